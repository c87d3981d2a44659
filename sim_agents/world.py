"""The simulated world: targets the controller never sees, agents, disk sensors.

Pure (numpy, shapely, the core's dynamics): the ROS node and the headless
runner both drive this class.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from coverage_controller.core.detected import SensorReport
from coverage_controller.core.dynamics import saturate, single_integrator_step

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
    """

    def __init__(self, *, targets: Sequence[Sequence[Sequence[float]]], positions: np.ndarray,
                 sensor_radius: float, max_speed: float, seed: int = 0, position_noise: float = 0.0) -> None:
        self.targets = [shapely.Polygon(t) for t in targets]
        for t in self.targets:
            shapely.prepare(t)
        self._target_union = shapely.union_all(self.targets) if self.targets else shapely.Polygon()
        self.positions = np.array(positions, dtype=float).reshape(-1, 2)
        self.sensor_radius = float(sensor_radius)
        self.max_speed = float(max_speed)
        self.rng = np.random.default_rng(seed)
        self.position_noise = float(position_noise)
        self.t = 0.0

    @property
    def n(self) -> int:
        return len(self.positions)

    def step(self, u: np.ndarray, dt: float) -> None:
        """Advance by ``dt`` under commands ``u`` (N, 2), saturated at the speed limit."""
        self.positions = single_integrator_step(self.positions, saturate(u, self.max_speed), dt)
        self.t += dt

    def measured_positions(self) -> np.ndarray:
        """Positions as odometry reports them (with the configured noise)."""
        if self.position_noise > 0:
            return self.positions + self.rng.normal(0.0, self.position_noise, self.positions.shape)
        return self.positions.copy()

    def sense(self) -> list[SensorReport]:
        """Every agent's report: rho_i and the parts of the targets inside its disk."""
        disks = shapely.buffer(shapely.points(self.positions), self.sensor_radius, quad_segs=16)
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
            for k, xy in zip(owner, np.split(coords, ends)):
                polygons[k].append(xy[:-1])                   # the closing point is not repeated
        return [SensorReport(agent=i, origin=tuple(self.positions[i]), radius=self.sensor_radius,
                             detected=bool(polygons[i]), polygons=tuple(polygons[i])) for i in range(self.n)]

    def sensing(self) -> np.ndarray:
        """(N,) bool: which agents' disks meet a target."""
        disks = shapely.buffer(shapely.points(self.positions), self.sensor_radius, quad_segs=16)
        return shapely.intersects(disks, self._target_union)

    def agents_per_target(self) -> list[int]:
        """Agents whose disk meets each target; an agent meeting two counts once, for the nearer."""
        counts = [0] * len(self.targets)
        if not self.targets:
            return counts
        pts = shapely.points(self.positions)
        dist = np.stack([shapely.distance(pts, t) for t in self.targets], axis=1)
        nearest = np.argmin(dist, axis=1)
        for i, j in enumerate(nearest):
            if dist[i, j] <= self.sensor_radius:
                counts[j] += 1
        return counts
