"""Runs as bags: a headless run written to the bag a live run records, and a bag read back as a run.

Both kinds of run leave one bag layout (rosbag2, MCAP storage), so that
``coverage bag``, ``replay``, ``check`` and ``plot`` work on either:

==========================  ===================================  ==========================
topic                       type                                 per
==========================  ===================================  ==========================
``/clock``                  ``rosgraph_msgs/msg/Clock``          simulation tick
``/<ns>/odom``              ``nav_msgs/msg/Odometry``            agent and tick
``/<ns>/detection``         ``coverage_interfaces/msg/Detection`` agent and tick
``/<ns>/cmd_vel``           ``geometry_msgs/msg/Twist`` (or      agent and control step
                            ``TwistStamped``)
``/coverage/status``        ``coverage_interfaces/msg/CoverageStatus``  control step
``/diagnostics``            ``diagnostic_msgs/msg/DiagnosticArray``     control step
==========================  ===================================  ==========================

plus, in live runs, ``/sim/ground_truth`` and optionally ``/coverage/markers``
and ``/coverage/density``.  The bag describes itself: the scenario YAML is
the attachment ``scenario.yaml`` (targets included: the figures and metrics
need them, the controller never reads them), the run's kind and agents are
the metadata record ``coverage_run``, and the parameters of each node are the
records ``parameters:/<node>`` (values JSON-encoded).

Timestamps
----------
A headless bag is stamped with simulated time: every message of a control
step at ``t`` has log time ``t`` (ns), in the order clock, odometry,
detections, commands, status, diagnostics.  A live bag has the recorder's
receive times (system clock, as ``ros2 bag record``).  Readers therefore
order messages by log time and break ties by that same kind order
(:data:`KIND_ORDER`), and take the time axis of a run from the status
messages' header stamps (the controller's clock: simulated time), never from
log times.

Every message field is read or written by :mod:`coverage_controller.nodes.conversions`;
this module only serialises (``rclpy.serialization``) and arranges.
"""

from __future__ import annotations

import bisect
import importlib
import json
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .bag import BagReader, BagWriter
from .bag.errors import BagFormatError
from .core.config import ControllerConfig, ScenarioConfig
from .core.detected import SensorReport
from .core.dynamics import saturate
from .core.errors import CoverageError
from .results import RunData, Snapshot

if TYPE_CHECKING:
    from .simulate import StepRecord

__all__ = [
    "CLOCK_TOPIC", "DIAGNOSTICS_TOPIC", "GROUND_TRUTH_TOPIC", "KIND_ORDER", "MARKERS_TOPIC", "DENSITY_TOPIC",
    "MSGTYPES", "RUN_METADATA", "SCENARIO_ATTACHMENT", "STATUS_TOPIC",
    "HeadlessBagWriter", "RecordedRun", "RecordedStep", "agent_topic", "controller_parameters",
    "headless_controller_parameters", "message_class", "read_recorded", "record_headless", "run_from_bag",
    "split_agent_topic",
]

CLOCK_TOPIC = "/clock"
STATUS_TOPIC = "/coverage/status"
DIAGNOSTICS_TOPIC = "/diagnostics"
MARKERS_TOPIC = "/coverage/markers"
DENSITY_TOPIC = "/coverage/density"
GROUND_TRUTH_TOPIC = "/sim/ground_truth"
SCENARIO_ATTACHMENT = "scenario.yaml"
RUN_METADATA = "coverage_run"
PARAMETERS_PREFIX = "parameters:"
CONTROLLER_NODE = "/controller"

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
_AGENT_KINDS = ("odom", "pose", "detection", "cmd_vel")
_GLOBAL_TOPICS = {CLOCK_TOPIC: "clock", STATUS_TOPIC: "status", DIAGNOSTICS_TOPIC: "diagnostics",
                  MARKERS_TOPIC: "markers", DENSITY_TOPIC: "density", GROUND_TRUTH_TOPIC: "ground_truth"}


def agent_topic(namespace: str, kind: str) -> str:
    """``/<ns>/<kind>`` for an agent namespace (leading/trailing slashes ignored)."""
    return f"/{namespace.strip('/')}/{kind}"


def split_agent_topic(topic: str) -> tuple[str, str] | None:
    """``(namespace, kind)`` of ``/<ns>/odom|pose|detection|cmd_vel``, else None."""
    ns, _, kind = topic.strip("/").rpartition("/")
    if ns and kind in _AGENT_KINDS:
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


def _seconds_to_ns(t: float) -> int:
    return int(round(max(t, 0.0) * 1e9))


def _json_values(values: Mapping[str, Any]) -> dict[str, str]:
    def plain(v: Any) -> Any:
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, np.generic):
            return v.item()
        return v
    return {str(k): json.dumps(plain(v)) for k, v in values.items()}


# =========================================================================== parameters


def headless_controller_parameters(scenario: ScenarioConfig) -> dict[str, Any]:
    """The ``/controller`` node parameters that compute exactly what a headless run computes.

    Holonomic agents, plain Twist commands, poses from odometry in ``world``,
    and the scenario's controller settings as :func:`~.simulate.run_headless`
    uses them (no wall-clock time limit on the QP: a headless run is
    deterministic).
    """
    from .nodes.params import controller_values

    ctl = replace(scenario.controller, cbf=replace(scenario.controller.cbf, time_limit_fraction=0.0))
    return {"scenario": scenario.name, "agents": list(scenario.agents.names), "world_frame": "world",
            "cmd_vel_stamped": False, "robot_model": "holonomic", "lookahead": 0.1, "max_angular_speed": 2.0,
            "pose_source": "odom", "use_sim_time": True, "actuation_delay": 0.0, "future_stamp_tolerance": 0.1,
            **controller_values(ctl)}


@dataclass(frozen=True)
class ControllerSetup:
    """What a re-run of the controller on recorded inputs needs to know of the live node.

    Attributes
    ----------
    config : ControllerConfig
        The core's configuration (parameter overrides and the unicycle's
        ``d_min`` inflation applied, as the node does), with no wall-clock
        time limit on the QP: a re-run is a computation, not a real-time
        loop (a limit cut re-run solves wherever this machine's load put it:
        a 200-agent bag's check failed at the steps its own QPs were cut).
    robot_model : str
    lookahead, max_angular_speed : float
    world_frame : str
    pose_source : {"odom", "pose"}
    cmd_vel_stamped : bool
    future_stamp_tolerance : float
        A pose stamped further ahead of the controller's clock is taken at its receipt.
    actuation_delay : float
        The node's ``actuation_delay``: >= 0 a fixed value, < 0 measured (the
        control period plus the longest of its recent step times).
    source : str
        Where the parameters came from (``bag`` or ``scenario defaults``).
    """

    config: ControllerConfig
    robot_model: str
    lookahead: float
    max_angular_speed: float
    world_frame: str
    pose_source: str
    cmd_vel_stamped: bool
    future_stamp_tolerance: float
    actuation_delay: float
    source: str


def controller_parameters(scenario: ScenarioConfig, values: Mapping[str, Any] | None, *, n_agents: int
                          ) -> ControllerSetup:
    """Build the controller's setup from its recorded parameters, as the node builds it.

    Parameters
    ----------
    scenario : ScenarioConfig
        The scenario inside the bag (its controller settings are the defaults).
    values : mapping or None
        The ``/controller`` node's parameters (decoded); None: the defaults.
    n_agents : int

    Raises
    ------
    ConfigError
        A recorded value is not valid for the core (one line).
    """
    from .nodes.params import CONTROLLER_TABLE, config_from_values

    v = dict(values or {})
    robot_model = str(v.get("robot_model", "holonomic"))
    lookahead = float(v.get("lookahead", 0.1))
    inflation = 2.0 * lookahead if robot_model == "unicycle" else 0.0
    names = {s.name for s in CONTROLLER_TABLE}
    base = replace(scenario.controller, n_agents=n_agents)
    config = config_from_values({k: val for k, val in v.items() if k in names}, base=base,
                                d_min_inflation=inflation)
    config = replace(config, cbf=replace(config.cbf, time_limit_fraction=0.0))
    return ControllerSetup(config=config, robot_model=robot_model, lookahead=lookahead,
                           max_angular_speed=float(v.get("max_angular_speed", 2.0)),
                           world_frame=str(v.get("world_frame", "world")),
                           pose_source=str(v.get("pose_source", "odom")),
                           cmd_vel_stamped=bool(v.get("cmd_vel_stamped", False)),
                           future_stamp_tolerance=float(v.get("future_stamp_tolerance", 0.1)),
                           actuation_delay=float(v.get("actuation_delay", 0.0 if not values else -1.0)),
                           source="bag" if values else "scenario defaults")


# =========================================================================== writing a headless run


class HeadlessBagWriter:
    """Write a headless run to a bag, one control step at a time (``run_headless(on_step=...)``).

    Every message is built by :mod:`~coverage_controller.nodes.conversions`
    exactly as the live nodes build it, serialised with
    ``rclpy.serialization.serialize_message`` and written raw, stamped with
    the simulated time of its step.

    Parameters
    ----------
    bag_dir : pathlib.Path
        The bag directory to create.
    scenario : ScenarioConfig
    scenario_text : str
        The scenario YAML (stored as the attachment ``scenario.yaml``).
    compression : {None, "zstd", "lz4"}
    metadata : mapping, optional
        Extra entries for the ``coverage_run`` record.

    Raises
    ------
    BagError
        The directory exists and is not empty, or cannot be written.
    """

    def __init__(self, bag_dir: Path, *, scenario: ScenarioConfig, scenario_text: str,
                 compression: str | None = None, metadata: Mapping[str, str] | None = None) -> None:
        from rclpy.serialization import serialize_message

        from .nodes import conversions as cv

        self._cv = cv
        self._serialize = serialize_message
        self.scenario = scenario
        self.agents = [a.strip("/") for a in scenario.agents.names]
        self.frame = "world"
        self._max_speed = scenario.agents.max_speed
        self._applied = np.zeros((len(self.agents), 2))
        self.steps = 0
        # No timed flush: nothing runs concurrently and a crash loses the run anyway.
        self.bag = BagWriter(bag_dir, compression=compression, flush_interval_s=None).open()
        try:
            self.bag.add_topic(CLOCK_TOPIC, MSGTYPES["clock"])
            for ns in self.agents:
                for kind in ("odom", "detection", "cmd_vel"):
                    self.bag.add_topic(agent_topic(ns, kind), MSGTYPES[kind])
            self.bag.add_topic(STATUS_TOPIC, MSGTYPES["status"])
            self.bag.add_topic(DIAGNOSTICS_TOPIC, MSGTYPES["diagnostics"])
            self.bag.attach(SCENARIO_ATTACHMENT, scenario_text.encode("utf-8"), "application/yaml")
            self.bag.write_metadata(RUN_METADATA, {"mode": "headless", "scenario": scenario.name,
                                                   "agents": json.dumps(self.agents), "time": "simulated",
                                                   **dict(metadata or {})})
            self.bag.write_metadata(PARAMETERS_PREFIX + CONTROLLER_NODE,
                                    _json_values(headless_controller_parameters(scenario)))
        except BaseException:
            self.bag.close()
            raise

    def _write(self, topic: str, ts: int, msg: Any) -> None:
        self.bag.write_raw(topic, ts, self._serialize(msg))

    def on_step(self, rec: StepRecord) -> None:
        """Write one control step: clock, odometry, detections, commands, status, diagnostics."""
        cv = self._cv
        ts = _seconds_to_ns(rec.t)
        stamp = cv.time_message(rec.t)
        self._write(CLOCK_TOPIC, ts, cv.clock_message(rec.t))
        for i, ns in enumerate(self.agents):
            vel = (self._applied[i, 0], self._applied[i, 1], 0.0)
            self._write(agent_topic(ns, "odom"), ts, cv.odometry_message(
                position=rec.positions[i], yaw=0.0, velocity=vel, stamp=stamp, frame_id=self.frame,
                child_frame_id=cv.base_link(ns)))
        for rep in rec.reports:
            ns = self.agents[rep.agent]
            self._write(agent_topic(ns, "detection"), ts,
                        cv.report_to_detection(rep, agent=ns, stamp=stamp, frame_id=self.frame))
        vel = cv.commands_to_velocities(rec.commands, yaws=np.zeros(len(self.agents)), robot_model=cv.HOLONOMIC)
        for i, ns in enumerate(self.agents):
            self._write(agent_topic(ns, "cmd_vel"), ts, cv.velocity_to_twist(vel[i], stamped=False))
        self.steps += 1
        diag = rec.diagnostics
        # the consumed inputs are named by stamp, and a zero stamp means "none": the step at t = 0 names nothing
        # (its inputs are unambiguous anyway: everything published at t = 0)
        folded = np.zeros(len(self.agents), dtype=np.int64)
        folded[[rep.agent for rep in rec.reports]] = ts
        named = ts > 0
        self._write(STATUS_TOPIC, ts, cv.status_message(
            diag, agents=self.agents, step=self.steps, stamp=stamp, frame_id=self.frame,
            pose_times=np.full(len(self.agents), rec.t) if named else None,
            detection_stamps_ns=folded if named else None))
        self._write(DIAGNOSTICS_TOPIC, ts, cv.diagnostics_message(
            name="coverage_controller", stamp=stamp, ok=bool(diag.qp_ok), message=diag.qp_status,
            values={"step": self.steps, "step_time_ms": diag.step_time_s * 1e3,
                    "qp_solve_time_ms": diag.qp_solve_time_s * 1e3, "stale_agents": 0, "dropped": 0}))
        self._applied = saturate(rec.commands, self._max_speed)

    def close(self) -> None:
        """Finish the bag (idempotent)."""
        self.bag.close()

    def __enter__(self) -> HeadlessBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def record_headless(scenario: ScenarioConfig, bag_dir: Path, *, scenario_text: str,
                    progress: Callable[[float, float, int, int, float], None] | None = None,
                    compression: str | None = None) -> RunData:
    """Run a scenario headless and write its bag; return the run as :func:`~.simulate.run_headless` does."""
    from .simulate import run_headless

    with HeadlessBagWriter(bag_dir, scenario=scenario, scenario_text=scenario_text,
                           compression=compression) as writer:
        return run_headless(scenario, scenario_text=scenario_text, progress=progress, on_step=writer.on_step)


# =========================================================================== reading a bag back


@dataclass
class RecordedStep:
    """One control step as the bag shows it.

    Attributes
    ----------
    t : float
        The status header stamp (the controller's clock, s).
    step : int
        The status' step counter.
    waiting : bool
        The controller was waiting for agents (no core step ran).
    poses : (N, 3) float
        Latest ``(x, y, yaw)`` of each agent received before the step's
        outputs (NaN for an agent not heard from yet).
    pose_times : (N,) float
        The time each pose is taken at, as the controller takes it: its
        header stamp; for an unstamped (zero) stamp, or one further ahead
        than ``future_stamp_tolerance``, the controller's clock when it could
        first have had it (the latest ``/clock`` published before it; its
        log time when the bag has no clock).  A pose stamped before the
        agent's previous one is refused, as the node refuses it.  -inf for an
        agent not heard from.
    reports : list of SensorReport
        The latest detection of each agent published since the previous
        step's outputs, in the order the agents first reported (the node
        keeps one report per agent until its step).
    velocities : (N, 3) float
        The recorded body-frame commands ``(vx, vy, wz)`` (NaN where the bag
        has none for this step).
    stale : list of str
    status : dict
        The status' plain values (:func:`~coverage_controller.nodes.conversions.status_values`).
    step_time_ms : float
        From ``/diagnostics`` (NaN when not recorded).
    diagnostics : dict
        The step's ``/diagnostics`` values (strings), empty when not recorded.
    named_inputs : bool
        The status named the inputs the step consumed (``pose_times``,
        ``detection_stamps``) and the bag holds every one of them: ``poses``,
        ``pose_times`` and ``reports`` are then exactly the controller's, not
        an estimate from publish order.
    """

    t: float
    step: int
    waiting: bool
    poses: np.ndarray
    pose_times: np.ndarray
    reports: list[SensorReport]
    velocities: np.ndarray
    stale: list[str]
    status: dict[str, Any]
    step_time_ms: float = math.nan
    diagnostics: dict[str, str] = field(default_factory=dict)
    named_inputs: bool = False


@dataclass
class RecordedRun:
    """A bag's run: its scenario, the controller's setup and the steps.

    Attributes
    ----------
    path : pathlib.Path
    scenario : ScenarioConfig
    scenario_text : str
    agents : list of str
    setup : ControllerSetup
    mode : str
        ``headless`` or ``live`` (``unknown`` for a bag without the record).
    steps : list of RecordedStep
    dropped : dict
        Messages that did not convert, by reason (counted, as the node counts them).
    topics : dict
        ``{topic: (msgtype, count)}``.
    """

    path: Path
    scenario: ScenarioConfig
    scenario_text: str
    agents: list[str]
    setup: ControllerSetup
    mode: str
    steps: list[RecordedStep]
    dropped: dict[str, int] = field(default_factory=dict)
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)


@dataclass
class _Event:
    key: tuple[int, int, int, int]       # (log ns, kind order, agent index, arrival)
    kind: str
    agent: int
    value: Any


def _decode_metadata(desc: Any) -> tuple[dict[str, str], dict[str, dict[str, Any]]]:
    run = dict(desc.metadata.get(RUN_METADATA, {}))
    params: dict[str, dict[str, Any]] = {}
    for name, values in desc.metadata.items():
        if name.startswith(PARAMETERS_PREFIX):
            node = name[len(PARAMETERS_PREFIX):]
            decoded = {}
            for k, v in values.items():
                try:
                    decoded[k] = json.loads(v)
                except json.JSONDecodeError:
                    decoded[k] = v
            params[node] = decoded
    return run, params


def _scenario_of(path: Path, desc: Any) -> tuple[ScenarioConfig, str]:
    from .scenarios import parse_scenario

    att = desc.attachments.get(SCENARIO_ATTACHMENT)
    if att is None:
        raise BagFormatError(f"{path}: not a coverage run bag (no {SCENARIO_ATTACHMENT} attachment)")
    try:
        text = att.text()
    except UnicodeDecodeError:
        raise BagFormatError(f"{path}: the {SCENARIO_ATTACHMENT} attachment is not UTF-8 text") from None
    try:
        return parse_scenario(text, source=f"{path}:{SCENARIO_ATTACHMENT}"), text
    except CoverageError as exc:
        raise BagFormatError(f"{path}: the scenario inside the bag is invalid: {exc}") from None


def _agents_of(run_meta: Mapping[str, str], params: Mapping[str, Any], scenario: ScenarioConfig) -> list[str]:
    """The agents in the controller's order: its parameter, else the run record, else the scenario's names."""
    if params.get("agents"):
        return [str(a).strip("/") for a in params["agents"]]
    if "agents" in run_meta:
        try:
            return [str(a).strip("/") for a in json.loads(run_meta["agents"])]
        except json.JSONDecodeError:
            pass
    return [a.strip("/") for a in scenario.agents.names]


def read_recorded(path: str | Path, *, on_progress: Callable[[int], None] | None = None) -> RecordedRun:
    """Read a coverage bag (headless or live) into its control steps.

    Inputs are assigned to steps by publish order (:func:`_publish_ordered`):
    a step's poses and reports are those published before the first of its
    outputs (its status or one of its commands).  Commands are paired with a
    status by header stamp when stamped, else with the status that follows
    them in publish order (the controller publishes every command of a step,
    then the step's status).

    Parameters
    ----------
    path : str or pathlib.Path
        Bag directory, its ``metadata.yaml`` or one ``.mcap`` file.
    on_progress : callable, optional
        Called with the number of messages read so far, every 10000.

    Raises
    ------
    BagNotFoundError, BagFormatError
        Missing, damaged, or not a coverage bag (one line).
    """
    from rclpy.serialization import deserialize_message

    from .nodes import conversions as cv

    path = Path(path)
    with BagReader(path) as bag:
        desc = bag.metadata()
        scenario, text = _scenario_of(path, desc)
        run_meta, all_params = _decode_metadata(desc)
        ctl_params = all_params.get(CONTROLLER_NODE)
        topics = {name: (t.msgtype, t.count) for name, t in bag.topics.items()}
        agents = _agents_of(run_meta, ctl_params or {}, scenario)
        if len(agents) != scenario.agents.n:
            raise BagFormatError(f"{path}: {len(agents)} agents recorded, but the scenario has {scenario.agents.n}")
        try:
            setup = controller_parameters(scenario, ctl_params, n_agents=len(agents))
        except CoverageError as exc:
            raise BagFormatError(f"{path}: the recorded controller parameters are invalid: {exc}") from None
        index = {a: i for i, a in enumerate(agents)}
        pose_kind = "pose" if setup.pose_source == "pose" else "odom"
        wanted = {STATUS_TOPIC, DIAGNOSTICS_TOPIC, CLOCK_TOPIC}
        for a in agents:
            wanted |= {agent_topic(a, pose_kind), agent_topic(a, "detection"), agent_topic(a, "cmd_vel")}
        classes: dict[str, type] = {}
        events: list[_Event] = []
        dropped: dict[str, int] = {}

        def drop(why: str) -> None:
            dropped[why] = dropped.get(why, 0) + 1

        for n, (topic, msgtype, ts, raw) in enumerate(_publish_ordered(path, bag.files, wanted & set(topics))):
            if on_progress is not None and n and n % 10000 == 0:
                on_progress(n)
            cls = classes.get(msgtype)
            if cls is None:
                try:
                    cls = classes[msgtype] = message_class(msgtype)
                except LookupError as exc:
                    raise BagFormatError(f"{path}: {exc}") from None
            try:
                msg = deserialize_message(bytes(raw), cls)
            except Exception as exc:  # rclpy raises plain Exception subclasses from C for bad CDR
                raise BagFormatError(f"{path}: message on {topic} at {ts} does not decode as {msgtype}: "
                                     f"{' '.join(str(exc).split())}") from None
            kind = topic_kind(topic) or ""
            split = split_agent_topic(topic)
            agent = index.get(split[0], -1) if split else -1
            value: Any
            if kind in ("odom", "pose"):
                pose, why = (cv.odometry_to_pose(msg, expected_frame=setup.world_frame) if kind == "odom"
                             else cv.pose_stamped_to_pose(msg, expected_frame=setup.world_frame))
                if pose is None:
                    drop(f"pose of {agents[agent]}: {why}")
                    continue
                value = (pose, cv.message_stamp(msg))
            elif kind == "detection":
                report, why, _bad = cv.detection_to_report(
                    msg, agent_index=agent, expected_agent=agents[agent], expected_frame=setup.world_frame,
                    default_radius=setup.config.sensor_radius)
                if report is None:
                    drop(f"detection of {agents[agent]}: {why}")
                    continue
                value = (report, cv.header_stamp_ns(msg))
            elif kind == "cmd_vel":
                vel, why = cv.twist_to_velocity(msg)
                if vel is None:
                    drop(f"cmd_vel of {agents[agent]}: {why}")
                    continue
                value = (vel, cv.header_stamp_ns(msg))
            elif kind == "status":
                value = cv.status_values(msg)
            elif kind == "diagnostics":
                value = (cv.header_stamp_ns(msg), cv.diagnostics_values(msg))
            elif kind == "clock":
                value = cv.clock_ns(msg)
            else:
                continue
            events.append(_Event((ts, KIND_ORDER[kind], agent, n), kind, agent, value))
    events.sort(key=lambda e: e.key)
    steps = _assemble_steps(events, len(agents), stamped=setup.cmd_vel_stamped,
                            has_clock=topics.get(CLOCK_TOPIC, ("", 0))[1] > 0,
                            future_tolerance=setup.future_stamp_tolerance)
    return RecordedRun(path=path, scenario=scenario, scenario_text=text, agents=agents, setup=setup,
                       mode=run_meta.get("mode", "unknown"), steps=steps, dropped=dropped, topics=topics)


def _publish_ordered(path: Path, files: Sequence[Path], topics: set[str]) -> Iterator[tuple[str, str, int, bytes]]:
    """``(topic, msgtype, publish time, data)`` of the files' messages on ``topics``, by publish time.

    Publish times are the senders' clock at ``publish()`` (the MCAP
    ``publish_time``; the log time for a headless bag, where both are the
    simulated time): unlike receive times they keep the order in which one
    node published, e.g. the controller's commands and then its status.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    from .bag.errors import UnknownTypeError
    from .bag.types import type_hash

    batch: list[tuple[int, int, str, str, bytes]] = []
    checked: set[tuple[str, str]] = set()
    for f in files:
        try:
            with f.open("rb") as fh:
                for schema, channel, message in make_reader(fh).iter_messages(topics=sorted(topics)):
                    msgtype = schema.name if schema is not None else ""
                    recorded = channel.metadata.get("topic_type_hash", "")
                    if recorded and (msgtype, recorded) not in checked:
                        checked.add((msgtype, recorded))
                        try:
                            installed = type_hash(msgtype)
                        except UnknownTypeError:
                            installed = recorded
                        if installed != recorded:
                            raise BagFormatError(
                                f"{path}: {channel.topic} was recorded with another definition of {msgtype} "
                                f"than the installed one ({recorded[:16]}... against {installed[:16]}...): "
                                "the bag is from another version of the interfaces")
                    batch.append((message.publish_time, len(batch), channel.topic, msgtype, message.data))
        except (McapError, OSError, ValueError, KeyError, EOFError) as exc:
            if isinstance(exc, BagFormatError):
                raise
            raise BagFormatError(f"{path}: damaged while reading {f.name}: {' '.join(str(exc).split())}") from None
    batch.sort(key=lambda m: (m[0], m[1]))
    for ts, _, topic, msgtype, data in batch:
        yield topic, msgtype, ts, data


class _NamedInputs:
    """The recorded poses and detections by (agent, stamp), to pick the ones a status names as consumed.

    A live controller takes a pose or a detection when its executor gets to
    it, so publish order only estimates which ones a step had; a status that
    names them (``pose_times``, ``detection_stamps``) settles it.
    """

    #: two stamps closer than this are the same (a pose stamp travels as float seconds in the tracker)
    MATCH_S = 5e-6

    def __init__(self, events: list[_Event], n: int) -> None:
        self.n = n
        self.poses: list[dict[int, list[tuple[float, np.ndarray]]]] = [{} for _ in range(n)]
        self.detections: list[dict[int, SensorReport]] = [{} for _ in range(n)]
        for e in events:
            if e.agent < 0:
                continue
            if e.kind in ("odom", "pose"):
                xyyaw, stamp = e.value
                if stamp is not None:
                    self.poses[e.agent].setdefault(int(round(stamp / self.MATCH_S)), []).append((stamp, xyyaw))
            elif e.kind == "detection":
                report, stamp_ns = e.value
                if stamp_ns:
                    self.detections[e.agent][int(stamp_ns)] = report

    def _pose(self, agent: int, t: float) -> tuple[float, np.ndarray] | None:
        """The recorded pose stamped ``t`` (its stamp in seconds as the node computes it, and the pose)."""
        key = int(round(t / self.MATCH_S))
        for k in (key, key - 1, key + 1):
            for stamp, xyyaw in reversed(self.poses[agent].get(k, ())):
                if abs(stamp - t) <= self.MATCH_S:
                    return stamp, xyyaw
        return None

    def apply(self, status: Mapping[str, Any], pose: np.ndarray, pose_t: np.ndarray,
              reports: list[SensorReport]) -> bool:
        """Replace the publish-order estimate by the named inputs, in place; True if every one was found."""
        ps, ds = status.get("pose_times"), status.get("detection_stamps_ns")
        if ps is None or ds is None or len(ps) != self.n or len(ds) != self.n:
            return False
        complete = True
        missing = set(status.get("missing_agents", ()))
        names = status.get("agents", ())
        for i, t in enumerate(ps):
            if not np.isfinite(t):
                if i < len(names) and names[i] in missing:     # never heard of: whatever was published, it had none
                    pose[i], pose_t[i] = np.nan, -np.inf
                else:
                    complete = False
                continue
            # the time exactly as the node held it: a last-bit difference in a pose's age changes the QP's data
            pose_t[i] = t
            found = self._pose(i, float(t))
            if found is None:
                complete = False             # taken at its receipt time, or not recorded: the estimate's pose
            else:
                pose[i] = found[1]
        estimate = {r.agent: r for r in reports}          # in the order the agents first reported
        order = [*estimate, *(i for i in range(self.n) if i not in estimate)]
        reports.clear()
        for i in order:
            ns = int(ds[i])
            if ns <= 0:
                continue
            found = self.detections[i].get(ns)
            if found is None:
                complete = False
                found = estimate.get(i)
            if found is not None:
                reports.append(found)
        return complete


def _assemble_steps(events: list[_Event], n: int, *, stamped: bool, has_clock: bool,
                    future_tolerance: float) -> list[RecordedStep]:
    statuses = [e for e in events if e.kind == "status"]
    if not statuses:
        return []
    keys = [e.key for e in statuses]
    stamps = {e.value["stamp_ns"]: k for k, e in enumerate(statuses)}
    # pair every command with one status: by header stamp, else with the next status in publish order
    cmd: list[dict[int, tuple[tuple[int, ...], np.ndarray, int]]] = [{} for _ in statuses]
    for e in events:
        if e.kind != "cmd_vel" or e.agent < 0:
            continue
        vel, stamp_ns = e.value
        if stamped and stamp_ns is not None:
            k = stamps.get(stamp_ns)
            if k is None:
                continue
            dist = 0
        else:
            k = bisect.bisect_right(keys, e.key)
            if k == len(keys):        # after the last status: the zero commands of a shutdown
                continue
            dist = keys[k][0] - e.key[0]
        have = cmd[k].get(e.agent)
        if have is None or dist < have[2]:
            cmd[k][e.agent] = (e.key, vel, dist)
    diag_by_stamp: dict[int, dict[str, str]] = {}
    for e in events:
        if e.kind == "diagnostics" and e.value[0] is not None:
            diag_by_stamp[e.value[0]] = dict(e.value[1])
    # the boundary of step k: the first of its outputs in publish order
    bounds = [min([keys[k], *(c[0] for c in cmd[k].values())]) for k in range(len(statuses))]
    for k in range(1, len(bounds)):       # keep the boundaries monotone
        bounds[k] = max(bounds[k], bounds[k - 1])
    named = _NamedInputs(events, n)
    steps: list[RecordedStep] = []
    pose = np.full((n, 3), np.nan)
    pose_t = np.full(n, -np.inf)
    clock = 0.0
    pending: dict[int, SensorReport] = {}
    inputs = iter(e for e in events if (e.kind in ("odom", "pose", "detection") and e.agent >= 0)
                  or e.kind == "clock")
    nxt = next(inputs, None)
    for k, st in enumerate(statuses):
        while nxt is not None and nxt.key < bounds[k]:
            if nxt.kind == "detection":
                pending[nxt.agent] = nxt.value[0]    # an agent keeps its first place, with its latest report
            elif nxt.kind == "clock":
                clock = max(clock, nxt.value * 1e-9)
            else:
                now = clock if has_clock else nxt.key[0] * 1e-9
                xyyaw, stamp = nxt.value
                taken = now if stamp is None or stamp > now + future_tolerance else stamp
                if taken >= pose_t[nxt.agent]:       # the node refuses a pose stamped before the previous one
                    pose[nxt.agent] = xyyaw
                    pose_t[nxt.agent] = taken
            nxt = next(inputs, None)
        s = st.value
        vel = np.full((n, 3), np.nan)
        for i, (_key, v, _d) in cmd[k].items():
            vel[i] = v
        waiting = s["qp_status"] == "waiting"        # bags of an older controller: no step ran
        diag = diag_by_stamp.get(s["stamp_ns"], {})
        try:
            step_ms = float(diag.get("step_time_ms", "nan"))
        except ValueError:
            step_ms = math.nan
        step_pose, step_t, reports = pose.copy(), pose_t.copy(), [] if waiting else list(pending.values())
        exact = not waiting and named.apply(s, step_pose, step_t, reports)
        steps.append(RecordedStep(t=s["stamp_ns"] * 1e-9, step=int(s["step"]), waiting=waiting, poses=step_pose,
                                  pose_times=step_t, reports=reports, velocities=vel, stale=list(s["stale_agents"]),
                                  status=s, step_time_ms=step_ms, diagnostics=diag, named_inputs=exact))
        if not waiting:
            pending = {}
    return steps


# =========================================================================== bag -> RunData


def _world_commands(velocities: np.ndarray, yaws: np.ndarray, robot_model: str) -> np.ndarray:
    v = np.nan_to_num(np.asarray(velocities, dtype=float))
    if robot_model == "unicycle":
        return np.column_stack([v[:, 0] * np.cos(yaws), v[:, 0] * np.sin(yaws)])
    return v[:, :2].copy()


def core_positions(poses: np.ndarray, setup: ControllerSetup) -> np.ndarray:
    """The positions the controller hands the core: the poses, or their look-ahead points (unicycle)."""
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    if setup.robot_model == "unicycle":
        return p[:, :2] + setup.lookahead * np.column_stack([np.cos(p[:, 2]), np.sin(p[:, 2])])
    return p[:, :2].copy()


def run_from_bag(path: str | Path, *, frame_times: Sequence[float] | None = None,
                 recorded: RecordedRun | None = None) -> RunData:
    """A bag as the :class:`~coverage_controller.results.RunData` the figures and metrics take.

    Time axis: the controller steps (status stamps) once every agent has a
    pose.  Positions: the odometry (zero-order hold).  Commands: the recorded
    ``cmd_vel`` in the world frame.  Ground-truth sensing, ``agents_per_target``
    and the target outlines come from the scenario inside the bag (the
    controller never reads them).  The density of the snapshots is eq. (4)
    rebuilt by folding the recorded detections into a controller's detected
    map, exactly as the controller folded them.

    Parameters
    ----------
    path : str or pathlib.Path
    frame_times : sequence of float, optional
        Also keep a :class:`Snapshot` at these times in ``extra["frames"]``
        (for the animation).
    recorded : RecordedRun, optional
        An already read bag (skips reading it again).

    Raises
    ------
    BagNotFoundError, BagFormatError
        Also when the bag holds no step with every agent's pose.
    """
    from sim_agents.world import World

    from .core.controller import CoverageController

    rec = recorded if recorded is not None else read_recorded(path)
    sc = rec.scenario
    setup = rec.setup
    steps = [s for s in rec.steps if not s.waiting and np.all(np.isfinite(s.poses[:, :2]))]
    if not steps:
        raise BagFormatError(f"{rec.path}: no controller step with every agent's pose in the bag")
    ctl = CoverageController(setup.config)
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions), sensor_radius=sc.agents.sensor_radius,
                  max_speed=sc.agents.max_speed)
    t = np.array([s.t for s in steps])
    t_end = float(t[-1])
    snap_at: dict[int, float] = {}
    for ts in sc.simulation.snapshot_times:
        k = int(np.argmin(np.abs(t - min(float(ts), t_end))))
        snap_at.setdefault(k, float(t[k]))
    frame_at: dict[int, float] = {}
    for ft in frame_times or ():
        k = int(np.argmin(np.abs(t - float(ft))))
        frame_at.setdefault(k, float(t[k]))
    pos_log, cmd_log, sense_log, md_log = [], [], [], []
    snapshots: list[Snapshot] = []
    frames: list[Snapshot] = []
    # reports of waiting steps are folded at the first real step, as the node does
    by_step = {id(s): s for s in steps}
    pending: list[SensorReport] = []
    k = -1
    for s in rec.steps:
        pending.extend(s.reports)
        if id(s) not in by_step:
            continue
        k += 1
        ctl.observe(pending)
        pending = []
        pos = s.poses[:, :2].copy()
        pos_log.append(pos)
        cmd_log.append(_world_commands(s.velocities, s.poses[:, 2], setup.robot_model))
        world.positions = pos
        sense_log.append(world.sensing())
        d = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(-1))
        d[np.diag_indices(len(pos))] = np.inf
        md_log.append(float(d.min()) if len(pos) > 1 else math.inf)
        for when, out in ((snap_at, snapshots), (frame_at, frames)):
            if k in when:
                dens = ctl.density_raster(core_positions(s.poses, setup)).astype(np.float32)
                out.append(Snapshot(t=when[k], positions=pos.copy(), density=dens, origin=ctl.fine.origin.copy(),
                                    resolution=ctl.fine.resolution))
    cost = np.array([s.status["cost"] for s in steps], dtype=float)
    qp_ok = np.array([not str(s.status["qp_status"]).startswith("fallback") for s in steps])
    dt = round(float(np.median(np.diff(t))), 9) if len(t) > 1 else setup.config.period
    inflation = 2.0 * setup.lookahead if setup.robot_model == "unicycle" else 0.0
    return RunData(
        scenario=sc.name, scenario_text=rec.scenario_text, workspace=np.asarray(sc.workspace),
        targets=[np.asarray(tg) for tg in sc.targets], d_min=setup.config.d_min - inflation,
        sensor_radius=sc.agents.sensor_radius, dt=dt, t=t, positions=np.asarray(pos_log), commands=np.asarray(cmd_log), sensing=np.asarray(sense_log),
        min_distance=np.asarray(md_log), cost=cost, qp_ok=qp_ok,
        step_ms=np.array([s.step_time_ms for s in steps], dtype=float), snapshots=snapshots,
        extra={"source": "bag", "bag": str(rec.path), "mode": rec.mode, "frames": frames,
               "dropped_messages": dict(rec.dropped)},
    )

