"""A bag read back into its control steps: what the controller received before each step and what it sent.

Both kinds of run leave one bag layout (rosbag2, MCAP storage): per agent
``/<ns>/odom`` (or ``pose``), ``/<ns>/detection`` and ``/<ns>/cmd_vel``;
``/clock``, ``/coverage/status``, ``/diagnostics`` and ``/sim/ground_truth``;
optionally ``/coverage/markers`` and ``/coverage/density``; every name but
``/diagnostics`` under the team's namespace when the graph ran in one
(``/team1/agent_0/odom``, and the team's own ``/team1/clock``).  The bag
describes itself: the scenario YAML is the attachment ``scenario.yaml``, the
run's kind, agents, namespace and clock topic the metadata record
``coverage_run``, and each node's parameters the records
``parameters:/<node>``.  Of ``/diagnostics`` only the team controller's
statuses are read (other teams on the domain publish there too).

A headless bag is stamped with simulated time; a live bag has the recorder's
receive times, and its time axis comes from the status messages' header
stamps (the controller's clock).  Inputs are assigned to steps in publish
order, and settled exactly wherever a status names the inputs its step
consumed (``pose_times``, ``detection_stamps``).
"""

from __future__ import annotations

import bisect
import json
import math
import re
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from nav_msgs.msg import OccupancyGrid
from rclpy.serialization import deserialize_message

from ..bag import BagReader
from ..bag.errors import BagFormatError
from ..core.config import ScenarioConfig
from ..core.detected import SensorReport
from ..core.errors import CoverageError
from ..core.loop import StampPolicy
from ..core.walls import Walls
from ..interface.detection import detection_to_report
from ..interface.errors import UnknownTypeError
from ..interface.frames import clock_ns, header_stamp_ns, message_stamp
from ..interface.map_source import MAP_TOPIC, MapTracker
from ..interface.names import (
    CLOCK_TOPIC,
    CONTROLLER_NODE_NAME,
    DIAGNOSTICS_TOPIC,
    KIND_ORDER,
    LEGACY_DIAGNOSTIC_NAME,
    PARAMETERS_PREFIX,
    RUN_METADATA,
    SCENARIO_ATTACHMENT,
    STATUS,
    agent_topic,
    diagnostic_name,
    message_class,
    normalize_namespace,
    qualify,
    split_agent_topic,
    topic_kind,
)
from ..interface.pose import odometry_to_pose, pose_stamped_to_pose
from ..interface.status import diagnostics_values, status_values
from ..interface.tf import TfPoses
from ..interface.twist import twist_to_velocity
from ..interface.types import type_hash
from ..scenarios import parse_scenario
from .parameters import ControllerSetup, controller_parameters
from .streams import OwnSteps

#: the numbers of a reason (one count per kind of refusal, not per value)
_NUMBER = re.compile(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?")

__all__ = ["RecordedRun", "RecordedStep", "read_recorded"]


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
    report_stamps_ns : list of int
        The header stamp of each of ``reports`` (0: unstamped).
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
    unresolved : list of str
        Why an input the status names cannot be told from the bag (one line each): several recorded
        detections of an agent carry the stamp it names, and it names no digest to tell them apart.
    frames : (N, 3) float or None
        ``pose_source: tf``: the localiser's frame of each of ``poses`` (``(x, y, yaw)`` of the odometry
        frame in the global one; NaN where none), as :meth:`ControlLoop.pose` takes it.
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
    report_stamps_ns: list[int] = field(default_factory=list)
    unresolved: list[str] = field(default_factory=list)
    frames: np.ndarray | None = None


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
    namespace : str
        The team's namespace (``/`` for the root): its topics are ``<namespace>/<agent>/odom``, ...
    foreign : dict
        ``{topic: count}`` of the status and diagnostics messages left out as not the controller's own
        (:class:`~.streams.OwnSteps`, in bags whose recorder kept the publication sequence numbers).
    maps : list of (int, bytes)
        The ``map`` messages (nav_msgs/OccupancyGrid CDR) in publish order, each with the step number of the
        first step published after it (the step from which the controller had it); empty: no map.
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
    namespace: str = "/"
    foreign: dict[str, int] = field(default_factory=dict)
    maps: list[tuple[int, bytes]] = field(default_factory=list)


class RecordedMaps:
    """The walls of a recorded run, step by step: its ``map`` messages read by the node's rule (:class:`MapTracker`).

    Parameters
    ----------
    rec : RecordedRun
    """

    def __init__(self, rec: RecordedRun) -> None:
        self._pending = list(rec.maps)
        self.settings = rec.setup.map_settings
        self.tracker = MapTracker(settings=self.settings, world_frame=rec.setup.world_frame)

    def take(self, step: int) -> Walls | None:
        """The walls of the map the controller took by ``step`` (None: no new map)."""
        walls = None
        while self._pending and self._pending[0][0] <= step:
            world, _line = self.tracker.offer(deserialize_message(self._pending.pop(0)[1], OccupancyGrid))
            if world is not None:
                walls = Walls(world, self.settings)
        return walls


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
    att = desc.attachments.get(SCENARIO_ATTACHMENT)
    if att is None:
        raise BagFormatError(f"{path}: not a covctl run bag (no {SCENARIO_ATTACHMENT} attachment)")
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


def _namespace_of(run_meta: Mapping[str, str], topics: Mapping[str, Any]) -> str:
    """The team's namespace: the run record's, else that of the one status topic (bags older than the record)."""
    if "namespace" in run_meta:
        return normalize_namespace(run_meta["namespace"])
    suffix = "/" + STATUS
    found = sorted(t for t in topics if t.endswith(suffix))
    return normalize_namespace(found[0][:-len(suffix)]) if len(found) == 1 else "/"


def read_recorded(path: str | Path, *, on_progress: Callable[[int], None] | None = None) -> RecordedRun:
    """Read a covctl bag (headless or live) into its control steps.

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
        Missing, damaged, or not a covctl bag (one line).
    """
    path = Path(path)
    with BagReader(path) as bag:
        desc = bag.metadata()
        scenario, text = _scenario_of(path, desc)
        run_meta, all_params = _decode_metadata(desc)
        topics = {name: (t.msgtype, t.count) for name, t in bag.topics.items()}
        namespace = _namespace_of(run_meta, topics)
        clock_topic = run_meta.get("clock_topic") or CLOCK_TOPIC
        controller = qualify(CONTROLLER_NODE_NAME, namespace)
        ctl_params = all_params.get(controller)
        diag_names = {diagnostic_name(controller), LEGACY_DIAGNOSTIC_NAME}
        agents = _agents_of(run_meta, ctl_params or {}, scenario)
        if len(agents) != scenario.agents.n:
            raise BagFormatError(f"{path}: {len(agents)} agents recorded, but the scenario has {scenario.agents.n}")
        try:
            setup = controller_parameters(scenario, ctl_params, n_agents=len(agents))
        except CoverageError as exc:
            raise BagFormatError(f"{path}: the recorded controller parameters are invalid: {exc}") from None
        index = {a: i for i, a in enumerate(agents)}
        pose_kind = "pose" if setup.pose_source == "pose" else "odom"
        wanted = {qualify(STATUS, namespace), DIAGNOSTICS_TOPIC, clock_topic}
        for a in agents:
            wanted |= {agent_topic(a, kind, namespace)
                       for kind in ((pose_kind,) if setup.tf_naming is None else ()) + ("detection", "cmd_vel")}
        # pose_source tf: the TF topics replayed through the node's own TfPoses, in publish order
        tf_poses = TfPoses(agents, setup.tf_naming) if setup.tf_naming is not None else None
        tf_source = ({} if tf_poses is None else
                     {qualify(topic, namespace): k for k, (topic, _static) in enumerate(tf_poses.sources)})
        wanted |= set(tf_source)
        map_topic = qualify(MAP_TOPIC, namespace)
        wanted.add(map_topic)
        maps: list[tuple[int, bytes]] = []      # (publish time, CDR) of each map message
        classes: dict[str, type] = {}
        events: list[_Event] = []
        dropped: dict[str, int] = {}

        def drop(why: str) -> None:
            dropped[why] = dropped.get(why, 0) + 1

        # the recorder keeps each message's DDS publication sequence number: the controller's own statuses
        # and diagnostics are told from another publisher's by it (OwnSteps)
        own = ({qualify(STATUS, namespace): OwnSteps(), DIAGNOSTICS_TOPIC: OwnSteps()}
               if run_meta.get("sequence") == "publication" else {})
        foreign: dict[str, int] = {}
        for n, (topic, msgtype, ts, raw, seq) in enumerate(_publish_ordered(path, bag.files,
                                                                            wanted & set(topics))):
            if on_progress is not None and n and n % 10000 == 0:
                on_progress(n)
            if topic in tf_source and tf_poses is not None:
                update = tf_poses.feed(tf_source[topic], bytes(raw))
                for i, why in update.refused:
                    drop(f"TF of {agents[i] if i >= 0 else 'no agent'}: {_NUMBER.sub('#', why)}")
                for i, got in update.poses:
                    events.append(_Event((ts, KIND_ORDER["pose"], i, n), "pose", i,
                                         (np.array(got.pose, dtype=float), got.stamp, got.frame)))
                continue
            if topic == map_topic:
                maps.append((ts, bytes(raw)))
                continue
            cls = classes.get(msgtype)
            if cls is None:
                try:
                    cls = classes[msgtype] = message_class(msgtype)
                except LookupError as exc:
                    raise BagFormatError(f"{path}: {exc}") from None
            try:
                msg = deserialize_message(bytes(raw), cls)
            except Exception as exc:  # noqa: BLE001 - rclpy raises plain Exception subclasses from C for bad CDR
                raise BagFormatError(f"{path}: message on {topic} at {ts} does not decode as {msgtype}: "
                                     f"{' '.join(str(exc).split())}") from None
            kind = topic_kind(topic, namespace, clock_topic=clock_topic) or ""
            split = split_agent_topic(topic, namespace)
            agent = index.get(split[0], -1) if split else -1
            value: Any
            if kind in ("odom", "pose"):
                pose, why = (odometry_to_pose(msg, expected_frame=setup.world_frame) if kind == "odom"
                             else pose_stamped_to_pose(msg, expected_frame=setup.world_frame))
                if pose is None:
                    drop(f"pose of {agents[agent]}: {why}")
                    continue
                value = (pose, message_stamp(msg))
            elif kind == "detection":
                report, why, _bad = detection_to_report(
                    msg, agent_index=agent, expected_agent=agents[agent], expected_frame=setup.world_frame,
                    default_radius=setup.config.sensor_radius)
                if report is None:
                    drop(f"detection of {agents[agent]}: {why}")
                    continue
                value = (report, header_stamp_ns(msg), zlib.crc32(raw))
            elif kind == "cmd_vel":
                vel, why = twist_to_velocity(msg)
                if vel is None:
                    drop(f"cmd_vel of {agents[agent]}: {why}")
                    continue
                value = (vel, header_stamp_ns(msg))
            elif kind == "status":
                value = status_values(msg)
                if topic in own and not own[topic].take(value["step"], seq, ts):
                    foreign[topic] = foreign.get(topic, 0) + 1
                    continue
            elif kind == "diagnostics":
                values = diagnostics_values(msg, names=diag_names)
                if not values:
                    continue                  # another team's controller, or another node, on /diagnostics
                if topic in own and not own[topic].take(_int(values.get("step")), seq, ts):
                    foreign[topic] = foreign.get(topic, 0) + 1
                    continue
                value = (header_stamp_ns(msg), values)
            elif kind == "clock":
                value = clock_ns(msg)
            else:
                continue
            events.append(_Event((ts, KIND_ORDER[kind], agent, n), kind, agent, value))
    events.sort(key=lambda e: e.key)
    steps = _assemble_steps(events, len(agents), stamped=setup.cmd_vel_stamped,
                            has_clock=topics.get(clock_topic, ("", 0))[1] > 0,
                            policy=StampPolicy(sim_time=setup.use_sim_time,
                                               future_tolerance=setup.future_stamp_tolerance))
    status_ts = [e.key[0] for e in events if e.kind == "status"]
    in_force = []
    for ts, raw_map in maps:      # a map holds from the first step published at or after it
        k = bisect.bisect_left(status_ts, ts)
        if k < len(steps):
            in_force.append((steps[k].step, raw_map))
    return RecordedRun(path=path, scenario=scenario, scenario_text=text, agents=agents, setup=setup,
                       mode=run_meta.get("mode", "unknown"), steps=steps, dropped=dropped, topics=topics,
                       namespace=namespace, foreign=foreign, maps=in_force)


def _int(text: str | None) -> int:
    """A recorded diagnostics value as an int (-1 when missing or not one)."""
    try:
        return int(text) if text is not None else -1
    except ValueError:
        return -1


def _publish_ordered(path: Path, files: Sequence[Path], topics: set[str]
                     ) -> Iterator[tuple[str, str, int, bytes, int]]:
    """``(topic, msgtype, publish time, data, sequence)`` of the files' messages on ``topics``, by publish time.

    Publish times are the senders' clock at ``publish()`` (the MCAP
    ``publish_time``; the log time for a headless bag, where both are the
    simulated time): unlike receive times they keep the order in which one
    node published, e.g. the controller's commands and then its status.
    """
    batch: list[tuple[int, int, str, str, bytes, int]] = []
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
                    batch.append((message.publish_time, len(batch), channel.topic, msgtype, message.data,
                                  message.sequence))
        except (McapError, OSError, ValueError, KeyError, EOFError) as exc:
            if isinstance(exc, BagFormatError):
                raise
            raise BagFormatError(f"{path}: damaged while reading {f.name}: {' '.join(str(exc).split())}") from None
    batch.sort(key=lambda m: (m[0], m[1]))
    for ts, _, topic, msgtype, data, seq in batch:
        yield topic, msgtype, ts, data, seq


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
        self.poses: list[dict[int, list[tuple[float, np.ndarray, Any]]]] = [{} for _ in range(n)]
        # per agent: stamp -> {digest: report} (several publishers may send one stamp)
        self.detections: list[dict[int, dict[int, SensorReport]]] = [{} for _ in range(n)]
        for e in events:
            if e.agent < 0:
                continue
            if e.kind in ("odom", "pose"):
                xyyaw, stamp = e.value[:2]
                frame = e.value[2] if len(e.value) > 2 else None
                if stamp is not None:
                    self.poses[e.agent].setdefault(int(round(stamp / self.MATCH_S)), []).append(
                        (stamp, xyyaw, frame))
            elif e.kind == "detection":
                report, stamp_ns, digest = e.value
                if stamp_ns:
                    self.detections[e.agent].setdefault(int(stamp_ns), {})[int(digest)] = report

    def _pose(self, agent: int, t: float) -> tuple[float, np.ndarray, Any] | None:
        """The recorded pose stamped ``t`` (its stamp in seconds as the node computes it, the pose, its frame)."""
        key = int(round(t / self.MATCH_S))
        for k in (key, key - 1, key + 1):
            for stamp, xyyaw, frame in reversed(self.poses[agent].get(k, ())):
                if abs(stamp - t) <= self.MATCH_S:
                    return stamp, xyyaw, frame
        return None

    def _detection(self, agent: int, stamp_ns: int, digest: int | None, unresolved: list[str]
                   ) -> SensorReport | None:
        """The recorded detection of ``agent`` stamped ``stamp_ns`` with CRC-32 ``digest`` (None: not named);
        why it cannot be told is added to ``unresolved``."""
        found = self.detections[agent].get(stamp_ns, {})
        if digest is not None:
            return found.get(digest)
        if len(found) > 1:
            unresolved.append(f"{len(found)} different detections of agent {agent} are stamped "
                              f"{stamp_ns * 1e-9:.3f} s (another publisher on its topic?), and the status names no "
                              "digest to tell which the controller folded (a controller older than detection_digests)")
            return None
        return next(iter(found.values()), None)

    def apply(self, status: Mapping[str, Any], pose: np.ndarray, pose_t: np.ndarray,
              reports: list[SensorReport], stamps: list[int], unresolved: list[str] | None = None,
              frames: np.ndarray | None = None) -> bool:
        """Replace the publish-order estimate by the named inputs, in place (``stamps``: those of ``reports``);
        True if every one was found.  Why one cannot be told from the bag is added to ``unresolved``."""
        unresolved = [] if unresolved is None else unresolved
        ps, ds = status.get("pose_times"), status.get("detection_stamps_ns")
        gs = status.get("detection_digests")
        digests = gs if gs is not None and len(gs) == self.n else None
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
                if frames is not None and found[2] is not None:
                    frames[i] = found[2]
        estimate = {r.agent: (r, ns) for r, ns in zip(reports, stamps)}   # in the order the agents first reported
        order = [*estimate, *(i for i in range(self.n) if i not in estimate)]
        reports.clear()
        stamps.clear()
        for i in order:
            ns = int(ds[i])
            if ns <= 0:
                continue
            found = self._detection(i, ns, None if digests is None else int(digests[i]), unresolved)
            if found is None:
                complete = False
                if i in estimate:
                    reports.append(estimate[i][0])
                    stamps.append(estimate[i][1])
            else:
                reports.append(found)
                stamps.append(ns)
        return complete


def _assemble_steps(events: list[_Event], n: int, *, stamped: bool, has_clock: bool,
                    policy: StampPolicy) -> list[RecordedStep]:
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
    frames = np.full((n, 3), np.nan)
    has_frames = False
    clock = 0.0
    pending: dict[int, tuple[SensorReport, int]] = {}
    inputs = iter(e for e in events if (e.kind in ("odom", "pose", "detection") and e.agent >= 0)
                  or e.kind == "clock")
    nxt = next(inputs, None)
    for k, st in enumerate(statuses):
        while nxt is not None and nxt.key < bounds[k]:
            if nxt.kind == "detection":
                # an agent keeps its first place, with its latest report
                pending[nxt.agent] = (nxt.value[0], int(nxt.value[1] or 0))
            elif nxt.kind == "clock":
                clock = max(clock, nxt.value * 1e-9)
            else:
                now = clock if has_clock else nxt.key[0] * 1e-9
                xyyaw, stamp = nxt.value[:2]
                taken, _ = policy.take(stamp, now)
                if taken >= pose_t[nxt.agent]:       # the node refuses a pose stamped before the previous one
                    pose[nxt.agent] = xyyaw
                    pose_t[nxt.agent] = taken
                    if len(nxt.value) > 2:
                        frames[nxt.agent] = nxt.value[2]
                        has_frames = True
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
        step_pose, step_t = pose.copy(), pose_t.copy()
        step_frames = frames.copy() if has_frames else None
        reports = [] if waiting else [r for r, _ in pending.values()]
        report_ns = [] if waiting else [ns for _, ns in pending.values()]
        unresolved: list[str] = []
        exact = not waiting and named.apply(s, step_pose, step_t, reports, report_ns, unresolved, step_frames)
        steps.append(RecordedStep(t=s["stamp_ns"] * 1e-9, step=int(s["step"]), waiting=waiting, poses=step_pose,
                                  pose_times=step_t, reports=reports, velocities=vel, stale=list(s["stale_agents"]),
                                  status=s, step_time_ms=step_ms, diagnostics=diag, named_inputs=exact,
                                  report_stamps_ns=report_ns, unresolved=unresolved, frames=step_frames))
        if not waiting:
            pending = {}
    return steps
