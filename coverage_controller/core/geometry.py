"""Small geometric measures shared by the controller, the simulator and the tools.

One implementation each of the minimum pairwise distance (the safety
measure ``d_min`` is judged by), of which disk footprints meet a region
(the paper's ``rho_i`` as ground truth), and of the nearest point of a
segment (the workspace's and the obstacles' barriers).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import shapely
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from .visibility import LineOfSight

__all__ = ["FOOTPRINT_QUAD_SEGS", "Segments", "closest_pair", "finite_pairs", "footprints", "min_distances",
           "min_pairwise_distance", "sensing"]

#: segments per quarter circle of a polygonised disk footprint
FOOTPRINT_QUAD_SEGS = 16


def closest_pair(positions: np.ndarray) -> tuple[int, int, float] | None:
    """The closest pair of points and their distance, or None for fewer than two finite points.

    Parameters
    ----------
    positions : (N, 2) float
        Rows with a non-finite coordinate are ignored.

    Returns
    -------
    (i, j, distance) with ``i < j`` indices into ``positions``, or None.
    """
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    idx = np.flatnonzero(np.all(np.isfinite(pos), axis=1))
    if len(idx) < 2:
        return None
    d, nn = (np.asarray(a) for a in cKDTree(pos[idx]).query(pos[idx], k=2))
    k = int(np.argmin(d[:, 1]))
    i, j = sorted((int(idx[k]), int(idx[nn[k, 1]])))
    return i, j, float(d[k, 1])


def min_pairwise_distance(positions: np.ndarray) -> float:
    """Smallest distance between two of the points (``inf`` for fewer than two).

    Parameters
    ----------
    positions : (N, 2) float
        Every row must be finite.
    """
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    if len(pos) < 2:
        return math.inf
    d = np.asarray(cKDTree(pos).query(pos, k=2)[0])
    return float(d[:, 1].min())


def min_distances(trajectory: np.ndarray) -> np.ndarray:
    """:func:`min_pairwise_distance` of every frame of a trajectory.

    Parameters
    ----------
    trajectory : (T, N, 2) float

    Returns
    -------
    (T,) float
    """
    traj = np.asarray(trajectory, dtype=float)
    if traj.ndim != 3 or traj.shape[-1] != 2:
        raise ValueError(f"trajectory must have shape (T, N, 2), got {traj.shape}")
    return np.array([min_pairwise_distance(p) for p in traj], dtype=float)


def footprints(positions: np.ndarray, radius: float) -> np.ndarray:
    """Polygonised disk footprints of radius ``radius`` around the points, as a shapely array ``(N,)``."""
    return np.asarray(shapely.buffer(shapely.points(np.asarray(positions, dtype=float).reshape(-1, 2)), float(radius),
                                     quad_segs=FOOTPRINT_QUAD_SEGS))


def sensing(positions: np.ndarray, radius: float, region: shapely.Geometry, *,
            sight: LineOfSight | None = None) -> np.ndarray:
    """Which footprints meet ``region`` (the targets' union): ``rho_i`` as ground truth, ``(N,)`` bool.

    With ``sight`` (a map's walls, :class:`.visibility.LineOfSight`), only the part of each disk in line of
    sight counts: a target behind a wall is not sensed.
    """
    disks = footprints(positions, radius) if sight is None else sight.footprints(positions, radius)
    return np.asarray(shapely.intersects(disks, region), dtype=bool)


class Segments:
    """Line segments ``a -> b``: the nearest point of each to a point, and its distance.

    Parameters
    ----------
    a, b : (S, 2) float
    """

    def __init__(self, a: np.ndarray, b: np.ndarray) -> None:
        self.a = np.asarray(a, dtype=float).reshape(-1, 2)
        self.b = np.asarray(b, dtype=float).reshape(-1, 2)
        self.ab = self.b - self.a
        self.ab2 = np.maximum(np.einsum("sd,sd->s", self.ab, self.ab), 1e-300)

    def nearest(self, points: np.ndarray, seg: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Distance from points to segments, and the nearest point of the segment.

        Parameters
        ----------
        points : (N, 2) float
        seg : (N,) int, optional
            One segment per point; default every segment for every point.

        Returns
        -------
        dist : (N, S) float, or (N,) with ``seg``
        nearest : (N, S, 2) float, or (N, 2) with ``seg``
        """
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if seg is None:
            p, a, ab, ab2 = p[:, None, :], self.a[None], self.ab[None], self.ab2[None]
        else:
            a, ab, ab2 = self.a[seg], self.ab[seg], self.ab2[seg]
        t = np.minimum(np.maximum(np.einsum("...d,...d->...", p - a, ab) / ab2, 0.0), 1.0)
        nearest = a + t[..., None] * ab
        diff = p - nearest
        return np.sqrt(np.einsum("...d,...d->...", diff, diff)), nearest


def finite_pairs(points: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points and goals as (N, 2) arrays, and the rows where both are finite.

    Parameters
    ----------
    points, goals : (N, 2) float

    Returns
    -------
    points : (N, 2) float
    goals : (N, 2) float, a new array (for the caller to change)
    ok : (K,) int
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    out = np.array(goals, dtype=float).reshape(-1, 2)
    ok = np.flatnonzero(np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(out), axis=1))
    return p, out, ok
