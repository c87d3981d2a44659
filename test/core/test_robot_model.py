"""The robot models: the core's point, the body mapping, the QP rows, the guard and the plant (pure)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coverage_controller.core.errors import ConfigError
from coverage_controller.core.robot_model import RobotModel, turn_rate_rows, unicycle_displacement

HOLO = RobotModel()
UNI = RobotModel(kind="unicycle", lookahead=0.2, max_angular_speed=2.0)


def test_holonomic_commands_are_world_velocities() -> None:
    u = np.array([[0.3, 0.4], [-0.1, 0.0]])
    np.testing.assert_allclose(HOLO.to_body(u, np.zeros(2)), [[0.3, 0.4, 0.0], [-0.1, 0.0, 0.0]])
    np.testing.assert_array_equal(HOLO.to_world(HOLO.to_body(u, np.zeros(2)), np.zeros(2)), u)
    assert HOLO.d_min_inflation == 0.0 and HOLO.extra_rows == 0 and HOLO.qp_rows(np.zeros(2)) is None


def test_unicycle_mapping_moves_the_lookahead_point_as_commanded() -> None:
    rng = np.random.default_rng(3)
    yaw = rng.uniform(-math.pi, math.pi, 20)
    u = rng.uniform(-0.5, 0.5, (20, 2))
    robot = RobotModel(kind="unicycle", lookahead=0.2, max_angular_speed=1e9)
    vw = robot.to_body(u, yaw)
    np.testing.assert_allclose(vw[:, 1], 0.0)
    c, s = np.cos(yaw), np.sin(yaw)
    # velocity of q = p + l (cos th, sin th) is (v c - l w s, v s + l w c): exactly u
    qdot = np.column_stack([vw[:, 0] * c - 0.2 * vw[:, 2] * s, vw[:, 0] * s + 0.2 * vw[:, 2] * c])
    np.testing.assert_allclose(qdot, u, atol=1e-12)
    # and integrating the unicycle for a short step moves q by about u dt
    poses = np.column_stack([rng.uniform(0, 5, (20, 2)), yaw])
    dt = 1e-3
    dxy, dyaw = unicycle_displacement(yaw, vw[:, 0], vw[:, 2], dt)
    after = np.column_stack([poses[:, :2] + dxy, yaw + dyaw])
    np.testing.assert_allclose(robot.core_points(after) - robot.core_points(poses), u * dt, atol=1e-5)


def test_unicycle_angular_limit_rows_and_inflation() -> None:
    robot = RobotModel(kind="unicycle", lookahead=0.1, max_angular_speed=1.5, max_reverse_speed=np.inf)
    vw = robot.to_body(np.array([[0.0, 0.5]]), np.zeros(1))
    assert vw[0, 2] == 1.5 and vw[0, 0] == pytest.approx(0.0)
    assert robot.d_min_inflation == pytest.approx(0.2) and robot.extra_rows == 2
    dirs, bounds = robot.qp_rows(np.array([0.3]))
    ref = turn_rate_rows(np.array([0.3]), lookahead=0.1, max_angular_speed=1.5)
    np.testing.assert_array_equal(dirs, ref[0])
    np.testing.assert_array_equal(bounds, ref[1])


@pytest.mark.parametrize("kwargs, key", [({"kind": "tank"}, "robot_model"), ({"lookahead": 0.0}, "lookahead"),
                                         ({"max_angular_speed": math.nan}, "max_angular_speed")])
def test_bad_models_are_refused_naming_the_setting(kwargs, key) -> None:
    with pytest.raises(ConfigError, match=key):
        RobotModel(**kwargs)


def test_unicycle_displacement_is_the_exact_arc() -> None:
    dxy, dth = unicycle_displacement(np.array([0.0]), np.array([1.0]), np.array([math.pi]), 1.0)
    np.testing.assert_allclose(dxy, [[0.0, 2.0 / math.pi]], atol=1e-12)  # half a circle of radius 1/pi
    dxy, _ = unicycle_displacement(np.array([math.pi / 2]), np.array([0.5]), np.array([0.0]), 2.0)
    np.testing.assert_allclose(dxy, [[0.0, 1.0]], atol=1e-12)


def test_guard_zeroes_non_finite_rows_and_clamps_only_what_is_over() -> None:
    vel = np.array([[0.3, 0.4, 0.0], [np.nan, 0.0, 0.0], [3.0, 4.0, 0.0]])
    g = HOLO.guard(vel, max_speed=0.5)
    np.testing.assert_array_equal(g.non_finite, [False, True, False])
    np.testing.assert_array_equal(g.clamped, [False, False, True])
    np.testing.assert_array_equal(g.velocities[0], vel[0])          # within the limit: untouched, bit for bit
    np.testing.assert_array_equal(g.velocities[1], 0.0)
    assert np.hypot(*g.velocities[2, :2]) == pytest.approx(0.5)
    g = UNI.guard(np.array([[1.0, 0.0, -9.0], [0.1, 0.0, 0.1]]), max_speed=0.5)
    np.testing.assert_array_equal(g.clamped, [True, False])
    np.testing.assert_allclose(g.velocities[0], [0.5, 0.0, -2.0])


def test_the_plant_applies_the_limits_it_reports() -> None:
    pos, yaw = np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([0.0, math.pi / 2])
    new, th, applied = HOLO.integrate(pos, yaw, np.array([[3.0, 4.0, 0.0], [0.1, 0.0, 0.0]]), 0.1, max_speed=0.5)
    np.testing.assert_allclose(new, [[0.03, 0.04], [1.01, 1.0]])
    np.testing.assert_allclose(applied[:, :2], [[0.3, 0.4], [0.1, 0.0]])
    np.testing.assert_array_equal(th, yaw)
    new, th, applied = UNI.integrate(pos, yaw, np.array([[1.0, 0.0, 9.0], [0.2, 0.0, 0.0]]), 0.1, max_speed=0.5)
    np.testing.assert_allclose(applied[:, [0, 2]], [[0.5, 2.0], [0.2, 0.0]])
    np.testing.assert_allclose(new[1], [1.0, 1.02], atol=1e-12)       # heading +y, straight
    assert th[0] == pytest.approx(0.2)
