"""The simulated world's walls: a map's obstacles that the simulated robots must never touch.

The simulator does not stop a robot at a wall (a real one would crash into
it): it counts every agent-step in which a robot's body, a disk of
``body_radius``, overlaps an obstacle, and keeps the least clearance seen.
"""

from __future__ import annotations

import math

import numpy as np

from coverage_controller.core.world_map import WorldMap

__all__ = ["BODY_GUARD", "WallMonitor"]

#: metres of ``obstacle_margin`` that are guard, not body: a robot collides when its centre comes nearer a wall
#: than ``obstacle_margin - BODY_GUARD``
BODY_GUARD = 0.05


class WallMonitor:
    """Wall collisions and the least clearance of the robots to the map's obstacles.

    Parameters
    ----------
    world : WorldMap
    body_radius : float
        Radius (m) of a robot's body (>= 0): it collides when nearer a wall than this.

    Attributes
    ----------
    collisions : int
        Agent-steps with a robot's body overlapping an obstacle.
    min_clearance : float
        The least distance (m) from a robot's centre to an obstacle seen (inf before the first look).
    """

    def __init__(self, world: WorldMap, *, body_radius: float) -> None:
        if not (math.isfinite(body_radius) and body_radius >= 0.0):
            raise ValueError(f"body_radius must be a finite number >= 0, got {body_radius!r}")
        self.world = world
        self.body_radius = float(body_radius)
        self.collisions = 0
        self.min_clearance = math.inf

    @classmethod
    def of(cls, world: WorldMap, *, obstacle_margin: float, previous: WallMonitor | None = None) -> WallMonitor:
        """The monitor of a map whose robots keep ``obstacle_margin``: bodies ``obstacle_margin - BODY_GUARD``
        in radius; with ``previous`` (the monitor of the map it replaces), its counts go on."""
        monitor = cls(world, body_radius=max(obstacle_margin - BODY_GUARD, 0.0))
        if previous is not None:
            monitor.collisions, monitor.min_clearance = previous.collisions, previous.min_clearance
        return monitor

    def observe(self, positions: np.ndarray) -> np.ndarray:
        """Look at the robots' true positions (N, 2): their clearance (N,), 0 for one inside an obstacle."""
        clear = self.world.clearance_at(np.asarray(positions, dtype=float).reshape(-1, 2))
        self.collisions += int(np.count_nonzero(clear < self.body_radius))
        if len(clear):
            self.min_clearance = min(self.min_clearance, float(clear.min()))
        return clear
