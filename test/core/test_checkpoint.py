"""The detected and explored maps in a file: written atomically, read back exactly, refused when not this map's."""

import numpy as np
import pytest

from coverage_controller.core.checkpoint import load_maps, save_maps
from coverage_controller.core.detected import DetectedMap, SensorReport
from coverage_controller.core.errors import StateError
from coverage_controller.core.grid import Raster
from coverage_controller.core.loop import ControlLoop
from coverage_controller.scenarios import load_scenario
from sim_agents.world import World

WS = [[0, 0], [10, 0], [10, 10], [0, 10]]


def _map(ws=WS) -> DetectedMap:
    return DetectedMap(Raster.over(ws, 0.05), Raster.over(ws, 0.25))


def test_a_map_comes_back_exactly_and_the_file_is_replaced_whole(tmp_path) -> None:
    m = _map()
    ring = np.array([[4.0, 4.0], [5.0, 4.0], [5.0, 5.0], [4.0, 5.0]])
    m.update_many([SensorReport(agent=0, origin=(4.5, 4.5), radius=1.0, detected=True, polygons=(ring,)),
                   SensorReport(agent=1, origin=(8.0, 8.0), radius=1.0, detected=False)])
    path = tmp_path / "state.npz"
    save_maps(path, m, t=12.5, scenario="s")
    save_maps(path, m, t=13.0, scenario="s")             # over the old one
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.npz"]      # no temporary file left
    back = _map()
    assert load_maps(path, back, scenario="s").t == 13.0
    np.testing.assert_array_equal(back.detected, m.detected)
    np.testing.assert_array_equal(back.explored, m.explored)
    assert back.detected.any() and back.unexplored_area() == m.unexplored_area()


def test_a_checkpoint_of_another_map_or_no_checkpoint_is_refused_in_one_line(tmp_path) -> None:
    path = tmp_path / "state.npz"
    save_maps(path, _map(), t=1.0, scenario="a")
    with pytest.raises(StateError, match="not this controller's"):
        load_maps(path, _map([[0, 0], [12, 0], [12, 10], [0, 10]]))
    with pytest.raises(StateError, match="of scenario 'a', not 'b'"):
        load_maps(path, _map(), scenario="b")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(StateError, match="not a controller checkpoint"):
        load_maps(tmp_path / "junk.npz", _map())
    with pytest.raises(FileNotFoundError):
        load_maps(tmp_path / "none.npz", _map())


def test_seats_come_back_for_the_same_agents_only(tmp_path) -> None:
    m = _map()
    path = tmp_path / "state.npz"
    seats = np.array([-1, 17, 40_000 - 1])
    save_maps(path, m, t=2.0, seats=seats, agents=["a", "b", "c"])
    np.testing.assert_array_equal(load_maps(path, _map(), agents=["a", "b", "c"]).seats, seats)
    assert load_maps(path, _map(), agents=["a", "c", "b"]).seats is None      # other agents, or another order
    assert load_maps(path, _map()).seats is None
    save_maps(path, m, t=2.0)                                                  # a checkpoint without seats
    assert load_maps(path, _map(), agents=["a", "b", "c"]).seats is None
    save_maps(path, m, t=2.0, seats=np.array([0, 40_000]), agents=["a", "b"])    # a cell this map has not
    with pytest.raises(StateError, match="seats are not cells of this map"):
        load_maps(path, _map(), agents=["a", "b"])


def _run_to(loop: ControlLoop, world: World, t_end: float) -> float:
    """The headless loop (poses, reports, step, drive) from the world's time to ``t_end``; returns the time."""
    period = loop.config.period
    t = world.t
    while t < t_end - 1e-9:
        for i, p in enumerate(world.measured_positions()):
            loop.pose_at(i, (p[0], p[1], 0.0), t)
        for rep in world.sense():
            loop.report(rep.agent, rep, int(round(t * 1e9)))
        world.drive(loop.step(t).velocities, period)
        t = world.t
    return t


def test_a_controller_resumed_with_its_seats_allocates_as_the_one_that_ran_on(tmp_path) -> None:
    """18 s into paper_three_areas, a controller restarted from the checkpoint of the one that ran on seats
    every agent as that one does: the seats are the allocation's memory.  Without them (measured, the maps
    alone) the restart allocated afresh: quotas [5, 5, 4] and agent 8, which held a target, sent exploring,
    against [5, 5, 5]."""
    sc = load_scenario("paper_three_areas")
    names = list(sc.agents.names)

    def world() -> World:
        return World(targets=sc.targets, positions=np.array(sc.agents.positions), sensor_radius=sc.agents.sensor_radius,
                     max_speed=sc.agents.max_speed, seed=sc.simulation.seed, position_noise=0.0)

    ran_on, w = ControlLoop(sc.controller), world()
    t = _run_to(ran_on, w, 18.0)
    path = tmp_path / "state.npz"
    save_maps(path, ran_on.controller.map, t=t, scenario=sc.name, seats=ran_on.controller.seats, agents=names)
    restarted = ControlLoop(sc.controller)
    resumed = load_maps(path, restarted.controller.map, scenario=sc.name, agents=names)
    assert resumed.seats is not None and np.count_nonzero(resumed.seats >= 0) >= 14
    restarted.controller.restore_seats(resumed.seats)
    positions, reports = w.measured_positions(), w.sense()
    for loop in (ran_on, restarted):
        for i, p in enumerate(positions):
            loop.pose_at(i, (p[0], p[1], 0.0), t)
        for rep in reports:
            loop.report(rep.agent, rep, int(round(t * 1e9)))
    a, b = ran_on.step(t).diagnostics, restarted.step(t).diagnostics
    assert a is not None and b is not None
    np.testing.assert_array_equal(b.assignment, a.assignment)
    np.testing.assert_array_equal(b.quotas, a.quotas)
