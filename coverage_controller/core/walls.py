"""A map's walls as the controller uses them: free rasters, geodesic partitions, the obstacle barrier.

With no map the controller is what it was (the paper's runs bit for bit).  With
one (:class:`Walls`):

- the rasters count only free space: a cell whose centre is solid is no part
  of the workspace, so neither density nor exploration ever lies in a wall;
- the partition is geodesic (:mod:`.geodesic`), on the fine raster: for the
  detected region, and (read at the coarse cells' centres) for the explorers;
  each step updates last step's cells from the agents that moved;
- every agent heads along its shortest free path to its goal (kept
  ``obstacle_margin`` and a cell from the walls), ``lookahead`` metres ahead
  (:meth:`.geodesic.GeodesicPartition.waypoints`): down the step's distance
  field for a goal in its own cell, down a field from the goal otherwise;
- the CBF-QP gets the obstacle rows (:mod:`.obstacle_barrier`);
- a report's footprint is what lies in line of sight (:mod:`.visibility`): a
  cell behind a wall is neither explored nor a miss, and the space to explore
  is the free cells a sensor sees from where the robots' paths go.
"""

from __future__ import annotations

from .geodesic import GeodesicPartition, free_and_passable
from .grid import Raster
from .obstacle_barrier import ObstacleBarrier
from .visibility import LineOfSight
from .world_map import MapSettings, WorldMap

__all__ = ["MapSettings", "Walls"]


class Walls:
    """A map and its settings, and what the controller derives from them.

    Parameters
    ----------
    world : WorldMap
    settings : MapSettings
    incremental : bool
        The geodesic partitions keep their cells and update them from the agents that moved, and a path's
        Dijkstra from a goal ends at the agent (:class:`~.geodesic.GeodesicPartition`); exact either way.
        False: full runs every step (the baseline ``covctl bench --map-case`` compares with).
    """

    def __init__(self, world: WorldMap, settings: MapSettings | None = None, *, incremental: bool = True) -> None:
        self.world = world
        self.settings = settings if settings is not None else MapSettings()
        self.incremental = bool(incremental)
        self.barrier = ObstacleBarrier(world, margin=self.settings.obstacle_margin)
        self.sight = LineOfSight(world)

    def free_raster(self, raster: Raster) -> Raster:
        """``raster`` with only the cells whose centre is in free space inside."""
        free, _ = free_and_passable(self.world, raster, 0.0)
        inside = free & raster.inside
        inside.setflags(write=False)
        return Raster(origin=raster.origin, resolution=raster.resolution, shape=raster.shape, inside=inside)

    def seeable_raster(self, raster: Raster, *, radius: float, viewpoints: GeodesicPartition) -> Raster:
        """``raster`` with only the cells a sensor of ``radius`` sees from a cell the partition's paths use.

        The viewpoints are ``viewpoints``' passable cells (``obstacle_margin`` and a cell from every wall):
        a free cell that no robot on them can see (in a slot of a wall, round a corner) is no part of the
        space to explore, as a cell no explorer can reach is not.
        """
        where = Raster(origin=viewpoints.raster.origin, resolution=viewpoints.raster.resolution,
                       shape=viewpoints.raster.shape, inside=viewpoints.passable)
        inside = self.sight.seeable(raster, radius=radius, viewpoints=where) & raster.inside
        inside.setflags(write=False)
        return Raster(origin=raster.origin, resolution=raster.resolution, shape=raster.shape, inside=inside)

    def partition(self, raster: Raster) -> GeodesicPartition:
        """The geodesic partition over ``raster``: paths keep ``obstacle_margin`` and a cell more from walls."""
        free, passable = free_and_passable(self.world, raster, self.settings.obstacle_margin + raster.resolution)
        return GeodesicPartition(raster=raster, free=free & raster.inside, passable=passable & raster.inside,
                                 incremental=self.incremental)
