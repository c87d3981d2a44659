"""A scenario's walls: its map_server map or its obstacle polygons, as the controller and the simulator use them.

One function builds them for every runner (headless, the nodes, the bench),
and refuses, with one line, what cannot be run: a map that does not load, an
agent that starts in a wall or nearer to one than ``obstacle_margin``, a
target that no agent can reach.
"""

from __future__ import annotations

import numpy as np
import shapely

from ..core.config import ScenarioConfig
from ..core.errors import ScenarioError
from ..core.grid import Raster
from ..core.walls import Walls
from ..core.world_map import MapError
from ..interface.map_io import scenario_world

__all__ = ["scenario_walls"]


def scenario_walls(scenario: ScenarioConfig) -> Walls | None:
    """The scenario's walls (None without a map and obstacles), checked against its agents and targets.

    Raises
    ------
    MapError
        The map does not load.
    ScenarioError
        An agent starts in a wall or within ``map.obstacle_margin`` of one; a target no agent can reach.
    """
    if not scenario.has_walls:
        return None
    try:
        world = scenario_world(scenario)
        assert world is not None
        walls = Walls(world, scenario.map_settings)
    except MapError as exc:
        raise ScenarioError("", str(exc)) from None
    world = walls.world
    pos = np.asarray(scenario.agents.positions, dtype=float)
    margin = scenario.map_settings.obstacle_margin
    clear = world.clearance_at(pos)
    bad = np.flatnonzero(clear < margin)
    if len(bad):
        i = int(bad[0])
        where = "inside a wall" if not world.is_free(pos[i:i + 1])[0] else \
            f"{clear[i]:.3f} m from a wall (map.obstacle_margin {margin})"
        raise ScenarioError("agents.positions", f"agent {i} starts {where}")
    raster = Raster.over(scenario.workspace, world.resolution)
    geo = walls.partition(raster)
    reached = geo.cells(pos).owner >= 0
    pts = raster.centres(np.flatnonzero(reached))
    r = scenario.agents.sensor_radius
    tree_pts = shapely.points(pts)
    for k, target in enumerate(scenario.targets):
        poly = shapely.Polygon(target)
        if not np.any(shapely.dwithin(poly, tree_pts, r)):
            raise ScenarioError(f"targets[{k}]", "no agent can reach within its sensor radius of it")
    return walls
