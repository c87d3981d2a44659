"""Compiled loops on a raster's cells (numba): the geodesic partition's shortest paths.

Loops that numpy cannot vectorise and scipy has no kernel fast enough for,
measured (docs/maps.md, docs/benchmarks.md): ``scipy.sparse.csgraph.dijkstra``
with ``min_only`` takes 46 ms on the 250k-cell warehouse with 50 agents, the
bucket queue 7 to 8 ms (on an idle machine), and its incremental update
(:func:`update_sources`) a part of that proportional to the cells of the agents
that moved.

The graph's moves: 8-connected, a diagonal step only where both cells beside
it are passable (:func:`_neighbour`, which :func:`walk_back` calls).  No cell
on the raster's edge is passable, so a move is a constant offset in the flat
array.  The queue's own loop (:func:`_dial`, every full and incremental run)
and the update's search of the moved sources' cells take the moves from a
table of offsets (:func:`_offsets`): measured on the 250k-cell warehouse, a
call of ``_neighbour`` in the queue's loop (inlined) made the kernel 3 times
slower.

Labels are lexicographic ``(distance, source)``: a cell goes to the nearest
source, and at an exact tie of the (floating-point) distances to the source of
the lowest index.  That makes the result a function of the sources alone, not
of the order the queue happens to visit cells in: the unique solution of
``label(q) = min(seed(q), min over neighbours c of (dist(c) + w(c, q), source(c)))``
(every edge is longer than 0, and floating-point addition is monotone), which
the full run (:func:`multi_source_distances`) and the incremental one
(:func:`update_sources`) both reach.

Compiled once per machine (``cache=True``, a few seconds) and kept in
``__pycache__`` (or numba's user cache where that is read-only).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["MOVES", "multi_source_distances", "spread_to_anchors", "spread_to_hanging", "update_sources", "walk_back"]

#: the moves (dy, dx), row-major around the cell
MOVES = np.array([(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)], dtype=np.int64)
_DY = MOVES[:, 0].copy()
_DX = MOVES[:, 1].copy()


@numba.njit(cache=True, nogil=True, inline="always")
def _neighbour(flat: np.ndarray, nx: int, c: int, j: int) -> int:  # pragma: no cover - compiled
    """The cell move ``j`` of :data:`MOVES` reaches from passable cell ``c`` of a raster ``nx`` wide whose edge
    is not passable, or -1: not passable, or a diagonal past a cell beside it that is not passable (no corner
    cutting)."""
    dy = _DY[j] * nx
    dx = _DX[j]
    q = c + dy + dx
    if not flat[q]:
        return -1
    if dy != 0 and dx != 0 and (not flat[c + dx] or not flat[c + dy]):
        return -1
    return q


@numba.njit(cache=True, nogil=True, inline="always")
def _offsets(nx: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """The eight moves on a raster ``nx`` wide as flat offsets, the four sides first, and for each diagonal
    (4 to 7) the offsets of the two cells beside it (0 for a side)."""
    step = np.array([-nx, -1, 1, nx, -nx - 1, -nx + 1, nx - 1, nx + 1], np.int64)
    side_y = np.array([0, 0, 0, 0, -nx, -nx, nx, nx], np.int64)
    side_x = np.array([0, 0, 0, 0, -1, 1, -1, 1], np.int64)
    return step, side_y, side_x


@numba.njit(cache=True, nogil=True)
def _grow(b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    g = np.empty(2 * len(b), b.dtype)
    g[: len(b)] = b
    return g


@numba.njit(cache=True, nogil=True, inline="always")
def _dial(passable: np.ndarray, h: float, dist: np.ndarray, owner: np.ndarray,
          seeds: np.ndarray, stop: np.int64, touched: np.ndarray, n_touched: int, track: bool
          ) -> tuple[float, np.ndarray, int]:  # pragma: no cover - compiled
    """Dijkstra from labelled cells, by a bucket queue of width ``h`` (Dial's algorithm).

    ``seeds`` are cells whose labels (``dist``, ``owner``) are set, sorted by
    distance; every other cell's label is an upper bound (inf, -1 when
    unknown).  An edge is at least ``h`` long, so no cell of a bucket can
    improve another of the same bucket and each is settled when its bucket is
    reached; an edge is shorter than ``2 h``, so three rotating buckets
    suffice, fed from the seeds as their buckets come up.  Linear in the cells
    visited.  With ``stop >= 0`` it ends once that cell is settled.

    No cell on the raster's edge is passable (:func:`_checked`), so a move is
    a constant offset in the flat array and needs no bounds check; and a
    bucket grows, when it must, before a cell's eight moves rather than at
    each push.  Measured on the 250k-cell warehouse with 50 sources, the two
    made a full run 3 times faster (20.5 against 6.8 ms) than the nested
    loops with a check per move and per push.

    Returns
    -------
    bound : float
        Every cell nearer than this is settled (inf: all are).
    touched, n_touched
        With ``track``, the cells whose label changed, appended (with repeats).
    """
    nx = passable.shape[1]
    flat = passable.ravel()
    diag = h * math.sqrt(2.0)
    step, side_y, side_x = _offsets(nx)
    b0 = np.empty(1024, np.int64)
    b1 = np.empty(1024, np.int64)
    b2 = np.empty(1024, np.int64)
    n0 = 0
    n1 = 0
    n2 = 0
    k = 0
    ns = len(seeds)
    base = 0.0                     # bucket b0 holds the distances from base, b1 from next1, b2 from next2
    while True:
        if n0 + n1 + n2 == 0:
            if k >= ns:
                break
            base = dist[seeds[k]]  # nothing queued: on to the next seed's distance
        # the next buckets' bases, as the rotation below computes them (a label goes to the bucket it is found in)
        next1 = base + h
        next2 = next1 + h
        while k < ns and dist[seeds[k]] < next1:
            if n0 == len(b0):
                b0 = _grow(b0)
            b0[n0] = seeds[k]
            n0 += 1
            k += 1
        for i in range(n0):
            c = b0[i]
            d = dist[c]
            if d < base:
                continue           # stale: improved into an earlier bucket (and expanded there) after it was queued
            o = owner[c]
            if n1 + 8 > len(b1):   # room for the eight moves' pushes
                b1 = _grow(b1)
            if n2 + 8 > len(b2):
                b2 = _grow(b2)
            if track and n_touched + 8 > len(touched):
                touched = _grow(touched)
            for j in range(8):
                q = c + step[j]
                if not flat[q]:
                    continue
                if j < 4:
                    nd = d + h
                elif flat[c + side_y[j]] and flat[c + side_x[j]]:
                    nd = d + diag
                else:
                    continue       # a diagonal past a cell that is not passable: no corner cutting
                if nd < dist[q] or (nd == dist[q] and o < owner[q]):
                    dist[q] = nd
                    owner[q] = o
                    if track:
                        touched[n_touched] = q
                        n_touched += 1
                    if nd < next2:
                        b1[n1] = q
                        n1 += 1
                    else:
                        b2[n2] = q
                        n2 += 1
        if stop >= 0 and dist[stop] < next1:
            return next1, touched, n_touched
        b0, b1, b2 = b1, b2, b0
        n0, n1, n2 = n1, n2, 0
        base = next1
    return np.inf, touched, n_touched


def multi_source_distances(passable: np.ndarray, sources: np.ndarray, h: float, *,
                           stop: int = -1) -> tuple[np.ndarray, np.ndarray, float]:
    """Multi-source shortest paths on the passable cells: 8-connected, no corner cutting.

    Parameters
    ----------
    passable : (ny, nx) bool
        No cell on the raster's edge is passable (ValueError otherwise; :class:`~.geodesic.GeodesicPartition`
        clears the edge).
    sources : (N,) int64
        Flat cell of each source (-1: none; a cell that is not passable: none).
    h : float
        Cell side (m).
    stop : int
        A cell: end once it is settled (-1: run to the end).

    Returns
    -------
    dist : (C,) float
        Metres to the nearest source, inf where none reaches (with ``stop``: exact below ``bound``, an upper bound
        elsewhere).
    owner : (C,) int64
        Index into ``sources`` of that source (the lowest at a tie), -1 where none reaches.
    bound : float
        Every cell nearer than this is settled (inf without ``stop``).
    """
    return _full_run(_checked(passable), float(h), _clean(passable, sources), np.int64(stop))


def _checked(passable: np.ndarray) -> np.ndarray:
    """``passable`` as a C-ordered bool raster with no passable cell on its edge (what :func:`_dial`'s moves
    assume: none leaves the raster or wraps round a row)."""
    p = np.ascontiguousarray(passable, dtype=np.bool_)
    if p.ndim != 2 or min(p.shape) < 1:
        raise ValueError(f"passable must be a (ny, nx) raster, got shape {p.shape}")
    if p[0].any() or p[-1].any() or p[:, 0].any() or p[:, -1].any():
        raise ValueError("passable cells on the raster's edge: the kernels need a border of cells that are not")
    return p


def _clean(passable: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """(N,) int64: the sources, -1 where not a passable cell."""
    s = np.asarray(sources, dtype=np.int64).reshape(-1).copy()
    ok = s >= 0
    s[ok] = np.where(passable.ravel()[s[ok]], s[ok], -1)
    return s


@numba.njit(cache=True, nogil=True)
def _full_run(passable: np.ndarray, h: float, sources: np.ndarray,
              stop: np.int64) -> tuple[np.ndarray, np.ndarray, float]:  # pragma: no cover - compiled
    total = passable.shape[0] * passable.shape[1]
    dist = np.full(total, np.inf)
    owner = np.full(total, -1, np.int64)
    seeds = np.empty(len(sources), np.int64)
    ns = 0
    for a in range(len(sources)):
        s = sources[a]
        if s >= 0 and owner[s] < 0:
            dist[s] = 0.0
            owner[s] = a           # a cell already taken keeps the source of the lower index
            seeds[ns] = s
            ns += 1
    touched = np.empty(1, np.int64)
    bound, touched, _ = _dial(passable, h, dist, owner, seeds[:ns], stop, touched, 0, False)
    return dist, owner, bound


@numba.njit(cache=True, nogil=True)
def _update(passable: np.ndarray, h: float, dist: np.ndarray, owner: np.ndarray,
            old: np.ndarray, new: np.ndarray, limit: int) -> tuple[np.ndarray, bool]:  # pragma: no cover - compiled
    ny, nx = passable.shape
    total = ny * nx
    n = len(new)
    nt = 0
    moved = np.zeros(n, np.bool_)
    for a in range(n):
        moved[a] = old[a] != new[a]
    # 0. when the sources that moved hold most of the map, a full run is cheaper (the same labels)
    held = 0
    for c in range(total):
        o = owner[c]
        if o >= 0 and moved[o]:
            held += 1
    if held > limit:
        d2, o2, _ = _full_run(passable, h, new, np.int64(-1))
        dist[:] = d2
        owner[:] = o2
        return np.empty(0, np.int64), True
    # 1. the cells of every source that moved: a source's cells are connected through cells of its own
    #    (each cell's label came from a neighbour of the same source), found from its old cell; the labelled
    #    cells beside them are the seeds (their labels come from sources that did not move: still exact for
    #    those), once those of other moved sources are left out
    #    The search may take every one of the eight moves, corners cut or not: a cell of the source is reached
    #    through the graph's moves anyway, and a cell beside one only by a cut corner is one more seed, which
    #    its own label makes harmless.  A cell that is not passable has no owner, so needs no test.
    step = _offsets(nx)[0]
    mark = np.zeros(total, np.bool_)
    seen = np.zeros(total, np.bool_)
    inv = np.empty(held + 1, np.int64)       # the moved sources' cells: ``held`` of them
    ni = 0
    cand = np.empty(1024, np.int64)
    nc = 0
    for a in range(n):
        s = old[a]
        if not moved[a] or s < 0 or owner[s] != a or mark[s]:
            continue
        start = ni
        mark[s] = True
        inv[ni] = s
        ni += 1
        while start < ni:
            c = inv[start]
            start += 1
            if nc + 8 > len(cand):
                cand = _grow(cand)
            for j in range(8):
                q = c + step[j]
                if mark[q]:
                    continue
                o = owner[q]
                if o == a:
                    mark[q] = True
                    inv[ni] = q
                    ni += 1
                elif o >= 0 and not seen[q]:
                    seen[q] = True
                    cand[nc] = q
                    nc += 1
    touched = np.empty(ni + 2 * n + 1024, np.int64)
    for i in range(ni):
        c = inv[i]
        dist[c] = np.inf
        owner[c] = -1
        touched[nt] = c
        nt += 1
    # 2. the seeds: those cells, and every source at its cell
    seeds = np.empty(nc + n + 1, np.int64)
    nsd = 0
    for i in range(nc):
        if not mark[cand[i]]:
            seeds[nsd] = cand[i]
            nsd += 1
    for a in range(n):
        s = new[a]
        if s < 0:
            continue
        if dist[s] > 0.0 or (dist[s] == 0.0 and a < owner[s]):
            dist[s] = 0.0
            owner[s] = a
            if nt == len(touched):
                touched = _grow(touched)
            touched[nt] = s
            nt += 1
            seeds[nsd] = s                 # (a cell queued twice is expanded twice: harmless)
            nsd += 1
    seeds = seeds[:nsd]
    order = np.argsort(dist[seeds], kind="mergesort")
    bound, touched, nt = _dial(passable, h, dist, owner, seeds[order], np.int64(-1), touched, nt, True)
    return touched[:nt], False


def update_sources(passable: np.ndarray, dist: np.ndarray, owner: np.ndarray, old: np.ndarray, new: np.ndarray,
                   h: float, *, limit: int | None = None) -> np.ndarray | None:
    """Bring :func:`multi_source_distances`' labels from sources ``old`` to ``new`` in place: a full run's exactly.

    Only what the sources that moved can change is visited: their old cells
    are cleared, and a Dijkstra runs from the labelled cells around them and
    from the sources, over the cleared cells and wherever a moved source is
    now nearer.  A source that did not move keeps its labels as bounds.

    Parameters
    ----------
    passable : (ny, nx) bool
        As for :func:`multi_source_distances`.
    dist, owner : (C,) float, (C,) int64
        A full run's labels for ``old`` (or this function's), changed in place.
    old, new : (N,) int64
        Flat cells of the sources before and now (-1 none; a cell that is not passable is none).
    h : float
    limit : int, optional
        When the moved sources held more cells than this, a full run replaces the update (default: three fifths
        of the passable cells; measured with random moves of one cell, on the 250k-cell warehouse with 50
        sources the update took 0.10, 0.16, 0.32, 0.48, 0.77, 1.10 and 1.38 of a full run's time when the
        moved ones held 6, 11, 21, 31, 51, 71 and 90 % of the passable cells, on the 40k-cell office with 15
        sources 0.05, 0.17, 0.45, 0.56, 0.86, 1.08 and 1.38 at 4, 11, 24, 33, 50, 69 and 90 %).

    Returns
    -------
    (K,) int64: the cells whose label changed (with repeats); None after a full run (any may have).
    """
    lim = 3 * int(np.count_nonzero(passable)) // 5 if limit is None else int(limit)
    touched, full = _update(_checked(passable), float(h), dist, owner, _clean(passable, old), _clean(passable, new),
                            lim)
    return None if full else touched


@numba.njit(cache=True, nogil=True)
def walk_back(dist: np.ndarray, passable: np.ndarray, starts: np.ndarray,
              limits: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """From each start cell, back along a shortest path until the distance is at most its limit.

    A step goes to the neighbour (a move of :func:`_neighbour`) with the
    least distance: a descent of the distance field that ends at the source,
    never through a cell that is not passable.

    Parameters
    ----------
    dist : (C,) float
        :func:`multi_source_distances`' distances.
    passable : (ny, nx) bool
    starts : (K,) int64
        Flat cells, reached (finite distance).
    limits : (K,) float

    Returns
    -------
    (K,) int64: the cell reached on each path.
    """
    nx = passable.shape[1]
    flat = passable.ravel()
    out = starts.copy()
    for k in range(len(starts)):
        c = starts[k]
        if not flat[c]:
            continue               # not a cell of the graph (no path): stays
        while dist[c] > limits[k] and dist[c] > 0.0:
            best = dist[c]
            nxt = c
            for j in range(8):
                q = _neighbour(flat, nx, c, j)
                if q >= 0 and dist[q] < best:
                    best = dist[q]
                    nxt = q
            if nxt == c:
                break
            c = nxt
        out[k] = c
    return out


@numba.njit(cache=True, nogil=True)
def spread_to_anchors(field: np.ndarray, origin: np.ndarray, anchor: np.ndarray, owner: np.ndarray,
                      distance: np.ndarray, cells: np.ndarray) -> None:  # pragma: no cover - compiled
    """Each of ``cells``' owner and distance: those of its anchor (a passable cell), -1 and inf without one.

    Parameters
    ----------
    field, origin : (C,) float, (C,) int64
        :func:`multi_source_distances`' distances and owners.
    anchor : (C,) int64
        The passable cell each cell hangs on, -1 none.
    owner, distance : (C,) int64, (C,) float
        Written at ``cells``.
    cells : (K,) int64
    """
    for i in range(len(cells)):
        c = cells[i]
        a = anchor[c]
        if a >= 0 and origin[a] >= 0:
            owner[c] = origin[a]
            distance[c] = field[a]
        else:
            owner[c] = -1
            distance[c] = np.inf


@numba.njit(cache=True, nogil=True)
def spread_to_hanging(field: np.ndarray, origin: np.ndarray, changed: np.ndarray, ptr: np.ndarray, hang: np.ndarray,
                      owner: np.ndarray, distance: np.ndarray) -> None:  # pragma: no cover - compiled
    """:func:`spread_to_anchors` for the cells hanging on ``changed`` passable cells (repeats allowed).

    Parameters
    ----------
    field, origin : (C,) float, (C,) int64
    changed : (K,) int64
        Passable cells whose label changed.
    ptr, hang : (C + 1,) int64, (F,) int64
        The free cells anchored on passable cell ``p`` are ``hang[ptr[p]:ptr[p + 1]]``.
    owner, distance : (C,) int64, (C,) float
        Written at those cells.
    """
    for i in range(len(changed)):
        p = changed[i]
        o = origin[p]
        d = field[p] if o >= 0 else np.inf
        for j in range(ptr[p], ptr[p + 1]):
            c = hang[j]
            owner[c] = o
            distance[c] = d
