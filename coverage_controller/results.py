"""What a run leaves behind, as plain arrays: written by the runners, read by plots and checks.

A run directory holds ``metrics.json`` (the figures a reader wants) and
``run.npz`` (time series and snapshots).  Plots read these (or a bag turned
into a :class:`RunData`), never the live controller.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["RunData", "Snapshot", "WallImage", "compute_metrics", "load_run", "save_run"]


@dataclass
class Snapshot:
    """The state at one snapshot time, for the figures.

    Attributes
    ----------
    t : float
    positions : (N, 2) float
    density : (ny, nx) float
        Eq. (4) on the detected region, 0 elsewhere.
    origin : (2,) float
    resolution : float
    """

    t: float
    positions: np.ndarray
    density: np.ndarray
    origin: np.ndarray
    resolution: float


@dataclass
class WallImage:
    """A map's walls, for the figures: its solid cells.

    Attributes
    ----------
    solid : (ny, nx) bool
        Cells a robot may not enter (row 0 at the bottom).
    origin : (2,) float
        The lower-left corner of cell (0, 0).
    resolution : float
    """

    solid: np.ndarray
    origin: np.ndarray
    resolution: float

    @classmethod
    def of(cls, world: Any) -> WallImage:
        """The walls of a :class:`~coverage_controller.core.world_map.WorldMap`."""
        return cls(solid=~np.asarray(world.free), origin=np.asarray(world.origin, dtype=float),
                   resolution=float(world.resolution))


@dataclass
class RunData:
    """Time series of one run (headless or live).

    Attributes
    ----------
    scenario : str
    scenario_text : str
        The scenario YAML, so a run describes itself.
    workspace : (V, 2) float
    targets : list of (K, 2) float
        Ground truth, for the figures and metrics only.
    d_min, sensor_radius, dt : float
    t : (T,) float
    positions : (T, N, 2) float
    commands : (T, N, 2) float
    sensing : (T, N) bool
        Ground-truth sensing (disk meets a target).
    min_distance : (T,) float
    cost : (T,) float
    qp_ok : (T,) bool
    step_ms : (T,) float
    snapshots : list of Snapshot
    extra : dict
    walls : WallImage or None
        The map's walls (None: no map).
    """

    scenario: str
    scenario_text: str
    workspace: np.ndarray
    targets: list[np.ndarray]
    d_min: float
    sensor_radius: float
    dt: float
    t: np.ndarray
    positions: np.ndarray
    commands: np.ndarray
    sensing: np.ndarray
    min_distance: np.ndarray
    cost: np.ndarray
    qp_ok: np.ndarray
    step_ms: np.ndarray
    snapshots: list[Snapshot] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)
    walls: WallImage | None = None


def agents_per_target(positions: np.ndarray, targets: Sequence[Any], sensor_radius: float, *,
                      seen: np.ndarray | None = None) -> list[int]:
    """Agents whose disk meets each target; an agent meeting two counts once, for the nearer.

    Parameters
    ----------
    positions : (N, 2) float
    targets : sequence of (K, 2) float or shapely polygons
    sensor_radius : float
    seen : (N,) shapely geometries, optional
        What each agent's sensor covers when it is not the whole disk (with walls, the part in line of
        sight: :meth:`~coverage_controller.core.visibility.LineOfSight.footprints`): an agent counts for a
        target only when this meets it.
    """
    import shapely

    counts = [0] * len(targets)
    if not len(targets):
        return counts
    pts = shapely.points(np.asarray(positions, dtype=float))
    polys = [shapely.Polygon(t) for t in targets]
    dist = np.stack([shapely.distance(pts, p) for p in polys], axis=1)
    if seen is not None:
        meets = np.stack([shapely.intersects(seen, p) for p in polys], axis=1)
        dist = np.where(meets, dist, np.inf)
    nearest = np.argmin(dist, axis=1)
    for i, j in enumerate(nearest):
        if dist[i, j] <= sensor_radius:
            counts[j] += 1
    return counts


def compute_metrics(run: RunData, **extra: Any) -> dict[str, Any]:
    """The metrics of a run, as ``metrics.json`` holds them."""
    all_sensing_t = np.flatnonzero(run.sensing.all(axis=1)) if len(run.t) else np.zeros(0, dtype=int)
    finite_md = run.min_distance[np.isfinite(run.min_distance)]
    metrics: dict[str, Any] = {
        "scenario": run.scenario,
        "agents": int(run.positions.shape[1]) if run.positions.ndim == 3 else 0,
        "dt_s": float(run.dt),
        "duration_s": float(run.t[-1] - run.t[0]) if len(run.t) else 0.0,
        "steps": int(len(run.t)),
        "all_sensing": bool(run.sensing[-1].all()) if len(run.t) else False,
        "time_all_sensing_s": float(run.t[all_sensing_t[0]]) if len(all_sensing_t) else None,
        "sensing_at_end": int(run.sensing[-1].sum()) if len(run.t) else 0,
        "min_pairwise_distance_m": float(finite_md.min()) if len(finite_md) else None,
        "d_min_m": float(run.d_min),
        "d_min_violations": int(np.count_nonzero(finite_md < run.d_min)),
        # a run with walls carries the simulator's own count (line of sight: the map is not in the RunData)
        "agents_per_target": run.extra["agents_per_target"] if "agents_per_target" in run.extra else
        agents_per_target(run.positions[-1], run.targets, run.sensor_radius) if len(run.t) else [],
        "final_cost": float(run.cost[-1]) if len(run.cost) else None,
        "controller_step_ms_median": float(np.median(run.step_ms)) if len(run.step_ms) else None,
        "controller_step_ms_p99": float(np.percentile(run.step_ms, 99)) if len(run.step_ms) else None,
        "qp_fallbacks": int(np.count_nonzero(~run.qp_ok)),
        "max_speed_commanded_mps": float(np.linalg.norm(run.commands, axis=2).max()) if run.commands.size else 0.0,
    }
    # a run with walls: the simulator's wall collisions and least clearance (sim_agents.walls.WallMonitor)
    metrics.update({k: run.extra[k] for k in ("wall_collisions", "min_wall_clearance") if k in run.extra})
    metrics.update(extra)
    return metrics


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def save_run(run: RunData, out_dir: Path, metrics: Mapping[str, Any]) -> None:
    """Write ``metrics.json`` and ``run.npz`` into ``out_dir`` (created if needed)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    snaps = run.snapshots
    np.savez_compressed(
        out_dir / "run.npz",
        scenario=np.array(run.scenario), scenario_text=np.array(run.scenario_text),
        workspace=run.workspace, targets=np.array(json.dumps([np.asarray(t).tolist() for t in run.targets])),
        d_min=run.d_min, sensor_radius=run.sensor_radius, dt=run.dt,
        t=run.t, positions=run.positions, commands=run.commands, sensing=run.sensing,
        min_distance=run.min_distance, cost=run.cost, qp_ok=run.qp_ok, step_ms=run.step_ms,
        snap_t=np.array([s.t for s in snaps]),
        snap_positions=np.array([s.positions for s in snaps]) if snaps else np.zeros((0, 0, 2)),
        snap_density=np.array([s.density for s in snaps], dtype=np.float32) if snaps else np.zeros((0, 0, 0)),
        snap_origin=np.array([s.origin for s in snaps]) if snaps else np.zeros((0, 2)),
        snap_resolution=np.array([s.resolution for s in snaps]),
        **({"walls_solid": run.walls.solid, "walls_origin": run.walls.origin,
            "walls_resolution": run.walls.resolution} if run.walls is not None else {}),
    )
    tmp = out_dir / "metrics.json.tmp"
    tmp.write_text(json.dumps(_clean(dict(metrics)), indent=2, default=_json_default) + "\n", encoding="utf-8")
    tmp.replace(out_dir / "metrics.json")


def load_run(path: Path) -> RunData:
    """Read a run directory (or its ``run.npz``) back into a :class:`RunData`."""
    f = path / "run.npz" if path.is_dir() else path
    with np.load(f, allow_pickle=False) as z:
        snaps = [
            Snapshot(t=float(z["snap_t"][i]), positions=z["snap_positions"][i], density=z["snap_density"][i],
                     origin=z["snap_origin"][i], resolution=float(z["snap_resolution"][i]))
            for i in range(len(z["snap_t"]))
        ]
        return RunData(
            scenario=str(z["scenario"]), scenario_text=str(z["scenario_text"]), workspace=z["workspace"],
            targets=[np.asarray(t) for t in json.loads(str(z["targets"]))], d_min=float(z["d_min"]),
            sensor_radius=float(z["sensor_radius"]), dt=float(z["dt"]), t=z["t"], positions=z["positions"],
            commands=z["commands"], sensing=z["sensing"], min_distance=z["min_distance"], cost=z["cost"],
            qp_ok=z["qp_ok"], step_ms=z["step_ms"], snapshots=snaps,
            walls=WallImage(solid=z["walls_solid"], origin=z["walls_origin"],
                            resolution=float(z["walls_resolution"])) if "walls_solid" in z else None,
        )
