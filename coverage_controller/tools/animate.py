"""An animation of a run: the snapshot figure's two panels, frame by frame.

Left: workspace, targets, agents with their sensor disks, the Voronoi
partition and each agent's recent track; right: the density of eq. (4) on
the detected region, as the controller held it.  Written as a GIF with
matplotlib's ``PillowWriter`` (Pillow comes with matplotlib), or as MP4 when
the path ends in ``.mp4`` and ffmpeg is installed.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FFMpegWriter, PillowWriter
from matplotlib.collections import LineCollection
from matplotlib.patches import Polygon

from ..core.partition import voronoi_cells
from ..results import RunData, Snapshot
from .plotting import _workspace_axes

__all__ = ["animate", "frame_times"]


def frame_times(t_start: float, t_end: float, *, period: float = 0.5) -> list[float]:
    """Frame times every ``period`` simulated seconds from ``t_start`` to ``t_end`` (both included)."""
    if t_end <= t_start:
        return [float(t_start)]
    times = list(np.arange(t_start, t_end, period))
    return [float(x) for x in times] + [float(t_end)]


def _voronoi_segments(positions: np.ndarray, workspace: np.ndarray) -> list[np.ndarray]:
    segs = []
    for cell in voronoi_cells(positions, workspace):
        for poly in getattr(cell, "geoms", [cell]):
            if not poly.is_empty and hasattr(poly, "exterior"):
                segs.append(np.asarray(poly.exterior.coords))
    return segs


def animate(run: RunData, path: Path, *, frames: Sequence[Snapshot] | None = None, fps: int = 10,
            trail_s: float = 5.0, dpi: int = 80) -> Path:
    """Write the animation of a run.

    Parameters
    ----------
    run : RunData
        Positions for the tracks; its ``extra["frames"]`` (from
        :func:`~coverage_controller.bagrun.run_from_bag` with ``frame_times``)
        are the frames unless ``frames`` is given.
    path : pathlib.Path
        ``.gif`` (Pillow) or ``.mp4`` (ffmpeg).
    frames : sequence of Snapshot, optional
    fps : int
    trail_s : float
        Length of the drawn track behind each agent (simulated seconds).
    dpi : int

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ValueError
        No frames, or ``.mp4`` without ffmpeg, or another suffix.
    """
    snaps = list(frames if frames is not None else run.extra.get("frames", []))
    if not snaps:
        raise ValueError("the run has no animation frames")
    suffix = path.suffix.lower()
    if suffix == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise ValueError("writing .mp4 needs ffmpeg, which is not installed; write a .gif instead")
        writer = FFMpegWriter(fps=fps)
    elif suffix == ".gif":
        writer = PillowWriter(fps=fps)
    else:
        raise ValueError(f"animation must be .gif or .mp4, not {path.name}")
    ws = np.asarray(run.workspace)
    vmax = max(float(np.max(s.density)) for s in snaps) or 1.0
    fig, (left, right) = plt.subplots(1, 2, figsize=(9.6, 4.4), gridspec_kw={"wspace": 0.3})
    n = run.positions.shape[1]
    colours = plt.cm.tab20(np.linspace(0, 1, max(n, 2)))
    # static parts once; per frame only the moving artists change (one draw per frame)
    _workspace_axes(left, run)
    voronoi = left.add_collection(LineCollection([], colors="k", linewidths=0.8, zorder=2))
    trails = left.add_collection(LineCollection([], colors=colours[:n], linewidths=1.2, alpha=0.9, zorder=3))
    disks = left.add_collection(LineCollection([], colors="red", linewidths=0.9, zorder=3))
    (agents,) = left.plot([], [], "k.", ms=7, zorder=4)
    ring = run.sensor_radius * np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 49)),
                                                np.sin(np.linspace(0, 2 * np.pi, 49))])
    snap0 = snaps[0]
    ny, nx = snap0.density.shape
    x0, y0 = snap0.origin
    extent = (x0, x0 + nx * snap0.resolution, y0, y0 + ny * snap0.resolution)
    image = right.imshow(np.ma.masked_equal(snap0.density, 0.0), origin="lower", extent=extent, cmap="viridis",
                         vmin=0.0, vmax=vmax, interpolation="nearest")
    fig.colorbar(image, ax=right, fraction=0.046, pad=0.04)
    right.add_patch(Polygon(ws, closed=True, facecolor="none", edgecolor="0.4", lw=1.0))
    (dots,) = right.plot([], [], "w.", ms=4)
    right.set_xlim(left.get_xlim())
    right.set_ylim(left.get_ylim())
    right.set_aspect("equal")
    right.set_title("density $\\phi(q, t)$, eq. (4)")
    right.set_xlabel("x [m]")
    right.set_yticklabels([])
    title = left.set_title("")

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with writer.saving(fig, str(path), dpi):
            for snap in snaps:
                lo = np.searchsorted(run.t, snap.t - trail_s)
                hi = np.searchsorted(run.t, snap.t, side="right")
                trails.set_segments([run.positions[lo:hi, i, :] for i in range(n)])
                voronoi.set_segments(_voronoi_segments(snap.positions, ws))
                disks.set_segments([p + ring for p in snap.positions])
                agents.set_data(snap.positions[:, 0], snap.positions[:, 1])
                sensing = run.sensing[min(max(hi - 1, 0), len(run.t) - 1)]
                title.set_text(f"{run.scenario}: t = {snap.t:5.1f} s, sensing {int(sensing.sum())}/{n}")
                image.set_data(np.ma.masked_equal(snap.density, 0.0))
                dots.set_data(snap.positions[:, 0], snap.positions[:, 1])
                writer.grab_frame()
    finally:
        plt.close(fig)
    return path
