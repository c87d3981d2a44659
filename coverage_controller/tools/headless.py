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
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from sim_agents.walls import WallMonitor
from sim_agents.world import World

from ..core.config import ScenarioConfig
from ..core.controller import StepDiagnostics
from ..core.detected import SensorReport
from ..core.geometry import min_pairwise_distance
from ..core.loop import ControlLoop, LoopStep
from ..results import RunData, Snapshot
from .map_scenario import scenario_walls

__all__ = ["Fault", "StepRecord", "run_headless"]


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
        (its detections carry malformed polygons during the interval).
    agent : int
    start, stop : float
        Interval in seconds (``stop`` is ignored for ``kill``).
    """

    kind: str
    agent: int
    start: float
    stop: float = float("inf")

    KINDS = ("kill", "silent", "nan_pose", "garbage_detection")

    def active(self, t: float) -> bool:
        return t >= self.start and (self.kind == "kill" or t < self.stop)


def _garbage(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    return (rng.uniform(-1e3, 1e3, (int(rng.integers(0, 3)), 2)), np.array([[np.nan, 1.0], [2.0, np.inf], [0, 0]]),
            np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]) + rng.uniform(0, 10, 2))


def _seconds_to_ns(t: float) -> int:
    return int(round(max(t, 0.0) * 1e9))


def run_headless(scenario: ScenarioConfig, *, scenario_text: str = "",
                 progress: Callable[[float, float, int, int, float], None] | None = None,
                 on_step: Callable[[StepRecord], None] | None = None,
                 faults: tuple[Fault, ...] = ()) -> RunData:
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

    Returns
    -------
    RunData
        ``extra`` holds ``non_finite_commands``, ``dropped_poses``, ``killed``, ``held_agent_steps``
        (agent-steps held still because the agent's own part of the QP had no solution) and ``step_errors``.
    """
    sim = scenario.simulation
    # a headless run is deterministic: no wall-clock time limit on the QP (live nodes keep theirs)
    ctl_cfg = replace(scenario.controller, cbf=replace(scenario.controller.cbf, time_limit_fraction=0.0))
    walls = scenario_walls(scenario)
    loop = ControlLoop(ctl_cfg, walls=walls)
    # a robot's body: the margin the controller keeps, less its guard (MapSettings.obstacle_margin's 5 cm)
    monitor = (WallMonitor(walls.world, body_radius=max(walls.settings.obstacle_margin - 0.05, 0.0))
               if walls is not None else None)
    world = World(targets=scenario.targets, positions=np.array(scenario.agents.positions),
                  sensor_radius=scenario.agents.sensor_radius, max_speed=scenario.agents.max_speed,
                  seed=sim.seed, position_noise=sim.position_noise)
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
    non_finite = dropped = held = 0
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
                loop.pose_at(i, (measured[i, 0], measured[i, 1], 0.0), t)
                delivered[i] = measured[i]
            stamp_ns = _seconds_to_ns(t)
            for rep in reports:
                if silent[rep.agent]:
                    continue
                if any(f.kind == "garbage_detection" and f.agent == rep.agent and f.active(t) for f in faults):
                    rep = replace(rep, detected=True, polygons=_garbage(fault_rng))
                loop.report(rep.agent, rep, stamp_ns)
            wall = time.perf_counter()
            out = loop.step(t)
            step_ms = (time.perf_counter() - wall) * 1e3
            non_finite += int(out.non_finite.any())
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
        targets=[np.asarray(tg) for tg in scenario.targets], d_min=ctl_cfg.d_min,
        sensor_radius=scenario.agents.sensor_radius, dt=dt, t=np.asarray(ts), positions=np.asarray(pos_log),
        commands=np.asarray(cmd_log), sensing=np.asarray(sense_log), min_distance=np.asarray(md_log),
        cost=np.asarray(cost_log), qp_ok=np.asarray(ok_log), step_ms=np.asarray(ms_log)[::per_control],
        snapshots=snapshots,
        extra={"non_finite_commands": non_finite, "dropped_poses": dropped,
               "killed": np.flatnonzero(dead).tolist(), "held_agent_steps": held,
               "step_errors": int(loop.counts["step_errors"]),
               **({"wall_collisions": monitor.collisions, "min_wall_clearance": monitor.min_clearance}
                  if monitor is not None else {})},
    )
