"""``pose_source: tf``: the controller's poses from each robot's TF, the way nav2 publishes it.

The node subscribes the TF topics of the convention (:class:`~coverage_controller.interface.tf.TfNaming`:
``<ns>/tf`` and ``<ns>/tf_static`` per robot, or the team's one ``tf`` and ``tf_static`` with prefixed
frames), feeds every message to :class:`~coverage_controller.interface.tf.TfPoses` (the code ``covctl
check`` replays a bag with) and hands each new pose to the node's one pose path with the localiser's
frame (:meth:`ControlLoop.pose`'s ``frame``).  A refused transform or a lookup that fails is a throttled
warning naming the robot and why; nothing stops the team.  Parameters: :data:`TF_PARAMETERS`
(nav2's names and defaults).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
from rclpy.node import Node
from tf2_msgs.msg import TFMessage

from ..core.errors import ConfigError
from ..interface.params import ParamSpec
from ..interface.tf import TF_CONVENTIONS, TF_QOS, TF_STATIC_QOS, TfNaming, TfPoses

__all__ = ["RELOCALISATION_LOG_M", "TF_PARAMETERS", "TfSource", "naming_of", "relocalisation_line"]

TF_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("global_frame", str, "map", "pose_source tf: the global frame poses are looked up in (nav2's "
              "global_frame); must be world_frame", read_only=True),
    ParamSpec("odom_frame", str, "odom", "pose_source tf: each robot's odometry frame (nav2's odom_frame); "
              "a change of global_frame -> odom_frame is a relocalisation", read_only=True),
    ParamSpec("robot_base_frame", str, "base_link", "pose_source tf: each robot's base frame (nav2's "
              "robot_base_frame)", read_only=True),
    ParamSpec("tf_convention", str, "namespaced", "pose_source tf: namespaced (<ns>/tf and <ns>/tf_static, "
              "frames unprefixed, as nav2_bringup remaps) or prefixed (the team's tf and tf_static, frames "
              "<ns>/odom_frame and <ns>/robot_base_frame, as robot_state_publisher's frame_prefix gives)",
              read_only=True),
)

#: a relocalisation that moves a robot's pose farther than this (m) is logged (smaller ones are the localiser's
#: ordinary corrections, taken as silently as an odometry pose)
RELOCALISATION_LOG_M = 0.05


def naming_of(values: dict[str, Any], *, world_frame: str) -> TfNaming:
    """The :class:`TfNaming` of the node's parameter values (ConfigError naming a bad one)."""
    if values["tf_convention"] not in TF_CONVENTIONS:
        raise ConfigError("tf_convention", f"must be one of {', '.join(TF_CONVENTIONS)}, got "
                                           f"{values['tf_convention']!r}")
    if values["global_frame"] != world_frame:
        raise ConfigError("global_frame", f"poses from TF are looked up in global_frame {values['global_frame']!r}, "
                                          f"but detections and markers are in world_frame {world_frame!r}: set "
                                          f"both to the same frame (world_frame:={values['global_frame']})")
    try:
        return TfNaming(convention=values["tf_convention"], global_frame=values["global_frame"],
                        odom_frame=values["odom_frame"], base_frame=values["robot_base_frame"])
    except ValueError as exc:
        key = str(exc).split(" ")[0]
        raise ConfigError(key if key in {s.name for s in TF_PARAMETERS} else "tf_convention", str(exc)) from None


class TfSource:
    """The TF subscriptions of a controller node.

    Parameters
    ----------
    node : rclpy.node.Node
    agents : list of str
    naming : TfNaming
    take : callable
        ``take(agent, pose (3,), stamp or None, frame)``: the node's pose path.
    refuse : callable
        ``refuse(agent, reason)``: a throttled warning (agent -1: a transform of no agent's frames).
    """

    def __init__(self, node: Node, agents: list[str], naming: TfNaming, *,
                 take: Callable[[int, np.ndarray, float | None, tuple[float, float, float]], Any],
                 refuse: Callable[[int, str], None]) -> None:
        self.poses = TfPoses(agents, naming)
        self.naming = naming
        self._take = take
        self._refuse = refuse
        self.topics = [node.resolve_topic_name(topic) for topic, _ in self.poses.sources]
        self.subscriptions = [
            node.create_subscription(TFMessage, topic, partial(self._on_tf, k), TF_STATIC_QOS if static else TF_QOS,
                                     raw=True)
            for k, (topic, static) in enumerate(self.poses.sources)]

    def clear(self) -> None:
        """The clock went back: forget every transform (as tf2_ros' buffer does on a jump back)."""
        self.poses.clear()

    def _on_tf(self, source: int, data: bytes) -> None:
        update = self.poses.feed(source, data)
        for i, why in update.refused:
            self._refuse(i, why)
        for i, got in update.poses:
            self._take(i, np.array(got.pose, dtype=float), got.stamp, got.frame)


def relocalisation_line(agent: str, metres: float, window: float) -> str:
    """The log line of a relocalisation (``metres`` it moved the robot's pose)."""
    return (f"{agent} relocalised: its localiser's map -> odom moved it {metres:.2f} m without motion; taken as "
            f"its place (not a second pose source), its safety radius {metres:.2f} m wider for "
            f"{window:g} s")
