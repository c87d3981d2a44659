"""CoverageController.set_walls: a map taken while the team runs (the ``map`` topic's newer map).

Taken before anything was sensed it is the controller built with it (so a node that loads its map at
start-up and ``covctl check`` agree with a headless run); taken later it keeps what was sensed where the
new map is free, drops it in the new walls, and the CBF keeps off the new walls.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from coverage_controller.core.controller import CoverageController
from coverage_controller.core.detected import SensorReport
from coverage_controller.core.walls import Walls
from coverage_controller.core.world_map import WorldMap
from coverage_controller.interface.map_io import scenario_world
from coverage_controller.scenarios import load_scenario


def _lab() -> tuple[object, Walls]:
    sc = load_scenario("lab_map")
    world = scenario_world(sc)
    assert world is not None
    return sc, Walls(world, sc.map_settings)


def _reports(pos: np.ndarray, r: float, target: np.ndarray | None = None) -> list[SensorReport]:
    out = []
    for i, p in enumerate(pos):
        hit = target is not None and i == 0
        out.append(SensorReport(agent=i, origin=(float(p[0]), float(p[1])), radius=r, detected=hit,
                                polygons=(target,) if hit else ()))
    return out


def test_walls_taken_before_anything_was_sensed_are_the_walls_it_was_built_with() -> None:
    sc, walls = _lab()
    built = CoverageController(sc.controller, walls=walls)
    later = CoverageController(sc.controller)
    later.set_walls(walls)
    pos = np.array(sc.agents.positions, dtype=float)
    r = sc.agents.sensor_radius
    for k in range(12):
        reps = _reports(pos, r)
        u_a, d_a = built.step(pos, reps, t=0.05 * k)
        u_b, d_b = later.step(pos, reps, t=0.05 * k)
        assert np.array_equal(u_a, u_b) and np.array_equal(d_a.goal, d_b.goal)
        pos = pos + 0.05 * u_a


def test_a_newer_map_keeps_what_was_sensed_where_it_is_free_and_the_cbf_keeps_off_its_walls() -> None:
    sc, walls = _lab()
    ctl = CoverageController(sc.controller, walls=walls)
    target = np.array([[1.8, 1.6], [2.6, 1.6], [2.6, 2.4], [1.8, 2.4]])
    pos = np.array(sc.agents.positions, dtype=float)
    pos[0] = (2.2, 2.0)
    ctl.step(pos, _reports(pos, sc.agents.sensor_radius, target), t=0.0)
    det_before = ctl.map.detected.copy()
    explored_before = ctl.map.explored.copy()
    assert det_before.sum() > 100 and explored_before.sum() > 0
    # a new wall across the left half of the sensed target (a shelf moved in)
    occ = walls.world.occupancy.copy()
    w = walls.world
    iy = ((np.array([1.5, 2.5]) - w.origin[1]) / w.resolution).astype(int)
    ix = ((np.array([1.6, 2.2]) - w.origin[0]) / w.resolution).astype(int)
    occ[iy[0]:iy[1], ix[0]:ix[1]] = 100
    newer = WorldMap.from_occupancy(occ, width=w.shape[1], height=w.shape[0], resolution=w.resolution,
                                    origin=w.origin)
    ctl.set_walls(Walls(newer, sc.map_settings))
    det = ctl.map.detected
    assert not det[~ctl.fine.inside].any()                       # nothing sensed lies in a wall
    kept = det_before & ctl.fine.inside
    assert np.array_equal(det, kept) and 0 < det.sum() < det_before.sum()
    assert np.array_equal(ctl.map.explored, explored_before & ctl.coarse.inside)
    # the CBF's obstacle rows are the new map's: an agent beside the new wall gets its row
    assert ctl.cbf.obstacles is ctl.walls.barrier and ctl.walls.world is newer
    assert ctl.walls.barrier is not walls.barrier


def test_no_map_again_is_the_workspace_alone() -> None:
    sc, walls = _lab()
    ctl = CoverageController(sc.controller, walls=walls)
    ctl.set_walls(None)
    plain = CoverageController(replace(sc.controller))
    assert ctl.walls is None and np.array_equal(ctl.fine.inside, plain.fine.inside)
    assert ctl.cbf.obstacles is None
