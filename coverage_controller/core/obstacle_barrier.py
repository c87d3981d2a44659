"""The obstacle barrier: CBF rows that keep every robot at least ``margin`` from every obstacle of a map.

The obstacle set ``O`` of a :class:`~.world_map.WorldMap` is the union of its
solid cells (squares) and everything off the map.  Its boundary is a finite
set of axis-aligned segments ``s`` (:meth:`~.world_map.WorldMap.boundary_segments`).
For each, the barrier is the one of the non-convex workspace
(docs/safety.md, "The obstacle barrier"):

    h_s(p) = dist(p, s) - m,          row:  g_s . u >= -gamma h_s(p),
    g_s = (p - q_s) / |p - q_s|       (q_s the nearest point of s).

``dist(., s)`` is convex, so for every step length ``tau`` in ``[0, T]``
``h_s(p + tau u) >= h_s(p) + tau g_s . u >= (1 - gamma tau) h_s(p) >= 0``:
along the whole straight step the robot keeps ``m`` from every segment in
reach.  A segment farther than ``m + v / gamma`` has a row the speed limit
implies, and cannot be reached within a period (``v T <= v / gamma``).  A
path from free space into ``O`` crosses its boundary, so a robot that keeps
``m`` from every boundary segment never enters an obstacle and stays at least
``m`` from it: the distance from a point outside ``O`` to ``O`` is its
distance to the nearest boundary segment.

A robot inside an obstacle (or off the map, or on a boundary segment) gets one
row only: towards the centre of the nearest free cell, at
``min(gamma (d + m), v_in / 2)``, as a robot outside the workspace is
commanded back.  Rows are per robot: the split QP projects each exactly.

A robot with inertia has its margin widened by its stopping margin ``e``
(``extra``): ``h_s = dist(p, s) - m - e``, so that braking from wherever a
step leaves it still stops it ``m`` away (:func:`widened_bounds`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from .geometry import Segments
from .world_map import WorldMap

__all__ = ["ObstacleBarrier", "disk_past_margin", "widened_bounds"]


def widened_bounds(h: np.ndarray, extra: np.ndarray | None, *, gamma: float, v_in: float) -> np.ndarray:
    """The bound ``b`` of a boundary row ``-g . u <= b`` whose margin is widened by ``extra``.

    ``h`` is the distance beyond the margin (``dist - m``).  Unwidened, the
    row is ``b = gamma h``, and a robot within the margin (``h < 0``) is
    pushed out at up to half the inscribed speed: ``max(gamma h, -v_in / 2)``.
    Widened by ``e >= 0`` (the robot's braking distance, or its position's
    uncertainty), ``h`` becomes ``h - e``: a robot keeps its stopping disk
    (radius ``e``) ``m`` from the boundary, so that braking from wherever the
    step leaves it stops it at least ``m`` away.  Where the disk reaches
    past the margin already while the robot is outside it (``0 <= h < e``:
    the disk grew, the robot sped up along a wall), the row is cut to
    ``b = 0``: the robot may not close on the boundary, and is not pushed
    off it either, so that ``u = 0`` still meets every row, as the pair
    rows' ``clip_widening`` cuts a pair's growth to the room it has.

    Parameters
    ----------
    h : (...) float
    extra : (...) float or None
        Broadcast against ``h``; None or all zero: the unwidened bound, bit for bit.
    gamma, v_in : float

    Returns
    -------
    (...) float
    """
    base = np.maximum(gamma * h, -0.5 * v_in)
    if extra is None or not np.any(extra > 0):
        return base
    widened = gamma * (h - extra)
    return np.where(h >= 0.0, np.maximum(widened, 0.0), base)


def disk_past_margin(h: np.ndarray, extra: np.ndarray, closing: np.ndarray | None = None) -> np.ndarray:
    """Where a robot outside a boundary's margin (``h = dist - m >= 0``) has a stopping disk of radius ``extra``
    that reaches past it (``h < extra``), and (with ``closing``, its speed towards the boundary) approaches it:
    the case :func:`widened_bounds` cuts to ``b = 0``, and in which the filter holds the robot
    (:meth:`~.cbf.CBFFilter.filter`).  Broadcast; (...) bool."""
    past = (h >= 0.0) & (h < extra)
    return past if closing is None else past & (closing > 0.0)


class ObstacleBarrier:
    """The map's boundary segments, indexed for the per-step query of the rows.

    Parameters
    ----------
    world : WorldMap
    margin : float
        Metres every robot keeps from every obstacle (> 0): the robot's body radius plus a guard.
    """

    def __init__(self, world: WorldMap, *, margin: float) -> None:
        if not (math.isfinite(margin) and margin > 0.0):
            raise ValueError(f"obstacle_margin must be a positive finite number, got {margin!r}")
        self.world = world
        self.margin = float(margin)
        a, b = world.boundary_segments()
        self.seg_a = a
        self.seg_b = b
        self._segments = Segments(a, b)
        ab = self._segments.ab
        # the segments cut into pieces of at most `piece` metres, their midpoints in a k-d tree: a segment is
        # within r of a point only if one of its pieces' midpoints is within r + piece / 2
        self.piece = 4.0 * world.resolution
        length = np.sqrt(self._segments.ab2)
        count = np.maximum(np.ceil(length / self.piece).astype(int), 1)
        seg = np.repeat(np.arange(len(a)), count)
        first = np.repeat(np.cumsum(count) - count, count)
        t = (np.arange(len(seg)) - first + 0.5) / count[seg]
        self._piece_seg = seg
        self._tree = cKDTree(a[seg] + t[:, None] * ab[seg]) if len(seg) else None

    def distances(self, points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every (point, segment) pair within ``radius``: point index, distance, nearest point of the segment.

        Parameters
        ----------
        points : (N, 2) float
        radius : float

        Returns
        -------
        agent : (K,) int
        dist : (K,) float
        nearest : (K, 2) float
        """
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if self._tree is None or len(p) == 0:
            return np.zeros(0, dtype=np.intp), np.zeros(0), np.zeros((0, 2))
        hits = self._tree.query_ball_point(p, radius + 0.5 * self.piece)
        agent_l: list[np.ndarray] = []
        seg_l: list[np.ndarray] = []
        for i, h in enumerate(hits):
            if h:
                s = np.unique(self._piece_seg[np.asarray(h, dtype=np.intp)])
                agent_l.append(np.full(len(s), i, dtype=np.intp))
                seg_l.append(s)
        if not agent_l:
            return np.zeros(0, dtype=np.intp), np.zeros(0), np.zeros((0, 2))
        agent = np.concatenate(agent_l)
        seg = np.concatenate(seg_l)
        dist, nearest = self._segments.nearest(p[agent], seg)
        keep = dist <= radius
        return agent[keep], dist[keep], nearest[keep]

    def disk_past_margin(self, positions: np.ndarray, extra: np.ndarray,
                         velocity: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: the robots outside the margin of some boundary segment whose stopping disk (radius
        ``extra``, (N,) float) reaches past it, and (with ``velocity``, (N, 2) float) which approach that
        segment (:func:`disk_past_margin`); NaN positions: False."""
        p = np.asarray(positions, dtype=float).reshape(-1, 2)
        e = np.asarray(extra, dtype=float).reshape(len(p))
        out = np.zeros(len(p), dtype=bool)
        use = np.all(np.isfinite(p), axis=1) & (e > 0)
        if not use.any():
            return out
        agent, dist, nearest = self.distances(p[use], self.margin + float(e[use].max()))
        idx = np.flatnonzero(use)[agent]
        closing = None
        if velocity is not None:
            v = np.asarray(velocity, dtype=float).reshape(len(p), 2)[idx]
            with np.errstate(invalid="ignore", divide="ignore"):
                g = (p[idx] - nearest) / dist[:, None]                  # away from the segment
            closing = np.where(dist > 1e-12, -np.einsum("ij,ij->i", g, v), 1.0)
        out[idx[disk_past_margin(dist - self.margin, e[idx], closing)]] = True
        return out

    def rows(self, positions: np.ndarray, *, fixed: np.ndarray, gamma: float, max_speed: float, v_in: float,
             tol: float, extra: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Each robot's obstacle rows ``a . u_i <= b``, tightened by ``tol``: (N, R, 2), (N, R), +inf padded.

        Parameters
        ----------
        positions : (N, 2) float
            Rows of absent robots may be NaN (they get no row).
        fixed : (N,) bool
            Robots held still (no row: ``u = 0`` meets every row of a robot outside the obstacles).
        gamma, max_speed, v_in : float
            The CBF gain (1/s), the speed limit and the speed polygon's inscribed speed (m/s).
        tol : float
            The QP's row tightening.
        extra : (N,) float, optional
            Metres added to each robot's margin (>= 0; its braking distance): :func:`widened_bounds`.
        """
        p = np.asarray(positions, dtype=float).reshape(-1, 2)
        n = len(p)
        fix = np.asarray(fixed, dtype=bool).reshape(n)
        grow = None if extra is None else np.asarray(extra, dtype=float).reshape(n)
        m = self.margin
        use = np.all(np.isfinite(p), axis=1) & ~fix
        pts = np.where(use[:, None], p, 0.0)
        free = self.world.is_free(pts)
        reach = m + max_speed / gamma + 1e-9 + (float(grow[use].max(initial=0.0)) if grow is not None else 0.0)
        agent, dist, nearest = self.distances(pts[use & free], reach)
        agent = np.flatnonzero(use & free)[agent]
        on = dist <= 1e-12                                    # on a boundary segment: commanded off it
        out_agents = np.flatnonzero(use & ~free)
        if on.any():
            out_agents = np.union1d(out_agents, agent[on])
            keep = ~np.isin(agent, agent[on])
            agent, dist, nearest = agent[keep], dist[keep], nearest[keep]
        g = (pts[agent] - nearest) / dist[:, None]             # away from the segment
        a_rows = -g
        b_rows = widened_bounds(dist - m, None if grow is None else grow[agent], gamma=gamma, v_in=v_in) - tol
        within = b_rows < max_speed                            # else implied by the speed polygon
        agent, a_rows, b_rows = agent[within], a_rows[within], b_rows[within]
        if len(out_agents):
            # inside an obstacle, off the map or on its boundary: towards the nearest free cell's centre
            iy, ix, _ = self.world.cell_of(pts[out_agents])
            ny_i, nx_i = self.world.nearest_free_index()
            target = self.world.centres(ny_i[iy, ix], nx_i[iy, ix])
            d = target - pts[out_agents]
            dn = np.linalg.norm(d, axis=1)
            towards = d / np.maximum(dn, 1e-300)[:, None]
            agent = np.concatenate([agent, out_agents])
            a_rows = np.concatenate([a_rows, -towards])
            b_rows = np.concatenate([b_rows, -np.minimum(gamma * (dn + m), 0.5 * v_in) - tol])
        counts = np.bincount(agent, minlength=n)
        r = int(counts.max(initial=0))
        out_a = np.zeros((n, r, 2))
        out_b = np.full((n, r), np.inf)
        if r:
            order = np.argsort(agent, kind="stable")
            agent, a_rows, b_rows = agent[order], a_rows[order], b_rows[order]
            slot = np.arange(len(agent)) - np.repeat(np.cumsum(counts) - counts, counts)
            out_a[agent, slot] = a_rows
            out_b[agent, slot] = b_rows
        return out_a, out_b
