"""The paper's figures, drawn from a :class:`~coverage_controller.results.RunData` (a run directory or a bag).

* ``snapshots.png``: one pair of panels per snapshot time; left: workspace
  (grey), targets (red squares), agents (black dots), sensor ranges (red
  circles), Voronoi boundaries (black; on a map, the geodesic cells' boundaries, walls dark grey); right: the
  density of eq. (4).
* ``min_distance.png``: minimum pairwise distance over time, d_min dashed red.
* ``trajectories.png``: every agent's path.
"""

from __future__ import annotations

import string
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.patches import Circle, Polygon

from ..core.grid import Raster
from ..core.partition import voronoi_cells
from ..core.walls import Walls
from ..core.world_map import WorldMap
from ..results import RunData, Snapshot, WallImage

__all__ = ["FIGURES", "FigureFailure", "plot_all", "plot_min_distance", "plot_snapshots", "plot_trajectories"]


def _workspace_axes(ax: plt.Axes, run: RunData) -> None:
    ws = np.asarray(run.workspace)
    ax.add_patch(Polygon(ws, closed=True, facecolor="0.85", edgecolor="0.4", lw=1.0, zorder=0))
    for tg in run.targets:
        ax.add_patch(Polygon(np.asarray(tg), closed=True, facecolor=(0.9, 0.2, 0.2, 0.55), edgecolor="darkred",
                             lw=1.0, zorder=1))
    if run.walls is not None:          # the map's solid cells, dark over the workspace
        w = run.walls
        ny, nx = w.solid.shape
        ax.imshow(np.ma.masked_where(~w.solid, np.ones(w.solid.shape)), origin="lower", cmap="gray", vmin=0.0,
                  vmax=3.0, interpolation="nearest", zorder=0.5,
                  extent=(w.origin[0], w.origin[0] + nx * w.resolution, w.origin[1], w.origin[1] + ny * w.resolution))
    xmin, ymin = ws.min(axis=0)
    xmax, ymax = ws.max(axis=0)
    pad = 0.02 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _voronoi_lines(ax: plt.Axes, positions: np.ndarray, workspace: np.ndarray) -> None:
    segs = []
    for cell in voronoi_cells(positions, workspace):
        if cell.is_empty:
            continue
        for poly in getattr(cell, "geoms", [cell]):
            if hasattr(poly, "exterior"):
                segs.append(np.asarray(poly.exterior.coords))
    ax.add_collection(LineCollection(segs, colors="k", linewidths=0.8, zorder=2))


def _geodesic_partition(walls: WallImage, workspace: np.ndarray) -> tuple[Walls, Raster]:
    """The map's walls (the default ``obstacle_margin``) and the raster at the map's cells over the workspace."""
    ny, nx = walls.solid.shape
    world = WorldMap.from_occupancy(np.where(walls.solid, 100, 0).astype(np.int8).ravel(), width=nx, height=ny,
                                    resolution=walls.resolution, origin=walls.origin)
    geo = Walls(world)
    return geo, geo.free_raster(Raster.over(workspace, walls.resolution))


def _geodesic_lines(ax: plt.Axes, positions: np.ndarray, walls: Walls, raster: Raster) -> None:
    """The boundaries of the geodesic cells (:mod:`~coverage_controller.core.geodesic`, the controller's
    partition): the cell edges between two free cells of different agents."""
    owner = walls.partition(raster).cells(positions).owner.reshape(raster.shape)
    h = raster.resolution
    x0, y0 = raster.origin
    segs = []
    iy, ix = np.nonzero((owner[:, :-1] != owner[:, 1:]) & (owner[:, :-1] >= 0) & (owner[:, 1:] >= 0))
    x = x0 + (ix + 1) * h
    segs += [np.stack([np.stack([x, y0 + iy * h], 1), np.stack([x, y0 + (iy + 1) * h], 1)], 1)]
    iy, ix = np.nonzero((owner[:-1, :] != owner[1:, :]) & (owner[:-1, :] >= 0) & (owner[1:, :] >= 0))
    y = y0 + (iy + 1) * h
    segs += [np.stack([np.stack([x0 + ix * h, y], 1), np.stack([x0 + (ix + 1) * h, y], 1)], 1)]
    ax.add_collection(LineCollection(np.concatenate(segs), colors="k", linewidths=0.8, zorder=2))


def _agents(ax: plt.Axes, positions: np.ndarray, radius: float) -> None:
    ax.add_collection(PatchCollection([Circle(p, radius) for p in positions], facecolor="none", edgecolor="red",
                                      linewidth=0.9, zorder=3))
    ax.plot(positions[:, 0], positions[:, 1], "k.", ms=7, zorder=4)


def plot_snapshots(run: RunData, path: Path) -> Path:
    """Write the snapshot figure (a left/right pair of panels per snapshot time)."""
    snaps: list[Snapshot] = run.snapshots
    if not snaps:
        raise ValueError("the run has no snapshots")
    cols = 2 if len(snaps) > 1 else 1
    rows = int(np.ceil(len(snaps) / cols))
    fig, axes = plt.subplots(rows, 2 * cols, figsize=(7.2 * cols, 3.5 * rows), squeeze=False,
                             gridspec_kw={"wspace": 0.5, "hspace": 0.35})
    vmax = max(float(np.max(s.density)) for s in snaps) or 1.0
    ws = np.asarray(run.workspace)
    geodesic = _geodesic_partition(run.walls, ws) if run.walls is not None else None
    for k, snap in enumerate(snaps):
        r, c = divmod(k, cols)
        left, right = axes[r, 2 * c], axes[r, 2 * c + 1]
        _workspace_axes(left, run)
        if geodesic is None:
            _voronoi_lines(left, snap.positions, ws)
        else:
            _geodesic_lines(left, snap.positions, *geodesic)
        _agents(left, snap.positions, run.sensor_radius)
        label = string.ascii_lowercase[k] if k < 26 else str(k)
        left.set_title(f"({label}) t = {snap.t:g} s")
        ny, nx = snap.density.shape
        x0, y0 = snap.origin
        extent = (x0, x0 + nx * snap.resolution, y0, y0 + ny * snap.resolution)
        im = right.imshow(np.ma.masked_equal(snap.density, 0.0), origin="lower", extent=extent, cmap="viridis",
                          vmin=0.0, vmax=vmax, interpolation="nearest")
        right.add_patch(Polygon(ws, closed=True, facecolor="none", edgecolor="0.4", lw=1.0))
        right.plot(snap.positions[:, 0], snap.positions[:, 1], "w.", ms=4)
        right.set_xlim(left.get_xlim())
        right.set_ylim(left.get_ylim())
        right.set_aspect("equal")
        right.set_title("density $\\phi(q, t)$, eq. (4)")
        right.set_xlabel("x [m]")
        right.set_yticklabels([])
        fig.colorbar(im, ax=right, fraction=0.046, pad=0.04)
    for k in range(len(snaps), rows * cols):
        r, c = divmod(k, cols)
        axes[r, 2 * c].axis("off")
        axes[r, 2 * c + 1].axis("off")
    fig.suptitle(f"{run.scenario}: detection and coverage", y=0.995)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_min_distance(run: RunData, path: Path) -> Path:
    """Minimum pairwise distance over time (blue) and d_min (red dashed)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(run.t, run.min_distance, color="tab:blue", lw=1.4, label="minimum pairwise distance")
    ax.axhline(run.d_min, color="red", ls="--", lw=1.2, label=f"$d_{{min}}$ = {run.d_min:g} m")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [m]")
    finite = run.min_distance[np.isfinite(run.min_distance)]
    top = float(finite.max()) if len(finite) else run.d_min * 2
    ax.set_ylim(0.0, max(top, run.d_min) * 1.1)
    ax.set_xlim(run.t[0], run.t[-1])
    ax.grid(alpha=0.3)
    ax.legend(loc="best")       # not over the curve (it settles high up, near the upper right corner)
    ax.set_title(f"{run.scenario}: minimum pairwise distance (min {finite.min():.3f} m)" if len(finite)
                 else run.scenario)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_trajectories(run: RunData, path: Path) -> Path:
    """Every agent's path: start (hollow circle), end (dot with sensor circle)."""
    fig, ax = plt.subplots(figsize=(5.6, 5.6))
    _workspace_axes(ax, run)
    n = run.positions.shape[1]
    colours = plt.cm.tab20(np.linspace(0, 1, max(n, 2)))
    for i in range(n):
        path_i = run.positions[:, i, :]
        ax.plot(path_i[:, 0], path_i[:, 1], "-", color=colours[i], lw=1.2, zorder=3)
        ax.plot(*path_i[0], "o", mfc="none", mec=colours[i], ms=6, zorder=4)
    _agents(ax, run.positions[-1], run.sensor_radius)
    ax.set_title(f"{run.scenario}: trajectories, t = {run.t[0]:g} to {run.t[-1]:g} s")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


#: the figures of a run, by file name
FIGURES: dict[str, Callable[[RunData, Path], Path]] = {
    "snapshots.png": plot_snapshots, "min_distance.png": plot_min_distance, "trajectories.png": plot_trajectories,
}


@dataclass(frozen=True)
class FigureFailure:
    """A figure that could not be drawn: its file name and why (one line)."""

    name: str
    reason: str


def plot_all(run: RunData, out_dir: Path) -> tuple[list[Path], list[FigureFailure]]:
    """The three figures of the paper into ``out_dir``, each on its own.

    A figure that fails is named with its reason and the others are still
    drawn: a run's figures are a view of results already written, never a
    reason to lose them.

    Returns
    -------
    written : list of Path
    failed : list of FigureFailure
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    failed: list[FigureFailure] = []
    for name, draw in FIGURES.items():
        try:
            written.append(draw(run, out_dir / name))
        except Exception as exc:  # noqa: BLE001 - any failure of one figure is reported, the others are drawn
            plt.close("all")
            failed.append(FigureFailure(name, f"{type(exc).__name__}: {' '.join(str(exc).split())}"))
    return written, failed
