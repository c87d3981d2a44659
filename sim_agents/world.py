"""The simulated world: targets the controller never sees, agents, disk sensors.

Pure (numpy, shapely, the core's robot model): the ROS node and the headless
runner both drive this class.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from coverage_controller.core.config import SensorNoiseConfig
from coverage_controller.core.detected import SensorReport
from coverage_controller.core.dynamics import Dynamics, Plant
from coverage_controller.core.geometry import footprints, sensing
from coverage_controller.core.robot_model import RobotModel, saturate, single_integrator_step
from coverage_controller.core.visibility import LineOfSight
from coverage_controller.core.world_map import WorldMap
from coverage_controller.results import agents_per_target

from .sensor_noise import NoisySensor

__all__ = ["World"]


class World:
    """Agents with disk sensors among static target polygons.

    Parameters
    ----------
    targets : sequence of (K, 2) float
        Target polygons (ground truth, simulator only).
    positions : (N, 2) float
        Initial positions (copied).
    sensor_radius, max_speed : float
    seed : int
        Seeds the odometry noise.
    position_noise : float
        Standard deviation (m) of the noise on *reported* positions.
    robot : RobotModel
        How body-frame commands move the agents (:meth:`drive`).
    dynamics : Dynamics, optional
        How the bases' velocities follow their commands (latency, rate
        limits, lag, speed factor: a :class:`~coverage_controller.core.dynamics.Plant`);
        default the single integrator (the command is the velocity).
    sensor_noise : SensorNoiseConfig, optional
        The sensor's errors (:mod:`sim_agents.sensor_noise`); default none.
    walls : WorldMap, optional
        The world's walls: a sensor sees only what lies in line of sight
        (:class:`~coverage_controller.core.visibility.LineOfSight`), for its reports and for the ground truth
        alike.  None: no walls, the whole disk.

    Attributes
    ----------
    positions : (N, 2) float
    yaws : (N,) float
        Headings (rad); 0 for holonomic agents.
    """

    def __init__(self, *, targets: Sequence[Sequence[Sequence[float]]], positions: np.ndarray,
                 sensor_radius: float, max_speed: float, seed: int = 0, position_noise: float = 0.0,
                 robot: RobotModel | None = None, dynamics: Dynamics | None = None,
                 sensor_noise: SensorNoiseConfig | None = None, walls: WorldMap | None = None) -> None:
        self.targets = [shapely.Polygon(t) for t in targets]
        for t in self.targets:
            shapely.prepare(t)
        self._target_union = shapely.union_all(self.targets) if self.targets else shapely.Polygon()
        self.positions = np.array(positions, dtype=float).reshape(-1, 2)
        self.sensor_radius = float(sensor_radius)
        self.max_speed = float(max_speed)
        self.rng = np.random.default_rng(seed)
        self.position_noise = float(position_noise)
        self.robot = robot if robot is not None else RobotModel()
        self.yaws = np.zeros(len(self.positions))
        self.t = 0.0
        self.dynamics = dynamics if dynamics is not None else Dynamics()
        self.plant = (None if self.dynamics.single_integrator
                      else Plant(self.dynamics, len(self.positions), unicycle=self.robot.unicycle))
        self.sight = LineOfSight(walls) if walls is not None else None
        self._seen_at: tuple[np.ndarray, np.ndarray] | None = None
        self.sensor = (NoisySensor(sensor_noise, targets=self._target_union)
                       if sensor_noise is not None and sensor_noise.active else None)

    @property
    def n(self) -> int:
        return len(self.positions)

    def set_walls(self, walls: WorldMap | None) -> None:
        """Take another map's walls (a newer ``map`` on the graph): the sensors see in line of sight of these."""
        self.sight = LineOfSight(walls) if walls is not None else None
        self._seen_at = None

    def step(self, u: np.ndarray, dt: float) -> None:
        """Advance by ``dt`` under world-frame point velocities ``u`` (N, 2), saturated at the speed limit."""
        self.positions = single_integrator_step(self.positions, saturate(u, self.max_speed), dt)
        self.t += dt

    def drive(self, velocities: np.ndarray, dt: float) -> np.ndarray:
        """Advance by ``dt`` under body-frame commands ``(vx, vy, wz)`` (N, 3) through :attr:`robot`.

        Returns
        -------
        (N, 3) float
            The body-frame velocity applied (after the dynamics and the limits), as odometry reports it.
        """
        if self.plant is not None:
            velocities = self.plant.step(velocities, dt)
        self.positions, self.yaws, applied = self.robot.integrate(self.positions, self.yaws, velocities, dt,
                                                                  max_speed=self.max_speed)
        self.t += dt
        return applied

    def measured_positions(self) -> np.ndarray:
        """Positions as odometry reports them (with the configured noise)."""
        if self.position_noise > 0:
            return self.positions + self.rng.normal(0.0, self.position_noise, self.positions.shape)
        return self.positions.copy()

    def sense(self) -> list[SensorReport]:
        """Every agent's report: rho_i and the parts of the targets inside its disk (through the noisy sensor,
        when there is one)."""
        exact = self._sense_exact()
        return exact if self.sensor is None else self.sensor.apply(exact)

    def footprints(self) -> np.ndarray:
        """(N,) shapely: what each agent's sensor covers now, its disk (the part in line of sight, with walls)."""
        if self.sight is None:
            return footprints(self.positions, self.sensor_radius)
        last = self._seen_at
        if last is None or not np.array_equal(last[0], self.positions):
            # kept for the positions it was made at: a step's report and its ground truth share one sweep
            last = (self.positions.copy(), self.sight.footprints(self.positions, self.sensor_radius))
            self._seen_at = last
        return last[1]

    def _sense_exact(self) -> list[SensorReport]:
        disks = self.footprints()
        hit = np.flatnonzero(shapely.intersects(disks, self._target_union))
        polygons: list[list[np.ndarray]] = [[] for _ in range(self.n)]
        if len(hit):
            # one vectorised call per operation, not one per agent (at 200 agents, 150 of them sensing, the
            # per-agent loop took 7 of the simulator's 50 ms a step); the same GEOS operations, so the same values
            parts, owner = shapely.get_parts(shapely.intersection(disks[hit], self._target_union), return_index=True)
            keep = (shapely.get_type_id(parts) == shapely.GeometryType.POLYGON) & (shapely.area(parts) > 0)
            parts, owner = parts[keep], hit[owner[keep]]
            coords, ring = shapely.get_coordinates(shapely.get_exterior_ring(parts), return_index=True)
            ends = np.flatnonzero(np.diff(ring)) + 1
            # in the precision a report travels in (geometry_msgs/Point32: float32), so that a headless controller
            # folds exactly what a live one and a bag's reader get (the closing point is not repeated)
            coords = coords.astype(np.float32).astype(float)
            for k, xy in zip(owner, np.split(coords, ends)):
                polygons[k].append(xy[:-1])
        return [SensorReport(agent=i, origin=tuple(self.positions[i]), radius=self.sensor_radius,
                             detected=bool(polygons[i]), polygons=tuple(polygons[i])) for i in range(self.n)]

    def sensing(self) -> np.ndarray:
        """(N,) bool: which agents' disks (the parts in line of sight, with walls) meet a target."""
        return sensing(self.positions, self.sensor_radius, self._target_union, sight=self.sight)

    def agents_per_target(self) -> list[int]:
        """Agents whose disk meets each target; an agent meeting two counts once, for the nearer.

        With walls, an agent counts for a target only when the part of its disk in line of sight meets it.
        """
        if self.sight is None:
            return agents_per_target(self.positions, self.targets, self.sensor_radius)
        return agents_per_target(self.positions, self.targets, self.sensor_radius, seen=self.footprints())
