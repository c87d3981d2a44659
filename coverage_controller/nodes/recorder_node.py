"""The ``recorder`` node: every topic of the coverage graph into a rosbag2 bag (MCAP storage).

It records the topics of its own namespace, resolved as the other nodes resolve them (per agent in
``agents``: odometry or pose, detection, cmd_vel; the status, ``/clock``, ``/diagnostics``, the ground
truth, and on request the markers, the density and ``extra_topics``), as raw CDR bytes with their
receive time, like ``ros2 bag record``; the graph is polled every ``discovery_period_s`` for late
publishers, other types and QoS.  The scenario, the run record and the nodes' parameters travel inside
the bag.  SIGINT and SIGTERM drain what has arrived and close the bag; after SIGKILL ``covctl bag
recover`` keeps all but the last 0.25 s.  A failing write is logged and counted, never fatal.  What it
could not record (sequence gaps, sample-lost events, failed writes) is logged and stored as the bag's
``recording_losses`` record.  Details: ``docs/bags.md``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ..bag import BagWriter, qos_profile
from ..bag.errors import BagError
from ..core.errors import ConfigError
from ..interface.map_source import MAP_TOPIC
from ..interface.names import (
    CLOCK_TOPIC,
    CONTROLLER_NODE_NAME,
    DENSITY,
    DIAGNOSTICS_TOPIC,
    GROUND_TRUTH,
    MARKERS,
    MSGTYPES,
    PARAMETERS_PREFIX,
    RECORDING_LOSSES,
    RUN_METADATA,
    SCENARIO_ATTACHMENT,
    STATUS,
    TF_KINDS,
    agent_name,
    compatible_qos,
    message_class,
    qualify,
    split_agent_topic,
)
from ..interface.params import ParamSpec, declare, parameter_names_of, parameter_values_of, ros_literal
from ..interface.runtime import spin_node, stream_events
from ..scenarios import parse_scenario
from ..scenarios import scenario_text as read_scenario

__all__ = ["NODE_PARAMETERS", "RecorderNode", "SequenceGaps", "main", "parameter_names", "recorder_command",
           "recorder_parameters"]

_STRING_ARRAYS = {
    "agents": "agent namespaces (default: the scenario's agent names)",
    "extra_topics": "more topics to record (their type comes from the graph)",
    "capture_parameters_of": "nodes whose parameters are stored in the bag (default controller, sim_agents: "
                             "relative names are in this node's namespace)",
}
_CAPTURE_DEFAULT = [CONTROLLER_NODE_NAME, "sim_agents"]
#: How often the open chunk is closed and handed to the OS: what a SIGKILL loses at most (plus a chunk in flight).
FLUSH_PERIOD_S = 0.25
#: Wall seconds a parameter request of another node may go unanswered before it is sent again.
CAPTURE_RETRY_S = 5.0
#: Topics with a sample-lost event handler at most: the single-threaded executor re-enters every handler in
#: Python at each wait (measured, 600 topics: 149-158 us per message taken without, 186-201 us with; 120 topics:
#: no difference within the noise).  The global topics come first; sequence gaps are counted on every topic.
LOST_EVENT_TOPICS = 120

NODE_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("bag_dir", str, "", "bag directory to create (must not exist, or be empty)", read_only=True),
    ParamSpec("scenario", str, "", "built-in scenario name or YAML path; its text is stored in the bag",
              read_only=True),
    ParamSpec("record_markers", bool, False, "also record /coverage/markers", read_only=True),
    ParamSpec("record_density", bool, False, "also record /coverage/density", read_only=True),
    ParamSpec("record_ground_truth", bool, True, "also record /sim/ground_truth", read_only=True),
    ParamSpec("any_agent", bool, True, "also record the agent topics of namespaces not in agents",
              read_only=True),
    ParamSpec("cmd_vel_type", str, "auto", "auto (Twist until the graph says otherwise), twist or twist_stamped",
              read_only=True),
    ParamSpec("split_duration_s", float, 0.0, "start a new storage file after this many seconds (0: never)",
              read_only=True),
    ParamSpec("split_size_mb", float, 0.0, "start a new storage file after this many MB (0: never)",
              read_only=True),
    ParamSpec("compression", str, "none", "MCAP chunk compression: none, zstd or lz4", read_only=True),
    ParamSpec("queue_depth", int, 100, "keep-last depth of every subscription", read_only=True),
    ParamSpec("discovery_period_s", float, 0.25, "how often the graph is polled for topics (s)", read_only=True),
    ParamSpec("drain_timeout_s", float, 2.0, "on SIGINT/SIGTERM, take arrived messages for at most this long",
              read_only=True),
    ParamSpec("observe_timeout_s", float, 10.0, "/sim/ground_truth (what a simulator's wait_for_observers counts) "
              "is subscribed once /coverage/status and every agent topic has a matched publisher, so that time "
              "starts with everything recorded; after this many seconds (s) it is subscribed anyway",
              read_only=True),
    ParamSpec("stats_period_s", float, 10.0, "log a one-line summary this often (s; 0: only at the end)",
              read_only=True),
)


def parameter_names() -> set[str]:
    """Every parameter the node declares (besides rclpy's own ``use_sim_time``)."""
    return {*(s.name for s in NODE_PARAMETERS), *_STRING_ARRAYS}


def recorder_parameters(bag_dir: str | Path, *, agents: Sequence[str], scenario: str,
                        record_markers: bool = False, record_density: bool = False,
                        cmd_vel_stamped: bool | None = None, compression: str | None = None,
                        split_duration_s: float | None = None, split_size_mb: float | None = None,
                        capture_parameters_of: Sequence[str] | None = None,
                        parameters: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The recorder's parameters for a run, as Python values (e.g. for graph.py's ``ProcessSpec``).

    Parameters
    ----------
    bag_dir : str or pathlib.Path
        E.g. ``<out>/bag``; must not exist yet (or be empty).
    agents : sequence of str
        Agent namespaces.
    scenario : str
        Built-in name or YAML path (its text goes into the bag).
    record_markers, record_density : bool
    cmd_vel_stamped : bool, optional
        The controller's ``cmd_vel_stamped``; None lets the recorder find out from the graph.
    compression : {None, "zstd", "lz4"}
    split_duration_s, split_size_mb : float, optional
    capture_parameters_of : sequence of str, optional
        Default ``controller`` and ``sim_agents`` (in the recorder's namespace).
    parameters : mapping, optional
        Any other parameter of :data:`NODE_PARAMETERS` (e.g. ``queue_depth``).

    Returns
    -------
    dict
    """
    out: dict[str, Any] = {
        "bag_dir": str(bag_dir), "scenario": str(scenario), "agents": [str(a) for a in agents],
        "record_markers": bool(record_markers), "record_density": bool(record_density),
        "cmd_vel_type": "auto" if cmd_vel_stamped is None else ("twist_stamped" if cmd_vel_stamped else "twist"),
        "compression": compression or "none",
    }
    if split_duration_s:
        out["split_duration_s"] = float(split_duration_s)
    if split_size_mb:
        out["split_size_mb"] = float(split_size_mb)
    if capture_parameters_of is not None:
        out["capture_parameters_of"] = [str(n) for n in capture_parameters_of]
    out.update(parameters or {})
    return out


def recorder_command(bag_dir: str | Path, *, agents: Sequence[str], scenario: str, node_name: str = "recorder",
                     python: str | None = None, **options: Any) -> list[str]:
    """The command line that starts the recorder as a process (for ``covctl run`` / graph.py).

    Start it with :func:`coverage_controller.dds_env.graph_env` as environment
    (and the repository on ``PYTHONPATH``), before the simulator lets time
    run, and stop it with SIGINT or SIGTERM after the others: it then takes
    what has arrived, closes the bag and exits 0.  It logs ``recording to
    <bag_dir>`` once its subscriptions exist, and it subscribes
    ``/sim/ground_truth`` once ``/coverage/status`` and every agent topic has a
    matched publisher (``observe_timeout_s``), so a simulator with
    ``wait_for_observers`` counting it holds time until the recorder hears
    the whole graph: the bag starts at the controller's first step.

    Parameters
    ----------
    bag_dir, agents, scenario
        As :func:`recorder_parameters`.
    node_name : str
    python : str, optional
        Interpreter (default ``sys.executable``).
    **options
        The other keywords of :func:`recorder_parameters`.

    Returns
    -------
    list of str
    """
    params = recorder_parameters(bag_dir, agents=agents, scenario=scenario, **options)
    cmd = [python or sys.executable, "-m", "coverage_controller.nodes.recorder_node", "--ros-args",
           "-r", f"__node:={node_name}"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={ros_literal(v)}"]
    return cmd


# --------------------------------------------------------------------------- QoS


def _policy_name(value: Any) -> str:
    return getattr(value, "name", str(value)).lower()


def _adapted_qos(publishers: Sequence[Any], depth: int) -> QoSProfile:
    """Subscription QoS that matches every publisher (rosbag2's rule)."""
    profiles = [p.qos_profile for p in publishers]
    return compatible_qos(best_effort=[q.reliability == ReliabilityPolicy.BEST_EFFORT for q in profiles],
                          transient_local=[q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in profiles],
                          depth=depth)


def _offered(publishers: Sequence[Any]) -> list[Any]:
    out = []
    for p in publishers:
        q = p.qos_profile
        rel = "best_effort" if q.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable"
        dur = "transient_local" if q.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile"
        out.append(qos_profile(reliability=rel, durability=dur))
    return out or [qos_profile()]


def _qos_key(q: QoSProfile) -> tuple[str, str]:
    return _policy_name(q.reliability), _policy_name(q.durability)


class SequenceGaps:
    """Messages of one topic that never reached the node, from the publishers' sequence numbers.

    Every publisher numbers its messages 1, 2, 3, ... (rclpy gives the
    number in a raw subscription's message info, without the publisher's
    identity).  Each message continues the stream whose last number is the
    closest below its own; one not above any stream's last starts a stream (a
    new or restarted publisher).  The count is then the sum over the streams
    of their span less what was received, which does not depend on how
    interleaved numbers are told apart, only on where the streams start: it is
    exact with one publisher, and with several when the first message of
    each reaches the node (a flood that joins a running simulator).  A
    publisher already running when the node joins starts with a number far
    above 1: while there are fewer streams than the topic has publishers
    (``publishers``, from the graph), a message above every stream but the
    closest one by a gap starts a stream of its own, so that such a
    publisher's earlier messages are not counted as lost.  Numbers skipped
    after a stream's last received message are not known.

    Attributes
    ----------
    missing : int
        Sequence numbers skipped so far.
    """

    #: streams kept at most (publishers that come and go: the least recently continued is forgotten)
    MAX_STREAMS = 16

    def __init__(self) -> None:
        self.missing = 0
        self._last: list[int] = []

    def add(self, seq: int | None, publishers: int = 1) -> None:
        """Take one received message's publication sequence number (None: the middleware gives none).

        ``publishers`` is how many publishers the topic has now (from the graph).
        """
        if seq is None or seq <= 0:
            return
        best = -1
        for k, last in enumerate(self._last):
            if last < seq and (best < 0 or last > self._last[best]):
                best = k
        unseen = len(self._last) < publishers and best >= 0 and seq - self._last[best] > 1
        if best < 0 or unseen:
            if len(self._last) >= self.MAX_STREAMS:
                self._last.pop(0)
            self._last.append(seq)
            return
        self.missing += seq - self._last.pop(best) - 1
        self._last.append(seq)                     # the most recently continued stream last


@dataclass
class _Sub:
    topic: str
    msgtype: str
    qos: QoSProfile
    handle: Any
    in_bag: bool = False


@dataclass
class _Capture:
    """A node whose parameters are being asked for: its client, and when the last request went out."""
    client: AsyncParameterClient
    sent_at: float | None = None


# --------------------------------------------------------------------------- the node


class RecorderNode(Node):
    """Record the coverage graph's topics raw into a bag.

    Parameters
    ----------
    node_name : str
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).

    Raises
    ------
    ConfigError
        A parameter is invalid (one line naming it).
    BagError
        The bag directory cannot be created (exists and is not empty, ...).
    """

    #: rclpy.experimental.EventsExecutor (7.1.6) fails on raw subscriptions whose callback takes the message
    #: info (SystemError: null argument to internal routine)
    DEFAULT_EXECUTOR = "single"

    def __init__(self, node_name: str = "recorder", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = declare(self, NODE_PARAMETERS)
        for name, text in _STRING_ARRAYS.items():
            p = self.declare_parameter(name, Parameter.Type.STRING_ARRAY,
                                       ParameterDescriptor(name=name, description=text, read_only=True))
            v[name] = list(p.value) if p.value is not None else None
        self.values = v
        if not v["bag_dir"]:
            raise ConfigError("bag_dir", "must name the bag directory to create")
        if v["compression"] not in ("none", "zstd", "lz4"):
            raise ConfigError("compression", f"must be none, zstd or lz4, got {v['compression']!r}")
        if v["cmd_vel_type"] not in ("auto", "twist", "twist_stamped"):
            raise ConfigError("cmd_vel_type", f"must be auto, twist or twist_stamped, got {v['cmd_vel_type']!r}")
        for key in ("discovery_period_s", "drain_timeout_s"):
            if not (math.isfinite(v[key]) and v[key] > 0):
                raise ConfigError(key, f"must be a positive number, got {v[key]!r}")
        for key in ("split_duration_s", "split_size_mb", "stats_period_s", "observe_timeout_s"):
            if not (math.isfinite(v[key]) and v[key] >= 0):
                raise ConfigError(key, f"must be >= 0, got {v[key]!r}")
        if v["queue_depth"] < 1:
            raise ConfigError("queue_depth", f"must be >= 1, got {v['queue_depth']!r}")

        scenario_text, scenario_name, names = "", "", []
        if v["scenario"]:
            scenario_text, source = read_scenario(v["scenario"])
            sc = parse_scenario(scenario_text, source=source, default_name=Path(v["scenario"]).stem)
            scenario_name, names = sc.name, list(sc.agents.names)
        agents = v["agents"] if v["agents"] else names
        self.agents: list[str] = [a.strip("/") for a in agents]
        if any(not a for a in self.agents) or len(set(self.agents)) != len(self.agents):
            raise ConfigError("agents", f"must be distinct non-empty namespaces, got {agents!r}")
        self.namespace = self.get_namespace()
        self.capture = [qualify(n, self.namespace) for n in
                        (v["capture_parameters_of"] if v["capture_parameters_of"] is not None else _CAPTURE_DEFAULT)]
        self.depth = int(v["queue_depth"])
        # every name as the graph's nodes resolve it: this namespace, and any remapping given to this node too
        # (a namespaced simulated team has its own clock, /clock remapped to <ns>/clock)
        resolve = self.resolve_topic_name
        self.names = {"status": resolve(STATUS), "clock": resolve(CLOCK_TOPIC),
                      "diagnostics": resolve(DIAGNOSTICS_TOPIC), "markers": resolve(MARKERS),
                      "density": resolve(DENSITY), "ground_truth": resolve(GROUND_TRUTH)}
        try:
            self._extra = {resolve(t) for t in (v["extra_topics"] or [])}
        except RuntimeError as exc:             # rclpy's RCLError: not a valid topic name
            raise ConfigError("extra_topics", str(exc).split(", at ")[0]) from None

        # The timed flush runs here (flush_timer below), not in the writer's own thread, so that a failing
        # flush (disk full) is seen and its messages are counted as lost.
        self.bag = BagWriter(
            v["bag_dir"], compression=None if v["compression"] == "none" else v["compression"],
            max_bag_duration_s=v["split_duration_s"] or None,
            max_bag_size_bytes=int(v["split_size_mb"] * 1e6) or None, flush_interval_s=None).open()
        self.bag_dir = self.bag.path
        if scenario_text:
            self.bag.attach(SCENARIO_ATTACHMENT, scenario_text.encode("utf-8"), "application/yaml")
        self.bag.write_metadata(RUN_METADATA, {"mode": "live", "scenario": scenario_name,
                                               "agents": json.dumps(self.agents), "time": "receive (system clock)",
                                               "namespace": self.namespace, "clock_topic": self.names["clock"],
                                               "sequence": "publication"})
        self.bag.write_metadata(PARAMETERS_PREFIX + self.get_fully_qualified_name(),
                                {k: json.dumps(val) for k, val in v.items()})

        self.received = 0
        self.written = 0                 # handed to the writer without an error
        self.flushed = 0                 # of those, covered by the last successful flush (on disk after a kill)
        self.lost: Counter[str] = Counter()
        self.gaps: dict[str, SequenceGaps] = {}      # per topic: sequence numbers that never arrived
        self._publisher_counts: dict[str, int] = {}        # per topic: its publishers at the last discovery
        self.sample_lost: Counter[str] = Counter()   # per topic: the middleware's sample-lost events
        # topics with a sample-lost handler (the global ones are kept a place before the agents' fill the rest)
        self._lost_watch: set[str] = set(self.names.values())
        self.failed = ""                 # the first write error; after it nothing more is written
        self._since_flush: Counter[str] = Counter()
        self._subs: dict[str, _Sub] = {}
        self._captured: set[str] = set()
        self._warned: set[str] = set()
        self._capturing: dict[str, _Capture] = {}
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._tf_topics = {self.resolve_topic_name(kind) for kind in TF_KINDS}
        self._map_topic = self.resolve_topic_name(MAP_TOPIC)   # the map in use, transient local as published

        cmd_type = {"twist_stamped": "geometry_msgs/msg/TwistStamped"}.get(v["cmd_vel_type"], MSGTYPES["cmd_vel"])
        for ns in self.agents:
            for kind in ("odom", "detection"):
                self._subscribe(self._agent_topic(ns, kind), MSGTYPES[kind])
            self._subscribe(self._agent_topic(ns, "cmd_vel"), cmd_type)
        # the ground truth waits for the rest (see observe_timeout_s): a simulator holding time until the
        # recorder subscribes it then starts time only when the controller's status and commands are matched
        self._observing = False
        self._started = time.monotonic()
        for kind, on in (("status", True), ("clock", True), ("diagnostics", True),
                         ("markers", v["record_markers"]), ("density", v["record_density"])):
            if on:
                self._subscribe(self.names[kind], MSGTYPES[kind])
        self._discover()
        self._discovery = self.create_timer(v["discovery_period_s"], self._discover, clock=self._steady)
        self._flush_timer = self.create_timer(FLUSH_PERIOD_S, self._flush, clock=self._steady)
        self._stats = (self.create_timer(v["stats_period_s"], self._log_stats, clock=self._steady)
                       if v["stats_period_s"] > 0 else None)
        self.get_logger().info(f"recording to {self.bag_dir} ({len(self._subs)} topics so far, "
                               f"{len(self.agents)} agents)")

    # ------------------------------------------------------------------ topics

    def _agent_topic(self, agent: str, kind: str) -> str:
        return self.resolve_topic_name(agent_name(agent, kind))

    def _wanted(self, topic: str) -> bool:
        v = self.values
        names = self.names
        if topic in (names["status"], names["clock"], names["diagnostics"]) or topic in self._extra:
            return True
        if topic in self._tf_topics:                 # the team's TF (pose_source tf, frame prefixes on its tf)
            return True
        if topic == self._map_topic:                 # the walls (docs/maps.md): a map run's bag is self-contained
            return True
        if topic == names["ground_truth"]:
            return bool(v["record_ground_truth"])
        if topic == names["markers"]:
            return bool(v["record_markers"])
        if topic == names["density"]:
            return bool(v["record_density"])
        split = split_agent_topic(topic, self.namespace)
        return split is not None and (split[0] in self.agents or bool(v["any_agent"]))

    def _event_callbacks(self, topic: str) -> Any:
        """rclpy's default QoS event handlers on every topic but the agent topics of agents other than the first.

        :func:`~coverage_controller.interface.runtime.stream_events`' policy, as in the nodes: the single-threaded
        executor re-enters every handler in Python at each wait (600 agent subscriptions at 200 agents),
        and a QoS or type mismatch of a kind of agent topic shows on the first agent's.  A topic that is
        not an agent's counts as the first agent's; one of a namespace not in ``agents`` as another's.
        The first :data:`LOST_EVENT_TOPICS` topics have a sample-lost handler too (every topic has its
        sequence gaps counted).
        """
        split = split_agent_topic(topic, self.namespace)
        if split is None or not self.agents:
            index = 0
        else:
            index = self.agents.index(split[0]) if split[0] in self.agents else -1
        events = stream_events(index, publisher=False)
        if topic not in self._lost_watch and len(self._lost_watch) >= LOST_EVENT_TOPICS:
            return events
        self._lost_watch.add(topic)
        return SubscriptionEventCallbacks(message_lost=partial(self._on_sample_lost, topic),
                                          use_default_callbacks=events.use_default_callbacks)

    def _subscribe(self, topic: str, msgtype: str, qos: QoSProfile | None = None) -> None:
        qos = qos or _adapted_qos(self.get_publishers_info_by_topic(topic), self.depth)
        old = self._subs.get(topic)
        if old is not None and old.msgtype == msgtype and _qos_key(old.qos) == _qos_key(qos):
            return
        if old is not None and old.in_bag and old.msgtype != msgtype:
            self._log_once(f"type:{topic}", f"{topic} is now {msgtype}, but {old.msgtype} is in the bag: "
                                            "keeping the recorded type")
            return
        try:
            cls = message_class(msgtype)
        except LookupError as exc:
            self._log_once(f"class:{topic}", f"not recording {topic}: {exc}")
            return
        if old is not None and old.msgtype != msgtype:
            # one participant may not subscribe one topic with two types: the old one goes first
            self.destroy_subscription(old.handle)
        try:
            handle = self.create_subscription(cls, topic, partial(self._on_message, topic), qos, raw=True,
                                              event_callbacks=self._event_callbacks(topic))
        except (RuntimeError, InvalidHandle) as exc:        # rclpy's RCLError is a RuntimeError
            self._log_once(f"create:{topic}:{msgtype}", f"cannot subscribe {topic} as {msgtype}: "
                                                        f"{' '.join(str(exc).split())}")
            if old is not None and old.msgtype != msgtype:
                self._subs.pop(topic, None)
            return
        if old is not None:
            if old.msgtype == msgtype:   # same type: the new one first, then the old one goes (no gap)
                self.destroy_subscription(old.handle)
            self.get_logger().info(f"{topic}: re-subscribed as {msgtype}, QoS {'/'.join(_qos_key(qos))}")
        self._subs[topic] = _Sub(topic, msgtype, qos, handle, in_bag=old.in_bag if old else False)

    def _observe_when_matched(self) -> None:
        """Subscribe the ground truth once the control topics are matched (or the timeout has passed)."""
        if self._observing:
            return
        if not self.values["record_ground_truth"]:       # nothing to hold back (real robots: no simulator)
            self._observing = True
            return
        needed = [self.names["status"]] + [self._agent_topic(ns, kind) for ns in self.agents
                                           for kind in ("odom", "detection", "cmd_vel")]
        unmatched = [t for t in needed if t not in self._subs or self._subs[t].handle.get_publisher_count() == 0]
        waited = time.monotonic() - self._started
        if unmatched and waited < self.values["observe_timeout_s"]:
            return
        if unmatched:
            self.get_logger().warn(f"{len(unmatched)} topics still without a publisher after {waited:.1f} s "
                                   f"(e.g. {unmatched[0]}): observing the simulation anyway")
        self._observing = True
        self._subscribe(self.names["ground_truth"], MSGTYPES["ground_truth"])

    def _discover(self) -> None:
        for topic, _types in self.get_topic_names_and_types():
            if not self._wanted(topic) or (topic == self.names["ground_truth"] and not self._observing):
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            self._publisher_counts[topic] = len(pubs)
            types = sorted({p.topic_type for p in pubs})
            if not types:
                continue
            if len(types) != 1:
                self._log_once(f"types:{topic}", f"not recording {topic}: its publishers have several types {types}")
                continue
            self._subscribe(topic, types[0], _adapted_qos(pubs, self.depth))
        self._observe_when_matched()
        self._capture_parameters()

    # ------------------------------------------------------------------ parameters of the other nodes

    def _capture_parameters(self) -> None:
        """Ask each node of ``capture_parameters_of`` for its parameters, once its services are matched.

        A node can be in the graph before its parameter services are matched; a request sent then is lost
        and never answered (seen with two teams starting at once: a bag without the controller's
        parameters).  So a request goes out only once the services are ready, and one without an answer
        after :data:`CAPTURE_RETRY_S` is sent again.
        """
        present: set[str] | None = None
        now = time.monotonic()
        for node in self.capture:
            if node in self._captured:
                continue
            pending = self._capturing.get(node)
            if pending is None:
                if present is None:
                    present = {f"{ns.rstrip('/')}/{name}" for name, ns in self.get_node_names_and_namespaces()}
                if node not in present:
                    continue
                pending = self._capturing[node] = _Capture(AsyncParameterClient(self, node))
            if pending.sent_at is not None and now - pending.sent_at < CAPTURE_RETRY_S:
                continue
            if not pending.client.services_are_ready():
                continue
            pending.sent_at = now
            pending.client.list_parameters(callback=partial(self._on_parameter_names, node))

    def _on_parameter_names(self, node: str, future: Any) -> None:
        pending = self._capturing.get(node)
        if pending is None or node in self._captured or future.result() is None:
            return
        names = parameter_names_of(future.result())
        pending.sent_at = time.monotonic()
        pending.client.get_parameters(names, callback=partial(self._on_parameter_values, node, names))

    def _on_parameter_values(self, node: str, names: list[str], future: Any) -> None:
        if node in self._captured or future.result() is None:
            return
        values = parameter_values_of(names, future.result())
        try:
            self.bag.write_metadata(PARAMETERS_PREFIX + node, {k: json.dumps(val) for k, val in values.items()})
        except (BagError, OSError) as exc:
            self.get_logger().error(f"cannot store the parameters of {node}: {exc}")
            return
        self._captured.add(node)
        self._capturing.pop(node, None)
        self.get_logger().info(f"stored the {len(values)} parameters of {node}")

    # ------------------------------------------------------------------ messages

    def _on_sample_lost(self, topic: str, info: QoSMessageLostInfo) -> None:
        self.sample_lost[topic] += int(info.total_count_change)

    def _on_message(self, topic: str, raw: bytes, info: dict[str, Any]) -> None:
        self.received += 1
        gaps = self.gaps.get(topic)
        if gaps is None:
            gaps = self.gaps[topic] = SequenceGaps()
        gaps.add(info.get("publication_sequence_number"), self._publisher_counts.get(topic, 1))
        if self.failed:
            self._lose(topic)
            return
        received = info.get("received_timestamp") or time.time_ns()
        source = info.get("source_timestamp") or received
        sub = self._subs.get(topic)
        try:
            if sub is not None and not sub.in_bag:
                try:
                    self.bag.add_topic(topic, sub.msgtype, qos=_offered(self.get_publishers_info_by_topic(topic)))
                except BagError as exc:       # e.g. a type the bag's typestore does not know: this topic only
                    self._log_once(f"add:{topic}", f"not recording {topic}: {exc}")
                    self._lose(topic)
                    return
                sub.in_bag = True
            # the writer's DDS sequence number as the MCAP sequence: which messages of the status are the
            # controller's own (docs/bags.md, "Whose messages")
            self.bag.write_raw(topic, received, raw, publish_time_ns=source,
                               sequence=info.get("publication_sequence_number"))
        except OSError as exc:                # disk full, I/O error: the file ends here
            self._fail(exc, topic)
            return
        except BagError as exc:               # this message only (e.g. a bad timestamp)
            self._log_once(f"write:{topic}", f"message on {topic} not recorded: {exc}")
            self._lose(topic)
            return
        self.written += 1
        self._since_flush[topic] += 1

    def _flush(self) -> None:
        if self.failed or not self._since_flush:
            return
        try:
            self.bag.flush()
        except (BagError, OSError) as exc:
            self._fail(exc, None)
            return
        self.flushed = self.written
        self._since_flush.clear()

    def _fail(self, exc: BaseException, topic: str | None) -> None:
        """A write or a flush failed: what was not flushed is lost, and so is everything after it.

        The storage file is cut at the failed write (a partial record), and
        :func:`~coverage_controller.bag.recover` keeps what comes before it; so
        nothing more is written, every further message is counted as lost.
        """
        self.failed = " ".join(str(exc).split()) or type(exc).__name__
        self.lost.update(self._since_flush)
        self.written -= sum(self._since_flush.values())
        self._since_flush.clear()
        if topic is not None:
            self.lost[topic] += 1
        self.get_logger().error(
            f"write failed ({self.failed}): {sum(self.lost.values())} messages lost so far; the bag keeps the "
            f"{self.written} before; recording no more, counting what is lost (run: covctl bag recover "
            f"{self.bag_dir})")

    def _lose(self, topic: str) -> None:
        self.lost[topic] += 1
        total = sum(self.lost.values())
        if total in (10, 100, 1000) or total % 10000 == 0:
            self.get_logger().error(f"{total} messages lost so far ({self.failed})")

    def _log_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warn(text)

    def losses(self) -> dict[str, dict[str, int]]:
        """Per topic with a loss: ``sequence_gaps`` (never reached the node), ``sample_lost`` (the middleware's
        events) and ``write_failures`` (reached it, not written)."""
        out: dict[str, dict[str, int]] = {}
        for topic in sorted({*self.gaps, *self.sample_lost, *self.lost}):
            gaps = self.gaps[topic].missing if topic in self.gaps else 0
            row = {"sequence_gaps": gaps, "sample_lost": int(self.sample_lost[topic]),
                   "write_failures": int(self.lost[topic])}
            if any(row.values()):
                out[topic] = row
        return out

    @staticmethod
    def _not_recorded(row: Mapping[str, int]) -> int:
        """Messages of a topic not in the bag: those that never arrived (the sequence gaps, or the middleware's
        sample-lost count where it is higher: both count the same messages) and those not written."""
        return max(row["sequence_gaps"], row["sample_lost"]) + row["write_failures"]

    def _loss_text(self) -> str:
        """``"6858 messages not recorded: /agent_1/detection 6858 (6858 sequence gaps)"`` ("" when none)."""
        rows = self.losses()
        if not rows:
            return ""
        total = sum(self._not_recorded(r) for r in rows.values())
        worst = sorted(rows.items(), key=lambda kv: -self._not_recorded(kv[1]))[:3]
        parts = [f"{t} {self._not_recorded(r)} (" + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in r.items()
                                                               if v) + ")" for t, r in worst]
        more = f", and {len(rows) - 3} more topics" if len(rows) > 3 else ""
        return f"{total} messages not recorded: {'; '.join(parts)}{more}"

    def _log_stats(self) -> None:
        lost = self._loss_text()
        self.get_logger().info(f"{self.written} messages on {sum(s.in_bag for s in self._subs.values())} topics"
                               + (f"; {lost}" if lost else ""))

    # ------------------------------------------------------------------ stopping

    def on_shutdown(self, executor: Any) -> None:
        """On SIGINT/SIGTERM (:func:`~coverage_controller.interface.runtime.spin_node`): take what has already
        arrived (:meth:`drain`), then finish the bag (:meth:`close`)."""
        self.drain(executor)
        self.close()

    def drain(self, executor: Any, *, quiet_s: float = 0.2) -> None:
        """Take the messages that have already arrived: spin until quiet for ``quiet_s`` (bounded)."""
        deadline = time.monotonic() + float(self.values["drain_timeout_s"])
        quiet_since = time.monotonic()
        while time.monotonic() < deadline:
            before = self.received
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if self.received != before:
                quiet_since = now
            elif now - quiet_since >= quiet_s:
                return

    def close(self) -> None:
        """Stop the subscriptions and finish the bag (idempotent); logs the counts."""
        for sub in list(self._subs.values()):
            self.destroy_subscription(sub.handle)
        self._subs.clear()
        if self.bag.closed:
            return
        missing = [n for n in self.capture if n not in self._captured]
        if missing:
            self.get_logger().warn(f"the bag has no parameters of {', '.join(missing)}: "
                                   + ("no answer from its parameter services" if len(missing) == 1 else
                                      "no answer from their parameter services"))
        rows = self.losses()
        if rows and not self.failed:
            try:
                self.bag.write_metadata(RECORDING_LOSSES, {t: json.dumps(r) for t, r in rows.items()})
            except (BagError, OSError) as exc:
                self.get_logger().error(f"cannot store what was not recorded in the bag: {exc}")
        try:
            self.bag.close()
        except (BagError, OSError) as exc:
            if not self.failed:
                self._fail(exc, None)
            self.get_logger().error(f"the bag {self.bag_dir} was not finished ({self.failed}): "
                                    f"{self.written} messages written, {sum(self.lost.values())} messages lost; "
                                    f"run: covctl bag recover {self.bag_dir}")
            return
        lost = self._loss_text()
        self.get_logger().info(f"closed {self.bag_dir}: {self.written} messages" + (f"; {lost}" if lost else
                                                                                   ", none lost"))


# --------------------------------------------------------------------------- main


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``recorder``: record until SIGINT/SIGTERM, then close the bag; exit status 0.

    The signal handlers only set a flag, so a write is never interrupted half
    way; the spin loop notices, drains what has arrived and closes the bag.
    """
    return spin_node(RecorderNode, prog="recorder", args=args)


if __name__ == "__main__":
    sys.exit(main())
