"""The geodesic partition's kernels against slow references, and its incremental update against full runs.

- the bucket-queue Dijkstra against a binary-heap Dijkstra on ``(distance, source)`` labels, written
  independently here: the same distances and owners, bit for bit;
- against the kernel it replaced (the old loop, kept below): the same distances bit for bit, the same
  owners except at exact ties of the distances (which went to whichever source the queue happened to
  visit first, and now go to the lowest index);
- the incremental update, over seeded random moves (small steps, jumps, sources leaving, arriving,
  sharing a cell): equal to a full run after every move;
- a controller on a map, incremental against full runs: the same commands, bit for bit.
"""

from __future__ import annotations

import heapq
import math

import numba
import numpy as np
import pytest
from test_geodesic import _reference_graph  # the graph built independently of the kernels

from coverage_controller.core.geodesic import GeodesicPartition, free_and_passable
from coverage_controller.core.grid import Raster
from coverage_controller.core.grid_kernels import MOVES, multi_source_distances, update_sources
from coverage_controller.core.world_map import WorldMap


def _random_passable(rng: np.random.Generator, shape: tuple[int, int], solid: float) -> np.ndarray:
    p = rng.random(shape) >= solid
    # a few walls with gaps, so that cells are reached round corners
    for _ in range(3):
        r = int(rng.integers(0, shape[0]))
        p[r, :] = False
        gap = int(rng.integers(0, shape[1] - 3))
        p[r, gap: gap + 3] = True
    p[[0, -1], :] = False                    # the kernels' precondition: the raster's edge is not passable
    p[:, [0, -1]] = False
    return p


def _heap_reference(passable: np.ndarray, sources: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Dijkstra with a binary heap on (distance, source) labels, over test_geodesic's independent graph."""
    graph, cells = _reference_graph(passable, h)
    at = np.full(passable.size, -1)
    at[cells] = np.arange(len(cells))
    dist = np.full(len(cells), np.inf)
    owner = np.full(len(cells), 1 << 60, dtype=np.int64)
    heap: list[tuple[float, int, int]] = []
    for a, s in enumerate(sources):
        if s >= 0 and at[s] >= 0 and (0.0, a) < (dist[at[s]], owner[at[s]]):
            dist[at[s]], owner[at[s]] = 0.0, a
            heapq.heappush(heap, (0.0, a, int(at[s])))
    while heap:
        d, o, c = heapq.heappop(heap)
        if (d, o) != (dist[c], owner[c]):
            continue
        for k in range(graph.indptr[c], graph.indptr[c + 1]):
            q = graph.indices[k]
            # the edge's length as the kernel adds it: h, or h sqrt(2) computed so
            nd = d + (h * math.sqrt(2.0) if graph.data[k] > 1.2 * h else h)
            if (nd, o) < (dist[q], owner[q]):
                dist[q], owner[q] = nd, o
                heapq.heappush(heap, (nd, o, q))
    full_d = np.full(passable.size, np.inf)
    full_o = np.full(passable.size, -1, dtype=np.int64)
    full_d[cells] = dist
    full_o[cells] = np.where(owner == 1 << 60, -1, owner)
    return full_d, full_o


@numba.njit
def _old_kernel(passable, sources, h):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """The loop the table-driven kernel replaced (2c91a93's multi_source_distances, growth by hand)."""
    ny, nx = passable.shape
    total = ny * nx
    dist = np.full(total, np.inf)
    owner = np.full(total, -1, np.int64)
    flat = passable.ravel()
    b = [np.empty(total * 8 + 8, np.int64) for _ in range(3)]
    n = [0, 0, 0]
    for a in range(len(sources)):
        s = sources[a]
        if s >= 0 and flat[s] and owner[s] < 0:
            dist[s] = 0.0
            owner[s] = a
            b[0][n[0]] = s
            n[0] += 1
    diag = h * math.sqrt(2.0)
    base = 0.0
    while n[0] + n[1] + n[2] > 0:
        for i in range(n[0]):
            c = b[0][i]
            d = dist[c]
            if d < base or d >= base + h:
                continue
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
                            b[1][n[1]] = q
                            n[1] += 1
                        else:
                            b[2][n[2]] = q
                            n[2] += 1
        b = [b[1], b[2], b[0]]
        n = [n[1], n[2], 0]
        base += h
    return dist, owner


def test_full_run_equals_the_heap_reference_bit_for_bit() -> None:
    rng = np.random.default_rng(11)
    for trial in range(6):
        p = _random_passable(rng, (23, 31), 0.2)
        cells = np.flatnonzero(p.ravel())
        src = rng.choice(cells, size=7, replace=trial % 2 == 0).astype(np.int64)   # some share a cell
        src[rng.random(7) < 0.15] = -1
        h = float(rng.choice([0.05, 0.1, 0.25]))
        dist, owner, bound = multi_source_distances(p, src, h)
        ref_d, ref_o = _heap_reference(p, src, h)
        assert bound == math.inf
        assert np.array_equal(dist, ref_d), trial
        assert np.array_equal(owner, ref_o), trial


def test_full_run_equals_the_old_kernel_except_at_exact_ties() -> None:
    rng = np.random.default_rng(3)
    for trial in range(6):
        p = _random_passable(rng, (40, 40), 0.15)
        src = rng.choice(np.flatnonzero(p.ravel()), size=6, replace=False).astype(np.int64)
        dist, owner, _ = multi_source_distances(p, src, 0.05)
        old_d, old_o = _old_kernel(p, src, 0.05)
        assert np.array_equal(dist, old_d)
        differ = np.flatnonzero(owner != old_o)
        # each differing cell is at an exact tie: its distance from the old owner equals that from the new one
        for c in differ[:50]:
            each = [multi_source_distances(p, src[[a]], 0.05)[0][c]
                    for a in (owner[c], old_o[c])]
            assert each[0] == each[1] == dist[c], (trial, c)
            assert owner[c] < old_o[c]


def test_incremental_update_equals_a_full_run_over_random_moves() -> None:
    rng = np.random.default_rng(2026)
    for trial in range(4):
        shape = (36, 44)
        p = _random_passable(rng, shape, 0.12)
        flat = p.ravel()
        cells = np.flatnonzero(flat)
        n = 9
        src = rng.choice(cells, size=n, replace=False).astype(np.int64)
        h = 0.05
        dist, owner, _ = multi_source_distances(p, src, h)
        for move in range(60):
            new = src.copy()
            for a in np.flatnonzero(rng.random(n) < 0.3):
                kind = rng.random()
                if kind < 0.7 and new[a] >= 0:                  # a step to a neighbouring cell
                    y, x = divmod(int(new[a]), shape[1])
                    dy, dx = MOVES[rng.integers(8)]
                    if 0 <= y + dy < shape[0] and 0 <= x + dx < shape[1]:
                        new[a] = (y + dy) * shape[1] + x + dx    # passable or not (then: none)
                elif kind < 0.8:
                    new[a] = rng.choice(cells)                  # a jump (a relocalisation)
                elif kind < 0.9:
                    new[a] = -1                                 # leaves (inactive)
                else:
                    new[a] = new[rng.integers(n)]               # onto another's cell (or back from -1)
            update_sources(p, dist, owner, src, new, h, limit=(None, 0, 1 << 40)[move % 3])   # default, full, update
            src = new
            full_d, full_o, _ = multi_source_distances(p, src, h)
            assert np.array_equal(dist, full_d), (trial, move)
            assert np.array_equal(owner, full_o), (trial, move)


def _map(solid: np.ndarray, h: float = 0.1) -> WorldMap:
    ny, nx = solid.shape
    return WorldMap.from_occupancy(np.where(solid, 100, 0).astype(np.int8), width=nx, height=ny,
                                   resolution=h, origin=(0.0, 0.0))


def test_partition_incremental_equals_full_runs_with_band_cells_and_waypoints() -> None:
    rng = np.random.default_rng(8)
    solid = rng.random((50, 70)) < 0.08
    solid[25, :60] = True
    world = _map(solid)
    raster = Raster.over(world.rectangle, world.resolution)
    free, passable = free_and_passable(world, raster, 0.12)
    inc = GeodesicPartition(raster=raster, free=free, passable=passable)
    full = GeodesicPartition(raster=raster, free=free, passable=passable, incremental=False)
    cells = np.flatnonzero(passable.ravel())
    pos = raster.centres(rng.choice(cells, size=8, replace=False))
    goals = raster.centres(rng.choice(cells, size=8, replace=False))
    for step in range(40):
        active = rng.random(8) < 0.9
        a = inc.cells(pos, active=active, key="k")
        b = full.cells(pos, active=active, key="k")
        for x, y in zip((a.owner, a.distance, a.field), (b.owner, b.distance, b.field), strict=True):
            assert np.array_equal(x, y), step
        some = active & (rng.random(8) < 0.7)                 # a subset, from the kept cells of all
        e = inc.cells(pos, active=some, key="e", start_from="k")
        f = full.cells(pos, active=some)
        for x, y in zip((e.owner, e.distance, e.field), (f.owner, f.distance, f.field), strict=True):
            assert np.array_equal(x, y), step
        wa = inc.waypoints(a, pos, goals, lookahead=0.7)
        wb = full.waypoints(b, pos, goals, lookahead=0.7)
        assert np.array_equal(wa, wb), step
        pos = pos + rng.normal(0, 0.06, pos.shape)
        pos = np.where(world.is_free(pos)[:, None], pos, raster.centres(rng.choice(cells, size=8)))
        if step % 7 == 0:
            goals = raster.centres(rng.choice(cells, size=8, replace=False))
    # the returned arrays are the caller's: a later update does not change them
    keep = inc.cells(pos, key="k")
    before = keep.owner.copy()
    inc.cells(pos[::-1], key="k")
    assert np.array_equal(keep.owner, before)


def test_a_passable_cell_on_the_raster_edge_is_refused_and_the_partition_clears_the_edge() -> None:
    p = np.ones((6, 7), dtype=bool)
    with pytest.raises(ValueError, match="edge"):
        multi_source_distances(p, np.array([10]), 0.1)
    with pytest.raises(ValueError, match="edge"):
        update_sources(p, np.full(p.size, np.inf), np.full(p.size, -1), np.array([10]), np.array([11]), 0.1)
    raster = Raster(origin=(0.0, 0.0), resolution=0.1, shape=p.shape, inside=p)
    part = GeodesicPartition(raster=raster, free=p, passable=p)
    assert not part.passable[[0, -1], :].any() and not part.passable[:, [0, -1]].any()
    assert part.passable[1:-1, 1:-1].all()
    assert p.all()                           # the caller's raster is not changed
