"""Small geometric measures shared by the controller, the simulator and the tools.

One implementation each of the minimum pairwise distance (the safety
measure ``d_min`` is judged by) and of which disk footprints meet a region
(the paper's ``rho_i`` as ground truth).
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from scipy.spatial import cKDTree

__all__ = ["FOOTPRINT_QUAD_SEGS", "closest_pair", "footprints", "min_distances", "min_pairwise_distance",
           "sensing"]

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


def sensing(positions: np.ndarray, radius: float, region: shapely.Geometry) -> np.ndarray:
    """Which footprints meet ``region`` (the targets' union): ``rho_i`` as ground truth, ``(N,)`` bool."""
    return np.asarray(shapely.intersects(footprints(positions, radius), region), dtype=bool)
