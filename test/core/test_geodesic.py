"""The geodesic partition: each free cell to the agent with the shortest free path; never through a wall."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from coverage_controller.core.geodesic import GeodesicPartition, free_and_passable
from coverage_controller.core.grid import Raster
from coverage_controller.core.world_map import WorldMap


def _map(solid: np.ndarray, h: float = 0.1) -> WorldMap:
    ny, nx = solid.shape
    return WorldMap.from_occupancy(np.where(solid, 100, 0).astype(np.int8), width=nx, height=ny,
                                   resolution=h, origin=(0.0, 0.0))


def _reference_graph(passable: np.ndarray, h: float) -> tuple[sp.csr_matrix, np.ndarray]:
    """The 8-neighbour graph without corner cutting, built independently of the kernel: (P, P), cells (P,)."""
    ny, nx = passable.shape
    cells = np.flatnonzero(passable.ravel())
    pos = {int(c): k for k, c in enumerate(cells)}
    rows, cols, vals = [], [], []
    for c in cells:
        y, x = divmod(int(c), nx)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                yy, xx = y + dy, x + dx
                if (dy, dx) == (0, 0) or not (0 <= yy < ny and 0 <= xx < nx) or not passable[yy, xx]:
                    continue
                if dy and dx and not (passable[y, xx] and passable[yy, x]):
                    continue
                rows.append(pos[int(c)])
                cols.append(pos[yy * nx + xx])
                vals.append(h * math.hypot(dy, dx))
    return sp.csr_matrix((vals, (rows, cols)), shape=(len(cells), len(cells))), cells


def _two_rooms() -> WorldMap:
    """6 m x 3 m, a wall at x = 3 m with a door in its top 0.8 m."""
    solid = np.zeros((30, 60), dtype=bool)
    solid[:22, 30] = True
    return _map(solid)


def _partition(world: WorldMap, clearance: float = 0.0) -> GeodesicPartition:
    raster = Raster.over(world.rectangle, world.resolution)
    free, passable = free_and_passable(world, raster, clearance)
    return GeodesicPartition(raster=raster, free=free, passable=passable)


def test_a_cell_never_reaches_through_a_wall() -> None:
    g = _partition(_two_rooms())
    # A deep in the left room, B just right of the wall, at the bottom
    sites = np.array([[0.5, 0.5], [3.3, 0.5]])
    parts = g.cells(sites)
    owner = parts.owner.reshape(g.raster.shape)
    # the left room's cells next to the wall are A's, though B is 0.3 m from them through the wall
    assert np.all(owner[:12, 25:30] == 0)
    # the Euclidean Voronoi would give them to B
    pts = g.raster.centres(np.ravel_multi_index((np.arange(12), np.full(12, 29)), g.raster.shape))
    assert np.all(np.linalg.norm(pts - sites[1], axis=1) < np.linalg.norm(pts - sites[0], axis=1))
    assert np.all(owner[:, 30][:22] == -1)                  # the wall is nobody's


def test_matches_one_dijkstra_per_agent_and_each_cell_is_connected() -> None:
    rng = np.random.default_rng(5)
    for trial in range(5):
        solid = rng.random((40, 50)) < 0.25
        world = _map(solid)
        g = _partition(world)
        free_cells = np.flatnonzero(g.passable.ravel())
        sites = g.raster.centres(rng.choice(free_cells, size=6, replace=False))
        parts = g.cells(sites)
        graph, cells = _reference_graph(g.passable, world.resolution)
        assert np.array_equal(cells, free_cells)
        src = np.searchsorted(cells, g.source_cells(sites))
        each = dijkstra(graph, directed=True, indices=src)              # (6, P)
        best = each.min(axis=0)
        got = parts.distance[free_cells]
        np.testing.assert_allclose(got, best, rtol=0, atol=1e-9)
        own = parts.owner[free_cells]
        reach = np.isfinite(best)
        # the owner's own distance is the least (ties may go either way)
        np.testing.assert_allclose(each[own[reach], np.flatnonzero(reach)], best[reach], atol=1e-9)
        assert np.all(own[~reach] == -1)
        # every agent's cell is one connected piece of the free space, holding the agent
        for a in range(6):
            sub = np.flatnonzero(own == a)
            n_comp, _ = connected_components(graph[sub][:, sub], directed=False)
            assert n_comp == 1, (trial, a)
            assert src[a] in sub
        # a geodesic distance is never shorter than the straight line
        pts = g.raster.centres(free_cells[reach])
        straight = np.linalg.norm(pts - sites[own[reach]], axis=1)
        assert np.all(got[reach] >= straight - 1e-9)


def test_no_corner_cutting_and_unreachable_rooms() -> None:
    solid = np.zeros((10, 10), dtype=bool)
    solid[5, :] = True                                     # a full wall: the top is closed off
    solid[4, 5] = False
    g = _partition(_map(solid, 0.2))
    parts = g.cells(np.array([[0.3, 0.3]]))
    owner = parts.owner.reshape(10, 10)
    assert np.all(owner[:5] == 0) and np.all(owner[6:] == -1) and np.all(owner[5] == -1)
    # two solid cells touching at a corner: no diagonal step between them
    solid = np.zeros((2, 2), dtype=bool)
    solid[0, 1] = solid[1, 0] = True
    g2 = _partition(_map(solid, 0.2))
    parts = g2.cells(np.array([[0.1, 0.1]]))
    assert parts.owner.reshape(2, 2)[1, 1] == -1


def test_clearance_band_cells_go_to_the_nearest_passable_cells_owner() -> None:
    world = _two_rooms()
    g = _partition(world, clearance=0.25)
    assert g.n_passable < int(g.free.sum())
    parts = g.cells(np.array([[0.8, 0.8], [5.0, 2.0]]))
    owner = parts.owner.reshape(g.raster.shape)
    band = g.free & ~g.passable
    assert np.all(owner[band] >= 0)
    assert np.all(owner[:20, :30][g.free[:20, :30]] == 0)


def test_waypoints_follow_the_path_through_the_door() -> None:
    world = _two_rooms()
    g = _partition(world, clearance=0.2)
    sites = np.array([[1.0, 0.5]])
    parts = g.cells(sites)
    goal = np.array([[5.0, 0.5]])                          # behind the wall: the way is up through the door
    w = g.waypoints(parts, sites, goal, lookahead=1.0)
    assert w[0, 1] > 0.5 + 0.3                              # it heads up towards the door, not into the wall
    step = np.linalg.norm(w[0] - sites[0])
    assert step <= 1.0 + 1e-9
    near = np.array([[1.5, 0.5]])
    np.testing.assert_array_equal(g.waypoints(parts, sites, near, lookahead=1.0), near)
    # following the waypoints gets there without entering a solid cell
    p = sites.copy()
    for _ in range(200):
        parts = g.cells(p)
        w = g.waypoints(parts, p, goal, lookahead=0.5)
        d = w - p
        p = p + d * min(1.0, 0.1 / max(float(np.linalg.norm(d)), 1e-12))
        assert world.is_free(p).all()
        assert world.clearance_at(p)[0] >= 0.2 - 0.1 * math.sqrt(2)
    assert np.linalg.norm(p - goal) < 0.2


def test_a_goal_in_another_agents_cell_is_reached_by_a_free_path_of_its_own() -> None:
    world = _two_rooms()
    g = _partition(world, clearance=0.2)
    sites = np.array([[1.0, 0.5], [5.0, 1.5]])
    parts = g.cells(sites)
    goal = np.array([[4.0, 0.5], [5.0, 1.5]])              # agent 0's goal: in agent 1's room, behind the wall
    assert parts.owner[g.raster.index_of(goal[:1])][0] == 1
    w = g.waypoints(parts, sites, goal, lookahead=1.0)
    # up towards the door, about the look-ahead away (a descent of the field: a free path, not the shortest)
    assert w[0, 1] > 0.5 + 0.3 and np.linalg.norm(w[0] - sites[0]) <= 1.0 + 3 * world.resolution
    np.testing.assert_array_equal(w[1], goal[1])
    again = g.waypoints(parts, sites, goal, lookahead=1.0)  # the goal's field is kept: the same answer
    np.testing.assert_array_equal(again, w)


@pytest.mark.parametrize("shape", [(3, 4)])
def test_world_map_distances(shape: tuple[int, int]) -> None:
    solid = np.zeros(shape, dtype=bool)
    solid[1, 1] = True
    w = _map(solid, 1.0)
    # the outside is solid: a corner cell's centre is 1 from the outside's centres
    assert w.distance_field[0, 3] == pytest.approx(1.0)
    assert w.distance_field[1, 1] == 0.0
    # exact distance to the solid square at (1, 1) and to the map's edge
    assert w.clearance_at(np.array([[2.5, 1.5]]))[0] == pytest.approx(0.5)
    assert w.clearance_at(np.array([[0.5, 0.5]]))[0] == pytest.approx(0.5)
    assert w.clearance_at(np.array([[1.5, 1.5]]))[0] == 0.0
    assert np.all(w.clearance <= w.distance_field)
    a, b = w.boundary_segments()
    # the map's outline (4 sides) plus the square's four sides, merged into maximal runs
    lengths = np.linalg.norm(b - a, axis=1)
    assert lengths.sum() == pytest.approx(2 * (shape[0] + shape[1]) + 4)
    # a free point's distance to the obstacle set is its distance to the nearest boundary segment
    rng = np.random.default_rng(0)
    pts = rng.uniform([0, 0], [shape[1], shape[0]], size=(200, 2))
    pts = pts[w.is_free(pts)]
    ab = b - a
    t = np.clip(((pts[:, None, :] - a[None]) * ab[None]).sum(-1) / (ab * ab).sum(-1), 0, 1)
    near = a[None] + t[..., None] * ab[None]
    seg = np.linalg.norm(pts[:, None, :] - near, axis=2).min(axis=1)
    np.testing.assert_allclose(seg, w.clearance_at(pts), atol=1e-12)
