"""Names on the wire: topics, message types, QoS profiles and the keys of a run's bag.

Every topic, QoS profile and bag metadata key of the graph is defined here
once; nodes, the recorder and the bag tools import them from here.

Per agent namespace ``ns``: ``/<ns>/odom`` or ``/<ns>/pose`` and
``/<ns>/detection`` from the robot, ``/<ns>/cmd_vel`` to it.  The controller
publishes ``/coverage/status``, ``/coverage/markers``, ``/coverage/density``
and ``/diagnostics``; the simulator ``/sim/ground_truth`` and ``/clock``.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    "CLOCK_TOPIC", "COMMAND_QOS", "CONTROLLER_NODE", "DENSITY_TOPIC", "DIAGNOSTICS_TOPIC", "GROUND_TRUTH_TOPIC",
    "INPUT_QOS", "KIND_ORDER", "MARKERS_TOPIC", "MSGTYPES", "PARAMETERS_PREFIX", "RECORDING_LOSSES", "ROBOT_QOS",
    "RUN_METADATA",
    "SCENARIO_ATTACHMENT", "STATUS_QOS_DEPTH", "STATUS_TOPIC", "TRUTH_QOS", "TWIST_STAMPED", "agent_topic",
    "compatible_qos", "message_class", "split_agent_topic", "topic_kind",
]

CLOCK_TOPIC = "/clock"
STATUS_TOPIC = "/coverage/status"
DIAGNOSTICS_TOPIC = "/diagnostics"
MARKERS_TOPIC = "/coverage/markers"
DENSITY_TOPIC = "/coverage/density"
GROUND_TRUTH_TOPIC = "/sim/ground_truth"
#: per-agent topic kinds (``/<ns>/<kind>``)
AGENT_KINDS = ("odom", "pose", "detection", "cmd_vel")

#: the bag's attachment holding the scenario YAML (targets included: the figures and metrics need them)
SCENARIO_ATTACHMENT = "scenario.yaml"
#: the bag's metadata record describing the run (``mode``, ``scenario``, ``agents``, ...)
RUN_METADATA = "coverage_run"
#: prefix of the bag's metadata records of a node's parameters (``parameters:/controller``), values JSON
PARAMETERS_PREFIX = "parameters:"
#: the bag's metadata record of what the recorder could not record, per topic (values JSON: ``sequence_gaps``,
#: ``sample_lost``, ``write_failures``), written when it closes the bag
RECORDING_LOSSES = "recording_losses"
CONTROLLER_NODE = "/controller"

# --------------------------------------------------------------------------- QoS
# The controller's per-agent subscriptions are best effort, keep-last 1.  A step uses the latest pose and the
# latest detection of each agent and nothing older, so a deeper queue only makes a loaded controller work through
# stale samples (with depth 10, 200 agents at 20 Hz put poses 0.5 s old into the steps).  A best-effort reader
# matches every writer, a reliable one only reliable writers, and odometry often comes with the sensor-data QoS
# (best effort), which a reliable subscription never hears.
INPUT_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
#: the controller's commands: reliable (matches every subscriber), keep-last 1 (only the latest command matters)
COMMAND_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
#: a robot's side (the simulator): odometry and detections out, cmd_vel in; reliable keep-last 10 (a reliable
#: writer matches every reader; the cmd_vel reader is reliable as lockstep needs every command)
ROBOT_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
#: the simulator's ground truth: deeper, so an observer never loses a sample
TRUTH_QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
#: keep-last depth of the controller's status, markers, density and diagnostics publishers
STATUS_QOS_DEPTH = 10


def compatible_qos(*, best_effort: Sequence[bool], transient_local: Sequence[bool], depth: int) -> QoSProfile:
    """A reader's QoS that matches every writer of a topic (rosbag2's rule for recording and playing back).

    Best effort if any writer is (a reliable reader never hears a best-effort
    writer); transient local only if every writer is; keep-last ``depth``.

    Parameters
    ----------
    best_effort, transient_local : sequence of bool
        One per writer.
    depth : int
    """
    rel = ReliabilityPolicy.BEST_EFFORT if any(best_effort) else ReliabilityPolicy.RELIABLE
    dur = (DurabilityPolicy.TRANSIENT_LOCAL if len(transient_local) and all(transient_local)
           else DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=rel, durability=dur)

#: Type of each topic kind (``cmd_vel`` may also be ``geometry_msgs/msg/TwistStamped``).
MSGTYPES: dict[str, str] = {
    "clock": "rosgraph_msgs/msg/Clock",
    "odom": "nav_msgs/msg/Odometry",
    "pose": "geometry_msgs/msg/PoseStamped",
    "detection": "coverage_interfaces/msg/Detection",
    "cmd_vel": "geometry_msgs/msg/Twist",
    "status": "coverage_interfaces/msg/CoverageStatus",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "markers": "visualization_msgs/msg/MarkerArray",
    "density": "nav_msgs/msg/OccupancyGrid",
    "ground_truth": "geometry_msgs/msg/PoseArray",
}


TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"


#: Order of the kinds of messages that share one log time (a headless step): inputs before outputs.
KIND_ORDER: dict[str, int] = {"clock": 0, "ground_truth": 1, "odom": 2, "pose": 2, "detection": 3, "cmd_vel": 4,
                              "status": 5, "diagnostics": 6, "markers": 7, "density": 8}


_GLOBAL_TOPICS = {CLOCK_TOPIC: "clock", STATUS_TOPIC: "status", DIAGNOSTICS_TOPIC: "diagnostics",
                  MARKERS_TOPIC: "markers", DENSITY_TOPIC: "density", GROUND_TRUTH_TOPIC: "ground_truth"}


def agent_topic(namespace: str, kind: str) -> str:
    """``/<ns>/<kind>`` for an agent namespace (leading/trailing slashes ignored)."""
    return f"/{namespace.strip('/')}/{kind}"


def split_agent_topic(topic: str) -> tuple[str, str] | None:
    """``(namespace, kind)`` of ``/<ns>/odom|pose|detection|cmd_vel``, else None."""
    ns, _, kind = topic.strip("/").rpartition("/")
    if ns and kind in AGENT_KINDS:
        return ns, kind
    return None


def topic_kind(topic: str) -> str | None:
    """The kind (a key of :data:`KIND_ORDER`) of a topic of the graph, or None for another topic."""
    if topic in _GLOBAL_TOPICS:
        return _GLOBAL_TOPICS[topic]
    split = split_agent_topic(topic)
    return split[1] if split else None


def message_class(msgtype: str) -> type:
    """The rclpy message class of a type name such as ``nav_msgs/msg/Odometry``.

    Raises
    ------
    LookupError
        The package or the type is not installed (one line).
    """
    pkg, _, name = msgtype.replace("/msg/", "/").partition("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError) as exc:
        raise LookupError(f"message type {msgtype} is not installed ({exc})") from None
