"""The ``sim_agents`` node: simulated agents with disk sensors among hidden target areas.

Per agent namespace ``ns`` it publishes ``<ns>/odom`` (nav_msgs/Odometry,
pose in ``world_frame``, twist in ``<ns>/base_link``) and ``<ns>/detection``
(coverage_interfaces/Detection) and subscribes ``<ns>/cmd_vel`` (Twist, or
TwistStamped with ``cmd_vel_stamped``).  It also publishes ``sim/ground_truth``
(geometry_msgs/PoseArray of the true poses, for observers that measure a run)
and, with ``publish_clock``, ``/clock``.  The names are relative to the node's
namespace, but ``/clock`` (:mod:`~coverage_controller.interface.names`).

Dynamics and sensing are :class:`~sim_agents.world.World`'s; unicycle
kinematics are the core's :class:`~coverage_controller.core.robot_model.RobotModel`'s.  With
``plant:=mujoco`` the agents are MuJoCo bodies with mass and torque-limited wheels instead
(:mod:`sim_agents.plants`, parameters ``mujoco.*``); the topics are the same.  With ``publish_clock`` the
node owns simulated time: every ``1 / (rate_hz * real_time_factor)`` wall
seconds it advances the world by ``1 / rate_hz`` and publishes the new time,
then the detections and the odometry of that time.  With ``lockstep`` it
advances as soon as every agent has sent a command since the last step (and
the paced time has come).
With ``hold_until_matched`` time stands still (poses and detections are still
published) until every agent's ``cmd_vel`` has a publisher, its ``odom`` a
subscriber, and ``sim/ground_truth`` has
``wait_for_observers`` subscribers, so a graph
that comes up in pieces starts from the scenario's initial state.  A command
older than ``cmd_timeout`` (simulated seconds) is replaced by zero.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import fields
from functools import partial
from typing import Any

import numpy as np
from coverage_interfaces.msg import Detection
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from tf2_msgs.msg import TFMessage

from coverage_controller.core.config import SensorNoiseConfig
from coverage_controller.core.errors import ConfigError
from coverage_controller.core.robot_model import HOLONOMIC, RobotModel
from coverage_controller.interface.detection import detection_cdr
from coverage_controller.interface.frames import base_link, clock_message, time_message
from coverage_controller.interface.map_source import MAP_PARAMETERS, MapSource, walls_status_name
from coverage_controller.interface.names import (
    CLOCK_TOPIC,
    DIAGNOSTICS_TOPIC,
    GROUND_TRUTH,
    ROBOT_QOS,
    STATUS_QOS_DEPTH,
    TRUTH_QOS,
    agent_name,
)
from coverage_controller.interface.params import (
    DYNAMICS_PARAMETERS,
    EXECUTOR_PARAMETER,
    Guard,
    ParamSpec,
    declare,
    dynamics_from_values,
    loosening,
)
from coverage_controller.interface.pose import odometry_cdr, pose_array_cdr
from coverage_controller.interface.runtime import spin_node, stream_events
from coverage_controller.interface.status import diagnostics_message
from coverage_controller.interface.tf import TF_CONVENTIONS, TF_QOS, TF_STATIC_QOS, TfNaming, tf_cdr
from coverage_controller.interface.twist import velocity_from_cdr
from coverage_controller.scenarios import load_scenario

from .localisation import Localisation, LocalisationSettings
from .plants import BODY_DESCRIPTIONS, KINEMATIC, PLANTS, MujocoBodies, bodies_of, make_world
from .walls import WallMonitor

__all__ = ["NODE_PARAMETERS", "SimAgentsNode", "main", "parameter_names", "parameter_specs"]

#: the MuJoCo bodies' parameters, ``mujoco.<field of MujocoBodies>``
MUJOCO_PARAMETERS: tuple[ParamSpec, ...] = tuple(
    ParamSpec(f"mujoco.{f.name}", float, float(f.default), BODY_DESCRIPTIONS[f.name], read_only=True)
    for f in fields(MujocoBodies))

SCENARIO_PARAMETER = ParamSpec("scenario", str, "paper_two_areas", "built-in scenario name or YAML path "
                               "(targets, initial positions, sensor radius, speed limit, dt)", read_only=True)

NODE_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("agents", list, ["agent_0"], "agent namespaces (default: the scenario's agent names)",
              read_only=True),
    ParamSpec("rate_hz", float, 20.0, "integration rate in simulated Hz (default: 1 / the scenario's dt)",
              read_only=True),
    ParamSpec("real_time_factor", float, 1.0, "simulated seconds per wall second (with publish_clock)"),
    ParamSpec("publish_clock", bool, True, "own simulated time: step it and publish /clock", read_only=True),
    ParamSpec("cmd_timeout", float, 0.5, "a command older than this (s) is replaced by zero",
              guard=Guard("higher", "how long a simulated robot keeps moving on its last command")),
    ParamSpec("robot_model", str, HOLONOMIC, "holonomic (cmd linear.x/y) or unicycle (linear.x, angular.z)",
              read_only=True),
    ParamSpec("max_angular_speed", float, 2.0, "unicycle turn-rate limit (rad/s)", read_only=True),
    *DYNAMICS_PARAMETERS,
    ParamSpec("speed_factor", float, 1.0, "the bases reach this fraction of their commands, in (0, 1] (a worn or "
              "loaded drive; default: the scenario's)", read_only=True),
    ParamSpec("cmd_vel_stamped", bool, False, "subscribe TwistStamped instead of Twist", read_only=True),
    ParamSpec("world_frame", str, "world", "fixed frame of odometry poses and detections", read_only=True),
    ParamSpec("seed", int, 0, "seed of the odometry noise (default: the scenario's)", read_only=True),
    ParamSpec("position_noise", float, 0.0, "std (m) of the noise on reported positions (default: the "
              "scenario's)", read_only=True),
    ParamSpec("hold_until_matched", bool, True, "keep time at 0 until every cmd_vel topic has a publisher and "
              "every odom topic a subscriber",
              read_only=True),
    ParamSpec("wait_for_observers", int, 0, "also wait for this many subscribers of sim/ground_truth",
              read_only=True),
    ParamSpec("wait_for_pose_readers", int, 1, "with hold_until_matched: wait until every pose topic (odom, or "
              "the TF the controller reads) has this many subscribers (the controller, and a recorder: a bag "
              "then holds the first poses the controller took)", read_only=True),
    ParamSpec("lockstep", bool, False, "with publish_clock: advance only once every agent has sent a command "
              "since the last step (the controller must run at rate_hz); real_time_factor is then an upper bound",
              read_only=True),
    ParamSpec("stamp_offset", float, 0.0, "seconds added to the stamps of odometry and detections: a robot whose "
              "clock runs ahead (> 0) or behind (< 0) of the controller's (ground truth keeps the true time)",
              read_only=True),
    ParamSpec("lockstep_timeout", float, 2.0, "wall seconds to wait for the commands of a lockstep step before "
              "advancing anyway"),
    ParamSpec("plant", str, KINEMATIC, f"how the agents move: {' or '.join(PLANTS)} (rigid bodies with mass and "
              "torque-limited wheels, parameters mujoco.*)", read_only=True),
    *MUJOCO_PARAMETERS,
    *(ParamSpec(f"sensor_noise.{name}", float, 0.0, text + " (default: the scenario's)", read_only=True)
      for name, text in (("false_positive_rate", "probability that a detection carries a false blob where no "
                                                 "target is"),
                         ("false_negative_rate", "probability that a detection of a target says nothing"),
                         ("vertex_sigma", "std (m) of the noise on every detected polygon vertex"),
                         ("origin_sigma", "std (m) of the noise on a detection's footprint centre"))),
    ParamSpec("sensor_noise.blob_radius", float, 0.2, "radius (m) of a false blob (default: the scenario's)",
              read_only=True),
    ParamSpec("sensor_noise.seed", int, 0, "seed of the sensor noise (default: the scenario's)", read_only=True),
    EXECUTOR_PARAMETER,
    ParamSpec("publish_tf", str, "", "also publish each robot's TF the nav2 way (sim_agents/localisation.py): "
              "namespaced (<ns>/tf, <ns>/tf_static, frames world_frame/odom/base_link) or prefixed (tf, "
              "tf_static, frames <ns>/odom, <ns>/base_link); odometry then comes in the drifting odom frame; "
              "empty: no TF", read_only=True),
    ParamSpec("tf_drift", float, LocalisationSettings.drift, "m/sqrt(m) random walk of each odometry frame with "
              "the distance travelled",
              read_only=True),
    ParamSpec("localiser_rate_hz", float, LocalisationSettings.rate_hz, "rate of the localiser's map -> odom",
              read_only=True),
    ParamSpec("transform_tolerance", float, LocalisationSettings.transform_tolerance, "seconds map -> odom is "
              "post-dated (AMCL's transform_tolerance)", read_only=True),
    ParamSpec("relocalisation_jump", float, LocalisationSettings.jump, "metres the localiser is off when it loses "
              "itself (a map -> odom jump there and back)", read_only=True),
    ParamSpec("relocalisation_period", float, LocalisationSettings.jump_period, "mean seconds between losses "
              "of each robot's localiser", read_only=True),
    ParamSpec("localiser_stop_agent", str, "", "this agent's map -> odom stops after localiser_stop_time "
              "(a localiser that died)", read_only=True),
    ParamSpec("localiser_stop_time", float, math.inf, "see localiser_stop_agent (s)", read_only=True),
)


def parameter_specs() -> dict[str, ParamSpec]:
    """Every parameter the node declares (besides rclpy's own ``use_sim_time``), by name."""
    return {s.name: s for s in (SCENARIO_PARAMETER, *NODE_PARAMETERS, *MAP_PARAMETERS)}


def parameter_names() -> set[str]:
    """Names of :func:`parameter_specs`."""
    return set(parameter_specs())


class SimAgentsNode(Node):
    """Simulated agents, their odometry, detections, ground truth and clock.

    Parameters
    ----------
    node_name : str
    **kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    def __init__(self, node_name: str = "sim_agents", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        scenario = load_scenario(declare(self, [SCENARIO_PARAMETER])["scenario"])
        sim = scenario.simulation
        v = declare(self, NODE_PARAMETERS, defaults={
            "agents": list(scenario.agents.names), "rate_hz": 1.0 / sim.dt, "seed": sim.seed,
            "position_noise": sim.position_noise, "robot_model": scenario.robot.kind,
            "max_angular_speed": scenario.robot.max_angular_speed,
            **{spec.name: getattr(scenario.dynamics, spec.name) for spec in DYNAMICS_PARAMETERS},
            "speed_factor": scenario.dynamics.speed_factor,
            **{f"sensor_noise.{f.name}": getattr(sim.sensor_noise, f.name) for f in fields(SensorNoiseConfig)}})
        agents = [a.strip("/") for a in v["agents"] or []]     # `-p agents:=[]` gives no value
        if len(agents) != scenario.agents.n or len(set(agents)) != len(agents) or not all(agents):
            raise ConfigError("agents", f"must be {scenario.agents.n} distinct namespaces (one per agent of "
                                        f"{scenario.name}), got {agents!r}")
        for key in ("rate_hz", "real_time_factor", "cmd_timeout", "max_angular_speed", "lockstep_timeout"):
            if not (math.isfinite(v[key]) and v[key] > 0):
                raise ConfigError(key, f"must be a positive finite number, got {v[key]!r}")
        self.agents = agents
        self.n = len(agents)
        self.dt = 1.0 / v["rate_hz"]
        self.real_time_factor: float = v["real_time_factor"]
        self.publish_clock: bool = v["publish_clock"]
        self.cmd_timeout: float = v["cmd_timeout"]
        self.robot = RobotModel(kind=v["robot_model"], max_angular_speed=v["max_angular_speed"])
        self.world_frame: str = v["world_frame"]
        self.position_noise: float = v["position_noise"]
        self.wait_for_observers: int = v["wait_for_observers"]
        self.wait_for_pose_readers: int = v["wait_for_pose_readers"]
        self.holding: bool = v["hold_until_matched"]
        self.lockstep: bool = v["lockstep"] and self.publish_clock
        self.lockstep_timeout: float = v["lockstep_timeout"]
        if not math.isfinite(v["stamp_offset"]):
            raise ConfigError("stamp_offset", f"must be a finite number of seconds, got {v['stamp_offset']!r}")
        self.stamp_offset: float = v["stamp_offset"]
        if self.publish_clock and self.get_parameter("use_sim_time").value:
            raise ConfigError("use_sim_time", "must be false when publish_clock is true (this node is the clock)")

        try:
            noise = SensorNoiseConfig(**{f.name: v[f"sensor_noise.{f.name}"] for f in fields(SensorNoiseConfig)})
        except ConfigError as exc:
            raise ConfigError(f"sensor_noise.{exc.key}", exc.problem) from None
        self.plant: str = v["plant"]
        self.world = make_world(self.plant, targets=scenario.targets, positions=np.array(scenario.agents.positions),
                                sensor_radius=scenario.agents.sensor_radius, max_speed=scenario.agents.max_speed,
                                seed=v["seed"], position_noise=self.position_noise, robot=self.robot,
                                bodies=bodies_of(v),
                                dynamics=dynamics_from_values(v, speed_factor=v["speed_factor"]),
                                sensor_noise=noise)
        # the map is the world's walls (docs/maps.md): the simulator does not stop a robot at one, it counts the
        # collisions and the least clearance, and reports them on /diagnostics ("<node>: walls")
        self.walls: WallMonitor | None = None
        self._walls_said: tuple[int, float, float] | None = None   # (collisions, min clearance, t) last observed
        self._walls_reported = -math.inf                             # simulated time of the last report
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS_DEPTH)
        self.maps = MapSource(self, scenario, world_frame=self.world_frame, apply=self._take_walls)
        self._cmd = np.zeros((self.n, 3))
        self._cmd_at = np.full(self.n, -np.inf)
        self._heard = np.zeros(self.n, dtype=bool)            # a command since the last state was published
        self._silent = self.n                                 # agents without one (the count of ~_heard)
        self._next_due = -math.inf                            # monotonic time of the next paced step
        self._last_step_wall = time.monotonic()
        self._clock_wall = -math.inf                          # monotonic time of the last /clock published
        self._held_wall = -math.inf                           # ... of the last state published while holding
        self._odom: list[bytes] = []                          # the odometry last published, as sent
        self._commanded = False                               # every agent has sent a command since the start
        self.dropped = 0
        self.t = 0.0
        self.tf_convention: str = v["publish_tf"]
        if self.tf_convention not in ("", *TF_CONVENTIONS):
            raise ConfigError("publish_tf", f"must be empty or one of {', '.join(TF_CONVENTIONS)}, got "
                                            f"{self.tf_convention!r}")
        try:
            tf_settings = LocalisationSettings(drift=v["tf_drift"], rate_hz=v["localiser_rate_hz"],
                                               transform_tolerance=v["transform_tolerance"],
                                               jump=v["relocalisation_jump"], jump_period=v["relocalisation_period"])
        except ValueError as exc:
            raise ConfigError("publish_tf", str(exc)) from None
        self.localisation = Localisation(self.n, tf_settings, seed=v["seed"]) if self.tf_convention else None
        self._stop_agent = agents.index(v["localiser_stop_agent"]) if v["localiser_stop_agent"] in agents else -1
        self._stop_time: float = v["localiser_stop_time"]
        self._estimate: np.ndarray | None = None            # the localiser's latest map -> odom
        self._localised = False                               # its first map -> odom has been published

        cmd_type = TwistStamped if v["cmd_vel_stamped"] else Twist
        self._stamped = cmd_type is TwistStamped       # raw: read from the bytes (velocity_from_cdr)
        self._cmd_subs = [
            self.create_subscription(cmd_type, agent_name(ns, "cmd_vel"), partial(self._on_cmd, i), ROBOT_QOS,
                                     event_callbacks=stream_events(i, publisher=False), raw=True)
            for i, ns in enumerate(agents)]
        self.odom_pubs = [self.create_publisher(Odometry, agent_name(ns, "odom"), ROBOT_QOS,
                                                event_callbacks=stream_events(i, publisher=True))
                          for i, ns in enumerate(agents)]
        self.det_pubs = [self.create_publisher(Detection, agent_name(ns, "detection"), ROBOT_QOS,
                                               event_callbacks=stream_events(i, publisher=True))
                         for i, ns in enumerate(agents)]
        self.truth_pub = self.create_publisher(PoseArray, GROUND_TRUTH, TRUTH_QOS)
        self.tf_pubs: list[Any] = []
        if self.tf_convention:
            naming = TfNaming(convention=self.tf_convention, global_frame=self.world_frame)
            # (global, odom, footprint, base): the odometry moves base_footprint, base_link is fixed on it
            self._tf_frames = [(g, o, (f"{a}/" if self.tf_convention == "prefixed" else "") + "base_footprint", b)
                               for a, (g, o, b) in zip(agents, (naming.frames(a) for a in agents))]
            for topic, static in naming.sources(agents):
                self.tf_pubs.append(self.create_publisher(TFMessage, topic, TF_STATIC_QOS if static else TF_QOS))
            self._publish_static_tf(naming)
        self._base_links = [base_link(ns) for ns in agents]
        self.clock_pub = self.create_publisher(ClockMsg, CLOCK_TOPIC, STATUS_QOS_DEPTH) if self.publish_clock else None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self._timer = self._make_timer()
        self.get_logger().info(f"{scenario.name}: {self.n} agents, {len(scenario.targets)} targets, "
                               f"{1 / self.dt:g} Hz, real-time factor {self.real_time_factor:g}, {self.robot.kind}, "
                               f"{self.plant} plant")

    # ------------------------------------------------------------------ configuration

    def _make_timer(self) -> Any:
        if self.publish_clock:
            # lockstep advances on the last command of a step (_on_cmd) when its paced time has come; the poll,
            # 10 times a paced period, advances when the commands came early, and on the lockstep timeout
            poll = self.dt / self.real_time_factor / (10.0 if self.lockstep else 1.0)
            return self.create_timer(poll, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        if self.real_time_factor != 1.0:
            self.get_logger().warn("real_time_factor is ignored without publish_clock")
        return self.create_timer(self.dt, self._tick)

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            positive = ("real_time_factor", "cmd_timeout", "lockstep_timeout")
            if p.name in positive and not (math.isfinite(p.value) and p.value > 0):
                return SetParametersResult(successful=False,
                                           reason=f"{p.name}: must be a positive finite number, got {p.value!r}")
        specs = parameter_specs()
        current = {p.name: self.get_parameter(p.name).value for p in params if p.name in specs}
        reason = loosening(current, {p.name: p.value for p in params}, specs)
        return SetParametersResult(successful=not reason, reason=reason)

    def _after_set_parameters(self, params: list[Parameter]) -> None:
        self.cmd_timeout = self.get_parameter("cmd_timeout").value
        self.lockstep_timeout = self.get_parameter("lockstep_timeout").value
        rtf = self.get_parameter("real_time_factor").value
        if rtf != self.real_time_factor:
            self.real_time_factor = rtf
            self.destroy_timer(self._timer)
            self._timer = self._make_timer()

    # ------------------------------------------------------------------ callbacks

    def _now(self) -> float:
        return self.t if self.publish_clock else self.get_clock().now().nanoseconds * 1e-9

    def _on_cmd(self, i: int, data: bytes) -> None:
        vel, _, why = velocity_from_cdr(data, stamped=self._stamped)
        if vel is None:
            self.dropped += 1
            self.get_logger().warn(f"dropped cmd_vel of {self.agents[i]}: {why}", throttle_duration_sec=5.0)
            return
        self._cmd[i] = vel
        self._cmd_at[i] = self._now()
        first = not self._heard[i]
        self._heard[i] = True
        self._silent -= int(first)
        self._commanded = self._commanded or self._silent == 0
        if self.lockstep and not self.holding and first and self._silent == 0 and self._due():
            self._advance()         # the last command of the step, and its paced time has come: advance now

    def _matched(self) -> bool:
        # a reader of every odometry topic too: the controller's cmd_vel writers can be discovered before its
        # odometry readers, and a step then ran before it had heard every agent (a start-up step whose inputs
        # are not in the bag, seen once in CI); and the recorder's, which subscribes a TF topic only once it
        # discovers it: a bag without the first TF messages the controller took re-ran differently from then on
        # (test_closed_loop's tf-prefixed run under load: 6 start-up steps, then 0.02 m/s apart at the median)
        poses = self.tf_pubs[0::2] if self.tf_pubs else self.odom_pubs     # the controller's pose topics
        readers = max(1, self.wait_for_pose_readers)
        return (all(s.get_publisher_count() > 0 for s in self._cmd_subs)
                and all(p.get_subscription_count() >= readers for p in poses)
                and self.truth_pub.get_subscription_count() >= self.wait_for_observers)

    def _tick(self) -> None:
        if self.holding:
            if not self._matched():
                wall = time.monotonic()
                if wall - self._held_wall >= self.dt / self.real_time_factor:   # once a paced period, not a poll
                    self._held_wall = wall
                    self._publish_state(self._now(), np.zeros((self.n, 3)))
                return
            self.holding = False
            self.get_logger().info("every cmd_vel is matched: starting time")
        if self.publish_clock and not self._due():
            if self.lockstep and time.monotonic() - self._clock_wall >= self.dt / self.real_time_factor:
                # while waiting for commands, say the time again once a paced period: rclpy's time source takes
                # /clock best-effort, keep-last 1, and a clock lost in a burst of 400 agent messages left the
                # controller waiting for a time that never came (the lockstep timeout, 2 s, then stepped)
                self._publish_clock(self.t)
                if not self._commanded:
                    # and, until the controller has first commanded, the poses (the same bytes): its readers are
                    # best effort, and poses sent before they had matched this node's writers were dropped
                    # unseen (this node matched them first); in a loaded CI run the controller waited 2 s
                    for pub, data in zip(self.odom_pubs, self._odom):
                        pub.publish(data)
            return
        self._advance()

    def _advance(self) -> None:
        """One step of the world under the latest commands; then its time, and its state."""
        self._last_step_wall = time.monotonic()
        now = self._now()
        fresh = (now - self._cmd_at) <= self.cmd_timeout
        applied = self.world.drive(np.where(fresh[:, None], self._cmd, 0.0), self.dt)
        if self.publish_clock:
            self.t = self.world.t
            # the time first: the state of that time is then never ahead of a listener's clock, and a controller
            # under use_sim_time waits, at its new time, for a pose of every agent (input_grace)
            self._publish_clock(self.t)
        self._publish_state(self._now(), applied)

    def _publish_clock(self, t: float) -> None:
        self.clock_pub.publish(clock_message(t))
        self._clock_wall = time.monotonic()

    def _due(self) -> bool:
        """Whether a paced (and, in lockstep, commanded) step may run now."""
        wall = time.monotonic()
        if wall < self._next_due - 1e-4:
            return False
        # every step after the first waits for its commands (the first one's state, at time 0, is the one held)
        if self.lockstep and self.t > 0 and self._silent > 0:
            if wall - self._last_step_wall < self.lockstep_timeout:
                return False
            self.get_logger().warn(f"lockstep: no command from {self._silent} "
                                   f"agents in {self.lockstep_timeout:g} s; stepping anyway",
                                   throttle_duration_sec=5.0)
        self._next_due = max(self._next_due + self.dt / self.real_time_factor, wall)
        return True

    def _publish_state(self, t: float, velocity: np.ndarray) -> None:
        stamp = time_message(max(t + self.stamp_offset, 0.0)) if self.stamp_offset else time_message(t)
        measured = self.world.measured_positions()
        var = self.position_noise ** 2
        # detections before poses: a controller steps once it has a new pose of every agent
        # the messages go out as their CDR bytes (the interface's *_cdr writers, tested against rclpy's): at 200
        # agents rclpy's message classes, conversion and serialisation took 11 ms a step
        for rep in self.world.sense():
            i = rep.agent
            self.det_pubs[i].publish(detection_cdr(rep, agent=self.agents[i], stamp=stamp,
                                                      frame_id=self.world_frame))
        if self.localisation is not None:
            self._publish_tf(t, stamp, measured, velocity, var)
        else:
            self._odom = [odometry_cdr(position=xy, yaw=yaw, velocity=vel, stamp=stamp, frame_id=self.world_frame,
                                       child_frame_id=self._base_links[i], position_variance=var)
                          for i, (xy, yaw, vel) in enumerate(zip(measured.tolist(), self.world.yaws.tolist(),
                                                                 velocity.tolist()))]
        for pub, data in zip(self.odom_pubs, self._odom):
            pub.publish(data)
        if self.walls is not None:       # before the ground truth: an observer that stops at it has the report
            self._report_walls(t, stamp)
        self.truth_pub.publish(pose_array_cdr(positions=self.world.positions, yaws=self.world.yaws,
                                              stamp=time_message(t) if self.stamp_offset else stamp,
                                                 frame_id=self.world_frame))
        self._heard[:] = False
        self._silent = self.n

    def _take_walls(self, walls: Any) -> None:
        """The map is the world's walls: the sensors see in line of sight of them, and touching one is counted."""
        self.world.set_walls(walls.world)
        self.walls = WallMonitor.of(walls.world, obstacle_margin=walls.settings.obstacle_margin, previous=self.walls)

    def _report_walls(self, t: float, stamp: Any) -> None:
        """Count this step's wall collisions; report the totals when they change, and once a simulated second."""
        assert self.walls is not None
        said = self._walls_said
        if said is None or t != said[2]:      # a state published again while holding is the same step
            self.walls.observe(self.world.positions)
        now = (self.walls.collisions, self.walls.min_clearance)
        if said is not None and now == said[:2] and 0.0 <= t - self._walls_reported < 1.0:
            self._walls_said = (*now, t)
            return
        self._walls_said = (*now, t)
        self._walls_reported = t
        self.diag_pub.publish(diagnostics_message(
            name=walls_status_name(self.get_fully_qualified_name()), stamp=stamp, ok=now[0] == 0,
            message=f"{now[0]} wall collisions" if now[0] else "no wall collision",
            values={"wall_collisions": now[0], "min_wall_clearance": float(now[1])}))


    # ------------------------------------------------------------------ TF (publish_tf)

    def _publish_static_tf(self, naming: TfNaming) -> None:
        """``base_footprint -> base_link`` (static, transient local), as a robot description has it: the odometry
        moves ``base_footprint``, so that every robot's chain has a static part."""
        edges = [(foot, base, (0.0, 0.0, 0.0), 0.0) for _g, _o, foot, base in self._tf_frames]
        statics = self.tf_pubs[1::2]
        if naming.convention == "prefixed":
            statics[0].publish(tf_cdr(edges))
        else:
            for pub, edge in zip(statics, edges):
                pub.publish(tf_cdr([edge]))

    def _publish_tf(self, t: float, stamp: Any, measured: np.ndarray, velocity: np.ndarray, var: float) -> None:
        """The localiser's map -> odom (post-dated, at its rate) and the odometry (odom -> base_footprint, and
        the odometry topic in the odom frame) of the state at time ``t``."""
        loc = self.localisation
        assert loc is not None
        truth = np.column_stack([measured, self.world.yaws])
        loc.advance(t, truth)
        odom = loc.odometry(truth)
        stamp_s = stamp.sec + 1e-9 * stamp.nanosec
        due = loc.due(t)
        if due or self._estimate is None:
            self._estimate = loc.estimate()
        first = t == 0.0 or not self._localised
        estimate = self._estimate if due or first else None
        self._localised = True
        tol = loc.settings.transform_tolerance
        per_agent: list[list[tuple[str, str, Any, float]]] = []
        for i, (g, o, foot, _base) in enumerate(self._tf_frames):
            edges: list[tuple[str, str, Any, float]] = []
            if estimate is not None and not (i == self._stop_agent and t >= self._stop_time):
                if first:               # the localiser's initial pose (said again until time starts): it holds from now
                    edges.append((g, o, estimate[i].tolist(), stamp_s))
                edges.append((g, o, estimate[i].tolist(), stamp_s + tol))
            edges.append((o, foot, odom[i].tolist(), stamp_s))
            per_agent.append(edges)
        dynamic = self.tf_pubs[0::2]
        if self.tf_convention == "prefixed":
            dynamic[0].publish(tf_cdr([e for edges in per_agent for e in edges]))
        else:
            for pub, edges in zip(dynamic, per_agent):
                pub.publish(tf_cdr(edges))
        self._odom = [odometry_cdr(position=xyyaw[:2], yaw=xyyaw[2], velocity=vel, stamp=stamp,
                                   frame_id=self._tf_frames[i][1], child_frame_id=self._tf_frames[i][2],
                                   position_variance=var)
                      for i, (xyyaw, vel) in enumerate(zip(odom.tolist(), velocity.tolist()))]


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``sim_agents``: exit 0 after a clean stop, 2 (one line on stderr) on a bad configuration."""
    return spin_node(SimAgentsNode, prog="sim_agents", args=args)


if __name__ == "__main__":
    sys.exit(main())
