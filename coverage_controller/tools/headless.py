"""The headless runner: the control loop driven by a for-loop instead of a timer.

Deterministic for a given scenario and seed: the QP runs without its
wall-clock time limit here (the live controller node keeps it, tied to the
control period), so a run never depends on how loaded the machine is.  A live
ROS run differs only in transport and timing: the same
:class:`~coverage_controller.core.loop.ControlLoop` and the same
:class:`~sim_agents.world.World`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
import shapely

from sim_agents.plants import KINEMATIC, make_world
from sim_agents.walls import WallMonitor
from sim_agents.world import World

from ..core.config import ScenarioConfig
from ..core.controller import StepDiagnostics
from ..core.detected import SensorReport
from ..core.geometry import footprints, min_pairwise_distance
from ..core.health import ASSUMED_ENVELOPE, PeerChecks
from ..core.loop import ControlLoop, LoopStep
from ..results import RunData, Snapshot, WallImage
from .map_scenario import scenario_walls

__all__ = ["UNDECLARED_CHECKS", "Fault", "StepRecord", "false_claim", "run_headless"]

#: the peer checks of a run whose dynamics are not declared: the envelope the controller node assumes
#: (its parameters follow_assumed_accel and follow_assumed_latency, automatic: ASSUMED_ENVELOPE)
UNDECLARED_CHECKS = PeerChecks(assumed_accel=ASSUMED_ENVELOPE[0], assumed_latency=ASSUMED_ENVELOPE[1])


@dataclass(frozen=True)
class StepRecord:
    """What one control step of a headless run saw and did (handed to ``on_step`` hooks, e.g. the bag writer).

    Attributes
    ----------
    step : LoopStep
        The control loop's step.
    positions : (N, 2) float
        The positions the robots reported (NaN: nothing delivered, e.g. a silent agent).
    truth : (N, 2) float or None
        The world's true positions at the step (what the simulator node publishes on ``/sim/ground_truth``).
    truth_yaws : (N,) float or None
        Their headings.
    """

    step: LoopStep
    positions: np.ndarray
    truth: np.ndarray | None = None
    truth_yaws: np.ndarray | None = None

    @property
    def t(self) -> float:
        return self.step.t

    @property
    def commands(self) -> np.ndarray:
        """The world-frame commands, ``(N, 2)``."""
        return self.step.commands

    @property
    def reports(self) -> tuple[SensorReport, ...]:
        return self.step.reports

    @property
    def diagnostics(self) -> StepDiagnostics | None:
        return self.step.diagnostics


@dataclass(frozen=True)
class Fault:
    """A fault injected into a headless run (the safety campaign's and the dropout test's).

    Attributes
    ----------
    kind : str
        ``kill`` (from ``start`` the agent stops for good and sends nothing),
        ``silent`` (no odometry or detection during the interval; the robot
        still obeys commands), ``nan_pose`` (its odometry carries NaN during
        the interval: dropped as the node drops it), ``garbage_detection``
        (its detections carry malformed polygons during the interval),
        ``false_claim`` (a second publisher on its detection topic: every
        control step of the interval, after the agent's own report, a
        report claiming its whole footprint as target, at its true position
        or at ``origin``, stamped ``stamp_ahead`` s ahead of the clock).
    agent : int
    start, stop : float
        Interval in seconds (``stop`` is ignored for ``kill``).
    stamp_ahead : float
        ``false_claim``: seconds its stamp is ahead of the clock.
    origin : (2,) float or None
        ``false_claim``: where the claimed footprint is (None: the agent's true position).
    """

    kind: str
    agent: int
    start: float
    stop: float = float("inf")
    stamp_ahead: float = 0.0
    origin: tuple[float, float] | None = None

    KINDS = ("kill", "silent", "nan_pose", "garbage_detection", "false_claim")

    def active(self, t: float) -> bool:
        return t >= self.start and (self.kind == "kill" or t < self.stop)


def _garbage(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    return (rng.uniform(-1e3, 1e3, (int(rng.integers(0, 3)), 2)), np.array([[np.nan, 1.0], [2.0, np.inf], [0, 0]]),
            np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]) + rng.uniform(0, 10, 2))


def false_claim(world: World, fault: Fault) -> SensorReport:
    """The report of a ``false_claim`` fault now: the whole footprint at its origin claimed as target.

    Its polygon is the simulator's polygonised disk, in the precision a detection travels in (float32).
    """
    at = world.positions[fault.agent] if fault.origin is None else np.asarray(fault.origin, dtype=float)
    disk = footprints(np.asarray(at, dtype=float).reshape(1, 2), world.sensor_radius)[0]
    ring = shapely.get_coordinates(shapely.get_exterior_ring(disk))[:-1].astype(np.float32).astype(float)
    return SensorReport(agent=fault.agent, origin=(float(at[0]), float(at[1])), radius=world.sensor_radius,
                        detected=True, polygons=(ring,))


def _seconds_to_ns(t: float) -> int:
    return int(round(max(t, 0.0) * 1e9))


def run_headless(scenario: ScenarioConfig, *, scenario_text: str = "",
                 progress: Callable[[float, float, int, int, float], None] | None = None,
                 on_step: Callable[[StepRecord], None] | None = None,
                 faults: tuple[Fault, ...] = (), checks: PeerChecks | None = None,
                 braking_margin: bool = True, plant: str = KINEMATIC,
                 bodies: Mapping[str, float] | None = None) -> RunData:
    """Run a scenario headless and return its time series.

    Poses and detections reach the controller through the same
    :class:`~coverage_controller.core.loop.ControlLoop` as in the ROS node,
    so stale, silent and killed agents are handled alike.

    Parameters
    ----------
    scenario : ScenarioConfig
    scenario_text : str
        The scenario's YAML, stored with the result.
    progress : callable, optional
        ``progress(t, duration, sensing, n, min_distance)``, called about once per simulated second.
    on_step : callable, optional
        Called with a :class:`StepRecord` after every control step.
    faults : tuple of Fault
    checks : PeerChecks, optional
        The peer checks' tolerances. Default: :class:`PeerChecks` (the single integrator: no response
        envelope assumed) for the paper's plant, the kinematic one without dynamics; where the agents have
        inertia the controller is told nothing of (MuJoCo bodies, or a scenario's undeclared ``dynamics``),
        :data:`UNDECLARED_CHECKS`, the envelope the controller node assumes, so that a headless run's
        controller is the live one (its braking margin keeps the walls and the pairs).
    braking_margin : bool
        Whether the barrier counts the braking distance of declared dynamics (False only to show what it holds).
    plant : {"kinematic", "mujoco"}
        How the agents move (:func:`sim_agents.plants.make_world`); kinematic: the paper's.
    bodies : mapping, optional
        With ``plant="mujoco"``: the bodies' values (:class:`sim_agents.plants.MujocoBodies` fields).

    Returns
    -------
    RunData
        ``extra`` holds ``non_finite_commands``, ``dropped_poses``, ``killed``, ``held_agent_steps``
        (agent-steps held still because the agent's own part of the QP had no solution), ``step_errors``,
        ``uncontrolled_agent_steps`` and ``inconsistent_agent_steps`` (agent-steps the peer checks held).
    """
    sim = scenario.simulation
    # a headless run is deterministic: no wall-clock time limit on the QP (live nodes keep theirs)
    ctl_cfg = replace(scenario.controller, cbf=replace(scenario.controller.cbf, time_limit_fraction=0.0))
    walls = scenario_walls(scenario)
    if checks is None and not scenario.declared_dynamics.limited and (plant != KINEMATIC
                                                                      or scenario.dynamics.limited):
        checks = UNDECLARED_CHECKS
    robot = scenario.robot
    if robot.unicycle:
        ctl_cfg = replace(ctl_cfg, d_min=ctl_cfg.d_min + robot.d_min_inflation)
    loop = ControlLoop(ctl_cfg, robot=robot, checks=checks, dynamics=scenario.declared_dynamics,
                       braking_margin=braking_margin, walls=walls)
    world = make_world(plant, targets=scenario.targets, positions=np.array(scenario.agents.positions),
                       sensor_radius=scenario.agents.sensor_radius, max_speed=scenario.agents.max_speed,
                       seed=sim.seed, position_noise=sim.position_noise, robot=robot, bodies=bodies,
                       dynamics=scenario.dynamics, sensor_noise=sim.sensor_noise,
                       walls=walls.world if walls is not None else None)
    # a robot's body: the margin the controller keeps, less its guard (MapSettings.obstacle_margin's 5 cm)
    monitor = (WallMonitor.of(walls.world, obstacle_margin=walls.settings.obstacle_margin)
               if walls is not None else None)
    n = world.n
    fault_rng = np.random.default_rng(sim.seed + 7919)
    dt = sim.dt
    per_control = int(round(ctl_cfg.period / dt))
    steps = int(round(sim.duration / dt))
    snap_steps = {int(round(min(t, sim.duration) / dt)): t for t in sim.snapshot_times}
    ts, pos_log, cmd_log, sense_log, md_log, cost_log, ok_log, ms_log = [], [], [], [], [], [], [], []
    snapshots: list[Snapshot] = []
    u = np.zeros((n, 2))
    vel = np.zeros((n, 3))
    cost, ok, step_ms = float("nan"), True, float("nan")
    last_progress = -1
    non_finite = dropped = held = uncontrolled = inconsistent = 0
    dead = np.zeros(n, dtype=bool)
    for k in range(steps + 1):
        t = k * dt
        for f in faults:
            if f.kind == "kill" and f.active(t):
                dead[f.agent] = True
        if k % per_control == 0:
            measured = world.measured_positions()
            reports = world.sense()
            silent = dead.copy()
            for f in faults:
                if f.kind == "silent" and f.active(t):
                    silent[f.agent] = True
            delivered = np.full((n, 2), np.nan)
            for i in range(n):
                if silent[i]:
                    continue
                if any(f.kind == "nan_pose" and f.agent == i and f.active(t) for f in faults):
                    dropped += 1                      # the interface drops a non-finite pose
                    continue
                loop.pose_at(i, (measured[i, 0], measured[i, 1], world.yaws[i]), t)
                delivered[i] = measured[i]
            stamp_ns = _seconds_to_ns(t)
            for rep in reports:
                if silent[rep.agent]:
                    continue
                if any(f.kind == "garbage_detection" and f.agent == rep.agent and f.active(t) for f in faults):
                    rep = replace(rep, detected=True, polygons=_garbage(fault_rng))
                loop.report(rep.agent, rep, stamp_ns)
            for f in faults:
                if f.kind == "false_claim" and f.active(t):     # a second publisher's message, arriving last
                    loop.report(f.agent, false_claim(world, f), _seconds_to_ns(t + f.stamp_ahead))
            wall = time.perf_counter()
            out = loop.step(t)
            step_ms = (time.perf_counter() - wall) * 1e3
            non_finite += int(out.non_finite.any())
            uncontrolled += len(out.state.uncontrolled)
            inconsistent += len(out.state.inconsistent)
            u, vel = out.commands, out.velocities
            if out.diagnostics is not None:
                cost, ok = out.diagnostics.cost, out.diagnostics.qp_ok
                held += int(np.count_nonzero(out.diagnostics.held)) if out.diagnostics.held is not None else 0
            else:
                ok = False
            if on_step is not None:
                on_step(StepRecord(step=out, positions=delivered, truth=world.positions.copy(),
                                   truth_yaws=world.yaws.copy()))
        sensing = world.sensing()
        if monitor is not None:
            monitor.observe(world.positions)
        ts.append(t)
        pos_log.append(world.positions.copy())
        cmd_log.append(u.copy())
        sense_log.append(sensing)
        md_log.append(min_pairwise_distance(world.positions))
        cost_log.append(cost)
        ok_log.append(ok)
        ms_log.append(step_ms)
        if k in snap_steps:
            snapshots.append(Snapshot(t=t, positions=world.positions.copy(),
                                      density=loop.controller.density_raster(world.positions).astype(np.float32),
                                      origin=loop.controller.fine.origin.copy(),
                                      resolution=loop.controller.fine.resolution))
        if progress is not None and int(t) != last_progress:
            last_progress = int(t)
            progress(t, sim.duration, int(sensing.sum()), n, md_log[-1])
        if k < steps:
            world.drive(np.where(dead[:, None], 0.0, vel), dt)
        if sim.stop_when_all_sensing and sensing.all() and k % per_control == 0 and t > 0:
            break
    return RunData(
        scenario=scenario.name, scenario_text=scenario_text, workspace=np.asarray(scenario.workspace),
        targets=[np.asarray(tg) for tg in scenario.targets], d_min=scenario.controller.d_min,
        sensor_radius=scenario.agents.sensor_radius, dt=dt, t=np.asarray(ts), positions=np.asarray(pos_log),
        commands=np.asarray(cmd_log), sensing=np.asarray(sense_log), min_distance=np.asarray(md_log),
        cost=np.asarray(cost_log), qp_ok=np.asarray(ok_log), step_ms=np.asarray(ms_log)[::per_control],
        snapshots=snapshots,
        extra={"non_finite_commands": non_finite, "dropped_poses": dropped,
               "killed": np.flatnonzero(dead).tolist(), "held_agent_steps": held,
               "step_errors": int(loop.counts["step_errors"]), "uncontrolled_agent_steps": uncontrolled,
               "inconsistent_agent_steps": inconsistent,
               **({"wall_collisions": monitor.collisions, "min_wall_clearance": monitor.min_clearance,
                   "agents_per_target": world.agents_per_target()}
                  if monitor is not None else {})},
        walls=WallImage.of(walls.world) if walls is not None else None,
    )
