"""Robots with inertia: the declared dynamics, the plant, the follow check that knows them, the braking margin."""

import math

import numpy as np
import pytest
import yaml

from coverage_controller.cli.main import main
from coverage_controller.core.config import scenario_from_mapping
from coverage_controller.core.dynamics import Dynamics, Plant, speed_now
from coverage_controller.core.errors import ConfigError, ScenarioError
from coverage_controller.core.health import PeerChecks, response_report
from coverage_controller.core.loop import ControlLoop
from coverage_controller.core.robot_model import RobotModel
from coverage_controller.scenarios import scenario_text
from coverage_controller.tools.dynamics_campaign import UNDECLARED_CHECKS, run_dynamics_campaign
from coverage_controller.tools.headless import run_headless
from sim_agents.world import World

BASE = {
    "name": "t",
    "workspace": [[0, 0], [10, 0], [10, 10], [0, 10]],
    "targets": [[[1, 1], [3, 1], [3, 3], [1, 3]]],
    "agents": {"positions": [[4, 5], [5, 5], [8, 8]], "sensor_radius": 1.0, "max_speed": 0.5},
    "controller": {"d_min": 0.5},
}
DT = 0.05


# ---------------------------------------------------------------------------------------------- the model

def test_the_default_is_the_single_integrator() -> None:
    d = Dynamics()
    assert d.single_integrator and not d.limited
    assert d.braking_distance(0.5) == 0.0 and d.response_window(max_speed=0.5) == 0.0
    prev, tgt = np.zeros((2, 3)), np.array([[0.5, 0.0, 0.0], [-0.3, 0.2, 1.0]])
    np.testing.assert_array_equal(d.rate_limit(prev, tgt, DT, unicycle=False), tgt)
    world = World(targets=[], positions=np.zeros((2, 2)), sensor_radius=1.0, max_speed=0.5)
    assert world.plant is None


def test_braking_distance_is_latency_lag_and_the_brake() -> None:
    d = Dynamics(max_accel=1.0, max_decel=0.5, latency=0.1, time_constant=0.05)
    assert float(d.braking_distance(0.5)) == pytest.approx(0.5 * 0.15 + 0.25 / 1.0)
    assert d.response_window(max_speed=0.5) == pytest.approx(0.1 + 2 * 0.5 / 0.5 + 0.2)


def test_the_rate_limit_is_nav2s_accelerating_and_decelerating_and_keeps_a_holonomic_direction() -> None:
    d = Dynamics(max_accel=1.0, max_decel=2.0, max_angular_accel=4.0, max_angular_decel=8.0)
    # a unicycle per axis: speeding up at max_accel, slowing (or crossing zero) at max_decel
    prev = np.array([[0.2, 0.0, 0.0], [0.4, 0.0, 1.0], [0.1, 0.0, 0.0]])
    tgt = np.array([[0.5, 0.0, 1.0], [0.0, 0.0, 0.0], [-0.5, 0.0, 0.0]])
    out = d.rate_limit(prev, tgt, 0.1, unicycle=True)
    np.testing.assert_allclose(out, [[0.3, 0.0, 0.4], [0.2, 0.0, 0.2], [-0.1, 0.0, 0.0]])
    # holonomic: the step moves along the segment towards the target (its direction kept)
    out = d.rate_limit(np.zeros((1, 3)), np.array([[0.3, 0.4, 0.0]]), 0.1, unicycle=False)
    np.testing.assert_allclose(out, [[0.06, 0.08, 0.0]])


def test_the_plant_acts_after_its_latency_and_ramps_at_its_limit() -> None:
    plant = Plant(Dynamics(max_accel=1.0, max_decel=1.0, latency=0.1), 1, unicycle=False)
    cmd = np.array([[0.5, 0.0, 0.0]])
    v = [plant.step(cmd, DT)[0, 0] for _ in range(12)]
    assert v[:2] == [0.0, 0.0]                               # 0.1 s late
    np.testing.assert_allclose(v[2:6], [0.05, 0.1, 0.15, 0.2])
    assert v[-1] == pytest.approx(0.5)
    slow = Plant(Dynamics(speed_factor=0.5), 1, unicycle=False)
    assert slow.step(cmd, DT)[0, 0] == pytest.approx(0.25)


@pytest.mark.parametrize("key, value", [("max_accel", 0.0), ("max_decel", -1.0), ("latency", -0.1),
                                        ("time_constant", math.inf), ("speed_factor", 1.5)])
def test_bad_dynamics_are_refused_by_name(key, value) -> None:
    with pytest.raises(ConfigError, match=key):
        Dynamics(**{key: value})
    with pytest.raises(ScenarioError, match=f"dynamics.{key}"):
        scenario_from_mapping({**BASE, "dynamics": {key: value}})


def test_a_scenario_declares_dynamics_and_a_robot() -> None:
    sc = scenario_from_mapping({**BASE, "robot": {"model": "unicycle", "max_reverse_speed": 0.1},
                                "dynamics": {"max_accel": 0.5, "max_decel": "inf", "latency": 0.1,
                                             "speed_factor": 0.8, "declared": False}})
    assert sc.robot.unicycle and sc.robot.max_reverse_speed == 0.1 and sc.robot.extra_rows == 3
    assert sc.dynamics == Dynamics(max_accel=0.5, latency=0.1, speed_factor=0.8)
    assert sc.declared_dynamics == Dynamics()
    with pytest.raises(ScenarioError, match="dynamics.accel: unknown key"):
        scenario_from_mapping({**BASE, "dynamics": {"accel": 1.0}})
    with pytest.raises(ScenarioError, match="robot.model"):
        scenario_from_mapping({**BASE, "robot": {"model": "tank"}})


# ---------------------------------------------------------------------------------------------- the follow check

def _plant_loop(dynamics: Dynamics, *, declared: bool, checks: PeerChecks | None = None,
                steps: int = 200, override=None):
    """The loop against a plant with ``dynamics`` (declared to the loop or not); the uncontrolled agents seen."""
    cfg = scenario_from_mapping(BASE).controller
    loop = ControlLoop(cfg, checks=checks, dynamics=dynamics if declared else None)
    world = World(targets=[], positions=np.array(BASE["agents"]["positions"], dtype=float), sensor_radius=1.0,
                  max_speed=0.5, dynamics=dynamics)
    seen: set[int] = set()
    out = None
    for k in range(steps):
        t = k * DT
        for i in range(world.n):
            loop.pose_at(i, (*world.positions[i], 0.0), t)
        out = loop.step(t)
        seen |= set(out.state.uncontrolled)
        vel = out.velocities.copy()
        for i, v in (override(k) if override else {}).items():
            vel[i, :2] = v
        world.drive(vel, DT)
    return seen, loop, out


@pytest.mark.parametrize("declared", [True, False])
def test_a_base_that_accelerates_brakes_and_lags_is_not_held(declared) -> None:
    dyn = Dynamics(max_accel=0.5, max_decel=0.5, latency=0.1, speed_factor=0.6)
    seen, loop, _ = _plant_loop(dyn, declared=declared, checks=None if declared else UNDECLARED_CHECKS)
    assert not seen
    # the far agent was commanded towards the target all the way: its response is reported, slower than commanded
    assert 0.4 < loop.monitor.speed_ratio[2] < 0.8 and loop.monitor.lag[2] > 0.0


@pytest.mark.parametrize("declared", [True, False])
def test_a_teleop_on_a_slow_base_is_still_caught(declared) -> None:
    dyn = Dynamics(max_accel=0.5, max_decel=0.5, latency=0.1)
    teleop = np.array([0.0, -0.5])            # sideways of every command the far agent gets (towards the target)
    seen, _, _ = _plant_loop(dyn, declared=declared, checks=None if declared else UNDECLARED_CHECKS, steps=120,
                             override=lambda k: {2: teleop} if k >= 60 else {})
    assert 2 in seen


def test_a_stuck_base_is_still_caught_with_dynamics_declared() -> None:
    dyn = Dynamics(max_accel=1.0, max_decel=1.0, latency=0.05)
    seen, _, _ = _plant_loop(dyn, declared=True, steps=120, override=lambda k: {2: np.zeros(2)})
    assert 2 in seen


# ---------------------------------------------------------------------------------------------- the braking margin

def test_the_braking_margin_is_what_holds_d_min() -> None:
    """16 agents 0.7 m apart, a high gain, bases at 0.3 m/s^2 and 0.1 s late: without the margin the bodies come
    closer than d_min (measured 0.43 m of 0.5); with it they do not."""
    data = yaml.safe_load(scenario_text("grid_4x4")[0])
    data["controller"]["gain"] = 5.0
    data["simulation"]["duration"] = 12.0
    data["dynamics"] = {"max_accel": 0.3, "max_decel": 0.3, "latency": 0.1}
    sc = scenario_from_mapping(data)
    off = run_headless(sc, braking_margin=False)
    on = run_headless(sc)
    assert off.min_distance.min() < sc.controller.d_min - 0.02
    assert on.min_distance.min() >= sc.controller.d_min
    assert on.extra["uncontrolled_agent_steps"] == 0 and on.extra["held_agent_steps"] == 0


def test_the_margin_grows_with_the_speed_and_is_off_without_declared_dynamics() -> None:
    cfg = scenario_from_mapping(BASE).controller
    assert not ControlLoop(cfg).braking_margin().any()
    loop = ControlLoop(cfg, dynamics=Dynamics(max_accel=0.5, max_decel=0.5, latency=0.1))
    rest = loop.braking_margin()
    loop.monitor.velocity[0] = [0.4, 0.0]
    moving = loop.braking_margin()
    assert moving[0] > rest[0] > 0 and moving[1] == rest[1]
    s = min(0.4 + 0.5 * (cfg.period + 0.1), 0.5)
    assert moving[0] == pytest.approx(s * 0.1 + s * s / 1.0)


# ---------------------------------------------------------------------------------------------- a differential drive

def test_the_reverse_row_bounds_reverse_speed_and_zero_stays_feasible() -> None:
    robot = RobotModel(kind="unicycle", max_reverse_speed=0.1)
    dirs, bounds = robot.qp_rows(np.array([0.0, np.pi / 2]))
    assert dirs.shape == (2, 3, 2) and np.all(bounds >= 0)      # zero satisfies every row
    np.testing.assert_allclose(dirs[:, 2], [[-1.0, 0.0], [0.0, -1.0]], atol=1e-12)
    np.testing.assert_allclose(bounds[:, 2], 0.1)
    assert RobotModel(kind="unicycle", max_reverse_speed=np.inf).extra_rows == 2
    assert RobotModel().qp_rows(np.zeros(1)) is None


def test_a_unicycle_turns_first_and_holds_its_heading_at_rest_by_default_a_holonomic_robot_neither() -> None:
    uni, holo = RobotModel(kind="unicycle"), RobotModel()
    assert (uni.max_reverse_speed, uni.goal_deadband, uni.extra_rows) == (0.1, 0.03, 3)
    assert (holo.max_reverse_speed, holo.goal_deadband, holo.extra_rows) == (np.inf, 0.0, 0)
    # as defaults of settings that may change the kind, automatic values stay automatic, given ones stay
    assert uni.overridable() == {"max_reverse_speed": -1.0, "goal_deadband": -1.0}
    assert RobotModel(kind="holonomic", goal_deadband=0.05).overridable() == {"max_reverse_speed": -1.0,
                                                                              "goal_deadband": 0.05}
    with pytest.raises(ConfigError, match="goal_deadband"):
        RobotModel(goal_deadband=np.inf)


def test_the_goal_deadband_holds_a_point_at_its_goal_with_hysteresis() -> None:
    band = 0.05
    loop = ControlLoop(scenario_from_mapping(BASE).controller, robot=RobotModel(goal_deadband=band))
    pos = np.array(BASE["agents"]["positions"], dtype=float)
    t = 0.0
    for _ in range(400):                                   # the points settle on their goals
        for i in range(3):
            loop.pose_at(i, (*pos[i], 0.0), t)
        out = loop.step(t)
        pos = pos + DT * out.commands
        t += DT
    assert loop._at_goal.all() and np.all(out.commands == 0.0)
    goal = out.diagnostics.goal[0].copy()
    # pushed 1.5 bands off its goal: still at rest (hysteresis); 2.5 bands: it moves back
    for off, held in ((1.5 * band, True), (2.5 * band, False)):
        pos[0] = goal + [off, 0.0]
        for i in range(3):
            loop.pose_at(i, (*pos[i], 0.0), t)
        out = loop.step(t)
        t += DT
        assert bool(loop._at_goal[0]) is held and bool(np.all(out.commands[0] == 0.0)) is held


# ---------------------------------------------------------------------------------------------- the campaign

def test_a_small_dynamics_campaign_is_clean(capsys) -> None:
    totals = run_dynamics_campaign(runs=2, seed=5, duration=8.0)
    assert totals["runs"] == 2 and totals["d_min_violations"] == 0
    assert totals["held_agent_steps"]["uncontrolled"] == 0
    assert "2 runs: 0 d_min violations" in capsys.readouterr().out


def test_covctl_campaign_dynamics_runs_and_refuses_a_second_campaign(capsys) -> None:
    assert main(["campaign", "--dynamics", "1", "--seed", "7", "--duration", "4"]) == 0
    assert "1 runs: 0 d_min violations" in capsys.readouterr().out
    assert main(["campaign", "--dynamics", "1", "--fuzz", "3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "different campaigns" in err


def test_slow_agents_are_reported_with_their_speed_ratio_and_lag() -> None:
    out = response_report(["a", "b", "c"], np.array([1.0, 0.55, 0.95]), np.array([0.0, 0.4, 0.1]))
    assert out == {"slow_agents": 1, "b.speed_ratio": 0.55, "b.lag_s": 0.4}


def test_the_speed_now_is_at_most_the_last_bound_plus_what_the_base_gains_since() -> None:
    measured, sent = np.array([0.02, 0.3, np.nan]), np.array([0.5, 0.1, 0.2])
    first = speed_now(measured, sent, previous=None, accel=0.5, elapsed=0.05)
    assert first[:2] == pytest.approx([0.5, 0.3])                 # the larger of the two, as before
    later = speed_now(measured, sent, previous=np.array([0.02, 0.3, np.inf]), accel=0.5, elapsed=0.05)
    assert later[0] == pytest.approx(0.045)                        # a command of 0.5 m/s, but 0.025 m/s gained
    assert later[1] == pytest.approx(0.3)                          # the measured speed within the bound
    assert np.isnan(later[2])                                      # a bound that is not finite limits nothing
    assert np.array_equal(speed_now(measured[:2], sent[:2], previous=np.zeros(2), accel=math.inf, elapsed=0.05),
                          first[:2])
    d = Dynamics(max_accel=0.5, max_decel=0.5)
    assert (d.stopping_margin(measured[:2], sent[:2], period=0.05, max_speed=0.5, bound=later[:2])
            <= d.stopping_margin(measured[:2], sent[:2], period=0.05, max_speed=0.5)).all()
