"""The central ``controller`` node: agents' poses and detections in, velocity commands out.

A thin node over :class:`~coverage_controller.core.loop.ControlLoop` (the same loop ``covctl simulate``
and ``covctl check`` run): callbacks check the bytes and store them; a timer on the node's clock
(simulated time under ``use_sim_time``) runs a step as soon as every fresh agent has sent a new pose
(bounded by ``1 / gamma`` on the wall clock and ``input_grace`` on simulated time), then publishes the
commands, ``coverage/status``, ``/diagnostics`` and, at ``viz_rate_hz``, ``coverage/markers`` and
``coverage/density``.  Every name is relative to the node's namespace but ``/diagnostics``.  The node is
given the workspace and the settings of a scenario, never its targets.

Topics and parameters: ``docs/ros.md``; stamps, stale agents and the output guard: ``docs/safety.md``;
other nodes on the domain (a second pose source, foreign commands, a ``/clock`` that goes back, floods,
``state_file`` checkpoints): ``docs/faults.md``.
"""

from __future__ import annotations

import math
import sys
import time
import zlib
from collections import deque
from collections.abc import Sequence
from dataclasses import replace
from functools import partial
from typing import Any

import numpy as np
import shapely
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from visualization_msgs.msg import MarkerArray

from ..core.checkpoint import load_maps, save_maps
from ..core.controller import CoverageController, StepDiagnostics
from ..core.errors import ConfigError, StateError
from ..core.health import AgentTracker, PeerChecks, follow_envelope, response_report
from ..core.loop import ControlLoop, PoseVerdict
from ..core.robot_model import AUTOMATIC, HOLONOMIC, RobotModel
from ..interface.detection import detection_origin, detection_problem, report_from_cdr
from ..interface.frames import base_link
from ..interface.map_source import MAP_PARAMETERS, MapSource
from ..interface.names import (
    COMMAND_QOS,
    DENSITY,
    DIAGNOSTICS_TOPIC,
    INPUT_QOS,
    MARKERS,
    STATUS,
    STATUS_QOS_DEPTH,
    agent_name,
    diagnostic_name,
)
from ..interface.params import (
    CONTROLLER_TABLE,
    DYNAMICS_PARAMETERS,
    EXECUTOR_PARAMETER,
    Guard,
    ParamSpec,
    config_from_values,
    controller_values,
    declare,
    dynamics_from_values,
    hold_problem,
    limit_problem,
    load_controller_view,
    loosening,
    validate_update,
)
from ..interface.pose import pose_from_cdr
from ..interface.runtime import guard_clock, spin_node, stream_events
from ..interface.status import diagnostics_message, status_message
from ..interface.twist import twist_cdr
from ..interface.viz import coverage_markers, density_grid
from .events import StepEvents
from .tf_source import RELOCALISATION_LOG_M, TF_PARAMETERS, TfSource, naming_of, relocalisation_line

__all__ = ["ControllerNode", "NODE_PARAMETERS", "PEER_PARAMETERS", "SCENARIO_PARAMETER", "main", "parameter_names",
           "parameter_specs"]

SCENARIO_PARAMETER = ParamSpec(
    "scenario", str, "paper_two_areas",
    "built-in scenario name or YAML path; the controller reads its workspace, agents and settings, "
    "never its targets", read_only=True)

NODE_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("agents", list, ["agent_0"], "agent namespaces, in the controller's order (default: the "
              "scenario's agent names, agent_0..agent_{N-1})", read_only=True),
    ParamSpec("world_frame", str, "world", "fixed frame of poses, detections and markers (REP-105)",
              read_only=True),
    ParamSpec("cmd_vel_stamped", bool, False, "publish TwistStamped (Jazzy diff_drive_controller) instead of "
              "Twist", read_only=True),
    ParamSpec("robot_model", str, HOLONOMIC, "holonomic (linear.x/y) or unicycle (linear.x, angular.z "
              "through a look-ahead point)", read_only=True),
    ParamSpec("lookahead", float, 0.1, "look-ahead distance l (m) of the unicycle mapping; d_min given to the "
              "core is d_min + 2 l", read_only=True),
    ParamSpec("max_angular_speed", float, 2.0, "unicycle angular speed limit (rad/s) the robots can follow",
              guard=Guard("higher", "the turn-rate limit the robots can follow")),
    ParamSpec("max_reverse_speed", float, AUTOMATIC, "unicycle reverse-speed limit (m/s), a QP row: a goal "
              "behind is reached by turning first (inf: none; negative: automatic, 0.1 for a unicycle)",
              read_only=True),
    ParamSpec("goal_deadband", float, AUTOMATIC, "metres from its goal within which a point's nominal command is "
              "zero until it is twice as far (no heading dither at rest; 0: none; negative: automatic, 0.03 for a "
              "unicycle, 0 for a holonomic robot)", read_only=True),
    ParamSpec("pose_source", str, "odom", "odom: <ns>/odom (nav_msgs/Odometry); pose: <ns>/pose "
              "(geometry_msgs/PoseStamped); tf: each robot's base frame in global_frame from TF (tf_convention)",
              read_only=True),
    ParamSpec("publish_markers", bool, True, "publish coverage/markers (MarkerArray)"),
    ParamSpec("publish_density", bool, True, "publish coverage/density (OccupancyGrid)"),
    ParamSpec("viz_rate_hz", float, 2.0, "rate of the markers and the density grid (Hz)", read_only=True),
    ParamSpec("actuation_delay", float, -1.0, "seconds from a step until its command acts at the robots, during "
              "which they move under the previous one (every safety radius grows by max_speed x this); "
              "negative: automatic, one control period plus the longest recent step time on the node's clock",
              guard=Guard("lower", "the safety radius grown by max_speed x the delay (an automatic delay counts "
                                   "as its value now)")),
    ParamSpec("future_stamp_tolerance", float, 0.1, "a pose stamped up to this far (s) ahead of the controller's "
              "clock is taken at its stamp (clocks agree to within this); further ahead the receipt time is used "
              "and the stamp counted as bad", guard=Guard("higher", "how far ahead of the clock a pose stamp is "
                                                                    "believed")),
    ParamSpec("input_grace", float, 0.25, "under use_sim_time: wall seconds a due step waits for a new pose of "
              "every fresh agent before it runs on the poses it has (a simulated clock can run ahead of the "
              "messages of its time)"),
    ParamSpec("wait_for_status_readers", int, 0, "before its first step, wait until coverage/status has this "
              "many matched subscribers, seen from the publisher (a recorder: the recording has the first step)",
              range=(0, 1000), read_only=True),
    ParamSpec("wait_for_cmd_readers", int, 0, "before its first step, wait until every cmd_vel has this many "
              "matched subscribers, seen from the publishers (a simulator and a recorder: 2)", range=(0, 1000),
              read_only=True),
    ParamSpec("allow_loosening", bool, False, "accept run-time parameter changes that loosen a guarded safety "
              "setting (d_min down, gamma up, ...; each logged as a warning); read-only, so only the operator's "
              "start-up configuration can allow it", read_only=True),
    EXECUTOR_PARAMETER,
)

#: the peer checks (docs/faults.md): read-only, a change at run time would loosen a safety check unguarded
PEER_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("pose_jump_tolerance", float, PeerChecks.pose_jump_tolerance, "a pose farther than max_speed x "
              "elapsed + this (m) from the agent's last one is refused as implausible and holds the agent "
              "(inf: no check)", read_only=True),
    ParamSpec("consistent_after", float, PeerChecks.consistent_after, "seconds an agent held for an inconsistent "
              "pose stream or for not following its commands, or every agent after a /clock fault, must be free "
              "of the fault before it is commanded again", read_only=True),
    ParamSpec("follow_window", float, PeerChecks.follow_window, "time constant (s) of the residual between the "
              "displacement an agent was commanded and the one its poses show", read_only=True),
    ParamSpec("follow_tolerance", float, PeerChecks.follow_tolerance, "residual (m) beyond which an agent is not "
              "following its commands (a foreign cmd_vel, a stuck wheel): zero command, an obstacle that may move "
              "at max_speed (inf: no check)", read_only=True),
    ParamSpec("detection_tolerance", float, PeerChecks.detection_tolerance, "a detection whose origin is farther "
              "than max_speed x |pose time - stamp| + this (m) from the agent's tracked pose is dropped "
              "(inf: no check)", read_only=True),
    ParamSpec("evade_horizon", float, PeerChecks.evade_horizon, "seconds ahead of a moving uncontrolled agent "
              "within which the others step out of its path (0: they only keep the barrier)", read_only=True),
    ParamSpec("min_speed_ratio", float, PeerChecks.min_speed_ratio, "an agent moving along its command at this "
              "fraction of it or more follows it (slower: judged against the command in full)", read_only=True),
    ParamSpec("follow_assumed_accel", float, -1.0, "with no dynamics declared: the slowest base acceleration "
              "(m/s^2) the follow check allows (inf: the single integrator; negative: automatic, 0.3)",
              read_only=True),
    ParamSpec("follow_assumed_latency", float, -1.0, "with no dynamics declared: the longest command latency (s) "
              "the follow check allows (negative: automatic, 0.15)", read_only=True),
    ParamSpec("relocalisation_window", float, PeerChecks.relocalisation_window, "pose_source tf: seconds an "
              "agent's safety radius stays grown by its largest recent relocalisation (a map -> odom jump)",
              read_only=True),
    ParamSpec("graph_check_period", float, 1.0, "how often (wall s) the publishers of every agent's pose, "
              "detection and cmd_vel topics are counted (a second one is named in a warning); 0: never",
              read_only=True),
    ParamSpec("state_file", str, "", "write the detected and explored maps and the allocation's seats to this "
              "file every checkpoint_period and resume from it on start (empty: no checkpoint)", read_only=True),
    ParamSpec("checkpoint_period", float, 1.0, "seconds (wall) between checkpoints of a changed map",
              read_only=True),
)


#: the step timer polls this many times per control period (the deadline's resolution); steps themselves run
#: on a complete pose set or at the deadline
POLLS_PER_PERIOD = 8
#: a complete pose set triggers a step once this fraction of a period has passed since the last one
MIN_INTERVAL = 0.8
#: the counters published on /diagnostics
_COUNTERS = ("dropped_messages", "dropped_polygons", "bad_stamps", "late_poses", "clock_jumps", "qp_fallbacks",
             "qp_held_steps", "step_errors", "too_close_steps", "outside_steps", "non_finite_outputs",
             "clamped_outputs", "implausible_poses", "implausible_reports", "uncontrolled_steps",
             "inconsistent_steps", "clock_refused", "held_steps", "behind_checks", "superseded_detections",
             "future_reports")
#: a wall-clock probe of the executor runs this many times per control period
LAG_PROBES_PER_PERIOD = 1
#: the probe warns when it runs later than this many control periods (and BEHIND_MIN_S): five missed steps;
#: on the shared 2-core machine, scheduling alone delayed it by up to 0.17 s in the in-process tests
BEHIND_PERIODS = 5
BEHIND_MIN_S = 0.25
#: at most this many agent topics are counted per graph check (round robin: a check costs the same at 200 agents)
GRAPH_TOPICS_PER_CHECK = 60


def parameter_specs() -> dict[str, ParamSpec]:
    """Every parameter the node declares (besides rclpy's own ``use_sim_time``), by name."""
    return {s.name: s for s in (SCENARIO_PARAMETER, *NODE_PARAMETERS, *PEER_PARAMETERS, *TF_PARAMETERS,
                                *MAP_PARAMETERS, *CONTROLLER_TABLE)}


def parameter_names() -> set[str]:
    """Names of :func:`parameter_specs`."""
    return set(parameter_specs())


def _check_node_values(v: dict[str, Any]) -> None:
    agents = list(v["agents"] or [])      # `-p agents:=[]` gives no value (rcl cannot type an empty list)
    if not agents or any(not a or not isinstance(a, str) for a in agents) or len(set(agents)) != len(agents):
        raise ConfigError("agents", f"must be a non-empty list of distinct namespaces, got {agents!r}")
    if v["pose_source"] not in ("odom", "pose", "tf"):
        raise ConfigError("pose_source", f"must be odom, pose or tf, got {v['pose_source']!r}")
    for key in ("viz_rate_hz",):
        if not (math.isfinite(v[key]) and v[key] > 0):
            raise ConfigError(key, f"must be a positive finite number, got {v[key]!r}")
    for key in ("actuation_delay", "future_stamp_tolerance", "input_grace"):
        reason = _node_value_problem(key, v[key])
        if reason:
            raise ConfigError(key, reason)


def _peer_checks(v: dict[str, Any]) -> PeerChecks:
    """The loop's :class:`PeerChecks` of the node's parameters (ConfigError naming a bad one)."""
    for key in ("graph_check_period", "checkpoint_period"):
        if not (math.isfinite(v[key]) and v[key] >= 0):
            raise ConfigError(key, f"must be a non-negative finite number of seconds, got {v[key]!r}")
    accel, latency = follow_envelope(v["follow_assumed_accel"], v["follow_assumed_latency"])
    return PeerChecks(pose_jump_tolerance=v["pose_jump_tolerance"], consistent_after=v["consistent_after"],
                      follow_window=v["follow_window"], follow_tolerance=v["follow_tolerance"],
                      detection_tolerance=v["detection_tolerance"], evade_horizon=v["evade_horizon"],
                      min_speed_ratio=v["min_speed_ratio"], assumed_accel=accel, assumed_latency=latency,
                      relocalisation_window=v["relocalisation_window"])


def _node_value_problem(key: str, value: Any) -> str:
    """Why a value of a dynamic node parameter is refused ('' when it is fine)."""
    if key == "max_angular_speed" and not (math.isfinite(value) and value > 0):
        return f"must be a positive finite number, got {value!r}"
    if key == "actuation_delay" and not (math.isfinite(value) and value <= 10.0):
        return f"must be a finite number of seconds <= 10 (negative: automatic), got {value!r}"
    if key in ("future_stamp_tolerance", "input_grace") and not (math.isfinite(value) and value >= 0):
        return f"must be a non-negative finite number, got {value!r}"
    return ""


class ControllerNode(Node):
    """The central coverage controller as a ROS 2 node.

    Parameters
    ----------
    node_name : str
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).

    Raises
    ------
    ConfigError
        A parameter is invalid (one line naming it).

    Attributes
    ----------
    counts : collections.Counter
        Cumulative event counts: ``dropped_messages``, ``dropped_polygons``, ``bad_stamps``,
        ``late_poses``, ``clock_jumps``, ``qp_fallbacks``, ``qp_held_steps``, ``step_errors``, ``too_close_steps``,
        ``outside_steps``, ``non_finite_outputs``, ``clamped_outputs``; and the peer faults
        (docs/faults.md): ``implausible_poses``, ``implausible_reports``, ``uncontrolled_steps``,
        ``inconsistent_steps``, ``clock_refused``, ``held_steps``, ``behind_checks``,
        ``superseded_detections``.
    drops : collections.Counter
        Refused messages by one-line reason (``"pose of agent_1: position is not finite"``).
    step_wall : collections.deque
        ``time.perf_counter()`` at the start of each recent step (for measurements).
    """

    def __init__(self, node_name: str = "controller", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        scenario_name = declare(self, [SCENARIO_PARAMETER])["scenario"]
        view = load_controller_view(scenario_name)
        self._scenario_name: str = view.name
        robot = view.robot                                  # a scenario's robot and dynamics are the defaults
        v = declare(self, NODE_PARAMETERS, defaults={
            "agents": list(view.agents.names), "robot_model": robot.kind, "lookahead": robot.lookahead,
            "max_angular_speed": robot.max_angular_speed, **robot.overridable()})
        _check_node_values(v)
        checks = _peer_checks(peer := declare(self, PEER_PARAMETERS))
        tf_values = declare(self, TF_PARAMETERS)
        naming = naming_of(tf_values, world_frame=v["world_frame"]) if v["pose_source"] == "tf" else None
        self.agents: list[str] = [a.strip("/") for a in v["agents"]]
        self.n = len(self.agents)
        self.world_frame: str = v["world_frame"]
        self.stamped: bool = v["cmd_vel_stamped"]
        self.robot = RobotModel(kind=v["robot_model"], lookahead=v["lookahead"],
                                max_angular_speed=v["max_angular_speed"], max_reverse_speed=v["max_reverse_speed"],
                                goal_deadband=v["goal_deadband"])
        dynamics = dynamics_from_values(declare(self, DYNAMICS_PARAMETERS, defaults={
            spec.name: getattr(view.declared_dynamics, spec.name) for spec in DYNAMICS_PARAMETERS}))
        self.publish_markers: bool = v["publish_markers"]
        self.publish_density: bool = v["publish_density"]
        self.viz_period: float = 1.0 / v["viz_rate_hz"]
        self.actuation_delay: float = v["actuation_delay"]
        self.input_grace: float = v["input_grace"]
        self.allow_loosening: bool = v["allow_loosening"]
        self._loosened = ""                                 # a loosening accepted (allow_loosening), to log once set
        self._changes: list[tuple[str, Any, Any]] = []     # (name, old, new) of the set being taken, to log once set
        counts = (v["wait_for_status_readers"], v["wait_for_cmd_readers"])
        self._readers_needed: tuple[int, int] | None = counts if any(counts) else None
        # the scenario's settings are the defaults of the parameters; overrides win
        self._base = replace(view.controller, n_agents=self.n)
        values = declare(self, CONTROLLER_TABLE, defaults=controller_values(self._base))
        self.sim_time: bool = bool(self.get_parameter("use_sim_time").value)
        config = self._core_config(values)
        # how long the robots hold each command: the start-up control period (what they were set up for); a
        # faster rate at run time does not shorten it (hold_problem)
        self.command_hold: float = config.period
        # a unicycle's turn-rate limit is two rows per agent inside the CBF-QP (clipping it afterwards would
        # move the look-ahead point off the filtered command and break its barrier)
        self.loop = ControlLoop(config, robot=self.robot, sim_time=self.sim_time,
                                future_stamp_tolerance=v["future_stamp_tolerance"], checks=checks, dynamics=dynamics)
        self.maps = MapSource(self, view, world_frame=self.world_frame, apply=self.core.set_walls, publish=True)
        self._workspace = shapely.Polygon(config.workspace)
        shapely.prepare(self._workspace)
        self.state_file: str = peer["state_file"]
        self._resume()

        # ---- state written by the callbacks (convert, then hand to the loop)
        self._pose_wall = np.full(self.n, np.nan)          # perf_counter() of the latest pose callback
        self._new_pose = np.zeros(self.n, dtype=bool)      # a pose arrived since the last step
        self.events = StepEvents(log=self.get_logger(), agents=self.agents, hint=self._publisher_hint)
        self.counts = self.events.counts                   # named counters, on /diagnostics
        self.drops = self.events.drops                     # refused messages per kind of reason
        self._say = self.events.say
        self.steps = 0
        self.last_latency_ms = math.nan
        self.step_wall: deque[float] = deque(maxlen=4096)
        self._compute: deque[float] = deque(maxlen=20)     # node-clock duration of recent steps (s)
        self._step_wall_s: deque[float] = deque(maxlen=20)  # wall duration of recent steps (s)
        self._last_viz = -math.inf
        self._last_step_t = -math.inf                      # node clock at the last step
        self._stepped = False                              # a step has run (the first waits for every agent)
        self._due_wall: float | None = None                # perf_counter() since a sim-time step waits for poses
        # ---- the other nodes (docs/faults.md)
        self._det_raw: dict[int, bytes] = {}               # newest checked detection bytes of each agent, decoded
        self._det_digest = np.zeros(self.n, dtype=np.int64)  # CRC-32 of the bytes of the report the loop holds
        self._hold_until = -math.inf                       # node clock until which every agent is held (a /clock)
        self._hold_why = ""
        self._arrivals = np.zeros((2, self.n), dtype=np.int64)   # messages per (pose, detection) x agent
        self._lag = 0.0                                    # wall seconds the latest probe ran late
        self._overload = ""
        self._overload_wall = -math.inf                    # monotonic time the last overload was seen
        self._probe_wall = math.nan                        # monotonic time of the last probe (none yet)
        self._named_publishers: dict[str, tuple[str, ...]] = {}  # topic -> the publishers last named (graph check)
        self._graph_next = 0                               # round-robin position of the graph check
        self._saved_version = -1                           # map version of the last checkpoint

        pose_type, pose_topic = (Odometry, "odom") if v["pose_source"] == "odom" else (PoseStamped, "pose")
        self._pose_type = pose_type
        self._pose_kind = pose_topic if naming is None else "tf"
        from coverage_interfaces.msg import CoverageStatus, Detection

        # raw subscriptions, read from their bytes (pose_from_cdr, report_from_cdr): rclpy's generated classes
        # took 37 us an Odometry, 400 messages a step at 200 agents
        self.tf: TfSource | None = None
        if naming is not None:
            self.tf = TfSource(self, self.agents, naming, take=self._take_pose, refuse=self._refused_tf)
        for i, ns in enumerate(self.agents):
            if naming is None:
                self.create_subscription(pose_type, agent_name(ns, pose_topic), partial(self._on_pose, i),
                                         INPUT_QOS, event_callbacks=stream_events(i, publisher=False), raw=True)
            self.create_subscription(Detection, agent_name(ns, "detection"), partial(self._on_detection, i),
                                     INPUT_QOS, event_callbacks=stream_events(i, publisher=False), raw=True)
        # relative names: the node's namespace moves the whole team; /diagnostics stays absolute (one aggregated
        # topic per domain), the status on it named after this node
        self.cmd_pubs = [self.create_publisher(TwistStamped if self.stamped else Twist, agent_name(ns, "cmd_vel"),
                                               COMMAND_QOS, event_callbacks=stream_events(i, publisher=True))
                         for i, ns in enumerate(self.agents)]
        self._base_links = [base_link(ns) for ns in self.agents]
        self.status_pub = self.create_publisher(CoverageStatus, STATUS, STATUS_QOS_DEPTH)
        self.markers_pub = self.create_publisher(MarkerArray, MARKERS, STATUS_QOS_DEPTH)
        self.density_pub = self.create_publisher(OccupancyGrid, DENSITY, STATUS_QOS_DEPTH)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS_DEPTH)
        self._diagnostic_name = diagnostic_name(self.get_fully_qualified_name())

        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        # a /clock rclpy's time source cannot take (a negative time) is refused in front of it and holds the agents
        guard_clock(self, self._on_clock_refused)
        self._timer = self.create_timer(config.period / POLLS_PER_PERIOD, self._poll)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._wall_timer = self.create_timer(2.0, self._check_inputs, clock=steady)
        self._probe_period = config.period / LAG_PROBES_PER_PERIOD
        self._probe = self.create_timer(self._probe_period, self._check_lag, clock=steady)
        self._topics = [(i, kind, self.resolve_topic_name(agent_name(ns, kind))) for i, ns in enumerate(self.agents)
                        for kind in ((pose_topic,) if naming is None else ()) + ("detection", "cmd_vel")]
        if peer["graph_check_period"] > 0:
            self._graph_timer = self.create_timer(peer["graph_check_period"], self._check_graph, clock=steady)
        if self.state_file and peer["checkpoint_period"] > 0:
            self._checkpoint_timer = self.create_timer(peer["checkpoint_period"], self._checkpoint, clock=steady)
        if self.sim_time:   # the simulated clock stands still while a step waits for its poses: grace on the wall
            self._grace_timer = self.create_timer(config.period / POLLS_PER_PERIOD, self._grace_over,
                                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"{self.n} agents ({', '.join(self.agents[:4])}{', ...' if self.n > 4 else ''}), scenario "
            f"{view.name}, {config.rate_hz:g} Hz, d_min {config.d_min:g} m, {self.robot.kind}"
            f"{', sim time' if self.sim_time else ''}")

    @property
    def core(self) -> CoverageController:
        """The core controller the loop steps."""
        return self.loop.controller

    @property
    def tracker(self) -> AgentTracker:
        """The loop's agent tracker."""
        return self.loop.tracker

    # ------------------------------------------------------------------ callbacks: convert and store

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _note_clock(self, now: float) -> None:
        """Detect a clock that went back (a restarted simulation, a reset bag, a stray /clock): every agent stale
        until its next pose (the loop ages the old timeline's poses past stale_timeout) and held still until
        the clock has run on for consistent_after."""
        last = self.loop.last_clock
        if self.loop.note_clock(now):
            self.counts["clock_jumps"] += 1
            if self.tf is not None:
                self.tf.clear()
            self._new_pose[:] = False
            self._last_step_t = -math.inf
            self._last_viz = -math.inf
            self._start_hold(f"the clock jumped back from {last:.3f} s to {now:.3f} s", now,
                             f"({self.loop.counts['clock_jumps']} jumps so far)")

    def _start_hold(self, why: str, now: float, tally: str = "") -> None:
        """Hold every agent still until the node's clock reads ``now + consistent_after``; warn once a fault."""
        first = not self._hold_why
        self._hold_until = max(self._hold_until if not first else -math.inf,
                               now + self.loop.monitor.checks.consistent_after)
        self._hold_why = f"clock: {why}"
        if first:
            clocks = self.count_publishers("/clock")
            self.get_logger().warn(
                f"{why}: every agent held still (zero command) until the clock has run on for "
                f"{self.loop.monitor.checks.consistent_after:g} s and their poses are fresh"
                f"{f'; {clocks} publishers on /clock' if clocks > 1 else ''} {tally}".rstrip())

    def _on_clock_refused(self, why: str) -> None:
        """A /clock message rclpy's time source cannot take was refused (:func:`guard_clock`): hold the agents."""
        self.counts["clock_refused"] += 1
        self._start_hold(f"refused {why} (the time source cannot take it; the clock stays at {self._now():.3f} s)",
                         self._now(), f"({self.counts['clock_refused']} refused so far)")

    def _hold_reason(self, t: float) -> str:
        """Why this step holds every agent ("" when it does not); says once when a hold ends."""
        if not self._hold_why:
            return ""
        if t < self._hold_until:
            return self._hold_why
        self.get_logger().info(f"the clock has run on for {self.loop.monitor.checks.consistent_after:g} s since "
                               "its last fault: commanding again")
        self._hold_why = ""
        return ""

    def _publisher_hint(self, i: int, kind: str) -> str:
        """``"; 2 publishers on /agent_3/odom: /a, /b"`` when an agent's topic has more than one publisher."""
        topic = self.resolve_topic_name(agent_name(self.agents[i], kind))
        count = self.count_publishers(topic)
        if kind == self._pose_kind and self.tf is None:    # a robot's TF has several publishers by design
            self.loop.monitor.sources[i] = count
        if count <= 1:
            return ""
        names = self._publisher_names(topic)
        return f"; {len(names)} publishers on {topic}: {', '.join(names)}"

    def _publisher_names(self, topic: str) -> tuple[str, ...]:
        return tuple(sorted(f"{p.node_namespace.rstrip('/')}/{p.node_name}"
                            for p in self.get_publishers_info_by_topic(topic)))

    def _refused_pose(self, i: int, verdict: PoseVerdict) -> None:
        agent = self.agents[i]
        if verdict.refused == "older":
            self.events.drop(f"pose of {agent}: stamped before its previous pose", bad_stamp=True,
                       detail=f" ({verdict.previous - verdict.time:.3f} s before it"
                              f"{self._publisher_hint(i, self._pose_kind)})")
            return
        c = verdict.check
        assert c is not None
        self.counts["implausible_poses"] += 1
        self.events.drop(f"pose of {agent}: farther from its last pose than it can have moved",
                   detail=f" ({c.jump:.2f} m in {c.elapsed:.3f} s, at most {c.allowed:.2f} m"
                          f"{self._publisher_hint(i, self._pose_kind)}): {agent} held still as an obstacle until "
                          f"its poses are consistent for {self.loop.monitor.checks.consistent_after:g} s")

    def _on_pose(self, i: int, data: bytes) -> None:
        pose, stamp, why = pose_from_cdr(data, msg_type=self._pose_type, expected_frame=self.world_frame)
        if pose is None:
            self._arrivals[0, i] += 1
            self.events.drop(f"pose of {self.agents[i]}: {why}")
            return
        self._take_pose(i, pose, stamp)

    def _refused_tf(self, i: int, why: str) -> None:
        """A transform of agent ``i``'s TF refused, or its pose not looked up (-1: a transform of no agent's)."""
        self.events.drop(f"TF of {self.agents[i] if i >= 0 else 'no agent'}", detail=f": {why}")

    def _take_pose(self, i: int, pose: np.ndarray, stamp: float | None,
                   frame: tuple[float, float, float] | None = None) -> None:
        """The one path of a decoded pose into the loop (odom, pose or TF; ``frame``: the localiser's, from TF)."""
        self._arrivals[0, i] += 1
        now = self._now()
        self._note_clock(now)
        # the loop keeps the point the core controls: the body, or a unicycle's look-ahead point
        verdict = self.loop.pose(i, pose, stamp, now, frame=frame)
        if verdict.relocalised > RELOCALISATION_LOG_M:
            self._say(f"relocalised:{i}", relocalisation_line(self.agents[i], verdict.relocalised,
                                                              self.loop.monitor.checks.relocalisation_window))
        if not verdict.accepted:
            if verdict.note in ("unstamped", "future"):
                self.events.stamp(i, verdict.note, stamp, now, stale_timeout=self.tracker.stale_timeout)
            self._refused_pose(i, verdict)
            return
        self.events.stamp(i, verdict.note, stamp, now, stale_timeout=self.tracker.stale_timeout)
        if verdict.check is not None and verdict.check.reanchored:
            self.get_logger().warn(
                f"{self.agents[i]}: its poses now come from {verdict.check.jump:.2f} m away, and those of the old "
                f"place stopped {verdict.check.elapsed:.2f} s ago: taken as its new place (relocalised?)")
        t_pose, previous = verdict.time, verdict.previous
        self._pose_wall[i] = time.perf_counter()
        # a pose of a time already had (a repeat) completes no pose set, nor one taken before the first /clock
        # (the state a simulator holds before its time starts: the first step waits for that of its own time), nor,
        # under simulated time, one of a time already stepped (a late one: counted, the next step ran on it as
        # soon as the other agents' new poses came, and a 200-agent graph locked into stepping every time on
        # 199 poses of the time before)
        stepped = self.sim_time and (now == 0.0 or t_pose <= self._last_step_t)
        self._new_pose[i] |= t_pose > previous and not stepped
        if self._pose_set_complete(now):
            self._step()

    def _on_detection(self, i: int, data: bytes) -> None:
        """Check the bytes (size, header, number of regions: microseconds) and keep the newest of each agent; it is
        decoded at the step (:meth:`_decode_detections`): a flood costs a dictionary update a message."""
        self._arrivals[1, i] += 1
        why = detection_problem(data, expected_agent=self.agents[i], expected_frame=self.world_frame)
        if why is not None:
            self.events.drop(f"detection of {self.agents[i]}: {why}")
            return
        # its origin checked against the agent's pose now (the loop checks the one it folds again): a report of
        # another place must be said even when a newer one of the agent's own replaces it before the step
        head = detection_origin(data)
        if head is not None and math.isfinite(head[1][0]) and math.isfinite(head[1][1]) and self.loop.monitor.known(i):
            stamp_ns, origin = head
            now_ns = self.get_clock().now().nanoseconds
            refused = self.loop.check_report(i, origin, stamp_ns if stamp_ns else now_ns, now_ns * 1e-9)
            if refused is not None:
                self.events.refused_report(refused)
                return
        if i in self._det_raw:
            self.counts["superseded_detections"] += 1
        self._det_raw[i] = data

    def _decode_detections(self) -> None:
        """Decode the newest detection of each agent that sent one, in the order they first arrived."""
        raw, self._det_raw = self._det_raw, {}
        for i, data in raw.items():
            report, stamp_ns, why, bad = report_from_cdr(data, agent_index=i, expected_agent=self.agents[i],
                                                            expected_frame=self.world_frame,
                                                            default_radius=self.core.config.sensor_radius)
            if bad:
                self.drops[f"polygons of {self.agents[i]}"] += bad
                self.counts["dropped_polygons"] += bad
            if report is None:
                self.events.drop(f"detection of {self.agents[i]}: {why}")
                continue
            # the loop keeps only the latest report of each agent until the step; its digest names it in the status
            self.loop.report(i, report, stamp_ns if stamp_ns else self.get_clock().now().nanoseconds)
            self._det_digest[i] = zlib.crc32(data)

    # ------------------------------------------------------------------ the other nodes: graph, lag, checkpoint

    def _check_graph(self) -> None:
        """Count the publishers of a share of the agents' topics; name a second one (once per change)."""
        n = len(self._topics)
        own = f"{self.get_namespace().rstrip('/')}/{self.get_name()}"
        for _ in range(min(n, GRAPH_TOPICS_PER_CHECK)):
            i, kind, topic = self._topics[self._graph_next % n]
            self._graph_next += 1
            count = self.count_publishers(topic)
            if kind == self._pose_kind:
                self.loop.monitor.sources[i] = count
            if count <= 1:
                if self._named_publishers.pop(topic, None) is not None:
                    self.get_logger().info(f"{topic} has one publisher again")
                continue
            names = self._publisher_names(topic)
            if len(names) <= 1 or self._named_publishers.get(topic) == names:
                continue
            self._named_publishers[topic] = names
            agent = self.agents[i]
            if kind == "cmd_vel":
                others = [nm for nm in names if nm != own] or list(names)
                self.get_logger().warn(
                    f"another publisher on {topic} besides this controller: {', '.join(others)} (a teleop or a "
                    f"second controller?): {agent} is held as an uncontrolled obstacle whenever it does not "
                    f"follow this controller's commands")
            elif kind == "detection":
                self.get_logger().warn(f"{len(names)} publishers on {topic}: {', '.join(names)}: every report is "
                                       f"checked against {agent}'s tracked pose")
            else:
                self.get_logger().warn(
                    f"{len(names)} publishers on {topic}: {', '.join(names)} (a second localisation?): a pose "
                    f"farther than {agent} can have moved is refused and holds it")

    def _check_lag(self) -> None:
        """The wall-clock probe: how late the executor runs this timer; beyond BEHIND_PERIODS periods, say why."""
        wall = time.monotonic()
        gap = wall - self._probe_wall
        self._probe_wall = wall
        if math.isnan(gap):                                # the first probe: nothing to measure from yet
            self._arrivals[:] = 0
            return
        self._lag = max(gap - self._probe_period, 0.0)
        period = self.core.config.period
        if self._lag <= max(BEHIND_PERIODS * period, BEHIND_MIN_S):
            if self._overload and wall - self._overload_wall > 2.0:
                self.get_logger().info(f"keeping up with the inputs again (was: {self._overload})")
                self._overload = ""
            self._arrivals[:] = 0
            return
        self.counts["behind_checks"] += 1
        flat = self._arrivals.ravel()
        order = np.argsort(flat)[::-1][:2]
        kinds = (self._pose_kind, "detection")
        name = [f"{self.resolve_topic_name(agent_name(self.agents[k % self.n], kinds[k // self.n]))}" for k in order]
        top = int(flat[order[0]]) if len(order) else 0
        if top > max(3.0, 3.0 * gap / period):
            cause = (f"busiest input {name[0]}: {top} messages in {gap:.2f} s"
                     + (f" (next {name[1]}: {int(flat[order[1]])})" if len(order) > 1 else ""))
        else:
            steps = max(self._step_wall_s) * 1e3 if self._step_wall_s else math.nan
            cause = (f"no input flood (at most {top} messages a topic in {gap:.2f} s); control steps took up to "
                     f"{steps:.0f} ms (wall)")
        self._overload, self._overload_wall = cause, wall
        self._arrivals[:] = 0
        self._say("behind", f"falling behind: the controller handled its inputs {self._lag:.2f} s late (control "
                            f"period {period:g} s); {cause}")

    def _resume(self) -> None:
        """Read the checkpoint of ``state_file`` (if any) into the detected map and the allocation's seats."""
        if not self.state_file:
            return
        m = self.core.map
        try:
            t, seats = load_maps(self.state_file, m, scenario=self._scenario_name, agents=self.agents)
        except FileNotFoundError:
            self.get_logger().info(f"no checkpoint in {self.state_file} yet: starting with an empty map")
            return
        except StateError as exc:
            self.get_logger().warn(f"not resuming: {exc}; starting with an empty map")
            return
        if seats is not None:
            self.core.restore_seats(seats)
        explored = int(np.count_nonzero(m.explored & m.coarse.inside))
        self.get_logger().info(
            f"resumed the maps of {self.state_file} (written at t = {t:.2f} s): {len(m.detected_index())} detected "
            f"cells, {explored} of {int(np.count_nonzero(m.coarse.inside))} exploration cells explored; "
            + (f"{int(np.count_nonzero(seats >= 0))} agents' seats" if seats is not None else
               "no seats of these agents (allocating afresh)"))

    def _checkpoint(self) -> None:
        """Write the maps and the seats to ``state_file`` if they changed since the last checkpoint."""
        m = self.core.map
        seats = self.core.seats
        key = hash((m.version, m.unexplored_area(), seats.tobytes()))
        if key == self._saved_version:
            return
        try:
            save_maps(self.state_file, m, t=self._now(), scenario=self._scenario_name, seats=seats,
                      agents=self.agents)
        except OSError as exc:
            self._say("checkpoint", f"cannot write the checkpoint {self.state_file}: {exc}", level="error")
            return
        self._saved_version = key

    # ------------------------------------------------------------------ parameters

    def _current_values(self) -> dict[str, Any]:
        return {s.name: self.get_parameter(s.name).value for s in CONTROLLER_TABLE}

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate a set of changes (one, or an atomic set): every value, then the safety guard.

        The guard (:func:`~.params.loosening`) compares each guarded value with the current one and refuses
        a loosening (unless ``allow_loosening`` was given at start-up); every derived condition is checked
        on the values the set leaves, against what the robots do: ``gamma`` against the longer of the new
        period and the start-up command hold (:func:`~.params.hold_problem`).
        """
        update = {p.name: p.value for p in params}
        self._loosened = ""
        for key in ("max_angular_speed", "actuation_delay", "future_stamp_tolerance", "input_grace"):
            if key in update:
                reason = _node_value_problem(key, update[key])
                if reason:
                    return SetParametersResult(successful=False, reason=f"{key}: {reason}")
        if "use_sim_time" in update and update["use_sim_time"] != self.sim_time:
            return SetParametersResult(successful=False, reason="use_sim_time: read-only once the controller runs "
                                       "(its stamp policy and the QP's time limit were set for the clock it had)")
        current = self._current_values()
        config, reason = validate_update(current, update, base=self._base, d_min_inflation=self.robot.d_min_inflation)
        if config is None:
            return SetParametersResult(successful=False, reason=reason)
        reason = hold_problem(config.gamma, config.period, self.command_hold) or limit_problem(
            config, self.core.config, positions=self.tracker.positions)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        specs = parameter_specs()
        guarded = {k: self.get_parameter(k).value for k in update if k in specs and specs[k].guard is not None}
        if "actuation_delay" in update:      # an automatic delay (negative) counts as the value it has now
            guarded["actuation_delay"] = self._actuation_delay()
            update = {**update, "actuation_delay": self._actuation_delay(update["actuation_delay"])}
        reason = loosening(guarded, update, specs)
        if reason and not self.allow_loosening:
            return SetParametersResult(successful=False, reason=reason)
        self._loosened = reason
        self._changes = [(p.name, self.get_parameter(p.name).value, p.value) for p in params]
        return SetParametersResult(successful=True)

    def _core_config(self, values: dict[str, Any]) -> Any:
        """The core's configuration from the parameter values.

        The QP's time limit is a wall-clock bound for real-time operation.
        Under ``use_sim_time`` it is not applied (as in headless runs): the
        simulated clock does not move while a step computes, so the limit
        only made the commands depend on the machine's load (a lockstep
        ``swarm_200`` run stopped every agent at 124 of 296 steps on it).
        """
        config = config_from_values(values, base=self._base, d_min_inflation=self.robot.d_min_inflation)
        if self.sim_time:
            config = replace(config, cbf=replace(config.cbf, time_limit_fraction=0.0))
        return config

    def _after_set_parameters(self, params: list[Parameter]) -> None:
        names = {p.name for p in params}
        if self._loosened:
            self.get_logger().warn(f"allow_loosening is true, so this change was taken: {self._loosened}")
            self._loosened = ""
        self.events.parameters_changed(self._changes)
        self._changes = []
        self.robot = replace(self.robot, max_angular_speed=self.get_parameter("max_angular_speed").value)
        self.loop.reconfigure(robot=self.robot,
                              future_stamp_tolerance=self.get_parameter("future_stamp_tolerance").value)
        self.publish_markers = self.get_parameter("publish_markers").value
        self.publish_density = self.get_parameter("publish_density").value
        self.actuation_delay = self.get_parameter("actuation_delay").value
        self.input_grace = self.get_parameter("input_grace").value
        if not names & {s.name for s in CONTROLLER_TABLE}:
            return
        new = self._core_config(self._current_values())
        old = self.core.config
        if new == old:
            return      # the same values again (a `ros2 param load` of a dump): nothing to rebuild, no step delayed
        # Hot swap: the core keeps its maps and rebuilds its CBF filter.  Settings the core bakes in at
        # construction (rasters, detected map) are read-only parameters.
        self.loop.reconfigure(new)
        if new.rate_hz != old.rate_hz:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(new.period / POLLS_PER_PERIOD, self._poll)

    # ------------------------------------------------------------------ when to step

    def _deadline(self) -> float:
        """Longest hold (node-clock seconds) before a step runs without a complete pose set."""
        cfg = self.core.config
        if self.sim_time:
            return cfg.period                     # the simulated clock is discrete: one step per period
        return max(cfg.period, min(1.25 * cfg.period, 1.0 / cfg.gamma))

    def _pose_set_complete(self, now: float) -> bool:
        """Every fresh agent has a new pose since the last step, and 0.8 of a period has passed.

        Before the first step every agent counts as fresh: the first step waits (up to the deadline, or
        ``input_grace`` under simulated time) for each agent's first pose. Otherwise the first pose to arrive
        completes the set, the first step runs on one agent, and two runs of the same lockstep graph part
        at t = 0.1 s (measured: all sensing at 16.8 s in one run of ``covctl run paper_two_areas``, 15.85 s in
        the next).
        """
        if now - self._last_step_t < MIN_INTERVAL * self.core.config.period or (self.sim_time and now == 0.0):
            return False
        fresh = (now - self.tracker.stamp) <= self.tracker.stale_timeout
        return bool(np.all(self._new_pose | ~fresh)) if self._stepped else bool(np.all(self._new_pose))

    def _poll(self) -> None:
        now = self._now()
        if self.sim_time and now == 0.0:
            return
        if now < self._last_step_t:
            self._step()                                   # the clock went back
        elif now - self._last_step_t >= self._deadline() - 1e-9:
            if self.sim_time and not self._pose_set_complete(now) and self.input_grace > 0:
                # simulated time: the step of this time waits for its poses (a pose completing the set runs it,
                # or _grace_over), so that it never runs on the previous time's poses of some agents
                if self._due_wall is None:
                    self._due_wall = time.perf_counter()
                return
            self._step()

    def _grace_over(self) -> None:
        if self._due_wall is not None and time.perf_counter() - self._due_wall >= self.input_grace:
            self._step()

    def _actuation_delay(self, value: float | None = None) -> float:
        """The delay a step adds (``value``: of that ``actuation_delay`` setting; default the current one)."""
        setting = self.actuation_delay if value is None else value
        if setting >= 0:
            return setting
        return self.core.config.period + (max(self._compute) if self._compute else 0.0)

    # ------------------------------------------------------------------ the step

    def _readers_matched(self) -> bool:
        """Whether the publishers see the readers ``wait_for_*_readers`` ask for (a subscriber's side can see a
        match before the publisher's does, and what is published before that is not delivered to it)."""
        status, cmd = self._readers_needed
        return (self.status_pub.get_subscription_count() >= status
                and all(p.get_subscription_count() >= cmd for p in self.cmd_pubs))

    def _check_inputs(self) -> None:
        if self._readers_needed is not None and not self._readers_matched():
            status, cmd = self._readers_needed
            self.get_logger().warn(f"waiting for {status} subscribers of {self.status_pub.topic_name} and {cmd} of "
                                   "every cmd_vel (wait_for_status_readers, wait_for_cmd_readers): not commanding yet")
        if self.sim_time and self.get_clock().now().nanoseconds == 0:
            self.get_logger().warn("use_sim_time is true but no /clock has arrived: not commanding")
            return
        missing = [self.agents[i] for i in self.tracker.state(self._now()).missing]
        if missing:
            self.get_logger().warn(f"waiting for poses of {len(missing)} agents: {', '.join(missing[:5])}"
                                   f"{' ...' if len(missing) > 5 else ''}")

    def _publish_commands(self, velocities: np.ndarray, stamp: Any) -> None:
        # as CDR bytes (twist_cdr, tested against rclpy's): rclpy's classes, conversion and serialisation cost
        # about as much again as the publish
        for i, (pub, vel) in enumerate(zip(self.cmd_pubs, np.asarray(velocities, dtype=float).tolist())):
            pub.publish(twist_cdr(vel, stamped=self.stamped, stamp=stamp, frame_id=self._base_links[i]))

    def _step(self) -> None:
        wall0 = time.perf_counter()
        self._due_wall = None
        now = self.get_clock().now()
        if self.sim_time and now.nanoseconds == 0:
            return
        t = now.nanoseconds * 1e-9
        self._note_clock(t)
        if not np.isfinite(self._pose_wall).any():
            return                                   # no agent heard from yet: nothing to command (warned every 2 s)
        if self._readers_needed is not None:
            if not self._readers_matched():
                return                               # a recording is not listening yet (warned every 2 s)
            self._readers_needed = None              # only before the first step: a reader lost later stops nothing
        self.step_wall.append(wall0)
        stamp = now.to_msg()
        delay = self._actuation_delay()
        self._new_pose[:] = False
        self._last_step_t = t
        self._stepped = True
        self._decode_detections()
        out = self.loop.step(t, actuation_delay=delay, hold=self._hold_reason(t))
        self._publish_commands(out.velocities, stamp)     # commands first, everything else after
        self.events.peers(out, checks=self.loop.monitor.checks, residual=self.loop.monitor.residual,
                          max_speed=self.core.config.max_speed)
        if out.diagnostics is None:
            self.counts["step_errors"] += 1
            self.get_logger().error(f"controller step failed, every agent stopped: {out.error}",
                                    throttle_duration_sec=1.0)
            return
        self.events.outputs(out.non_finite, out.clamped)
        diag, state = out.diagnostics, out.state
        wall_pub = time.perf_counter()
        heard = self._pose_wall[np.isfinite(self._pose_wall)]
        self.last_latency_ms = (wall_pub - float(heard.max())) * 1e3 if len(heard) else math.nan
        self._compute.append(max(self._now() - t, 0.0))
        self._step_wall_s.append(wall_pub - wall0)
        self.steps += 1
        self.events.step(state, diag, config=self.core.config, workspace=self._workspace)
        stale = [self.agents[i] for i in state.stale]
        missing = [self.agents[i] for i in sorted(state.missing + state.dropped)]
        # what this step consumed is named in its status, so that a recording re-runs on exactly these inputs
        self.status_pub.publish(status_message(
            diag, agents=self.agents, step=self.steps, stamp=stamp, frame_id=self.world_frame, stale=stale,
            missing=missing, step_time_s=wall_pub - wall0, input_latency_s=self.last_latency_ms * 1e-3,
            qp_fallbacks=self.counts["qp_fallbacks"],
            dropped_messages=self.counts["dropped_messages"] + self.counts["dropped_polygons"],
            bad_stamps=self.counts["bad_stamps"], pose_times=out.pose_times,
            detection_stamps_ns=out.detection_stamps_ns,
            detection_digests=np.where(out.detection_stamps_ns != 0, self._det_digest, 0), actuation_delay_s=delay,
            inconsistent=[self.agents[i] for i in state.inconsistent],
            uncontrolled=[self.agents[i] for i in state.uncontrolled], hold=out.hold, executor_lag_s=self._lag,
            overload=self._overload))
        held = diag.held is not None and bool(diag.held.any())
        self.diag_pub.publish(diagnostics_message(
            name=self._diagnostic_name, stamp=stamp, ok=bool(diag.qp_ok and state.active.all() and not held),
            message=diag.qp_status,
            values={"step": self.steps, "step_time_ms": diag.step_time_s * 1e3,
                    "node_step_time_ms": (wall_pub - wall0) * 1e3,
                    "odom_to_cmd_latency_ms": self.last_latency_ms, "qp_solve_time_ms": diag.qp_solve_time_s * 1e3,
                    "actuation_delay_s": self._actuation_delay(),
                    "stale_agents": len(stale), "missing_agents": len(missing),
                    "executor_lag_s": self._lag,
                    **{k: int(self.counts[k]) for k in _COUNTERS},
                    **response_report(self.agents, self.loop.monitor.speed_ratio, self.loop.monitor.lag)}))
        if t - self._last_viz >= self.viz_period - 1e-9 or t < self._last_viz:
            self._last_viz = t
            self._publish_viz(state.positions, diag, stamp)

    def _publish_viz(self, positions: np.ndarray, diag: StepDiagnostics, stamp: Any) -> None:
        fine = self.core.fine
        positions = np.where(np.isfinite(positions), positions, np.nan)
        known = np.all(np.isfinite(positions), axis=1)
        if self.publish_markers and self.markers_pub.get_subscription_count():
            cells = fine.centres(np.flatnonzero(self.core.map.detected.ravel()))
            self.markers_pub.publish(coverage_markers(
                positions=positions[known], workspace=self.core.config.workspace, centroids=diag.centroid,
                goals=diag.goal,
                sensor_radius=self.core.config.sensor_radius, detected_cells=cells, resolution=fine.resolution,
                stamp=stamp, frame_id=self.world_frame))
        if self.publish_density and self.density_pub.get_subscription_count():
            self.density_pub.publish(density_grid(self.core.density_raster(positions), inside=fine.inside,
                                                     origin=fine.origin, resolution=fine.resolution, stamp=stamp,
                                                     frame_id=self.world_frame))

    # ------------------------------------------------------------------ shutdown

    def stop_agents(self, *, timeout_s: float = 1.0) -> None:
        """Publish a zero command to every agent and wait (bounded) until subscribers acknowledge it."""
        self._publish_commands(np.zeros((self.n, 3)), self.get_clock().now().to_msg())
        deadline = time.monotonic() + timeout_s
        for pub in self.cmd_pubs:
            left = deadline - time.monotonic()
            if left <= 0 or not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                # reliable delivery is still under way (acks ride on DDS heartbeats); nothing more to do here
                self.get_logger().info(f"zero commands not yet acknowledged by every subscriber after {timeout_s:g} s")
                return

    def on_shutdown(self, executor: Any = None) -> None:
        """Last word before the context goes: stop every agent (and write the last checkpoint)."""
        self.stop_agents()
        if self.state_file:
            self._checkpoint()


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``controller``: exit 0 after a clean stop, 2 (one line on stderr) on a bad configuration."""
    return spin_node(ControllerNode, prog="controller", args=args)


if __name__ == "__main__":
    sys.exit(main())
