"""The map as a ROS input: the map parameters, the ``map`` topic (a newer map replaces the old one, a bad one
is refused and the old one kept), and the controller's re-publication of a file's map, in one process."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from coverage_controller.core.errors import ConfigError
from coverage_controller.core.walls import Walls
from coverage_controller.core.world_map import MapSettings, WorldMap
from coverage_controller.interface.frames import time_message
from coverage_controller.interface.map_io import (
    map_to_occupancy_grid,
    occupancy_grid_to_map,
    scenario_world,
    with_map_file,
)
from coverage_controller.interface.map_source import (
    MAP_QOS,
    MapSource,
    MapTracker,
    change_line,
    map_defaults,
    map_settings_of,
)
from coverage_controller.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]
LAB = ROOT / "coverage_controller" / "scenarios" / "maps" / "lab.yaml"


def _room(*, wall_at: int | None = None, resolution: float = 0.1) -> WorldMap:
    """A 20 x 10 room with a border wall, and a wall column at ``wall_at``."""
    occ = np.zeros((10, 20), dtype=np.int8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = 100
    if wall_at is not None:
        occ[2:8, wall_at] = 100
    return WorldMap.from_occupancy(occ, width=20, height=10, resolution=resolution, origin=(0.0, 0.0))


def _msg(world: WorldMap, frame: str = "world") -> OccupancyGrid:
    return map_to_occupancy_grid(world, stamp=time_message(1.0), frame_id=frame)


def test_a_different_map_is_taken_and_its_change_counted_the_same_one_changes_nothing() -> None:
    tracker = MapTracker(settings=MapSettings(), world_frame="world", world=_room())
    world, line = tracker.offer(_msg(_room()))
    assert world is None and line == "" and tracker.taken == 0
    world, line = tracker.offer(_msg(_room(wall_at=10)))
    assert world is not None and tracker.world is world and tracker.taken == 1
    assert line == "map from 'map': 20 x 10 cells at 0.1 m, 138 free; 6 cells changed (6 free <-> solid)"
    world, line = tracker.offer(_msg(_room(resolution=0.05)))
    assert world is not None and "replaces a 20 x 10 map at 0.1 m (every cell changed)" in line


@pytest.mark.parametrize("change, words", [
    (lambda m: setattr(m.header, "frame_id", "map"), "frame_id 'map' is not the world frame 'world'"),
    (lambda m: setattr(m.info, "resolution", 0.0), "resolution must be a positive finite number"),
    (lambda m: setattr(m.info.origin.position, "x", float("nan")), "origin must be two finite numbers"),
    (lambda m: setattr(m, "data", [100] * len(m.data)), "no free cell"),
    (lambda m: setattr(m.info, "width", 7), "values for 7 x 10 cells"),
])
def test_a_bad_map_is_refused_in_one_line_and_the_old_one_kept(change, words: str) -> None:
    old = _room()
    tracker = MapTracker(settings=MapSettings(), world_frame="world", world=old)
    msg = _msg(_room(wall_at=5))
    change(msg)
    world, line = tracker.offer(msg)
    assert world is None and words in line and "\n" not in line and line.endswith("the map in use is kept")
    assert tracker.world is old and tracker.refused == 1


def test_unknown_cells_follow_the_settings() -> None:
    occ = np.zeros((10, 20), dtype=np.int8)
    occ[3:6, 3:6] = -1
    msg = _msg(WorldMap.from_occupancy(occ, width=20, height=10, resolution=0.1, origin=(0.0, 0.0)))
    blocked, _ = MapTracker(settings=MapSettings(), world_frame="world").offer(msg)
    free, _ = MapTracker(settings=MapSettings(unknown_free=True), world_frame="world").offer(msg)
    assert blocked is not None and free is not None
    assert int(blocked.free.sum()) == 191 and int(free.free.sum()) == 200


def test_the_map_parameters_default_to_the_scenario_and_name_a_bad_value() -> None:
    sc = load_scenario("lab_map")
    values = {"map": "", **map_defaults(sc)}
    assert map_settings_of(values, sc.map_settings) == sc.map_settings
    assert map_settings_of({**values, "map_unknown_free": True}, sc.map_settings).unknown_free
    with pytest.raises(ConfigError, match=r"^map_obstacle_margin: must be a positive finite number"):
        map_settings_of({**values, "map_obstacle_margin": -1.0}, sc.map_settings)
    with pytest.raises(ConfigError, match=r"^map_free_max: must be an integer in 0\.\.100"):
        map_settings_of({**values, "map_free_max": 101}, sc.map_settings)


def test_a_map_file_replaces_the_scenario_walls() -> None:
    office = load_scenario("office_rooms")
    assert office.obstacles and scenario_world(office) is not None
    with_lab = with_map_file(office, LAB)
    assert with_lab.map_file == str(LAB) and with_lab.obstacles == ()
    assert scenario_world(with_lab).shape == (140, 180)
    assert with_map_file(office, "") is office
    assert scenario_world(load_scenario("paper_two_areas")) is None


def test_a_map_through_its_message_is_the_map_read_from_the_file() -> None:
    """The resolution is a float32 in the message: both maps take the shortest decimal it holds, so the bag's
    map is the file's, cell for cell and to the last bit of its resolution."""
    world = scenario_world(load_scenario("lab_map"))
    msg = _msg(world)
    assert msg.info.resolution == np.float32(0.05)
    back = occupancy_grid_to_map(msg)
    assert back.resolution == world.resolution == 0.05
    assert np.array_equal(back.occupancy, world.occupancy) and np.array_equal(back.origin, world.origin)
    assert change_line(world, back, source="x").endswith("0 cells changed (0 free <-> solid)")


def _spin(executor: SingleThreadedExecutor, cond, limit_s: float = 10.0) -> bool:
    import time
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
        if cond():
            return True
    return False


def test_map_source_republishes_a_files_map_and_takes_a_newer_one_from_the_topic(ctx) -> None:
    sc = load_scenario("lab_map")
    node = Node("controller", context=ctx, parameter_overrides=[Parameter("map", value=str(LAB))])
    taken: list[Walls] = []
    source = MapSource(node, replace(sc, map_file=""), world_frame="world", apply=taken.append, publish=True)
    assert len(taken) == 1 and taken[0].world.shape == (140, 180) and source.publisher is not None
    other = Node("map_server", context=ctx)
    got: list[OccupancyGrid] = []
    # a late subscriber, transient local as map_server's readers: it still gets the file's map
    other.create_subscription(OccupancyGrid, "map", got.append, MAP_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(other)
    assert _spin(executor, lambda: bool(got)), "the file's map was not re-published"
    assert occupancy_grid_to_map(got[0]).shape == (140, 180)
    # its own map coming back changes nothing
    _spin(executor, lambda: False, limit_s=0.3)
    assert len(taken) == 1
    # a bad map from another node: refused, the old one kept
    pub = other.create_publisher(OccupancyGrid, "map", MAP_QOS)
    bad = _msg(source.world)
    bad.info.resolution = 0.0
    pub.publish(bad)
    assert _spin(executor, lambda: source.tracker.refused == 1)
    assert len(taken) == 1 and source.world.shape == (140, 180)
    # a newer map (a door closed): taken, handed on, and the controller stops offering the old one
    occ = source.world.occupancy.copy()
    occ[40:60, 60:62] = 100
    newer = WorldMap.from_occupancy(occ, width=180, height=140, resolution=0.05, origin=(-1.0, -0.5))
    pub.publish(_msg(newer))
    assert _spin(executor, lambda: len(taken) == 2)
    assert np.array_equal(taken[1].world.occupancy, occ) and source.publisher is None
    executor.shutdown()
    other.destroy_node()
    node.destroy_node()


def test_map_source_without_a_map_waits_for_the_topic(ctx) -> None:
    node = Node("sim_agents", context=ctx)
    taken: list[Walls] = []
    source = MapSource(node, load_scenario("paper_two_areas"), world_frame="world", apply=taken.append)
    assert source.world is None and not taken and source.publisher is None
    node.destroy_node()


def test_a_map_file_that_does_not_load_stops_the_node_in_one_line(ctx, tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text("image: absent.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                                     "occupied_thresh: 0.65\nfree_thresh: 0.25\n")
    node = Node("controller", context=ctx, parameter_overrides=[Parameter("map", value=str(tmp_path / "m.yaml"))])
    with pytest.raises(ConfigError) as info:
        MapSource(node, load_scenario("paper_two_areas"), world_frame="world", apply=print)
    assert str(info.value).startswith("map: ") and "no such file" in str(info.value)
    assert "\n" not in str(info.value)
    node.destroy_node()
