"""A map as the core sees it: which cells are free, which are solid, how far each is from a wall.

The layers above build a :class:`WorldMap` from a map_server file or a
``nav_msgs/OccupancyGrid`` (:mod:`coverage_controller.interface.map_io`); the
core never parses a file or a message.  The raster is the OccupancyGrid's:
row 0 is the row at the origin's ``y`` (the bottom of the map), column 0 the
column at its ``x``, so cell ``(iy, ix)`` covers
``[x0 + ix h, x0 + (ix + 1) h] x [y0 + iy h, y0 + (iy + 1) h]``.

Which cells are traversable:

- ``0 <= value <= free_max`` is free (``free_max`` 0: only the cells a
  map_server trinary or scale map, or slam_toolbox, calls free);
- ``-1`` (unknown) is solid unless ``unknown_free``;
- every other value (up to 100) is solid, and so is everything outside the map.

Solid cells are squares: the obstacle set is their union, closed.  The
boundary of that set is a list of axis-aligned segments
(:meth:`WorldMap.boundary_segments`), the cell edges between a solid and a
free cell, merged along each row and column; the obstacle barrier
(:mod:`.obstacle_barrier`) keeps robots off them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy import ndimage

from .deadlock import DeadlockConfig
from .errors import ConfigError, CoverageError

__all__ = ["MapError", "MapSettings", "WorldMap", "rasterise_obstacles"]


class MapError(CoverageError, ValueError):
    """A map that cannot be used: the message says why, in one line."""


_SQRT_HALF = math.sqrt(0.5)


@dataclass(frozen=True, eq=False)
class WorldMap:
    """An occupancy raster in the world frame: free / solid cells, distances to the solid ones.

    Build it with :meth:`from_occupancy`, which validates; the attributes are read-only arrays.

    Attributes
    ----------
    occupancy : (ny, nx) int8
        OccupancyGrid values: -1 unknown, 0 free ... 100 occupied; row 0 at the bottom.
    origin : (2,) float
        World position of the lower-left corner of cell (0, 0).
    resolution : float
        Cell side (m).
    free : (ny, nx) bool
        The traversable cells.
    """

    occupancy: np.ndarray
    origin: np.ndarray
    resolution: float
    free_max: int
    unknown_free: bool
    free: np.ndarray
    _cache: dict[str, object] = field(default_factory=dict, repr=False)

    @classmethod
    def from_occupancy(cls, values: np.ndarray | Sequence[int], *, width: int, height: int, resolution: float,
                       origin: Sequence[float], yaw: float = 0.0, free_max: int = 0,
                       unknown_free: bool = False) -> WorldMap:
        """A map of ``height`` rows of ``width`` OccupancyGrid values, row-major from the bottom row.

        Parameters
        ----------
        values : (height * width,) or (height, width) int
            -1 (unknown) or 0..100.
        width, height : int
            Cells (> 0).
        resolution : float
            Cell side (m, finite, > 0).
        origin : (2,) float
            The lower-left corner of cell (0, 0) (finite).
        yaw : float
            The map's rotation; only 0 is supported (a rotated map is refused).
        free_max : int
            Largest value that is free (0..100).
        unknown_free : bool
            Whether unknown cells are traversable.

        Raises
        ------
        MapError
            A shape, resolution, origin or value that cannot be used, or a map without a free cell.
        """
        if not (isinstance(width, (int, np.integer)) and isinstance(height, (int, np.integer))) \
                or width <= 0 or height <= 0:
            raise MapError(f"map: width and height must be positive integers, got {width} x {height}")
        res = float(resolution)
        if not math.isfinite(res) or res <= 0.0:
            raise MapError(f"map: resolution must be a positive finite number of metres, got {resolution!r}")
        # nav_msgs/MapMetaData's resolution is a float32: a map read from a file is the map its message carries,
        # so the controller, the simulator and a re-run from the bag's map see the same cells.  The resolution is
        # the shortest decimal that float32 holds (0.05 from a file and 0.0500000007 from a message are both
        # 0.05): a map's cells are where a float64 decimal puts them (a point at 0.1 is on a cell edge, not
        # 3e-8 m short of it), the same from a file, a scenario's polygons and a message
        res = float(np.format_float_positional(np.float32(res), unique=True, trim="-"))
        if res <= 0.0:
            raise MapError(f"map: resolution must be a positive finite number of metres, got {resolution!r}")
        org = np.asarray(origin, dtype=float).reshape(-1)
        if org.shape != (2,) or not np.all(np.isfinite(org)):
            raise MapError(f"map: origin must be two finite numbers, got {list(np.asarray(origin).ravel())}")
        if not math.isfinite(float(yaw)):
            raise MapError(f"map: origin yaw must be finite, got {yaw!r}")
        if abs(math.remainder(float(yaw), 2 * math.pi)) > 1e-9:
            raise MapError(f"map: origin yaw must be 0 (a rotated map is not supported), got {yaw!r}")
        if not 0 <= int(free_max) <= 100:
            raise MapError(f"map: free_max must be in 0..100, got {free_max}")
        raw = np.asarray(values)
        if raw.size != int(width) * int(height):
            raise MapError(f"map: {raw.size} values for {width} x {height} cells")
        if raw.dtype.kind not in "iu":
            raise MapError(f"map: values must be integers, got {raw.dtype}")
        grid = raw.astype(np.int16).reshape(int(height), int(width))
        bad = (grid < -1) | (grid > 100)
        if bad.any():
            raise MapError(f"map: {int(bad.sum())} values outside -1..100 (the first is {int(grid[bad][0])})")
        occ = grid.astype(np.int8)
        free = (occ >= 0) & (occ <= int(free_max))
        if unknown_free:
            free |= occ < 0
        if not free.any():
            raise MapError("map: no free cell")
        occ.setflags(write=False)
        free.setflags(write=False)
        org.setflags(write=False)
        return cls(occupancy=occ, origin=org, resolution=res, free_max=int(free_max),
                   unknown_free=bool(unknown_free), free=free)

    # ------------------------------------------------------------------ geometry

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx)."""
        return (int(self.occupancy.shape[0]), int(self.occupancy.shape[1]))

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the whole map."""
        ny, nx = self.shape
        x0, y0 = float(self.origin[0]), float(self.origin[1])
        return (x0, y0, x0 + nx * self.resolution, y0 + ny * self.resolution)

    @property
    def rectangle(self) -> np.ndarray:
        """(4, 2) float: the map's outline, counter-clockwise (a workspace polygon)."""
        x0, y0, x1, y1 = self.bounds
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    @property
    def n_free(self) -> int:
        return int(np.count_nonzero(self.free))

    def cell_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Row, column and whether each point lies on the map: ``(K,) int, (K,) int, (K,) bool``.

        Rows and columns of points off the map are clipped to it.
        """
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            fx = np.floor((p[:, 0] - self.origin[0]) / self.resolution)
            fy = np.floor((p[:, 1] - self.origin[1]) / self.resolution)
        ny, nx = self.shape
        on = np.isfinite(fx) & np.isfinite(fy) & (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny)
        ix = np.where(on, fx, 0).astype(np.intp)
        iy = np.where(on, fy, 0).astype(np.intp)
        return iy, ix, on

    def is_free(self, points: np.ndarray) -> np.ndarray:
        """(K,) bool: the point is on the map, in a free cell."""
        iy, ix, on = self.cell_of(points)
        return on & self.free[iy, ix]

    def centres(self, iy: np.ndarray, ix: np.ndarray) -> np.ndarray:
        """(K, 2) float: the centres of cells ``(iy, ix)``."""
        h = self.resolution
        return np.column_stack([self.origin[0] + (np.asarray(ix) + 0.5) * h,
                                self.origin[1] + (np.asarray(iy) + 0.5) * h])

    # ------------------------------------------------------------------ distances

    def _edt(self) -> tuple[np.ndarray, np.ndarray]:
        got = self._cache.get("edt")
        if got is None:
            # a border of solid cells round the map: outside it is solid too
            padded = np.pad(self.free, 1, constant_values=False)
            dist, idx = ndimage.distance_transform_edt(padded, return_indices=True)
            got = (np.asarray(dist)[1:-1, 1:-1] * self.resolution, np.asarray(idx)[:, 1:-1, 1:-1] - 1)
            self._cache["edt"] = got
        return got  # type: ignore[return-value]

    @property
    def distance_field(self) -> np.ndarray:
        """(ny, nx) float: metres from each cell's centre to the nearest solid cell's centre (0 on solid)."""
        return self._edt()[0]

    @property
    def clearance(self) -> np.ndarray:
        """(ny, nx) float: a lower bound of the distance from each cell's centre to the obstacle set (m).

        The distance to a solid square is at least the distance to its centre
        less half its diagonal: ``distance_field - h / sqrt(2)``, at least 0.
        """
        got = self._cache.get("clearance")
        if got is None:
            got = np.maximum(self.distance_field - _SQRT_HALF * self.resolution, 0.0)
            got.setflags(write=False)
            self._cache["clearance"] = got
        return got  # type: ignore[return-value]

    def clearance_at(self, points: np.ndarray) -> np.ndarray:
        """(K,) float: the exact distance from each point to the obstacle set (0 inside it).

        Exact over the solid squares of the point's neighbourhood: the
        distance field gives the radius to look within.
        """
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.zeros(len(p))
        iy, ix, on = self.cell_of(p)
        h = self.resolution
        for k in np.flatnonzero(on & self.free[iy, ix]):
            reach = self.distance_field[iy[k], ix[k]] + 2 * h
            out[k] = self._exact_distance(p[k], reach)
        return out

    def _exact_distance(self, point: np.ndarray, reach: float) -> float:
        h = self.resolution
        ny, nx = self.shape
        c0 = int(math.floor((point[0] - reach - self.origin[0]) / h)) - 1
        c1 = int(math.floor((point[0] + reach - self.origin[0]) / h)) + 2
        r0 = int(math.floor((point[1] - reach - self.origin[1]) / h)) - 1
        r1 = int(math.floor((point[1] + reach - self.origin[1]) / h)) + 2
        rows = np.arange(r0, r1)
        cols = np.arange(c0, c1)
        gy, gx = np.meshgrid(rows, cols, indexing="ij")
        inside = (gy >= 0) & (gy < ny) & (gx >= 0) & (gx < nx)
        solid = np.ones(gy.shape, dtype=bool)
        solid[inside] = ~self.free[gy[inside], gx[inside]]
        lo_x = self.origin[0] + gx[solid] * h
        lo_y = self.origin[1] + gy[solid] * h
        dx = np.maximum(np.maximum(lo_x - point[0], point[0] - (lo_x + h)), 0.0)
        dy = np.maximum(np.maximum(lo_y - point[1], point[1] - (lo_y + h)), 0.0)
        return float(np.sqrt(dx * dx + dy * dy).min(initial=math.inf))

    def nearest_free_index(self) -> np.ndarray:
        """(2, ny, nx) int: for each cell, the row and column of the nearest free cell (itself when free)."""
        got = self._cache.get("nearest_free")
        if got is None:
            _, idx = ndimage.distance_transform_edt(~self.free, return_indices=True)
            got = np.asarray(idx)
            self._cache["nearest_free"] = got
        return got  # type: ignore[return-value]

    # ------------------------------------------------------------------ the obstacle boundary

    def boundary_segments(self) -> tuple[np.ndarray, np.ndarray]:
        """The boundary of the obstacle set: ``(S, 2)`` start and ``(S, 2)`` end points.

        Every cell edge between a free cell and a solid one (or the outside
        of the map), merged into maximal straight runs along each row and
        column.  A point in free space is at the same distance from the
        obstacle set as from the nearest of these segments.
        """
        got = self._cache.get("segments")
        if got is None:
            got = _boundary_segments(self.free, self.origin, self.resolution)
            self._cache["segments"] = got
        return got  # type: ignore[return-value]


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximal runs of True along axis 1 of ``mask`` (R, L): (row, start, stop) with stop exclusive."""
    padded = np.pad(mask, ((0, 0), (1, 1)), constant_values=False).astype(np.int8)
    d = np.diff(padded, axis=1)
    r_start, c_start = np.nonzero(d == 1)
    r_stop, c_stop = np.nonzero(d == -1)
    return r_start, c_start, c_stop


def _boundary_segments(free: np.ndarray, origin: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    ny, nx = free.shape
    solid = np.pad(~free, 1, constant_values=True)            # (ny + 2, nx + 2), outside solid
    f = ~solid
    starts: list[np.ndarray] = []
    ends: list[np.ndarray] = []
    # horizontal edges: between padded rows r and r + 1 (the line y = origin_y + r h in map rows), where one
    # side is free and the other solid
    edge_h = f[:-1, 1:-1] != f[1:, 1:-1]                       # (ny + 1, nx)
    rows, c0, c1 = _runs(edge_h)
    y = origin[1] + rows * h
    starts.append(np.column_stack([origin[0] + c0 * h, y]))
    ends.append(np.column_stack([origin[0] + c1 * h, y]))
    edge_v = f[1:-1, :-1] != f[1:-1, 1:]                       # (ny, nx + 1)
    cols, r0, r1 = _runs(edge_v.T)
    x = origin[0] + cols * h
    starts.append(np.column_stack([x, origin[1] + r0 * h]))
    ends.append(np.column_stack([x, origin[1] + r1 * h]))
    a = np.concatenate(starts).astype(float)
    b = np.concatenate(ends).astype(float)
    a.setflags(write=False)
    b.setflags(write=False)
    return a, b


@dataclass(frozen=True)
class MapSettings:
    """How the controller treats a map (the scenario's ``map`` section).

    Attributes
    ----------
    obstacle_margin : float
        Metres every robot's centre keeps from every obstacle: the body radius plus a guard.  0.15 m: the
        radius of a small differential-drive base (0.1 m) with 5 cm to spare.
    lookahead : float
        Metres along its shortest path an agent heads for, when its goal is farther.
    free_max : int
        Largest OccupancyGrid value that is free (0: only cells a map calls free).
    unknown_free : bool
        Unknown cells (-1) are traversable (default not).
    resolution : float
        Cell side (m) of the map rasterised from a scenario's obstacle polygons.
    deadlock : DeadlockConfig
        The narrow-passage rule: a standstill short of the goal resolved by a sidestep (:mod:`.deadlock`).
    """

    obstacle_margin: float = 0.15
    lookahead: float = 1.0
    free_max: int = 0
    unknown_free: bool = False
    resolution: float = 0.05
    deadlock: DeadlockConfig = field(default_factory=DeadlockConfig)

    def __post_init__(self) -> None:
        for key in ("obstacle_margin", "lookahead", "resolution"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(key, f"must be a positive finite number, got {v!r}")
        if isinstance(self.free_max, bool) or not isinstance(self.free_max, int) or not 0 <= self.free_max <= 100:
            raise ConfigError("free_max", f"must be an integer in 0..100, got {self.free_max!r}")
        if not isinstance(self.unknown_free, bool):
            raise ConfigError("unknown_free", f"must be true or false, got {self.unknown_free!r}")
        if not isinstance(self.deadlock, DeadlockConfig):
            raise ConfigError("deadlock", f"must be a mapping of the deadlock rule's settings, got {self.deadlock!r}")


def rasterise_obstacles(*, workspace: Sequence[Sequence[float]], obstacles: Sequence[Sequence[Sequence[float]]],
                        resolution: float) -> WorldMap:
    """A map of a workspace polygon with polygonal obstacles (holes).

    A cell is free when its square lies in the workspace and meets no
    obstacle (a cell an obstacle only touches is solid: the map errs on the
    side of the wall).

    Parameters
    ----------
    workspace : (V, 2) float
    obstacles : sequence of (K, 2) float
    resolution : float
        Cell side (m).

    Raises
    ------
    MapError
        A resolution that cannot be used, an obstacle that is not a valid polygon, no free cell.
    """
    res = float(resolution)
    if not math.isfinite(res) or res <= 0.0:
        raise MapError(f"map: resolution must be a positive finite number of metres, got {resolution!r}")
    ws = shapely.Polygon(workspace)
    holes = []
    for i, ob in enumerate(obstacles):
        poly = shapely.Polygon(ob)
        if not poly.is_valid or poly.area <= 0.0:
            raise MapError(f"obstacles[{i}]: not a valid polygon with an area")
        holes.append(poly)
    x0, y0, x1, y1 = ws.bounds
    nx = max(1, int(math.ceil((x1 - x0) / res - 1e-9)))
    ny = max(1, int(math.ceil((y1 - y0) / res - 1e-9)))
    gx, gy = np.meshgrid(x0 + np.arange(nx) * res, y0 + np.arange(ny) * res)
    eps = 1e-9 * res                       # the last row and column end on the workspace's edge, to rounding
    boxes = shapely.box(gx.ravel() + eps, gy.ravel() + eps, gx.ravel() + res - eps, gy.ravel() + res - eps)
    free = shapely.covers(ws, boxes)
    if holes:
        blocked = shapely.union_all(holes)
        shapely.prepare(blocked)
        free &= ~shapely.intersects(blocked, boxes)
    values = np.where(free, 0, 100).astype(np.int8)
    return WorldMap.from_occupancy(values, width=nx, height=ny, resolution=res, origin=(x0, y0))
