"""Line of sight (issue 25, "Exploration"): a sensor does not see through walls.

The rule (:mod:`coverage_controller.core.visibility`): a point of the disk is seen when the segment from the
sensor to it crosses no solid cell.  Checked against shapely on seeded random maps, in both forms (the raster
mask and the polygon), then where it is used: the simulator's reports and ground truth, and the controller's
explored map and misses.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from coverage_controller.core.config import scenario_from_mapping
from coverage_controller.core.controller import CoverageController
from coverage_controller.core.detected import DetectedMap, SensorReport
from coverage_controller.core.grid import Raster
from coverage_controller.core.visibility import LineOfSight
from coverage_controller.core.walls import Walls
from coverage_controller.core.world_map import WorldMap, rasterise_obstacles
from sim_agents.plants import PLANTS, make_world, mujoco_missing
from sim_agents.world import World


def _random_map(rng: np.random.Generator, *, n: int = 48, h: float = 0.05) -> WorldMap:
    """A seeded map of ``n`` x ``n`` cells: solid boxes of random sizes and scattered solid cells."""
    occ = np.zeros((n, n), dtype=np.int8)
    for _ in range(int(rng.integers(3, 8))):
        r0, c0 = rng.integers(0, n, 2)
        hr, wc = rng.integers(1, 10, 2)
        occ[r0:r0 + hr, c0:c0 + wc] = 100
    occ[rng.random((n, n)) < 0.02] = 100
    origin = rng.uniform(-3, 3, 2)
    return WorldMap.from_occupancy(occ, width=n, height=n, resolution=h, origin=tuple(origin))


def _solid(world: WorldMap) -> shapely.Geometry:
    iy, ix = np.nonzero(~world.free)
    x0, y0 = world.origin[0] + ix * world.resolution, world.origin[1] + iy * world.resolution
    return shapely.union_all(shapely.box(x0, y0, x0 + world.resolution, y0 + world.resolution))


@pytest.mark.parametrize("seed", range(6))
def test_the_mask_is_exactly_line_of_sight_and_agrees_with_the_polygon(seed: int) -> None:
    rng = np.random.default_rng(seed)
    world = _random_map(rng)
    sight = LineOfSight(world)
    solid = _solid(world)
    shapely.prepare(solid)
    # a raster of its own (another origin and cell side than the map's), over the map
    x0, y0, x1, y1 = world.bounds
    raster = Raster.over([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float(rng.choice([0.05, 0.07, 0.2])))
    free_pts = world.centres(*np.nonzero(world.free))
    for origin in free_pts[rng.choice(len(free_pts), 4, replace=False)] + rng.uniform(-0.02, 0.02, (4, 2)):
        if not world.is_free(origin[None])[0]:
            continue
        radius = float(rng.uniform(0.6, 1.4))
        mask = sight.raster_mask(raster, origin, radius)
        gx, gy = np.meshgrid(raster.xs, raster.ys)
        centres = np.column_stack([gx.ravel(), gy.ravel()])
        within = (np.hypot(centres[:, 0] - origin[0], centres[:, 1] - origin[1]) <= radius).reshape(raster.shape)
        segs = shapely.linestrings(np.stack([np.broadcast_to(origin, centres.shape), centres], axis=1))
        # the segment runs inside a wall (longer than rounding: a centre on a cell's edge is computed a few ulps
        # from it), or it ends in a solid cell (a centre on a cell's edge is in the cell above or right of it, as
        # a raster's free cells are decided); the origins are random, so no segment runs along a wall's face
        iy, ix, on = world.cell_of(centres)
        through = shapely.length(shapely.intersection(segs, solid)) > 1e-9
        blocked = (through | ~(on & world.free[iy, ix])).reshape(raster.shape)
        assert not (mask & blocked).any(), "a visible cell has a wall on its segment to the sensor"
        assert not (within & ~blocked & ~mask).any(), "a cell in the disk with a clear segment is not visible"
        assert not (mask & ~within).any()
        # the polygon holds the same centres, but for those on its edge: on a wall's face, or between the circle
        # and the polygonised disk (16 segments a quarter: within r (1 - cos(pi / 64)) of the edge)
        poly = sight.polygon(origin, radius)
        assert poly.is_valid and poly.area > 0
        inside = shapely.contains_xy(poly, gx, gy)
        differ = np.flatnonzero((inside != mask).ravel())
        if len(differ):
            edge = shapely.distance(shapely.points(centres[differ]), shapely.boundary(poly))
            assert float(edge.max()) <= radius * (1 - np.cos(np.pi / 64)) + 1e-6
        # into a wall only by the rays' angular offset either side of a corner (slivers of ~1e-9 m)
        assert shapely.area(shapely.intersection(poly, solid)) < 1e-8, "the polygon reaches into a wall"


def test_an_open_disk_is_the_footprint_itself_and_nothing_is_seen_from_inside_a_wall() -> None:
    world = rasterise_obstacles(workspace=[[0, 0], [6, 0], [6, 4], [0, 4]],
                                obstacles=[[[4.0, 0.0], [4.2, 0.0], [4.2, 4.0], [4.0, 4.0]]], resolution=0.05)
    sight = LineOfSight(world)
    disk = shapely.Point(2.0, 2.0).buffer(1.0, quad_segs=16)
    assert sight.open_disk(np.array([[2.0, 2.0]]), 1.0)[0]
    assert shapely.equals_exact(sight.polygon(np.array([2.0, 2.0]), 1.0), disk, 0.0)
    assert sight.polygon(np.array([4.1, 2.0]), 1.0).is_empty
    raster = Raster.over([[0, 0], [6, 0], [6, 4], [0, 4]], 0.05)
    assert not sight.raster_mask(raster, np.array([4.1, 2.0]), 1.0).any()


WALL_WS = [[0, 0], [6, 0], [6, 4], [0, 4]]
#: a wall across the workspace but for a door at the top (y 3.2 .. 4)
WALL = [[3.0, 0.0], [3.2, 0.0], [3.2, 3.2], [3.0, 3.2]]


def _walls() -> Walls:
    return Walls(rasterise_obstacles(workspace=WALL_WS, obstacles=[WALL], resolution=0.05))


def test_the_simulated_sensor_does_not_see_a_target_behind_a_wall() -> None:
    walls = _walls()
    behind = [[3.4, 1.0], [4.4, 1.0], [4.4, 2.0], [3.4, 2.0]]             # 0.6 m from the agent, behind the wall
    beside = [[2.0, 0.8], [2.7, 0.8], [2.7, 1.2], [2.0, 1.2]]
    pos = np.array([[2.8, 1.5], [2.8, 1.5]])
    blind = World(targets=[behind], positions=pos, sensor_radius=1.0, max_speed=0.5, walls=walls.world)
    rep = blind.sense()[0]
    assert not rep.detected and rep.polygons == ()
    assert not blind.sensing().any() and blind.agents_per_target() == [0]
    # through walls (no map) the same agent senses it: the test tells the two apart
    seer = World(targets=[behind], positions=pos, sensor_radius=1.0, max_speed=0.5)
    assert seer.sense()[0].detected and seer.sensing().all()
    # a target on its own side is reported as before, clipped to the part in line of sight
    both = World(targets=[behind, beside], positions=pos, sensor_radius=1.0, max_speed=0.5, walls=walls.world)
    rep = both.sense()[0]
    assert rep.detected and len(rep.polygons) == 1
    got = shapely.Polygon(rep.polygons[0])
    assert got.within(shapely.Polygon(beside).buffer(1e-5)) and got.area > 0.2
    assert both.agents_per_target() == [0, 2]


@pytest.mark.parametrize("plant", PLANTS)
def test_both_plants_sense_in_line_of_sight(plant: str) -> None:
    if plant != "kinematic" and mujoco_missing() is not None:
        pytest.skip(mujoco_missing() or "")
    walls = _walls()
    world = make_world(plant, targets=[[[3.4, 1.0], [4.4, 1.0], [4.4, 2.0], [3.4, 2.0]]],
                       positions=np.array([[2.8, 1.5]]), sensor_radius=1.0, max_speed=0.5, walls=walls.world)
    assert not world.sense()[0].detected and not world.sensing().any()


def test_a_target_seen_through_a_door_is_only_its_part_in_line_of_sight() -> None:
    walls = _walls()
    target = [[3.4, 2.6], [4.2, 2.6], [4.2, 3.8], [3.4, 3.8]]              # behind the wall's top, by the door
    world = World(targets=[target], positions=np.array([[2.6, 3.5]]), sensor_radius=1.2, max_speed=0.5,
                  walls=walls.world)
    rep = world.sense()[0]
    assert rep.detected
    got = shapely.union_all([shapely.Polygon(p) for p in rep.polygons])
    seen = walls.sight.polygon(np.array([2.6, 3.5]), 1.2)
    whole = shapely.Point(2.6, 3.5).buffer(1.2, quad_segs=16).intersection(shapely.Polygon(target))
    assert 0 < got.area < 0.9 * whole.area
    assert got.difference(seen.buffer(1e-5)).area < 1e-9


def test_a_cell_behind_a_wall_is_neither_explored_nor_a_miss() -> None:
    walls = _walls()
    fine = walls.free_raster(Raster.over(WALL_WS, 0.05))
    coarse = walls.free_raster(Raster.over(WALL_WS, 0.2))
    origin = (2.7, 1.5)
    claimed = np.array([[3.3, 1.0], [4.0, 1.0], [4.0, 2.0], [3.3, 2.0]])  # detected earlier, from the other side
    maps = {}
    for name, sight in (("walls", walls.sight), ("through", None)):
        m = DetectedMap(fine, coarse, sight=sight)
        m.update(SensorReport(agent=1, origin=(3.9, 1.5), radius=1.0, detected=True, polygons=(claimed,)))
        before = m.detected.copy()
        m.update(SensorReport(agent=0, origin=origin, radius=1.0, detected=False))
        maps[name] = (m, before)
    m, before = maps["walls"]
    assert before.any() and np.array_equal(m.detected, before), "a cell behind the wall was taken as a miss"
    # from agent 0's report alone: nothing right of the wall is explored
    alone = DetectedMap(fine, coarse, sight=walls.sight)
    alone.update(SensorReport(agent=0, origin=origin, radius=1.0, detected=False))
    pts = coarse.centres(np.flatnonzero(alone.explored.ravel()))
    assert len(pts) > 30 and pts[:, 0].max() < 3.0
    # through the wall (no sight) the same reports clear the claim and explore behind it
    m, before = maps["through"]
    assert m.detected.sum() < 0.8 * before.sum()
    through = DetectedMap(fine, coarse)
    through.update(SensorReport(agent=0, origin=origin, radius=1.0, detected=False))
    assert through.coarse.centres(np.flatnonzero(through.explored.ravel()))[:, 0].max() > 3.2
    # a free cell never seen stays unexplored: the explored space is only what was in line of sight
    assert alone.unexplored_area() > through.unexplored_area()



def test_a_free_cell_no_robot_can_see_is_not_space_to_explore() -> None:
    # a room with an L-shaped slot in its top wall, 0.1 m wide: too narrow for a robot, and its far leg round
    # the corner is seen from nowhere a robot can be
    ws = [[0, 0], [4, 0], [4, 3.2], [0, 3.2]]
    walls_l = [[[0.0, 2.0], [1.9, 2.0], [1.9, 3.2], [0.0, 3.2]],            # the wall left of the slot
               [[2.0, 2.0], [4.0, 2.0], [4.0, 2.9], [2.0, 2.9]],            # right of it, under the leg
               [[1.9, 3.0], [4.0, 3.0], [4.0, 3.2], [1.9, 3.2]]]            # over the leg
    walls = Walls(rasterise_obstacles(workspace=ws, obstacles=walls_l, resolution=0.05))
    fine = walls.free_raster(Raster.over(ws, 0.05))
    coarse = walls.free_raster(Raster.over(ws, 0.1))
    seeable = walls.seeable_raster(coarse, radius=1.0, viewpoints=walls.partition(fine))
    pts = coarse.centres(np.flatnonzero((coarse.inside & ~seeable.inside).ravel()))
    # dropped: the slot's far leg (x 2.0 .. 4.0), round its corner, and the top of its first leg (a robot
    # stays 0.2 m below the wall, more than the sensor's 1 m from it); nothing of the room
    assert len(pts) and np.all(pts[:, 1] > 2.0), pts
    leg = coarse.centres(np.flatnonzero(coarse.inside.ravel()))
    leg = leg[(leg[:, 0] > 2.1) & (leg[:, 1] > 2.9)]
    assert len(leg) >= 15 and not seeable.inside.ravel()[coarse.index_of(leg)].any()
    room = coarse.centres(np.flatnonzero(seeable.inside.ravel()))
    assert (room[:, 1] < 2.0).sum() == (coarse.centres(np.flatnonzero(coarse.inside.ravel()))[:, 1] < 2.0).sum()
    # the controller explores only what can be seen: its coarse raster is the seeable one
    sc = scenario_from_mapping({"name": "slot", "workspace": ws, "obstacles": walls_l,
                                "targets": [[[3.0, 0.5], [3.5, 0.5], [3.5, 1.0], [3.0, 1.0]]],
                                "agents": {"positions": [[0.5, 0.5], [1.2, 0.5]], "sensor_radius": 1.0,
                                           "max_speed": 0.5}, "controller": {"d_min": 0.5}})
    ctl = CoverageController(sc.controller, walls=Walls(walls.world, sc.map_settings))
    free = walls.free_raster(Raster.over(ws, sc.controller.exploration.resolution))
    expected = walls.seeable_raster(free, radius=1.0, viewpoints=walls.partition(fine))
    assert np.array_equal(ctl.coarse.inside, expected.inside)
    assert ctl.coarse.inside.sum() < free.inside.sum()
