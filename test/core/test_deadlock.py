"""Narrow passages (core/deadlock.py): robots meeting head-on in a door or an aisle stand for good without the
rule (the CBF deadlock), and reach the other side with it; d_min and the obstacle margin hold throughout.

The scenes are built here: a room 8 x 4 m split by a wall with a door 2 d_min wide (1 m), or by two blocks
leaving an aisle 1 m wide and 3 m long; agents on both sides, each with a fixed goal on the other side,
steered by the controller's own free-path waypoints (``GeodesicPartition.waypoints``) through
``CoverageController.step``'s ``nominal``: the rule acts on the nominal command inside the controller,
before the CBF-QP, as in a run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coverage_controller.core.config import ControllerConfig, ccw, scenario_from_mapping
from coverage_controller.core.controller import CoverageController
from coverage_controller.core.deadlock import DeadlockConfig, DeadlockResolver
from coverage_controller.core.detected import SensorReport
from coverage_controller.core.errors import ScenarioError
from coverage_controller.core.walls import Walls
from coverage_controller.core.world_map import MapSettings, rasterise_obstacles

T = 0.05
D_MIN = 0.5
WORKSPACE = [[0, 0], [8, 0], [8, 4], [0, 4]]
#: a wall at x 3.9..4.1 with a door at y 1.5..2.5 (2 d_min), or an aisle x 2.5..5.5, y 1.5..2.5
SCENES = {
    "door": [[[3.9, 0], [4.1, 0], [4.1, 1.5], [3.9, 1.5]], [[3.9, 2.5], [4.1, 2.5], [4.1, 4], [3.9, 4]]],
    "aisle": [[[2.5, 0], [5.5, 0], [5.5, 1.5], [2.5, 1.5]], [[2.5, 2.5], [5.5, 2.5], [5.5, 4], [2.5, 4]]],
}
LEFT = [[1.8, 2.0], [1.0, 2.0], [1.8, 1.2], [1.8, 2.8]]
RIGHT = [[6.2, 2.0], [7.0, 2.0], [6.2, 2.8], [6.2, 1.2]]


def _goals(k: int, x: float) -> list[list[float]]:
    """A queue of goals on the passage's axis, 0.7 m apart from ``x`` inwards."""
    return [[x - 0.7 * i if x > 4 else x + 0.7 * i, 2.0] for i in range(k)]


def passage_run(scene: str, left: int, right: int, *, steps: int, rule: bool = True, sensing: bool = False,
                **settings: float) -> tuple[np.ndarray, np.ndarray, Walls, CoverageController]:
    """Agents ``left`` and ``right`` of the passage, each heading for the other side: positions (steps + 1, N, 2).

    ``sensing``: every agent reports a detection every step (nothing claimed: rho only)."""
    world = rasterise_obstacles(workspace=WORKSPACE, obstacles=SCENES[scene], resolution=0.05)
    walls = Walls(world, MapSettings(deadlock=DeadlockConfig(enabled=rule, **settings)))
    pos = np.array(LEFT[:left] + RIGHT[:right], dtype=float)
    goals = np.array(_goals(left, 7.0) + _goals(right, 1.0), dtype=float)
    ctl = CoverageController(ControllerConfig(workspace=ccw(WORKSPACE), n_agents=len(pos), d_min=D_MIN), walls=walls)
    geo = walls.partition(ctl.fine)
    hist = [pos.copy()]
    for k in range(steps):
        reports = [SensorReport(agent=i, origin=(float(pos[i, 0]), float(pos[i, 1])), radius=ctl.config.sensor_radius,
                                detected=True) for i in range(len(pos)) if sensing]
        waypoints = geo.waypoints(geo.cells(pos), pos, goals, lookahead=walls.settings.lookahead)
        u, _ = ctl.step(pos, reports, k * T, nominal=-(pos - waypoints))
        pos = pos + T * u
        hist.append(pos.copy())
    return np.asarray(hist), goals, walls, ctl


def _safe(hist: np.ndarray, walls: Walls) -> None:
    """d_min between every pair and the obstacle margin at every sample (and halfway between samples)."""
    n = hist.shape[1]
    i, j = np.triu_indices(n, 1)
    assert np.linalg.norm(hist[:, i] - hist[:, j], axis=2).min() >= D_MIN
    mid = 0.5 * (hist[1:] + hist[:-1])
    clear = walls.world.clearance_at(np.concatenate([hist, mid]).reshape(-1, 2))
    assert clear.min() >= walls.settings.obstacle_margin - 1e-6


def _on_goal_side(pos: np.ndarray, left: int) -> np.ndarray:
    return np.concatenate([pos[:left, 0] > 5.6, pos[left:, 0] < 2.4])


def _standstill(hist: np.ndarray, goals: np.ndarray) -> None:
    """The end of the run: nobody moved a centimetre in the last 5 s, everybody more than 2 m from its goal."""
    assert np.linalg.norm(hist[-1] - hist[-1 - int(5 / T)], axis=1).max() < 0.01
    assert np.linalg.norm(hist[-1] - goals, axis=1).min() > 2.0


def test_two_robots_in_a_door_stand_for_good_without_the_rule_and_pass_with_it() -> None:
    hist, goals, walls, ctl = passage_run("door", 1, 1, steps=300, rule=False)
    assert ctl.deadlock is None
    _standstill(hist, goals)
    _safe(hist, walls)
    hist, goals, walls, ctl = passage_run("door", 1, 1, steps=320)
    assert ctl.deadlock is not None and ctl.deadlock.standstills >= 1
    assert _on_goal_side(hist[-1], 1).all()
    _safe(hist, walls)


def test_a_robot_alone_is_never_turned() -> None:
    """Nothing stands: the rule changes nothing, bit for bit."""
    off, _, _, _ = passage_run("door", 1, 0, steps=160, rule=False)
    on, _, _, ctl = passage_run("door", 1, 0, steps=160)
    assert ctl.deadlock is not None and ctl.deadlock.standstills == 0
    assert np.array_equal(off, on)


@pytest.mark.slow
# the two hardest cases of docs/maps.md's table (four robots; 2 vs 1 and the aisle's 1 vs 1 pass the same way,
# measured there): the suite's time is shared
@pytest.mark.parametrize(("scene", "left", "right"), [("door", 2, 2), ("aisle", 2, 2)])
def test_four_robots_in_a_door_or_an_aisle(scene: str, left: int, right: int) -> None:
    hist, goals, walls, _ = passage_run(scene, left, right, steps=300, rule=False)
    _standstill(hist, goals)
    hist, goals, walls, ctl = passage_run(scene, left, right, steps=450)
    assert _on_goal_side(hist[-1], left).all(), hist[-1]
    _safe(hist, walls)


def test_the_resolver_turns_two_agents_standing_together_clockwise_and_never_one_at_its_goal() -> None:
    c = DeadlockConfig(window=1.0, hold=0.5, angle=90.0)
    r = DeadlockResolver(3, c, reach=1.0)
    pos = np.array([[0.0, 0.0], [0.6, 0.0], [5.0, 0.0]])
    u = np.array([[0.5, 0.0], [-0.5, 0.0], [0.05, 0.0]])  # agent 2 is 5 cm from its goal: below min_command
    act = np.ones(3, dtype=bool)
    out = [r.adjust(k * T, pos, u, act) for k in range(int(1.0 / T) + 1)]
    assert all(np.array_equal(o, u) for o in out[:-1])  # standing, but not yet for a window
    assert np.allclose(out[-1][:2], [[0.0, -0.5], [0.0, 0.5]])   # each turned to its own right
    assert np.array_equal(out[-1][2], u[2])
    assert r.sidestepping.tolist() == [True, True, False] and r.standstills == 2
    # the sidestep ends after hold; agents that move never stand
    later = [r.adjust(1.0 + k * T, pos + [[0.0, -0.02 * k], [0.0, 0.02 * k], [0.0, 0.0]], u, act)
             for k in range(1, 40)]
    assert np.array_equal(later[-1], u) and r.standstills == 2


def test_an_agent_pressed_against_one_at_rest_or_covering_is_left_alone() -> None:
    """A deadlock takes two that want to move: a recruit whose goal another agent holds is not turned; nor is
    an agent the caller says covers a target."""
    r = DeadlockResolver(2, DeadlockConfig(window=1.0), reach=1.0)
    pos = np.array([[0.0, 0.0], [0.6, 0.0]])
    act = np.ones(2, dtype=bool)
    resting = np.array([[0.5, 0.0], [0.0, 0.0]])
    for k in range(60):
        assert np.array_equal(r.adjust(k * T, pos, resting, act), resting)
    both = np.array([[0.5, 0.0], [-0.5, 0.0]])
    covering = np.array([False, True])
    for k in range(60, 120):
        assert np.array_equal(r.adjust(k * T, pos, both, act, eligible=~covering), both)
    assert r.standstills == 0


def test_a_repeated_standstill_gives_way_to_the_agent_of_higher_priority() -> None:
    c = DeadlockConfig(window=1.0, hold=0.5)
    r = DeadlockResolver(2, c, reach=1.0)
    pos = np.array([[0.0, 0.0], [0.6, 0.0]])
    u = np.array([[0.5, 0.0], [-0.5, 0.0]])
    act = np.ones(2, dtype=bool)
    t = 0.0
    while r.standstills < 4:                              # they stand, sidestep (without moving), stand again
        out = r.adjust(t, pos, u, act)
        t += T
    assert r.yielding.tolist() == [False, True]          # agent 0 has the priority: agent 1 backs out
    back = math.radians(c.yield_angle)
    assert np.allclose(out[1], [-0.5 * math.cos(back), 0.5 * math.sin(back)])


def test_the_settings_come_from_the_map_section_and_bad_ones_are_one_line() -> None:
    base = {"workspace": WORKSPACE, "targets": [[[6, 1], [7, 1], [7, 2], [6, 2]]],
            "agents": {"positions": [[1.0, 1.0], [1.0, 2.0]]}, "obstacles": SCENES["door"]}
    sc = scenario_from_mapping({**base, "map": {"deadlock": {"window": 3.0, "enabled": False}}})
    assert sc.map_settings.deadlock == DeadlockConfig(window=3.0, enabled=False)
    assert scenario_from_mapping(base).map_settings.deadlock == DeadlockConfig()
    for bad, key in (({"window": -1.0}, "map.deadlock.window"), ({"angle": 200.0}, "map.deadlock.angle"),
                     ({"sidestep": 1}, "map.deadlock.sidestep"), (3, "map.deadlock")):
        with pytest.raises(ScenarioError, match=key.replace(".", r"\.")) as e:
            scenario_from_mapping({**base, "map": {"deadlock": bad}})
        assert "\n" not in str(e.value)


def test_an_agent_that_senses_a_target_is_never_turned_but_its_neighbour_is() -> None:
    """A sidestep could only take an agent that senses a target off it (seed 25000077 of the random-map
    campaign: a recruit that sensed the target over a wall stub, beside another standing recruit, was turned
    down the stub into its shadow every 7.5 s and ended the run sensing nothing); its neighbour standing with
    it still sidesteps."""
    r = DeadlockResolver(2, DeadlockConfig(window=1.0, hold=0.5, angle=90.0), reach=1.0)
    pos = np.array([[0.0, 0.0], [0.6, 0.0]])
    u = np.array([[0.5, 0.0], [-0.5, 0.0]])
    act = np.ones(2, dtype=bool)
    senses = np.array([True, False])
    out = [r.adjust(k * T, pos, u, act, keep=senses) for k in range(int(1.0 / T) + 1)]
    assert np.array_equal(out[-1][0], u[0])                    # kept: not turned
    assert np.allclose(out[-1][1], [0.0, 0.5])                 # its neighbour turns to its own right
    assert r.sidestepping.tolist() == [False, True] and r.standstills == 1


def test_two_robots_in_a_door_that_sense_a_target_are_not_turned_by_the_controller() -> None:
    """The controller keeps the agents whose last report sensed a target: in the door scene, each reporting a
    detection, neither is ever turned (without the condition: 2 standstills), and they move exactly as without
    the rule."""
    off, _, _, _ = passage_run("door", 1, 1, steps=120, rule=False, sensing=True)
    on, _, _, ctl = passage_run("door", 1, 1, steps=120, sensing=True)
    assert ctl.deadlock is not None and ctl.deadlock.standstills == 0
    assert np.array_equal(off, on)
