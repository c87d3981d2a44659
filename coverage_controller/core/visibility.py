"""Line of sight: the part of a sensor's disk that a real sensor sees past a map's walls.

A point ``p`` of the disk of radius ``r`` about ``o`` is *visible* when the
segment ``[o, p]`` crosses no solid cell of the map (:class:`.WorldMap`:
solid cells are closed squares, everything off the map is solid).  From an
origin inside a solid cell nothing is visible.  One rule, two forms:

- a **raster mask** (:meth:`LineOfSight.window_mask`): the cells of any
  raster whose centre is visible, within the disk ``|c - o| <= r`` (the
  controller's explored map and the evidence's misses,
  :class:`.detected.DetectedMap`).  Each centre's segment is walked through
  the map's cells (Amanatides and Woo's grid traversal), compiled with numba:
  exact, and about ``r / h`` steps per cell.
- a **polygon** (:meth:`LineOfSight.footprints`): the visibility polygon of
  the origin among the walls' boundary segments within the disk's box, by an
  angular sweep (a ray just either side of every segment end and box corner;
  between two consecutive rays the nearest segment is one and the same, so
  its hits are joined by a straight edge), intersected with the polygonised
  disk (:func:`.geometry.footprints`).  The simulator's Detection regions are
  the targets' parts in it, and ground-truth sensing asks whether it meets a
  target (:func:`.geometry.sensing`).

The two agree to a cell: a cell centre that one holds and the other does not
lies on the polygon's edge, on a wall's face (where the cell convention of
:func:`_clear` decides) or between the circle and the polygonised disk
(within ``r (1 - cos(pi / 64))``, 1.2 mm at 1 m); the rays' angular offset
of ``1e-9`` rad either side of a corner moves a shadow's edge by about
``1e-9`` m.  An origin whose clearance is at least ``r`` sees the whole
disk: both forms skip the walk there, and the polygon is the footprint
itself.  ``test/core/test_visibility.py`` checks both against shapely on
seeded random maps.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import shapely

from .geometry import footprints as disk_footprints
from .grid import Raster
from .world_map import WorldMap

__all__ = ["LineOfSight"]

#: the angular offset (rad) of the rays either side of a segment end: at 1.5 m, 1.5e-9 m off the true shadow
_EPS_ANGLE = 1e-9


#: a crossing this near (in the segment's parameter, 0..1) the segment's end, or this near another, is at it
_T_TOL = 1e-9


@numba.njit(cache=True, nogil=True)
def _solid_at(solid: np.ndarray, ix: int, iy: int) -> bool:  # pragma: no cover - compiled
    ny, nx = solid.shape
    return ix < 0 or ix >= nx or iy < 0 or iy >= ny or solid[iy, ix]


@numba.njit(cache=True, nogil=True)
def _axis(u0: float, iu: int, du: float) -> tuple[int, float, float]:  # pragma: no cover - compiled
    """Along one axis of a segment starting at ``u0`` (in cell ``iu``) and changing by ``du``: the step (-1, 0,
    1), the change of the parameter t (0 at the start, 1 at the end) from one cell edge to the next, and t at
    the first edge crossed."""
    if du > 0.0:
        return 1, 1.0 / du, (iu + 1 - u0) / du
    if du < 0.0:
        return -1, -1.0 / du, (u0 - iu) / -du
    return 0, np.inf, np.inf


@numba.njit(cache=True, nogil=True)
def _clear(solid: np.ndarray, u0: float, v0: float, u1: float, v1: float) -> bool:  # pragma: no cover - compiled
    """Whether the segment from ``(u0, v0)`` to ``(u1, v1)`` (in map cells) crosses no solid cell (off the map is
    solid): the cells whose inside the segment passes through, in order (Amanatides and Woo), and its ends' cells.

    A point's cell is ``floor`` of its coordinates (:meth:`.WorldMap.cell_of`), so an end on a cell edge is in
    the cell above or right of it, as the rasters' free cells are decided (:func:`.geodesic.free_and_passable`).
    A segment through a cell corner goes on to the diagonal cell: the two beside it are only touched at a point.
    """
    ix = int(math.floor(u0))
    iy = int(math.floor(v0))
    if _solid_at(solid, ix, iy) or _solid_at(solid, int(math.floor(u1)), int(math.floor(v1))):
        return False
    sx, tdx, tmx = _axis(u0, ix, u1 - u0)
    sy, tdy, tmy = _axis(v0, iy, v1 - v0)
    while min(tmx, tmy) < 1.0 - _T_TOL:
        if tmx < tmy - _T_TOL:
            ix += sx
            tmx += tdx
        elif tmy < tmx - _T_TOL:
            iy += sy
            tmy += tdy
        else:
            ix += sx
            iy += sy
            tmx += tdx
            tmy += tdy
        if _solid_at(solid, ix, iy):
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _window_mask(solid: np.ndarray, map_origin: np.ndarray, map_h: float, raster_origin: np.ndarray,
                 raster_h: float, rows: np.ndarray, cols: np.ndarray, origins: np.ndarray, radii: np.ndarray,
                 clearance: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """(K, W, W) bool: window cells whose centre lies in report k's disk and is in line of sight of its origin.

    The origin's cell's clearance less half its diagonal is a distance within which no wall lies: a centre
    strictly nearer is seen without a walk (and the whole disk when that distance is at least the radius).
    """
    kk, w = rows.shape
    ny, nx = solid.shape
    out = np.zeros((kk, w, w), np.bool_)
    half_diagonal = math.sqrt(0.5) * map_h
    for k in range(kk):
        ox = origins[k, 0]
        oy = origins[k, 1]
        r2 = radii[k] * radii[k]
        u0 = (ox - map_origin[0]) / map_h
        v0 = (oy - map_origin[1]) / map_h
        cx = int(math.floor(u0))
        cy = int(math.floor(v0))
        free = 0 <= cx < nx and 0 <= cy < ny and not solid[cy, cx]
        # no wall nearer the origin than this: a centre strictly nearer is seen without a walk
        near = max(clearance[cy, cx] - half_diagonal, 0.0) if free else 0.0
        open_disk = near >= radii[k]
        near2 = near * near
        for i in range(w):
            y = raster_origin[1] + (rows[k, i] + 0.5) * raster_h
            dy = y - oy
            for j in range(w):
                x = raster_origin[0] + (cols[k, j] + 0.5) * raster_h
                dx = x - ox
                if dx * dx + dy * dy > r2:
                    continue
                if open_disk or dx * dx + dy * dy < near2:
                    out[k, i, j] = True
                else:
                    out[k, i, j] = _clear(solid, u0, v0, (x - map_origin[0]) / map_h, (y - map_origin[1]) / map_h)
    return out


@numba.njit(cache=True, nogil=True)
def _visibility_ring(ox: float, oy: float, half: float, a: np.ndarray, b: np.ndarray,
                     eps: float) -> np.ndarray:  # pragma: no cover - compiled
    """(R, 2) float: the visibility polygon of ``(ox, oy)`` within the square of half-width ``half`` about it.

    ``a``, ``b`` (S, 2): the walls' boundary segments, axis-aligned.  Those meeting the square are clipped to it
    (a segment's end is where the nearest wall may change), the square's edges are added (every ray meets
    one), and a ray is cast just either side (``eps`` rad) of every segment end: its first hit is a vertex,
    counter-clockwise from the ray at -pi.
    """
    x0 = ox - half
    y0 = oy - half
    x1 = ox + half
    y1 = oy + half
    m = len(a)
    sa = np.empty((m + 4, 2))
    sb = np.empty((m + 4, 2))
    k = 0
    for s in range(m):
        lox = min(a[s, 0], b[s, 0])
        hix = max(a[s, 0], b[s, 0])
        loy = min(a[s, 1], b[s, 1])
        hiy = max(a[s, 1], b[s, 1])
        if hix < x0 or lox > x1 or hiy < y0 or loy > y1:
            continue
        lox = min(max(lox, x0), x1)
        hix = min(max(hix, x0), x1)
        loy = min(max(loy, y0), y1)
        hiy = min(max(hiy, y0), y1)
        if hix - lox <= 0.0 and hiy - loy <= 0.0:
            continue
        sa[k, 0] = lox
        sa[k, 1] = loy
        sb[k, 0] = hix
        sb[k, 1] = hiy
        k += 1
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    for c in range(4):
        sa[k, 0] = corners[c, 0]
        sa[k, 1] = corners[c, 1]
        sb[k, 0] = corners[(c + 1) % 4, 0]
        sb[k, 1] = corners[(c + 1) % 4, 1]
        k += 1
    angles = np.empty(4 * k)
    for s in range(k):
        ta = math.atan2(sa[s, 1] - oy, sa[s, 0] - ox)
        tb = math.atan2(sb[s, 1] - oy, sb[s, 0] - ox)
        angles[4 * s] = ta - eps
        angles[4 * s + 1] = ta + eps
        angles[4 * s + 2] = tb - eps
        angles[4 * s + 3] = tb + eps
    angles.sort()
    out = np.empty((len(angles), 2))
    for r in range(len(angles)):
        dx = math.cos(angles[r])
        dy = math.sin(angles[r])
        best = np.inf
        for s in range(k):
            ex = sb[s, 0] - sa[s, 0]
            ey = sb[s, 1] - sa[s, 1]
            den = dx * ey - dy * ex
            if den == 0.0:
                continue                                    # parallel: the rays either side meet it
            wx = sa[s, 0] - ox
            wy = sa[s, 1] - oy
            t = (wx * ey - wy * ex) / den
            u = (wx * dy - wy * dx) / den
            if t > 0.0 and 0.0 <= u <= 1.0 and t < best:
                best = t
        out[r, 0] = ox + best * dx
        out[r, 1] = oy + best * dy
    return out


@numba.njit(cache=True, nogil=True)
def _seen_from_any(solid: np.ndarray, map_origin: np.ndarray, map_h: float, view: np.ndarray,
                   view_origin: np.ndarray, view_h: float, pts: np.ndarray, radius: float,
                   offsets: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """(K,) bool: some viewpoint cell (``view``) centre within ``radius`` of each point has a clear segment to it.

    ``offsets`` (M, 2): (row, column) steps from the point's own viewpoint-raster cell, nearest first, so that
    the search usually stops at the first few.
    """
    ny, nx = view.shape
    out = np.zeros(len(pts), np.bool_)
    r2 = radius * radius
    for k in range(len(pts)):
        px = pts[k, 0]
        py = pts[k, 1]
        fx = int(math.floor((px - view_origin[0]) / view_h))
        fy = int(math.floor((py - view_origin[1]) / view_h))
        u1 = (px - map_origin[0]) / map_h
        v1 = (py - map_origin[1]) / map_h
        for m in range(len(offsets)):
            r = fy + offsets[m, 0]
            c = fx + offsets[m, 1]
            if r < 0 or r >= ny or c < 0 or c >= nx or not view[r, c]:
                continue
            x = view_origin[0] + (c + 0.5) * view_h
            y = view_origin[1] + (r + 0.5) * view_h
            if (x - px) ** 2 + (y - py) ** 2 > r2:
                continue
            if _clear(solid, (x - map_origin[0]) / map_h, (y - map_origin[1]) / map_h, u1, v1):
                out[k] = True
                break
    return out


class LineOfSight:
    """What a disk sensor sees past the walls of ``world`` (the module's rule, as a mask and as a polygon).

    Parameters
    ----------
    world : WorldMap
        The walls: its solid cells (not ``free``) block the view, and so does everything off the map.
    """

    def __init__(self, world: WorldMap) -> None:
        self.world = world
        self._solid = np.ascontiguousarray(~world.free)
        self._map_origin = np.asarray(world.origin, dtype=float).copy()
        self._clearance = np.ascontiguousarray(world.clearance)
        a, b = world.boundary_segments()
        self._a = np.ascontiguousarray(a, dtype=float)
        self._b = np.ascontiguousarray(b, dtype=float)

    def open_disk(self, origins: np.ndarray, radii: np.ndarray | float) -> np.ndarray:
        """(K,) bool: no wall within the disk of each origin (its whole disk is visible), from the map's clearance.

        Conservative: the distance from a point to the walls is at least its cell's clearance less half the
        cell's diagonal.
        """
        return self._free_open(origins, radii)[1]

    def _free_open(self, origins: np.ndarray, radii: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(K,) bool each: the origin is in a free cell; besides, no wall lies within its disk."""
        o = np.asarray(origins, dtype=float).reshape(-1, 2)
        r = np.broadcast_to(np.asarray(radii, dtype=float), (len(o),))
        iy, ix, on = self.world.cell_of(o)
        free = on & self.world.free[iy, ix]
        clear = self._clearance[iy, ix] - math.sqrt(0.5) * self.world.resolution
        return free, free & (clear >= r)

    def window_mask(self, raster: Raster, rows: np.ndarray, cols: np.ndarray, origins: np.ndarray,
                    radii: np.ndarray) -> np.ndarray:
        """Which cells of each report's window are in its disk and in line of sight of its origin.

        Parameters
        ----------
        raster : Raster
            The raster the windows index (its origin and resolution; cells off it are computed as any other).
        rows, cols : (K, W) int
            The rows and columns of each window.
        origins : (K, 2) float
            The sensors' positions (finite).
        radii : (K,) float
            Their radii (m, > 0).

        Returns
        -------
        (K, W, W) bool
            ``[k, i, j]``: the centre of cell ``(rows[k, i], cols[k, j])`` is within ``radii[k]`` of
            ``origins[k]`` and the segment between them crosses no solid cell.
        """
        o = np.ascontiguousarray(origins, dtype=float).reshape(-1, 2)
        r = np.ascontiguousarray(radii, dtype=float).reshape(-1)
        rr = np.ascontiguousarray(rows, dtype=np.int64)
        cc = np.ascontiguousarray(cols, dtype=np.int64)
        if not (rr.shape == cc.shape and rr.ndim == 2 and rr.shape[0] == len(o) == len(r)):
            raise ValueError(f"window_mask: rows {rr.shape}, cols {cc.shape}, {len(o)} origins, {len(r)} radii")
        return _window_mask(self._solid, self._map_origin, float(self.world.resolution),
                            np.asarray(raster.origin, dtype=float), float(raster.resolution), rr, cc, o, r,
                            self._clearance)

    def seeable(self, raster: Raster, *, radius: float, viewpoints: Raster) -> np.ndarray:
        """(ny, nx) bool: the cells of ``raster`` (inside) that a sensor of ``radius`` sees from a viewpoint.

        Parameters
        ----------
        raster : Raster
            The cells to test (those inside).
        radius : float
            The sensor's radius (m).
        viewpoints : Raster
            Where a sensor can be: the centres of its cells inside.

        Each cell's centre is tested by the module's rule against the viewpoints within ``radius``, nearest
        first, until one sees it (the segment is the same both ways).
        """
        out = np.zeros(raster.shape, dtype=bool)
        idx = np.flatnonzero(raster.inside.ravel())
        if len(idx) == 0:
            return out
        vh = float(viewpoints.resolution)
        reach = int(np.ceil(radius / vh)) + 1
        dy, dx = np.mgrid[-reach:reach + 1, -reach:reach + 1]
        order = np.argsort(dy.ravel() ** 2 + dx.ravel() ** 2, kind="stable")
        offsets = np.ascontiguousarray(np.column_stack([dy.ravel(), dx.ravel()])[order], dtype=np.int64)
        seen = _seen_from_any(self._solid, self._map_origin, float(self.world.resolution),
                              np.ascontiguousarray(viewpoints.inside, dtype=np.bool_),
                              np.asarray(viewpoints.origin, dtype=float), vh, raster.centres(idx), float(radius),
                              offsets)
        out.ravel()[idx[seen]] = True
        return out

    def raster_mask(self, raster: Raster, origin: np.ndarray, radius: float) -> np.ndarray:
        """(ny, nx) bool: the cells of ``raster`` whose centre is within ``radius`` of ``origin`` and visible."""
        o = np.asarray(origin, dtype=float).reshape(1, 2)
        out = np.zeros(raster.shape, dtype=bool)
        rs, cs = raster.window(o[0], float(radius))
        nr, nc = rs.stop - rs.start, cs.stop - cs.start
        if nr <= 0 or nc <= 0:
            return out
        w = max(nr, nc)                                      # a square window over the disk's cells
        rows = (rs.start + np.arange(w, dtype=np.int64))[None, :]
        cols = (cs.start + np.arange(w, dtype=np.int64))[None, :]
        out[rs, cs] = self.window_mask(raster, rows, cols, o, np.array([float(radius)]))[0, :nr, :nc]
        return out

    def polygon(self, origin: np.ndarray, radius: float) -> shapely.Geometry:
        """The visible part of the polygonised disk of ``radius`` about ``origin`` (empty from inside a wall)."""
        return self.footprints(np.asarray(origin, dtype=float).reshape(1, 2), radius)[0]

    def footprints(self, positions: np.ndarray, radius: float) -> np.ndarray:
        """(N,) shapely geometries: each sensor's visible footprint, the part of its disk in line of sight.

        The disk is :func:`.geometry.footprints`' polygon, returned as it is where no wall lies within it.
        """
        pos = np.asarray(positions, dtype=float).reshape(-1, 2)
        disks = disk_footprints(pos, radius)
        r = float(radius)
        free, whole = self._free_open(pos, r)
        out = disks.copy()
        out[~free] = shapely.Polygon()
        todo = np.flatnonzero(free & ~whole)
        if len(todo):
            half = r * (1.0 + 1e-3)
            seen = np.array([shapely.Polygon(_visibility_ring(float(pos[k, 0]), float(pos[k, 1]), half, self._a,
                                                              self._b, _EPS_ANGLE)) for k in todo])
            bad = ~shapely.is_valid(seen)
            if bad.any():
                seen[bad] = shapely.make_valid(seen[bad])
            out[todo] = shapely.intersection(seen, disks[todo])
        return out
