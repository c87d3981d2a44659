"""A bag as the :class:`~coverage_controller.results.RunData` the figures and metrics take."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import shapely

from ..bag.errors import BagFormatError
from ..core.controller import CoverageController
from ..core.detected import SensorReport
from ..core.geometry import min_pairwise_distance, sensing
from ..results import RunData, Snapshot, WallImage
from .reader import RecordedMaps, RecordedRun, read_recorded

__all__ = ["run_from_bag"]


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
    rec = recorded if recorded is not None else read_recorded(path)
    sc = rec.scenario
    setup = rec.setup
    steps = [s for s in rec.steps if not s.waiting and np.all(np.isfinite(s.poses[:, :2]))]
    if not steps:
        raise BagFormatError(f"{rec.path}: no controller step with every agent's pose in the bag")
    ctl = CoverageController(setup.config)
    maps = RecordedMaps(rec)
    truth = shapely.union_all([shapely.Polygon(tg) for tg in sc.targets]) if sc.targets else shapely.Polygon()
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
        if (walls := maps.take(s.step)) is not None:
            ctl.set_walls(walls)
        ctl.observe(pending)
        pending = []
        pos = s.poses[:, :2].copy()
        pos_log.append(pos)
        cmd_log.append(setup.robot.to_world(s.velocities, s.poses[:, 2]))
        sense_log.append(sensing(pos, sc.agents.sensor_radius, truth,
                                 sight=ctl.walls.sight if ctl.walls is not None else None))
        md_log.append(min_pairwise_distance(pos))
        for when, out in ((snap_at, snapshots), (frame_at, frames)):
            if k in when:
                dens = ctl.density_raster(setup.robot.core_points(s.poses)).astype(np.float32)
                out.append(Snapshot(t=when[k], positions=pos.copy(), density=dens, origin=ctl.fine.origin.copy(),
                                    resolution=ctl.fine.resolution))
    cost = np.array([s.status["cost"] for s in steps], dtype=float)
    qp_ok = np.array([not str(s.status["qp_status"]).startswith("fallback") for s in steps])
    dt = round(float(np.median(np.diff(t))), 9) if len(t) > 1 else setup.config.period
    return RunData(
        scenario=sc.name, scenario_text=rec.scenario_text, workspace=np.asarray(sc.workspace),
        targets=[np.asarray(tg) for tg in sc.targets], d_min=setup.config.d_min - setup.robot.d_min_inflation,
        sensor_radius=sc.agents.sensor_radius, dt=dt, t=t, positions=np.asarray(pos_log),
        commands=np.asarray(cmd_log), sensing=np.asarray(sense_log),
        min_distance=np.asarray(md_log), cost=cost, qp_ok=qp_ok,
        step_ms=np.array([s.step_time_ms for s in steps], dtype=float), snapshots=snapshots,
        extra={"source": "bag", "bag": str(rec.path), "mode": rec.mode, "frames": frames,
               "dropped_messages": dict(rec.dropped)},
        walls=WallImage.of(maps.tracker.world) if maps.tracker.world is not None else None,
    )
