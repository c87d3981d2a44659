"""A physics plant for the simulated agents: MuJoCo bodies with mass, torque-limited wheels and casters.

The kinematic :class:`~sim_agents.world.World` moves every agent at its commanded velocity from the moment
the command arrives.  :class:`MujocoWorld` is the same world (targets, sensors, odometry noise: World's own
code) whose agents are rigid bodies in a MuJoCo model generated here (MJCF, headless, no viewer):

* **unicycle** (differential drive): a box chassis on a free joint, two wheels (cylinders) on hinge joints,
  each driven by a velocity servo (``<velocity kv=...>``) whose torque is clipped at ``wheel_torque``
  (``forcerange``), and two frictionless ball casters (``condim="1"``) front and back so that it stands.
  A body command ``(v, w)`` becomes the wheel speeds ``(v -+ w b / 2) / r``; the wheels push the chassis
  through ground friction.  While a servo is saturated the base accelerates at about
  ``a = 2 tau / (r (m + m_w))`` (``m`` the whole mass, ``m_w`` one wheel's, whose spin inertia
  ``m_w r^2 / 2`` adds ``m_w / 2`` per wheel), so :class:`MujocoBodies` sets ``tau`` from the
  acceleration ``max_accel`` one asks for unless ``wheel_torque`` is given.
* **holonomic**: a disc on slide joints x, y and a hinge about z (no ground contact: it glides), with
  force-limited velocity servos on each (force ``m a``, torque ``I_z alpha``).

Agents collide with each other (their chassis, wheels and discs), never with themselves.  Everything is
deterministic: MuJoCo has no randomness, and the odometry noise is World's seeded generator.

Pure: numpy and mujoco (no rclpy).  The simulator node (``plant:=mujoco``) drives it like World.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np

from coverage_controller.core.config import SensorNoiseConfig
from coverage_controller.core.errors import ConfigError
from coverage_controller.core.robot_model import RobotModel, saturate
from coverage_controller.core.world_map import WorldMap

from .plants import MujocoBodies
from .world import World

__all__ = ["MujocoPlant", "MujocoWorld", "mjcf"]

GRAVITY = 9.81


def _f(x: float) -> str:
    return f"{x:.9g}"


def _unicycle_body(i: int, x: float, y: float, yaw: float, b: MujocoBodies) -> str:
    r, rc, half_track = b.wheel_radius, b.caster_radius, b.wheel_track / 2
    chassis_mass = b.mass - 2 * b.wheel_mass - 2 * b.caster_mass
    lx, ly = b.chassis_length / 2, b.chassis_width / 2
    hz = 0.04
    cx = lx - rc                                    # casters under the chassis' front and back ends
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    return f"""
    <body name="a{i}" pos="{_f(x)} {_f(y)} {_f(r)}" quat="{' '.join(map(_f, q))}">
      <freejoint name="a{i}_root"/>
      <geom name="a{i}_chassis" type="box" size="{_f(lx)} {_f(ly)} {_f(hz)}" pos="0 0 {_f(hz - r + 2 * rc)}"
            mass="{_f(chassis_mass)}" class="robot"/>
      <geom name="a{i}_caster_f" type="sphere" size="{_f(rc)}" pos="{_f(cx)} 0 {_f(rc - r)}" mass="{_f(b.caster_mass)}"
            class="caster"/>
      <geom name="a{i}_caster_b" type="sphere" size="{_f(rc)}" pos="{_f(-cx)} 0 {_f(rc - r)}"
            mass="{_f(b.caster_mass)}" class="caster"/>
      <body name="a{i}_wheel_l" pos="0 {_f(half_track)} 0" zaxis="0 1 0">
        <joint name="a{i}_left" type="hinge" axis="0 0 1"/>
        <geom name="a{i}_wheel_l" type="cylinder" size="{_f(r)} {_f(b.wheel_width / 2)}" mass="{_f(b.wheel_mass)}"
              class="robot"/>
        <geom name="a{i}_tyre_l" type="sphere" size="{_f(r)}" mass="0" class="tyre"/>
      </body>
      <body name="a{i}_wheel_r" pos="0 {_f(-half_track)} 0" zaxis="0 1 0">
        <joint name="a{i}_right" type="hinge" axis="0 0 1"/>
        <geom name="a{i}_wheel_r" type="cylinder" size="{_f(r)} {_f(b.wheel_width / 2)}" mass="{_f(b.wheel_mass)}"
              class="robot"/>
        <geom name="a{i}_tyre_r" type="sphere" size="{_f(r)}" mass="0" class="tyre"/>
      </body>
    </body>"""


def _holonomic_body(i: int, x: float, y: float, yaw: float, b: MujocoBodies) -> str:
    radius, hz = b.chassis_length / 2, 0.04
    return f"""
    <body name="a{i}" pos="{_f(x)} {_f(y)} {_f(hz)}">
      <joint name="a{i}_x" type="slide" axis="1 0 0"/>
      <joint name="a{i}_y" type="slide" axis="0 1 0"/>
      <joint name="a{i}_yaw" type="hinge" axis="0 0 1" ref="0"/>
      <geom name="a{i}_chassis" type="cylinder" size="{_f(radius)} {_f(hz)}" mass="{_f(b.mass)}" class="glider"/>
    </body>"""


def mjcf(*, positions: np.ndarray, yaws: np.ndarray, kind: str, bodies: MujocoBodies, max_speed: float,
         max_angular_speed: float) -> str:
    """The MJCF text of ``N`` agents on a ground plane.

    Parameters
    ----------
    positions : (N, 2) float
        Start positions (m): the wheel axle's centre (unicycle) or the disc's centre (holonomic).
    yaws : (N,) float
        Start headings (rad).
    kind : {"holonomic", "unicycle"}
    bodies : MujocoBodies
    max_speed, max_angular_speed : float
        The commands' limits (m/s, rad/s): they bound the servos' ``ctrlrange``.

    Returns
    -------
    str
        A complete ``<mujoco>`` document; actuators in agent order: ``left, right`` (unicycle) or
        ``x, y, yaw`` (holonomic).
    """
    b = bodies
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    th = np.asarray(yaws, dtype=float).reshape(-1)
    if kind == "unicycle":
        bodies_xml = "".join(_unicycle_body(i, x, y, t, b) for i, ((x, y), t) in enumerate(zip(pos, th)))
        wheel_speed = (max_speed + max_angular_speed * b.wheel_track / 2) / b.wheel_radius
        tau = b.torque
        actuators = "".join(
            f'\n    <velocity name="a{i}_{side}" joint="a{i}_{side}" kv="{_f(b.servo_gain)}" '
            f'ctrlrange="{_f(-wheel_speed)} {_f(wheel_speed)}" forcerange="{_f(-tau)} {_f(tau)}"/>'
            for i in range(len(pos)) for side in ("left", "right"))
    else:
        bodies_xml = "".join(_holonomic_body(i, x, y, t, b) for i, ((x, y), t) in enumerate(zip(pos, th)))
        force = b.mass * b.max_accel
        radius = b.chassis_length / 2
        inertia_z = b.mass * radius ** 2 / 2
        torque = inertia_z * b.max_angular_accel
        # the servos' time constants: m / kv and I_z / kv, the same as the wheel servos' (J_wheel / kv)
        j_wheel = (b.mass / 2 + b.wheel_mass / 2) * b.wheel_radius ** 2
        kv_lin = b.servo_gain * b.mass / j_wheel
        kv_yaw = b.servo_gain * inertia_z / j_wheel
        actuators = "".join(
            f'\n    <velocity name="a{i}_x" joint="a{i}_x" kv="{_f(kv_lin)}" ctrlrange="{_f(-max_speed)} '
            f'{_f(max_speed)}" forcerange="{_f(-force)} {_f(force)}"/>'
            f'\n    <velocity name="a{i}_y" joint="a{i}_y" kv="{_f(kv_lin)}" ctrlrange="{_f(-max_speed)} '
            f'{_f(max_speed)}" forcerange="{_f(-force)} {_f(force)}"/>'
            f'\n    <velocity name="a{i}_yaw" joint="a{i}_yaw" kv="{_f(kv_yaw)}" ctrlrange="{_f(-max_angular_speed)} '
            f'{_f(max_angular_speed)}" forcerange="{_f(-torque)} {_f(torque)}"/>'
            for i in range(len(pos)))
    # contype/conaffinity: bit 1 the ground, bit 2 the robots.  Wheels and casters touch the ground; chassis,
    # wheels and discs touch other robots (a body never collides with its own parent or children).  Casters
    # are frictionless (condim 1) and win the contact parameters (priority) over the ground.
    return f"""<mujoco model="coverage_agents">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(b.timestep)}" integrator="implicitfast" gravity="0 0 {-GRAVITY}"/>
  <default>
    <default class="robot"><geom contype="2" conaffinity="2" condim="3"/></default>
    <default class="tyre"><geom contype="1" conaffinity="1" condim="3" friction="{_f(b.friction)} 0.005 0.0001"
                               group="3"/></default>
    <default class="caster"><geom contype="1" conaffinity="1" condim="1" priority="1" friction="0 0 0"/></default>
    <default class="glider"><geom contype="2" conaffinity="2" condim="1"/></default>
  </default>
  <worldbody>
    <geom name="ground" type="plane" size="0 0 0.1" contype="1" conaffinity="1"
          friction="{_f(b.friction)} 0.005 0.0001"/>
{bodies_xml}
  </worldbody>
  <actuator>{actuators}
  </actuator>
</mujoco>
"""


class MujocoPlant:
    """N agents' bodies in one MuJoCo model: body-frame commands in, poses and measured velocities out.

    Parameters
    ----------
    positions : (N, 2) float
        Start positions (m).
    yaws : (N,) float
        Start headings (rad); a holonomic agent keeps its yaw servo at zero turn rate.
    robot : RobotModel
        The kind of body and the turn-rate limit.
    max_speed : float
        Linear speed limit (m/s): commands are saturated at it, as World saturates them.
    bodies : MujocoBodies
    settle : float
        Seconds of physics with the wheels held before time 0, so that the bodies rest on their contacts.
    """

    def __init__(self, *, positions: np.ndarray, yaws: np.ndarray, robot: RobotModel, max_speed: float,
                 bodies: MujocoBodies | None = None, settle: float = 0.3) -> None:
        pos = np.asarray(positions, dtype=float).reshape(-1, 2)
        th = np.asarray(yaws, dtype=float).reshape(-1)
        if len(th) != len(pos):
            raise ConfigError("yaws", f"must have one heading per agent ({len(pos)}), got {len(th)}")
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(th))):
            raise ConfigError("positions", "start positions and headings must be finite")
        if not (math.isfinite(max_speed) and max_speed > 0):
            raise ConfigError("max_speed", f"must be a positive finite number, got {max_speed!r}")
        self.bodies = bodies if bodies is not None else MujocoBodies()
        self.robot = robot
        self.max_speed = float(max_speed)
        self.n = len(pos)
        self.xml = mjcf(positions=pos, yaws=th, kind=robot.kind, bodies=self.bodies, max_speed=self.max_speed,
                        max_angular_speed=robot.max_angular_speed)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        root = [self.model.joint(f"a{i}_root" if robot.unicycle else f"a{i}_x") for i in range(self.n)]
        self._qpos = np.array([j.qposadr[0] for j in root], dtype=int)
        self._qvel = np.array([j.dofadr[0] for j in root], dtype=int)
        self._body = np.array([self.model.body(f"a{i}").id for i in range(self.n)], dtype=int)
        self._yaw0 = th.copy()
        mujoco.mj_forward(self.model, self.data)
        if settle > 0:
            mujoco.mj_step(self.model, self.data, nstep=max(1, int(round(settle / self.model.opt.timestep))))
        self.data.time = 0.0

    # ------------------------------------------------------------------ state

    @property
    def positions(self) -> np.ndarray:
        """(N, 2) float: the bodies' reference points in the world frame (axle centre or disc centre)."""
        return self.data.xpos[self._body, :2].copy()

    @property
    def yaws(self) -> np.ndarray:
        """(N,) float: headings (rad) in ``(-pi, pi]``."""
        if self.robot.unicycle:
            q = self.data.qpos[self._qpos[:, None] + np.arange(3, 7)]
            w, x, y, z = q.T
            return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return np.angle(np.exp(1j * (self._yaw0 + self.data.qpos[self._qpos + 2])))

    @property
    def tilts(self) -> np.ndarray:
        """(N,) float: angle (rad) between each body's up axis and the world's (0: upright)."""
        up = self.data.xmat[self._body].reshape(-1, 3, 3)[:, 2, 2]
        return np.arccos(np.clip(up, -1.0, 1.0))

    def body_velocities(self) -> np.ndarray:
        """(N, 3) float: measured body-frame ``(vx, vy, wz)`` of each agent (what an ideal odometry reports)."""
        th = self.yaws
        if self.robot.unicycle:
            v = self.data.qvel[self._qvel[:, None] + np.arange(6)]
            vw = v[:, :2]                                  # a free joint's linear velocity is in the world frame
            wz = self.data.cvel[self._body, 2]             # the body's angular velocity about the world z
        else:
            vw = self.data.qvel[self._qvel[:, None] + np.arange(2)]
            wz = self.data.qvel[self._qvel + 2]
        c, s = np.cos(th), np.sin(th)
        return np.column_stack([c * vw[:, 0] + s * vw[:, 1], -s * vw[:, 0] + c * vw[:, 1], wz])

    # ------------------------------------------------------------------ stepping

    def command(self, velocities: np.ndarray) -> np.ndarray:
        """Set the servos' targets from body-frame commands ``(vx, vy, wz)`` (N, 3); returns the limited commands.

        Unicycle: ``v`` clipped to ``max_speed`` and ``w`` to the turn-rate limit (``vy`` ignored), as the
        kinematic plant clips them.  Holonomic: ``(vx, vy)`` saturated at ``max_speed`` in norm, yaw rate 0.
        """
        cmd = np.nan_to_num(np.asarray(velocities, dtype=float).reshape(-1, 3))
        if len(cmd) != self.n:
            raise ConfigError("velocities", f"must have one row per agent ({self.n}), got {len(cmd)}")
        out = np.zeros_like(cmd)
        if self.robot.unicycle:
            v = np.clip(cmd[:, 0], -self.max_speed, self.max_speed)
            w = np.clip(cmd[:, 2], -self.robot.max_angular_speed, self.robot.max_angular_speed)
            b, r = self.bodies.wheel_track / 2, self.bodies.wheel_radius
            self.data.ctrl[0::2] = (v - w * b) / r
            self.data.ctrl[1::2] = (v + w * b) / r
            out[:, 0], out[:, 2] = v, w
        else:
            u = saturate(cmd[:, :2], self.max_speed)
            th = self.yaws
            c, s = np.cos(th), np.sin(th)
            # the holonomic command is the world-frame velocity (the body is kept parallel to the world frame)
            self.data.ctrl[0::3] = u[:, 0]
            self.data.ctrl[1::3] = u[:, 1]
            self.data.ctrl[2::3] = 0.0
            out[:, 0], out[:, 1] = c * u[:, 0] + s * u[:, 1], -s * u[:, 0] + c * u[:, 1]
        return out

    def step(self, velocities: np.ndarray, dt: float) -> np.ndarray:
        """Hold the commands for ``dt`` seconds of physics (whole substeps); returns :meth:`body_velocities`."""
        if not (math.isfinite(dt) and dt > 0):
            raise ConfigError("dt", f"must be a positive finite number of seconds, got {dt!r}")
        self.command(velocities)
        substeps = max(1, int(math.ceil(dt / self.bodies.timestep - 1e-9)))
        self.model.opt.timestep = dt / substeps
        mujoco.mj_step(self.model, self.data, nstep=substeps)
        return self.body_velocities()


class MujocoWorld(World):
    """:class:`~sim_agents.world.World` whose agents are :class:`MujocoPlant` bodies.

    Sensing, odometry noise and the counts are World's; :meth:`drive` steps the physics instead of the
    kinematic model.  Parameters as World's, plus ``bodies`` (:class:`MujocoBodies`) and ``yaws`` (start
    headings, default 0).

    Attributes
    ----------
    plant : MujocoPlant
    positions : (N, 2) float
    yaws : (N,) float
    """

    def __init__(self, *, targets: Sequence[Sequence[Sequence[float]]], positions: np.ndarray,
                 sensor_radius: float, max_speed: float, seed: int = 0, position_noise: float = 0.0,
                 robot: RobotModel | None = None, bodies: MujocoBodies | None = None,
                 yaws: np.ndarray | None = None, sensor_noise: SensorNoiseConfig | None = None,
                 walls: WorldMap | None = None) -> None:
        super().__init__(targets=targets, positions=positions, sensor_radius=sensor_radius, max_speed=max_speed,
                         seed=seed, position_noise=position_noise, robot=robot, sensor_noise=sensor_noise,
                         walls=walls)
        start_yaws = np.zeros(self.n) if yaws is None else np.asarray(yaws, dtype=float).reshape(-1)
        self.physics = MujocoPlant(positions=self.positions, yaws=start_yaws, robot=self.robot,
                                 max_speed=self.max_speed, bodies=bodies)
        self._sync()

    def _sync(self) -> None:
        self.positions = self.physics.positions
        self.yaws = self.physics.yaws

    def drive(self, velocities: np.ndarray, dt: float) -> np.ndarray:
        """Advance by ``dt`` under body-frame commands ``(vx, vy, wz)`` (N, 3) through the physics.

        Returns
        -------
        (N, 3) float
            The measured body-frame velocity at the end of the step, as odometry reports it.
        """
        measured = self.physics.step(velocities, dt)
        self._sync()
        self.t += dt
        return measured

    def step(self, u: np.ndarray, dt: float) -> None:
        """Advance by ``dt`` under world-frame velocities ``u`` (N, 2): holonomic bodies only."""
        if self.robot.unicycle:
            raise ConfigError("robot_model", "World.step takes world-frame velocities: a unicycle is driven "
                                             "with drive()")
        self.drive(np.column_stack([np.asarray(u, dtype=float).reshape(-1, 2), np.zeros(self.n)]), dt)
