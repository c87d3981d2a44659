"""The simulated agents' plants, chosen by name: one simulator, two ways of moving its agents.

``kinematic`` (the default) is :class:`~sim_agents.world.World`: every agent moves at its commanded
velocity from the moment the command arrives.  ``mujoco`` is :class:`~sim_agents.mujoco_world.MujocoWorld`:
rigid bodies with mass, torque-limited wheel servos and casters in MuJoCo, a physics engine we did not
write.  Both sense, report odometry and count alike (World's code).  The simulator node, the headless
runner and the tests build their world here.

MuJoCo is imported only when its plant is asked for, so that the kinematic simulator runs where the
``mujoco`` package is not installed (a ROS workspace that built only what rosdep installs).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from coverage_controller.core.config import SensorNoiseConfig
from coverage_controller.core.dynamics import Dynamics
from coverage_controller.core.errors import ConfigError
from coverage_controller.core.robot_model import RobotModel
from coverage_controller.core.world_map import WorldMap

from .world import World

__all__ = ["BODY_DESCRIPTIONS", "KINEMATIC", "MUJOCO", "MUJOCO_REQUIREMENT", "PLANTS", "MujocoBodies", "bodies_of",
           "make_world", "mujoco_missing"]

KINEMATIC = "kinematic"
MUJOCO = "mujoco"
PLANTS = (KINEMATIC, MUJOCO)
#: what provides ``import mujoco`` (requirements.txt pins it; scripts/setup_env.sh installs it)
MUJOCO_REQUIREMENT = "mujoco-core==4.2.0"


@dataclass(frozen=True)
class MujocoBodies:
    """The physical bodies of the agents, one set of values for all.

    Parameters
    ----------
    mass : float
        Whole robot (kg): chassis, wheels and casters.
    wheel_radius, wheel_track : float
        Differential drive: wheel radius and the distance between the wheels' centres (m).
    max_accel : float
        Linear acceleration (m/s^2) the torque (force) limit gives while the servos are saturated; used to
        set ``wheel_torque`` (and the holonomic force limit) when that is 0.
    wheel_torque : float
        Torque limit of each wheel servo (N m); 0: from ``max_accel`` (:attr:`torque`).
    max_angular_accel : float
        Holonomic bodies: the yaw servo's torque is ``I_z`` times this (rad/s^2).
    servo_gain : float
        ``kv`` of the wheel servos (N m per rad/s); the holonomic servos use ``kv`` scaled to their mass.
    friction : float
        Sliding friction coefficient between the wheels and the ground.
    timestep : float
        MuJoCo's integration step (s); a control period is integrated in whole substeps of at most this.
    chassis_length, chassis_width : float
        Size of the chassis box (m) and, for the holonomic disc, its diameter is ``chassis_length``.

    Raises
    ------
    ConfigError
        A value that is not a positive finite number (one line naming it), or a track narrower than the
        chassis.
    """

    mass: float = 3.7
    wheel_radius: float = 0.05
    wheel_track: float = 0.24
    max_accel: float = 0.5
    wheel_torque: float = 0.0
    max_angular_accel: float = 4.0
    servo_gain: float = 0.5
    friction: float = 1.0
    timestep: float = 0.002
    chassis_length: float = 0.30
    chassis_width: float = 0.18

    #: each wheel's mass (kg) and width (m); each caster's mass (kg) and radius (m): fixed, not parameters
    wheel_mass: ClassVar[float] = 0.1
    wheel_width: ClassVar[float] = 0.03
    caster_mass: ClassVar[float] = 0.01
    caster_radius: ClassVar[float] = 0.02

    def __post_init__(self) -> None:
        for key in ("mass", "wheel_radius", "wheel_track", "max_accel", "max_angular_accel", "servo_gain",
                    "friction", "timestep", "chassis_length", "chassis_width"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"mujoco.{key}", f"must be a positive finite number, got {value!r}")
        if not (isinstance(self.wheel_torque, (int, float)) and math.isfinite(self.wheel_torque)
                and self.wheel_torque >= 0):
            raise ConfigError("mujoco.wheel_torque", f"must be >= 0 (0: from max_accel), got {self.wheel_torque!r}")
        if self.mass <= 2 * (self.wheel_mass + self.caster_mass):
            raise ConfigError("mujoco.mass", f"must exceed the wheels' and casters' "
                              f"{2 * (self.wheel_mass + self.caster_mass):g} kg, got {self.mass!r}")
        if self.wheel_track - self.wheel_width <= self.chassis_width:
            raise ConfigError("mujoco.wheel_track", f"must exceed chassis_width + the wheel width "
                              f"({self.chassis_width + self.wheel_width:g} m), got {self.wheel_track!r}")
        if self.wheel_radius <= self.caster_radius:
            raise ConfigError("mujoco.wheel_radius", f"must exceed the casters' radius {self.caster_radius:g} m, "
                              f"got {self.wheel_radius!r}")

    @property
    def torque(self) -> float:
        """The wheel servos' torque limit (N m): ``wheel_torque``, else ``max_accel r (m + m_w) / 2``."""
        if self.wheel_torque > 0:
            return float(self.wheel_torque)
        return self.max_accel * self.wheel_radius * (self.mass + self.wheel_mass) / 2.0

    @property
    def nominal_accel(self) -> float:
        """The differential drive's linear acceleration (m/s^2) at the torque limit, ``2 tau / (r (m + m_w))``."""
        return 2.0 * self.torque / (self.wheel_radius * (self.mass + self.wheel_mass))


#: what each body parameter is, for the simulator's ``mujoco.<field>`` ROS parameters
BODY_DESCRIPTIONS = {
    "mass": "MuJoCo plant: each robot's mass (kg)",
    "wheel_radius": "MuJoCo plant: wheel radius (m)",
    "wheel_track": "MuJoCo plant: distance between the wheels' centres (m)",
    "max_accel": "MuJoCo plant: the linear acceleration (m/s^2) the wheel torque (holonomic: force) limit gives; "
                 "sets wheel_torque when that is 0",
    "wheel_torque": "MuJoCo plant: torque limit of each wheel servo (N m); 0: max_accel r (m + m_wheel) / 2",
    "max_angular_accel": "MuJoCo plant, holonomic bodies: the yaw servo's torque limit over the yaw inertia (rad/s^2)",
    "servo_gain": "MuJoCo plant: kv of the wheel velocity servos (N m s/rad)",
    "friction": "MuJoCo plant: wheel-ground sliding friction coefficient",
    "timestep": "MuJoCo plant: longest physics step (s); a control period is whole substeps",
    "chassis_length": "MuJoCo plant: chassis length (m; the holonomic disc's diameter)",
    "chassis_width": "MuJoCo plant: chassis width (m)",
}

def bodies_of(values: Mapping[str, Any]) -> dict[str, float]:
    """The :class:`MujocoBodies` fields among parameter ``values`` keyed ``mujoco.<field>`` (prefix removed)."""
    prefix = "mujoco."
    return {k[len(prefix):]: float(v) for k, v in values.items() if k.startswith(prefix)}


def mujoco_missing() -> str | None:
    """Why the MuJoCo plant cannot be built here (one line), or None when ``import mujoco`` works."""
    try:
        importlib.import_module("mujoco")
    except ImportError as exc:
        return (f"the MuJoCo plant needs the Python package mujoco ({exc}); install it with "
                f"`pip install {MUJOCO_REQUIREMENT}` (scripts/setup_env.sh does)")
    return None


def make_world(plant: str, *, targets: Sequence[Sequence[Sequence[float]]], positions: np.ndarray,
               sensor_radius: float, max_speed: float, seed: int = 0, position_noise: float = 0.0,
               robot: RobotModel | None = None, bodies: Mapping[str, Any] | None = None,
               dynamics: Dynamics | None = None, sensor_noise: SensorNoiseConfig | None = None,
               walls: WorldMap | None = None) -> World:
    """The world of plant ``plant`` (:data:`PLANTS`), with World's parameters.

    Parameters
    ----------
    plant : {"kinematic", "mujoco"}
    targets, positions, sensor_radius, max_speed, seed, position_noise, robot
        As :class:`~sim_agents.world.World`'s.
    bodies : mapping, optional
        MuJoCo only: :class:`~sim_agents.mujoco_world.MujocoBodies` fields (``mass``, ``max_accel``, ...);
        ignored by the kinematic plant.
    dynamics : Dynamics, optional
        Kinematic plant only: the declared response it integrates (:class:`~sim_agents.world.World`).
        A MuJoCo body's response comes from its mass and wheel torques, so it is ignored there.
    sensor_noise : SensorNoiseConfig, optional
        The sensor's errors (both plants sense with World's code).
    walls : WorldMap, optional
        The world's walls: both plants' sensors see only what lies in line of sight (World's code).

    Raises
    ------
    ConfigError
        An unknown plant, MuJoCo not installed, or a bad body value (one line naming it).
    """
    common: dict[str, Any] = {"targets": targets, "positions": positions, "sensor_radius": sensor_radius,
                              "max_speed": max_speed, "seed": seed, "position_noise": position_noise, "robot": robot,
                              "sensor_noise": sensor_noise, "walls": walls}
    if plant == KINEMATIC:
        return World(**common, dynamics=dynamics)
    if plant != MUJOCO:
        raise ConfigError("plant", f"must be one of {', '.join(PLANTS)}, got {plant!r}")
    missing = mujoco_missing()
    if missing is not None:
        raise ConfigError("plant", missing)
    module = importlib.import_module("sim_agents.mujoco_world")
    values = dict(bodies or {})
    unknown = sorted(set(values) - {f.name for f in fields(MujocoBodies)})
    if unknown:
        raise ConfigError(f"mujoco.{unknown[0]}", "not a body parameter of the MuJoCo plant")
    world: World = module.MujocoWorld(**common, bodies=MujocoBodies(**values))
    return world
