"""Compiled loops on a raster's cells (numba): the geodesic partition's shortest paths.

Two loops that numpy cannot vectorise and scipy has no kernel fast enough
for, measured (docs/benchmarks.md, "Maps"): ``scipy.sparse.csgraph.dijkstra``
with ``min_only`` takes 46 ms on the 250k-cell warehouse with 50 agents, a
binary-heap Dijkstra compiled with numba 12 ms, the bucket queue below 11 ms
(and 1.9 ms against 10 ms on the 40k-cell office): the step's budget is 25 ms.

Compiled once per machine (``cache=True``, about 2.5 s) and kept in
``__pycache__`` (or numba's user cache where that is read-only).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["multi_source_distances", "spread_to_anchors", "walk_back"]


@numba.njit(cache=True, nogil=True)
def _grow(a: np.ndarray) -> np.ndarray:
    b = np.empty(2 * len(a), a.dtype)
    b[: len(a)] = a
    return b


@numba.njit(cache=True, nogil=True)
def multi_source_distances(passable: np.ndarray, sources: np.ndarray,
                           h: float) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Multi-source shortest paths on the passable cells: 8-connected, no corner cutting.

    A diagonal step (length ``h sqrt 2``) needs both cells beside it passable;
    a straight one has length ``h``.  Exact Dijkstra distances, by a bucket
    queue of width ``h`` (Dial's algorithm): an edge is at least ``h`` long,
    so no cell of a bucket can improve another of the same bucket and each is
    settled when its bucket is reached; an edge is shorter than ``2 h``, so
    three rotating buckets suffice.  Linear in the number of cells.

    Parameters
    ----------
    passable : (ny, nx) bool
    sources : (N,) int64
        Flat cell of each source (-1: none); a cell already taken keeps the first source.
    h : float
        Cell side (m).

    Returns
    -------
    dist : (ny * nx,) float
        Metres to the nearest source, inf where none reaches.
    owner : (ny * nx,) int64
        Index into ``sources`` of that source, -1 where none reaches.
    """
    ny, nx = passable.shape
    total = ny * nx
    dist = np.full(total, np.inf)
    owner = np.full(total, -1, np.int64)
    flat = passable.ravel()
    b0 = np.empty(1024, np.int64)
    b1 = np.empty(1024, np.int64)
    b2 = np.empty(1024, np.int64)
    n0 = 0
    n1 = 0
    n2 = 0
    for a in range(len(sources)):
        s = sources[a]
        if s >= 0 and flat[s] and owner[s] < 0:
            dist[s] = 0.0
            owner[s] = a
            if n0 == len(b0):
                b0 = _grow(b0)
            b0[n0] = s
            n0 += 1
    diag = h * math.sqrt(2.0)
    base = 0.0                     # bucket b0 holds the distances in [base, base + h)
    while n0 + n1 + n2 > 0:
        for i in range(n0):
            c = b0[i]
            d = dist[c]
            if d < base or d >= base + h:
                continue           # stale: improved into an earlier bucket after it was queued here
            cy = c // nx
            cx = c - cy * nx
            o = owner[c]
            for dy in range(-1, 2):
                y = cy + dy
                if y < 0 or y >= ny:
                    continue
                for dx in range(-1, 2):
                    if dy == 0 and dx == 0:
                        continue
                    x = cx + dx
                    if x < 0 or x >= nx:
                        continue
                    q = y * nx + x
                    if not flat[q]:
                        continue
                    if dy != 0 and dx != 0:
                        if not flat[cy * nx + x] or not flat[y * nx + cx]:
                            continue
                        nd = d + diag
                    else:
                        nd = d + h
                    if nd < dist[q]:
                        dist[q] = nd
                        owner[q] = o
                        if nd < base + 2.0 * h:
                            if n1 == len(b1):
                                b1 = _grow(b1)
                            b1[n1] = q
                            n1 += 1
                        else:
                            if n2 == len(b2):
                                b2 = _grow(b2)
                            b2[n2] = q
                            n2 += 1
        b0, b1, b2 = b1, b2, b0
        n0, n1, n2 = n1, n2, 0
        base += h
    return dist, owner


@numba.njit(cache=True, nogil=True)
def walk_back(dist: np.ndarray, passable: np.ndarray, starts: np.ndarray,
              limits: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """From each start cell, back along a shortest path until the distance is at most its limit.

    A step goes to the neighbour (the moves of :func:`multi_source_distances`)
    with the least distance: a descent of the distance field that ends at the
    source, never through a cell that is not passable.

    Parameters
    ----------
    dist : (ny * nx,) float
        :func:`multi_source_distances`' distances.
    passable : (ny, nx) bool
    starts : (K,) int64
        Flat cells, reached (finite distance).
    limits : (K,) float

    Returns
    -------
    (K,) int64: the cell reached on each path.
    """
    ny, nx = passable.shape
    flat = passable.ravel()
    out = starts.copy()
    for k in range(len(starts)):
        c = starts[k]
        while dist[c] > limits[k] and dist[c] > 0.0:
            cy = c // nx
            cx = c - cy * nx
            best = dist[c]
            nxt = c
            for dy in range(-1, 2):
                y = cy + dy
                if y < 0 or y >= ny:
                    continue
                for dx in range(-1, 2):
                    if dy == 0 and dx == 0:
                        continue
                    x = cx + dx
                    if x < 0 or x >= nx:
                        continue
                    q = y * nx + x
                    if not flat[q]:
                        continue
                    if dy != 0 and dx != 0:
                        if not flat[cy * nx + x] or not flat[y * nx + cx]:
                            continue
                    if dist[q] < best:
                        best = dist[q]
                        nxt = q
            if nxt == c:
                break
            c = nxt
        out[k] = c
    return out


@numba.njit(cache=True, nogil=True)
def spread_to_anchors(field: np.ndarray, origin: np.ndarray, anchor: np.ndarray,
                      agents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Each cell's owner and distance: those of its anchor (a passable cell), -1 and inf without one.

    Parameters
    ----------
    field, origin : (C,) float, (C,) int64
        :func:`multi_source_distances`' distances and source indices.
    anchor : (C,) int64
        The passable cell each cell hangs on, -1 none.
    agents : (N,) int64
        The agent of each source index.

    Returns
    -------
    owner : (C,) int64
    distance : (C,) float
    """
    total = len(anchor)
    owner = np.full(total, -1, np.int64)
    distance = np.full(total, np.inf)
    for c in range(total):
        a = anchor[c]
        if a >= 0 and origin[a] >= 0:
            owner[c] = agents[origin[a]]
            distance[c] = field[a]
    return owner, distance
