"""The MuJoCo plant of the simulated agents (sim_agents/mujoco_world.py): bodies that accelerate, turn and stand.

Skipped, with the reason, where the ``mujoco`` package cannot be imported (requirements.txt installs it).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coverage_controller.core.errors import ConfigError
from coverage_controller.core.robot_model import RobotModel
from coverage_controller.scenarios import load_scenario
from sim_agents.plants import MujocoBodies, make_world, mujoco_missing
from sim_agents.world import World

MISSING = mujoco_missing()
pytestmark = pytest.mark.skipif(MISSING is not None, reason=MISSING or "")
DT = 0.05


def plant(kind: str = "unicycle", *, positions: np.ndarray | None = None, **bodies: float):
    from sim_agents.mujoco_world import MujocoPlant

    pos = np.array([[0.0, 0.0]]) if positions is None else positions
    return MujocoPlant(positions=pos, yaws=np.zeros(len(pos)), robot=RobotModel(kind=kind), max_speed=0.5,
                       bodies=MujocoBodies(**bodies))


def run(p, command: np.ndarray, seconds: float) -> np.ndarray:
    """Hold ``command`` (N, 3) for ``seconds``; the measured body velocities after each control period."""
    return np.array([p.step(command, DT) for _ in range(int(round(seconds / DT)))])


@pytest.mark.parametrize("kind", ["unicycle", "holonomic"])
@pytest.mark.parametrize("accel", [0.5, 1.0])
def test_it_accelerates_and_brakes_at_about_the_configured_limit_and_reaches_the_commanded_speed(
        kind: str, accel: float) -> None:
    p = plant(kind, max_accel=accel)
    v = run(p, np.array([[0.5, 0.0, 0.0]]), 1.5)[:, 0, 0]
    # while the servos are saturated the speed grows at about max_accel: not a step to 0.5 m/s
    t_ramp = 0.25 / accel                               # half way to the command
    k = int(round(t_ramp / DT)) - 1
    assert v[k] == pytest.approx(accel * t_ramp, rel=0.1)
    assert v[0] < 0.6 * accel * 2 * DT + 0.01           # nowhere near the command after one period
    reach = int(math.ceil((0.5 / accel + 0.2) / DT))
    assert np.all(np.abs(v[reach:] - 0.5) < 0.01), v
    x0 = p.positions[0, 0]
    braking = run(p, np.zeros((1, 3)), 1.2)[:, 0, 0]
    k = int(round(t_ramp / DT)) - 1
    assert braking[k] == pytest.approx(0.5 - accel * t_ramp, rel=0.1)
    assert abs(braking[-1]) < 0.01
    # the braking distance of a constant deceleration: v^2 / (2 a)
    assert p.positions[0, 0] - x0 == pytest.approx(0.25 / (2 * accel), rel=0.15)


def test_the_torque_limit_gives_the_acceleration_the_docs_state() -> None:
    b = MujocoBodies(max_accel=0.8)
    assert b.torque == pytest.approx(0.8 * b.wheel_radius * (b.mass + b.wheel_mass) / 2)
    assert b.nominal_accel == pytest.approx(0.8)
    given = MujocoBodies(wheel_torque=0.1)
    assert given.torque == 0.1 and given.nominal_accel == pytest.approx(2 * 0.1 / (0.05 * 3.8))
    v = run(plant(wheel_torque=0.1), np.array([[0.5, 0.0, 0.0]]), 0.3)[:, 0, 0]
    assert v[3] == pytest.approx(given.nominal_accel * 4 * DT, rel=0.1)


def test_a_unicycle_turns_in_place_and_on_an_arc() -> None:
    p = plant()
    w = run(p, np.array([[0.0, 0.0, 1.0]]), 2.0)[:, 0, 2]
    assert w[0] < 0.9 and np.all(np.abs(w[10:] - 1.0) < 0.02)
    assert np.linalg.norm(p.positions[0]) < 0.01            # in place: the axle's centre stays
    assert p.yaws[0] == pytest.approx(2.0 - 0.1, abs=0.1)   # 2 s at 1 rad/s, less the spin-up
    q = plant()
    arc = np.array([[0.5, 0.0, 0.5]])                       # a circle of radius v / w = 1 m, in 4 pi s
    run(q, arc, 2.0)                                        # up to speed
    path = []
    for _ in range(int(round(4 * math.pi / DT))):
        q.step(arc, DT)
        path.append(q.positions[0])
    r = np.linalg.norm(np.array(path) - np.mean(path, axis=0), axis=1)
    assert np.all(np.abs(r - 1.0) < 0.03), (r.min(), r.max())


def test_it_stays_upright_through_full_acceleration_braking_and_turns() -> None:
    p = plant(max_accel=1.0)
    tilt = []
    for cmd in ([0.5, 0, 0], [0.0, 0, 0], [-0.5, 0, 0], [0.5, 0, 2.0], [0.5, 0, -2.0], [0.0, 0, 0]):
        for _ in range(20):
            p.step(np.array([cmd]), DT)
            tilt.append(p.tilts[0])
    assert max(tilt) < math.radians(3.0)
    xml = p.xml
    assert xml.count('condim="1"') >= 1 and "forcerange" in xml and "<velocity" in xml


def test_it_is_deterministic_and_its_robots_are_independent() -> None:
    rng = np.random.default_rng(5)
    cmds = rng.uniform([0.0, 0, -2], [0.5, 0, 2], size=(60, 3, 3))
    start = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    a, b = plant(positions=start), plant(positions=start)
    for c in cmds:
        a.step(c, DT)
        b.step(c, DT)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.yaws, b.yaws)
    # robot 0 alone, with the same commands, moves as it moved among the others (far apart: no contact)
    alone = plant(positions=start[:1])
    for c in cmds:
        alone.step(c[:1], DT)
    assert np.allclose(alone.positions[0], a.positions[0], atol=1e-6)
    assert alone.yaws[0] == pytest.approx(a.yaws[0], abs=1e-6)
    # and the others moved on their own commands
    assert np.linalg.norm(a.positions[1] - start[1]) > 0.05 and np.linalg.norm(a.positions[2] - start[2]) > 0.05


def test_odometry_reports_the_measured_body_velocity() -> None:
    p = plant()
    run(p, np.array([[0.3, 0.0, 0.4]]), 1.5)
    before, yaw = p.positions[0].copy(), p.yaws[0]
    vel = p.step(np.array([[0.3, 0.0, 0.4]]), DT)[0]
    moved = (p.positions[0] - before) / DT
    body = np.array([math.cos(yaw) * moved[0] + math.sin(yaw) * moved[1],
                     -math.sin(yaw) * moved[0] + math.cos(yaw) * moved[1]])
    assert vel[0] == pytest.approx(0.3, abs=0.01) and abs(vel[1]) < 0.01 and vel[2] == pytest.approx(0.4, abs=0.02)
    assert body[0] == pytest.approx(vel[0], abs=0.01)


def test_commands_are_limited_as_the_kinematic_plant_limits_them() -> None:
    p = plant()
    applied = p.command(np.array([[3.0, 1.0, 9.0]]))
    assert applied.tolist() == [[0.5, 0.0, 2.0]]
    h = plant("holonomic")
    assert np.linalg.norm(h.command(np.array([[3.0, 4.0, 1.0]]))[0, :2]) == pytest.approx(0.5)
    assert np.all(np.isfinite(p.command(np.array([[math.nan, 0.0, math.inf]]))))


def test_a_holonomic_body_glides_without_turning() -> None:
    p = plant("holonomic", max_accel=1.0)
    run(p, np.array([[0.3, -0.4, 0.0]]), 2.0)
    v = p.body_velocities()[0]
    assert v[0] == pytest.approx(0.3, abs=0.01) and v[1] == pytest.approx(-0.4, abs=0.01)
    assert abs(p.yaws[0]) < 1e-6 and p.positions[0, 0] > 0.3 and p.positions[0, 1] < -0.4


def test_the_world_starts_at_the_scenarios_positions_and_senses_as_world_does() -> None:
    sc = load_scenario("paper_two_areas")
    kw = dict(targets=sc.targets, positions=np.array(sc.agents.positions), sensor_radius=sc.agents.sensor_radius,
              max_speed=sc.agents.max_speed, robot=RobotModel(kind="unicycle"))
    physical = make_world("mujoco", **kw, bodies={"max_accel": 0.5})
    kinematic = make_world("kinematic", **kw)
    assert type(kinematic) is World and isinstance(physical, World) and type(physical) is not World
    assert np.allclose(physical.positions, sc.agents.positions, atol=1e-3)
    for _ in range(60):   # drive towards the upper target: the sensors must see what World's see there
        physical.drive(np.tile([0.5, 0.0, 0.0], (10, 1)), DT)
    assert physical.t == pytest.approx(3.0)
    same = World(targets=sc.targets, positions=physical.positions, sensor_radius=sc.agents.sensor_radius,
                 max_speed=sc.agents.max_speed)
    assert physical.sense() == same.sense()
    assert physical.sensing().tolist() == same.sensing().tolist()
    assert physical.agents_per_target() == same.agents_per_target()
    assert physical.positions[0, 0] > sc.agents.positions[0][0] + 0.5


@pytest.mark.parametrize("values, words", [
    ({"mass": -1.0}, "mujoco.mass: must be a positive finite number"),
    ({"max_accel": math.nan}, "mujoco.max_accel: must be a positive finite number"),
    ({"wheel_torque": -0.1}, "mujoco.wheel_torque: must be >= 0"),
    ({"wheel_track": 0.1}, "mujoco.wheel_track: must exceed"),
    ({"mass": 0.2}, "mujoco.mass: must exceed the wheels"),
    ({"speed": 1.0}, "mujoco.speed: not a body parameter"),
])
def test_bad_body_values_give_one_line_errors(values: dict[str, float], words: str) -> None:
    sc = load_scenario("paper_two_areas")
    with pytest.raises(ConfigError) as info:
        make_world("mujoco", targets=sc.targets, positions=np.array(sc.agents.positions), sensor_radius=1.0,
                   max_speed=0.5, bodies=values)
    assert words in str(info.value) and "\n" not in str(info.value)
