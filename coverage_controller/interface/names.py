"""Names on the wire: topics, message types, QoS profiles and the keys of a run's bag.

Every topic, QoS profile and bag metadata key of the graph is defined here
once; nodes, the recorder and the bag tools import them from here.

Nodes create their endpoints with *relative* names, so that one namespace
(``-r __ns:=/team1``, a launch ``namespace``) moves a whole team: per agent
namespace ``ns``, ``<ns>/odom`` or ``<ns>/pose`` and ``<ns>/detection`` from the
robot, ``<ns>/cmd_vel`` to it; the controller's ``coverage/status``,
``coverage/markers`` and ``coverage/density``; the simulator's
``sim/ground_truth``.  Two names stay absolute, by ROS convention: ``/clock``
(every node's time source listens there; a namespaced simulated team remaps
it, see :mod:`coverage_controller.tools.description`) and ``/diagnostics``
(one aggregated topic per domain; each controller's status is named after its
node, :func:`diagnostic_name`, so that teams stay apart on it).

Bags hold resolved (absolute) names: :func:`qualify` and the ``*_TOPIC``
constants (the names in the root namespace) give them.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    "AGENT_KINDS", "CLOCK_TOPIC", "COMMAND_QOS", "CONTROLLER_NODE", "CONTROLLER_NODE_NAME", "DENSITY",
    "DENSITY_TOPIC", "DIAGNOSTICS_TOPIC", "GROUND_TRUTH", "GROUND_TRUTH_TOPIC", "INPUT_QOS", "KIND_ORDER",
    "LEGACY_DIAGNOSTIC_NAME", "MARKERS", "MARKERS_TOPIC", "MSGTYPES", "PARAMETERS_PREFIX", "RECORDING_LOSSES",
    "ROBOT_QOS", "RUN_METADATA", "SCENARIO_ATTACHMENT", "STATUS", "STATUS_QOS_DEPTH", "STATUS_TOPIC", "TF_KINDS",
    "TRUTH_QOS",
    "TWIST_STAMPED", "agent_name", "agent_topic", "compatible_qos", "diagnostic_name", "message_class",
    "namespace_of", "normalize_namespace", "qualify", "split_agent_topic", "topic_kind",
]

# --------------------------------------------------------------------------- names
#: relative names, resolved in the node's namespace
STATUS = "coverage/status"
MARKERS = "coverage/markers"
DENSITY = "coverage/density"
GROUND_TRUTH = "sim/ground_truth"
#: absolute names (ROS convention)
CLOCK_TOPIC = "/clock"
DIAGNOSTICS_TOPIC = "/diagnostics"
#: per-agent topic kinds (``<ns>/<kind>``)
AGENT_KINDS = ("odom", "pose", "detection", "cmd_vel", "tf", "tf_static")
#: the team's TF topics (relative: ``/tf`` and ``/tf_static`` in the root namespace; :mod:`.tf`)
TF_KINDS = ("tf", "tf_static")


def normalize_namespace(namespace: str | None) -> str:
    """A namespace as rcl writes it: ``"/"`` for the root, else ``"/a/b"`` (no trailing slash)."""
    parts = [p for p in (namespace or "").split("/") if p]
    return "/" + "/".join(parts)


def qualify(name: str, namespace: str | None = "/") -> str:
    """The absolute name of topic or node ``name`` in ``namespace`` (an absolute ``name`` is kept)."""
    if name.startswith("/"):
        return name
    ns = normalize_namespace(namespace)
    return f"{ns.rstrip('/')}/{name.strip('/')}"


def namespace_of(fully_qualified: str) -> str:
    """The namespace of a fully qualified node or topic name (``/team1/controller`` -> ``/team1``)."""
    return normalize_namespace(fully_qualified.rpartition("/")[0])


#: the names in the root namespace: what a graph started without a namespace, and every headless bag, holds
STATUS_TOPIC = qualify(STATUS)
MARKERS_TOPIC = qualify(MARKERS)
DENSITY_TOPIC = qualify(DENSITY)
GROUND_TRUTH_TOPIC = qualify(GROUND_TRUTH)

#: the bag's attachment holding the scenario YAML (targets included: the figures and metrics need them)
SCENARIO_ATTACHMENT = "scenario.yaml"
#: the bag's metadata record describing the run (``mode``, ``scenario``, ``agents``, ``namespace``, ...)
RUN_METADATA = "coverage_run"
#: prefix of the bag's metadata records of a node's parameters (``parameters:/controller``), values JSON
PARAMETERS_PREFIX = "parameters:"
#: the controller's node name, and its fully qualified name in the root namespace
CONTROLLER_NODE_NAME = "controller"
CONTROLLER_NODE = qualify(CONTROLLER_NODE_NAME)
#: the name of the controller's DiagnosticStatus before it was named after the node (headless bags keep it)
LEGACY_DIAGNOSTIC_NAME = "coverage_controller"


def diagnostic_name(node_fqn: str) -> str:
    """The name of a controller's ``DiagnosticStatus`` on ``/diagnostics``: ``"<node>: coverage step"``.

    ``/diagnostics`` is one topic for the whole domain, so the status is named
    after the node's fully qualified name (``team1/controller: coverage step``,
    diagnostic_updater's ``node: task`` form): an aggregator groups teams by
    it, and the bag reader and ``covctl run`` keep only their own team's.
    """
    return f"{node_fqn.strip('/')}: coverage step"

#: the bag's metadata record of what the recorder could not record, per topic (values JSON: ``sequence_gaps``,
#: ``sample_lost``, ``write_failures``), written when it closes the bag
RECORDING_LOSSES = "recording_losses"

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
    "tf": "tf2_msgs/msg/TFMessage",
    "tf_static": "tf2_msgs/msg/TFMessage",
}


TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"


#: Order of the kinds of messages that share one log time (a headless step): inputs before outputs.
KIND_ORDER: dict[str, int] = {"clock": 0, "ground_truth": 1, "odom": 2, "pose": 2, "detection": 3, "cmd_vel": 4,
                              "status": 5, "diagnostics": 6, "markers": 7, "density": 8, "tf_static": 2, "tf": 2}


_GLOBAL_KINDS = {STATUS: "status", MARKERS: "markers", DENSITY: "density", GROUND_TRUTH: "ground_truth",
                 "tf": "tf", "tf_static": "tf_static"}
_ABSOLUTE_KINDS = {DIAGNOSTICS_TOPIC: "diagnostics"}


def agent_name(agent: str, kind: str) -> str:
    """``<agent>/<kind>``: the relative name of an agent's topic (the node's namespace goes in front)."""
    return f"{agent.strip('/')}/{kind}"


def agent_topic(agent: str, kind: str, namespace: str | None = "/") -> str:
    """``/<namespace>/<agent>/<kind>``: the resolved name of an agent's topic (leading/trailing slashes ignored)."""
    return qualify(agent_name(agent, kind), namespace)


def _relative(topic: str, namespace: str | None) -> str | None:
    """``topic`` relative to ``namespace`` (``None`` when it is not inside it)."""
    ns = normalize_namespace(namespace).rstrip("/")
    if not topic.startswith(ns + "/"):
        return None
    return topic[len(ns) + 1:]


def split_agent_topic(topic: str, namespace: str | None = "/") -> tuple[str, str] | None:
    """``(agent, kind)`` of ``/<namespace>/<agent>/odom|pose|detection|cmd_vel|tf|tf_static``, else None."""
    rel = _relative(topic, namespace)
    if rel is None:
        return None
    ns, _, kind = rel.strip("/").rpartition("/")
    if ns and kind in AGENT_KINDS:
        return ns, kind
    return None


def topic_kind(topic: str, namespace: str | None = "/", *, clock_topic: str = CLOCK_TOPIC) -> str | None:
    """The kind (a key of :data:`KIND_ORDER`) of a resolved topic of the graph in ``namespace``, or None.

    ``clock_topic`` is where the graph's clock was (``/clock``, or a team's own ``/<ns>/clock``).
    """
    if topic == clock_topic:
        return "clock"
    if topic in _ABSOLUTE_KINDS:
        return _ABSOLUTE_KINDS[topic]
    rel = _relative(topic, namespace)
    if rel in _GLOBAL_KINDS:
        return _GLOBAL_KINDS[rel]
    split = split_agent_topic(topic, namespace)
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
