"""TF on the wire: the ``tf2_msgs/TFMessage`` codec, the two multi-robot conventions, and poses from it.

A nav2-localised robot's position in the global frame exists only in TF, as the chain
``map -> odom -> base_link`` (the localiser's ``map -> odom``, the odometry's ``odom -> base_link``).
Two conventions keep the robots of a team apart (:class:`TfNaming`):

``namespaced``
    each robot's TF on its own topics ``<ns>/tf`` and ``<ns>/tf_static``, with unprefixed frames
    ``map``, ``odom``, ``base_link``: what nav2_bringup's remapping ``/tf -> tf`` gives.  One
    buffer per robot.
``prefixed``
    every robot on the one ``tf`` and ``tf_static`` of the team's namespace (``/tf`` in the root), with
    frames ``<ns>/odom`` and ``<ns>/base_link`` under a shared ``map``: what robot_state_publisher's
    ``frame_prefix`` and diff_drive_controller's ``tf_frame_prefix`` give.  One buffer for all.

:class:`TfPoses` feeds the TFMessage bytes of these topics into
:class:`~coverage_controller.core.transforms.TransformBuffer` s and looks each robot up
(:func:`~coverage_controller.core.transforms.locate`): the controller node and ``covctl check``
both use it, so that a bag re-runs on the poses the node took.  Decoding goes through rosbags'
Jazzy typestore, which knows ``tf2_msgs`` whether or not a ``tf2_msgs`` package is installed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.transforms import CACHE_TIME_S, Located, Transform, TransformBuffer, locate
from .frames import Reason, seconds_of
from .types import typestore

__all__ = ["MAX_TF_BYTES", "TF", "TF_CONVENTIONS", "TF_MSGTYPE", "TF_QOS", "TF_STATIC", "TF_STATIC_QOS",
           "TfNaming", "TfPoses", "TfUpdate", "tf_cdr", "transforms_from_cdr"]

TF = "tf"
TF_STATIC = "tf_static"
TF_MSGTYPE = "tf2_msgs/msg/TFMessage"
TF_CONVENTIONS = ("namespaced", "prefixed")
#: a TFMessage larger than this is refused unread (one TransformStamped is about 100 bytes with its names)
MAX_TF_BYTES = 4 << 20
#: tf2_ros' listener QoS: /tf reliable, volatile, keep-last 100
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                    history=HistoryPolicy.KEEP_LAST)
#: tf2_ros' static listener and broadcaster QoS: /tf_static reliable, transient local (a late reader gets it)
TF_STATIC_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)

#: ``(parent, child, transform)``: one TransformStamped
Edge = tuple[str, str, Transform]


def transforms_from_cdr(data: bytes) -> tuple[list[Edge], Reason]:
    """The transforms of a ``tf2_msgs/TFMessage``'s CDR bytes, or ``([], reason)``.

    Each ``(parent, child, Transform)``; a stamp of zero is kept as time 0.0 (a static
    broadcaster's stamp is ignored by the buffer).
    """
    if len(data) > MAX_TF_BYTES:
        return [], f"{len(data)} bytes (at most {MAX_TF_BYTES})"
    try:
        msg: Any = typestore().deserialize_cdr(bytes(data), TF_MSGTYPE)
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds on bad CDR (SerdeError, struct, index)
        return [], f"undecodable {TF_MSGTYPE}: {' '.join(str(exc).split())[:200]}"
    out: list[Edge] = []
    for ts in msg.transforms:
        t, q = ts.transform.translation, ts.transform.rotation
        stamp = seconds_of(ts.header.stamp.sec, ts.header.stamp.nanosec)
        out.append((str(ts.header.frame_id), str(ts.child_frame_id),
                    Transform((float(t.x), float(t.y), float(t.z)), (float(q.x), float(q.y), float(q.z), float(q.w)),
                              stamp)))
    return out, None


def tf_cdr(edges: Iterable[tuple[str, str, Sequence[float], float]]) -> bytes:
    """The CDR bytes of a TFMessage of planar transforms ``(parent, child, (x, y, yaw), stamp seconds)``."""
    store = typestore()
    types = store.types
    Time, Header = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/Header"]
    Vec, Quat = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Quaternion"]
    Tr, TrS = types["geometry_msgs/msg/Transform"], types["geometry_msgs/msg/TransformStamped"]
    out = []
    for parent, child, (x, y, yaw), stamp in edges:
        ns = int(round(max(float(stamp), 0.0) * 1e9))
        out.append(TrS(header=Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                                     frame_id=parent),
                       child_frame_id=child,
                       transform=Tr(translation=Vec(x=float(x), y=float(y), z=0.0),
                                    rotation=Quat(x=0.0, y=0.0, z=math.sin(float(yaw) / 2.0),
                                                  w=math.cos(float(yaw) / 2.0)))))
    return bytes(store.serialize_cdr(types[TF_MSGTYPE](transforms=out), TF_MSGTYPE))


@dataclass(frozen=True)
class TfNaming:
    """Frame and topic names of one multi-robot TF convention (see the module's docstring).

    Attributes
    ----------
    convention : {"namespaced", "prefixed"}
    global_frame, odom_frame, base_frame : str
        nav2's ``global_frame`` (map), ``odom_frame`` (odom) and ``robot_base_frame`` (base_link),
        unprefixed.
    """

    convention: str = "namespaced"
    global_frame: str = "map"
    odom_frame: str = "odom"
    base_frame: str = "base_link"

    def __post_init__(self) -> None:
        if self.convention not in TF_CONVENTIONS:
            raise ValueError(f"tf_convention must be one of {', '.join(TF_CONVENTIONS)}, got {self.convention!r}")
        for name in ("global_frame", "odom_frame", "base_frame"):
            value = getattr(self, name)
            if not value or value.strip("/") != value or " " in value:
                raise ValueError(f"{name} must be a frame name without slashes at its ends, got {value!r}")

    def frames(self, agent: str) -> tuple[str, str, str]:
        """``(global, odom, base)`` frames of ``agent``."""
        if self.convention == "namespaced":
            return self.global_frame, self.odom_frame, self.base_frame
        a = agent.strip("/")
        return self.global_frame, f"{a}/{self.odom_frame}", f"{a}/{self.base_frame}"

    def topic(self, agent: str, *, static: bool) -> str:
        """The relative name of the topic ``agent``'s TF comes on (``<ns>/tf``, or the team's ``tf``)."""
        kind = TF_STATIC if static else TF
        return f"{agent.strip('/')}/{kind}" if self.convention == "namespaced" else kind

    def sources(self, agents: Sequence[str]) -> list[tuple[str, bool]]:
        """``(relative topic, static)`` of every topic to listen to, in the order :meth:`TfPoses.feed` numbers them
        (source ``k``: topic ``k``)."""
        if self.convention == "namespaced":
            return [(self.topic(a, static=s), s) for a in agents for s in (False, True)]
        return [(TF, False), (TF_STATIC, True)]


@dataclass(frozen=True)
class TfUpdate:
    """What :meth:`TfPoses.feed` made of one TFMessage.

    Attributes
    ----------
    poses : tuple of (int, Located)
        Agents whose chain has a newer time than their last pose, with the pose.
    refused : tuple of (int, str)
        ``(agent, reason)`` per refused transform or failed lookup; agent -1 when the transform
        names no agent's frame (prefixed convention).
    """

    poses: tuple[tuple[int, Located], ...]
    refused: tuple[tuple[int, str], ...]


class TfPoses:
    """Each agent's pose from TF (one code path for the node and the bag check).

    Parameters
    ----------
    agents : sequence of str
        Agent namespaces, in the controller's order.
    naming : TfNaming
    cache_time : float
        Seconds each buffer keeps.
    """

    def __init__(self, agents: Sequence[str], naming: TfNaming, *, cache_time: float = CACHE_TIME_S) -> None:
        self.agents = [a.strip("/") for a in agents]
        self.naming = naming
        self.sources = naming.sources(self.agents)
        n = len(self.agents)
        if naming.convention == "namespaced":
            self.buffers = [TransformBuffer(cache_time=cache_time) for _ in range(n)]
            self._buffer_of = list(range(n))
        else:
            self.buffers = [TransformBuffer(cache_time=cache_time)]
            self._buffer_of = [0] * n
        self._frames = [naming.frames(a) for a in self.agents]
        self._by_prefix = {a: i for i, a in enumerate(self.agents)}
        self.last_stamp = [-math.inf] * n          # the time of each agent's latest pose given out

    def clear(self) -> None:
        """Forget every transform (the clock went back); the next poses start afresh."""
        for b in self.buffers:
            b.clear()
        self.last_stamp = [-math.inf] * len(self.agents)

    def _agent_of(self, source: int, child: str) -> int:
        if self.naming.convention == "namespaced":
            return source // 2
        return self._by_prefix.get(child.partition("/")[0], -1) if "/" in child else -1

    def feed(self, source: int, data: bytes) -> TfUpdate:
        """Take the bytes of one TFMessage of source ``source`` (an index of :attr:`sources`) and look the
        agents it concerns up again."""
        _topic, static = self.sources[source]
        edges, why = transforms_from_cdr(data)
        if why is not None:
            return TfUpdate((), ((source // 2 if self.naming.convention == "namespaced" else -1, why),))
        return self.take(source, edges, static=static)

    def take(self, source: int, edges: Sequence[Edge], *, static: bool) -> TfUpdate:
        """:meth:`feed` of already decoded transforms."""
        b = source // 2 if self.naming.convention == "namespaced" else 0
        buffer = self.buffers[b]
        refused: list[tuple[int, str]] = []
        changed = False
        for parent, child, transform in edges:
            why = buffer.set_transform(parent, child, transform, static=static)
            if why is None:
                changed = True
            else:
                refused.append((self._agent_of(source, child.lstrip("/")), why))
        if not changed or static:
            # a static edge makes no newer chain time: the poses wait for the dynamic edges (and a tf_static that
            # arrives first, as a transient-local one does, is no refusal of a map frame that has not come yet)
            return TfUpdate((), tuple(refused))
        poses = []
        known = buffer.frames
        for i in (range(len(self.agents)) if self.naming.convention == "prefixed" else (b,)):
            g, o, base = self._frames[i]
            if self.naming.convention == "prefixed" and base not in known:
                continue                                 # this robot's TF has not come yet
            got, why = locate(buffer, global_frame=g, odom_frame=o, base_frame=base)
            if got is None:
                refused.append((i, why))
                continue
            stamp = got.stamp if got.stamp is not None else -math.inf
            if got.stamp is not None and stamp <= self.last_stamp[i]:
                continue                                 # nothing newer (a localiser's sample ahead of odometry)
            self.last_stamp[i] = stamp
            poses.append((i, got))
        return TfUpdate(tuple(poses), tuple(refused))
