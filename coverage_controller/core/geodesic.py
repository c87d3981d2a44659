"""The geodesic partition: every free cell to the agent with the shortest free path to it.

On a map with walls a Euclidean Voronoi cell reaches through a wall into the
next room.  Here the distance is the length of the shortest path through free
space, on the raster's cells: 8-connected, a diagonal step only where both
cells beside it are passable too (a path never squeezes between two solid
cells touching at a corner), edge lengths ``h`` and ``h sqrt(2)``.  One
multi-source Dijkstra (:func:`.grid_kernels.multi_source_distances`) gives
each cell its distance to the nearest agent and that agent: a distance, down which an agent reads the way to its goal.

Two sets of cells:

- **free**: the cells that count for coverage (their centre is in free space);
- **passable**: free cells at least ``clearance`` from every obstacle (a
  robot's centre can be there).  The graph is over these, so no path hugs a
  wall closer than a robot can.  A free cell nearer a wall than that belongs
  to the agent of the passable cell nearest to it.

Chosen over fast marching (scikit-fmm): one Dijkstra gives the owner of each
cell directly, where fast marching gives a distance from one front (the owners
would need one run per agent).  Compiled with numba, as a bucket queue: scipy's
``csgraph.dijkstra`` is 4 to 5 times slower on the benchmark maps
(:mod:`.grid_kernels`).  The 8-neighbour distance over-estimates the Euclidean one by at
most 8 % (1.082 in the worst direction), the same for every agent, so the
partition's boundaries are those of the true geodesic one to within that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .geometry import finite_pairs
from .grid import Raster
from .grid_kernels import multi_source_distances, spread_to_anchors, spread_to_hanging, update_sources, walk_back
from .world_map import WorldMap

__all__ = ["GeodesicCells", "GeodesicPartition", "free_and_passable"]

#: distance fields from goal cells kept for agents whose goal lies in another agent's cell
_GOAL_FIELDS = 64


def free_and_passable(world: WorldMap, raster: Raster, clearance: float) -> tuple[np.ndarray, np.ndarray]:
    """Which cells of ``raster`` are free, and which are passable (``clearance`` from every obstacle).

    A raster cell is free when its centre lies in the workspace and in a free
    map cell; passable when, besides, the map's lower bound of the clearance
    at the centre's map cell, less half that cell's diagonal (the centre may
    lie anywhere in it), is at least ``clearance``.

    Parameters
    ----------
    world : WorldMap
    raster : Raster
    clearance : float
        Metres (>= 0).

    Returns
    -------
    free, passable : (ny, nx) bool
    """
    ny, nx = raster.shape
    gx, gy = np.meshgrid(raster.xs, raster.ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    iy, ix, on = world.cell_of(pts)
    free = (on & world.free[iy, ix]).reshape(ny, nx) & raster.inside
    lower = world.clearance[iy, ix] - math.sqrt(0.5) * world.resolution
    passable = free & (lower.reshape(ny, nx) >= clearance)
    return free, passable


@dataclass(frozen=True)
class GeodesicCells:
    """One step's partition.

    Attributes
    ----------
    owner : (ny * nx,) int
        The agent each raster cell belongs to; -1 for a cell that is not free or that no agent can reach.
    distance : (ny * nx,) float
        Length (m) of the shortest free path from the owner to the cell (to its passable anchor for a cell
        in a wall's band); inf where ``owner`` is -1.
    field : (ny * nx,) float
        The distances on the passable cells alone (inf elsewhere): what paths descend.
    """

    owner: np.ndarray
    distance: np.ndarray
    field: np.ndarray


class _Labels:
    """One incremental partition's state: the sources' cells and the labels of a full run (or of its updates)."""

    def __init__(self, src: np.ndarray, dist: np.ndarray, origin: np.ndarray, owner: np.ndarray,
                 distance: np.ndarray) -> None:
        self.src, self.dist, self.origin, self.owner, self.distance = src, dist, origin, owner, distance
        self.cells: GeodesicCells | None = None      # what was returned for these sources

    def copy(self) -> _Labels:
        return _Labels(self.src.copy(), self.dist.copy(), self.origin.copy(), self.owner.copy(),
                       self.distance.copy())


class GeodesicPartition:
    """The free cells of a raster as a graph, and its multi-source shortest paths.

    Parameters
    ----------
    raster : Raster
    free, passable : (ny, nx) bool
        :func:`free_and_passable`; ``passable`` within ``free``.
    incremental : bool
        Keep each keyed partition (:meth:`cells`' ``key``) and update it from the sources that moved, and end
        a path's Dijkstra from a goal once it reaches the agent.  Both are exact: the same cells, distances
        and waypoints as the full runs (``False``, the baseline ``covctl bench --map-case`` compares with).
    """

    def __init__(self, *, raster: Raster, free: np.ndarray, passable: np.ndarray, incremental: bool = True) -> None:
        self.raster = raster
        self.free = np.asarray(free, dtype=bool)
        self.passable = np.asarray(passable, dtype=bool) & self.free
        # the raster's edge is never passable: the kernels' moves need no bounds check (a robot's centre within
        # half a cell of the workspace's bounding box is outside the workspace barrier's margin anyway)
        if self.passable.ndim == 2 and min(self.passable.shape) > 0:
            self.passable[[0, -1], :] = False
            self.passable[:, [0, -1]] = False
        self.incremental = bool(incremental)
        ny, nx = raster.shape
        if self.free.shape != (ny, nx):
            raise ValueError(f"free must be {(ny, nx)}, got {self.free.shape}")
        self._cells = np.flatnonzero(self.passable.ravel())
        # every cell's anchor: the nearest passable cell (itself when passable); -1 when there is none
        self._any = np.full(ny * nx, -1, dtype=np.intp)
        if len(self._cells):
            iy, ix = ndimage.distance_transform_edt(~self.passable, return_distances=False, return_indices=True)
            self._any = (np.asarray(iy) * nx + np.asarray(ix)).ravel().astype(np.intp)
        self._anchor = np.where(self.free.ravel(), self._any, -1).astype(np.int64)   # the free cells' anchors
        self._free_flat = np.flatnonzero(self.free.ravel()).astype(np.int64)
        # the free cells hanging on each passable cell (CSR by anchor): what an update of that cell changes
        anchored = self._anchor[self._free_flat]
        keep = anchored >= 0
        order = np.argsort(anchored[keep], kind="stable")
        self._hang = self._free_flat[keep][order].astype(np.int64)
        counts = np.bincount(anchored[keep], minlength=ny * nx)
        self._hang_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        # the labels of each keyed partition, and the distance field from each recent goal cell (with the
        # distance below which it is exact: goals are sticky)
        self._labels: dict[str, _Labels] = {}
        self._goal_fields: dict[int, tuple[np.ndarray, float]] = {}
        # compile the kernels now (or load them from numba's cache), not in the first step
        self._full(np.zeros(0, dtype=np.int64))
        update_sources(self.passable, np.full(ny * nx, np.inf), np.full(ny * nx, -1, dtype=np.int64),
                       np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), raster.resolution)
        walk_back(np.zeros(ny * nx), self.passable, np.zeros(0, dtype=np.int64), np.zeros(0))
        spread_to_hanging(np.zeros(ny * nx), np.zeros(ny * nx, dtype=np.int64), np.zeros(0, dtype=np.int64),
                          self._hang_ptr, self._hang, np.zeros(ny * nx, dtype=np.int64), np.zeros(ny * nx))

    @property
    def n_passable(self) -> int:
        return len(self._cells)

    def source_cells(self, sites: np.ndarray) -> np.ndarray:
        """(N,) int: the cell each site starts from (its own cell, or the nearest passable one)."""
        return self._any[self.raster.index_of(np.asarray(sites, dtype=float).reshape(-1, 2))]

    def _full(self, src: np.ndarray, stop: int = -1) -> tuple[np.ndarray, np.ndarray, float]:
        return multi_source_distances(self.passable, src, self.raster.resolution, stop=stop)

    def _spread(self, dist: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        total = len(self._anchor)
        owner = np.full(total, -1, dtype=np.int64)
        distance = np.full(total, np.inf)
        spread_to_anchors(dist, origin, self._anchor, owner, distance, self._free_flat)
        return owner, distance

    def cells(self, sites: np.ndarray, *, active: np.ndarray | None = None, key: str | None = None,
              start_from: str | None = None) -> GeodesicCells:
        """The geodesic partition of the raster among ``sites``.

        Parameters
        ----------
        sites : (N, 2) float
            Agent positions (finite where active).
        active : (N,) bool, optional
            Agents that own cells (default all).
        key : str, optional
            With ``incremental``: the partition is kept under this name, and the next call with the same key and
            N is an update from the agents whose start cell changed (exact: the same result as a full run).
        start_from : str, optional
            With ``incremental``: update from the partition kept under this key instead (e.g. the explorers'
            cells from every agent's of this step: only the agents that do not explore change).

        Returns
        -------
        GeodesicCells
            Arrays of its own (later calls do not change them; read-only with ``key``).
        """
        s = np.asarray(sites, dtype=float).reshape(-1, 2)
        n = len(s)
        use = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool).reshape(n)
        total = self.raster.shape[0] * self.raster.shape[1]
        if not use.any() or len(self._cells) == 0:
            return GeodesicCells(np.full(total, -1, dtype=np.int64), np.full(total, np.inf), np.full(total, np.inf))
        src = np.full(n, -1, dtype=np.int64)
        src[use] = self.source_cells(s[use])
        # an agent that shares its cell with an earlier one owns nothing
        state = None
        if key is not None and self.incremental:
            state = self._labels.get(start_from if start_from is not None else key)
            if state is not None and start_from is not None:
                state = state.copy()
        if state is None or len(state.src) != n:
            dist, origin, _ = self._full(src)
            owner, distance = self._spread(dist, origin)
            state = _Labels(src, dist, origin, owner, distance)
        elif not np.array_equal(state.src, src):
            changed = update_sources(self.passable, state.dist, state.origin, state.src, src, self.raster.resolution)
            state.src = src
            state.cells = None
            if changed is None:
                state.owner, state.distance = self._spread(state.dist, state.origin)
            else:
                spread_to_hanging(state.dist, state.origin, changed, self._hang_ptr, self._hang, state.owner,
                                  state.distance)
        if key is not None and self.incremental:
            self._labels[key] = state
            if state.cells is None:                    # copies, read-only: kept while no source changes
                state.cells = GeodesicCells(*(np.array(a) for a in (state.owner, state.distance, state.dist)))
                for a in (state.cells.owner, state.cells.distance, state.cells.field):
                    a.setflags(write=False)
            return state.cells
        return GeodesicCells(state.owner, state.distance, state.dist)

    def waypoints(self, parts: GeodesicCells, sites: np.ndarray, goals: np.ndarray, *,
                  lookahead: float) -> np.ndarray:
        """Where each agent heads for its goal: the point of its shortest path ``lookahead`` metres along.

        The path is the path tree's, from the goal's cell back to the agent;
        a goal nearer than ``lookahead`` along the path is returned as it is.
        A goal in another agent's cell is reached by a path of its own (one
        more Dijkstra, from the goal).

        Parameters
        ----------
        parts : GeodesicCells
            This step's partition of the same sites.
        sites, goals : (N, 2) float
        lookahead : float
            Metres (> 0).

        Returns
        -------
        (N, 2) float, a new array.
        """
        s, out, ok = finite_pairs(sites, goals)
        if len(ok) == 0 or len(self._cells) == 0:
            return out
        gcell = self.raster.index_of(out[ok])
        mine = parts.owner[gcell] == ok
        for k in ok[~mine]:
            out[k] = self._towards(s[k], out[k], lookahead)
        ok, gcell = ok[mine], gcell[mine]
        node = self._anchor[gcell]
        start = parts.field[node]
        src_dist = parts.field[self.source_cells(s[ok])]
        far = start - src_dist > lookahead
        ok, node = ok[far], node[far]
        if len(ok):
            end = walk_back(parts.field, self.passable, node.astype(np.int64), src_dist[far] + lookahead)
            out[ok] = self.raster.centres(end)
        return out

    def _goal_field(self, gcell: int, start: int) -> np.ndarray:
        """The distance field from ``gcell``, exact at least up to ``start``'s distance (cached per goal cell).

        With ``incremental`` the Dijkstra ends once ``start`` is settled: every cell nearer the goal is then
        exact, and every other cell's value is above ``start``'s, so a descent from ``start`` is the same as on
        the whole field.
        """
        hit = self._goal_fields.pop(gcell, None)
        if hit is None or not hit[0][start] < hit[1]:
            field, _, bound = self._full(np.array([gcell], dtype=np.int64), stop=start if self.incremental else -1)
            hit = (field, bound)
        self._goal_fields[gcell] = hit                    # the most recent last
        while len(self._goal_fields) > _GOAL_FIELDS:
            self._goal_fields.pop(next(iter(self._goal_fields)))
        return hit[0]

    def _towards(self, site: np.ndarray, goal: np.ndarray, lookahead: float) -> np.ndarray:
        """The point ``lookahead`` along the shortest free path from ``site`` to ``goal`` (the goal when nearer
        or unreachable)."""
        gcell = self._any[self.raster.index_of(goal[None])]
        start = self._any[self.raster.index_of(site[None])]
        if gcell[0] < 0 or start[0] < 0:
            return goal
        field = self._goal_field(int(gcell[0]), int(start[0]))
        d = field[start[0]]
        if not np.isfinite(d) or d <= lookahead:
            return goal
        end = walk_back(field, self.passable, start.astype(np.int64), np.array([d - lookahead]))
        return self.raster.centres(end)[0]
