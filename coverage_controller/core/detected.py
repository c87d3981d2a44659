"""The detected region and the explored space, built from sensor reports only.

The controller never sees the targets.  Each agent reports, for its disk
footprint, whether it sees a target (the paper's ``rho_i``) and the polygons
of what it sees (footprint intersected with the targets).  This module keeps

* ``detected``: fine-raster cells reported as target, and
* ``explored``: coarse-raster cells that have been inside some footprint.

The latest observation of a cell wins: a cell inside a report's polygons is
set to "target", and a cell inside the footprint but outside the polygons to
"not target" (cells within one fine cell of the footprint's rim are only ever
set, never cleared, so a polygonised disk edge does not erase what was seen).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from scipy import ndimage

from .grid import Raster

__all__ = ["DetectedMap", "SensorReport", "clean_polygons"]


@dataclass(frozen=True)
class SensorReport:
    """One agent's detection: rho_i and the sensed part of the targets.

    Attributes
    ----------
    agent : int
        Index of the reporting agent.
    origin : (2,) float
        Centre of the disk footprint when it sensed.
    radius : float
        Footprint radius in metres.
    detected : bool
        ``rho_i`` (eq. 5).
    polygons : tuple of (K, 2) float
        Parts of the targets inside the footprint (empty when not detected).
    """

    agent: int
    origin: tuple[float, float]
    radius: float
    detected: bool
    polygons: tuple[np.ndarray, ...] = field(default=())


def clean_polygons(polygons: Sequence[np.ndarray], clip: shapely.Geometry | None = None,
                   disk: tuple[np.ndarray, float] | None = None) -> shapely.Geometry:
    """Union of the valid parts of ``polygons`` (optionally clipped), as one geometry.

    Rings with fewer than 3 points, non-finite coordinates or no area are
    dropped; self-intersecting rings are repaired with ``make_valid``.  With
    ``disk = (centre, radius)``, rings whose vertices all lie in that disk
    are known to lie inside ``clip`` (a disk is convex) and are not clipped.
    """
    parts = []
    inside_disk = True
    for ring in polygons:
        arr = np.asarray(ring, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 3 or not np.all(np.isfinite(arr)):
            continue
        if disk is not None:
            d2 = ((arr - disk[0]) ** 2).sum(axis=1)
            inside_disk &= bool(np.all(d2 <= disk[1] ** 2))
        poly = shapely.Polygon(arr)
        if not poly.is_valid:
            poly = shapely.make_valid(poly)
        if poly.area > 0:
            parts.append(poly)
    if not parts:
        return shapely.Polygon()
    geom = parts[0] if len(parts) == 1 else shapely.union_all(parts)
    if clip is not None and not (disk is not None and inside_disk):
        geom = shapely.intersection(geom, clip)
    return geom


def _origin(origin: Any) -> tuple[float, float] | None:
    """A report's footprint centre as two finite floats, or None when it is not one."""
    if type(origin) is tuple and len(origin) == 2 and isinstance(origin[0], float) and isinstance(origin[1], float):
        x, y = float(origin[0]), float(origin[1])          # the common case, without a numpy round trip
    else:
        arr = np.asarray(origin, dtype=float)
        if arr.shape != (2,):
            return None
        x, y = float(arr[0]), float(arr[1])
    return (x, y) if math.isfinite(x) and math.isfinite(y) else None


class DetectedMap:
    """Accumulated detected region (fine raster) and explored space (coarse raster)."""

    def __init__(self, fine: Raster, coarse: Raster, *, min_shift: float = 0.0) -> None:
        self.fine = fine
        self.coarse = coarse
        self.min_shift = float(min_shift)
        self.detected = np.zeros(fine.shape, dtype=bool)
        self.explored = np.zeros(coarse.shape, dtype=bool)
        self.version = 0
        self._last: dict[int, tuple[float, float, bool]] = {}   # agent -> last folded origin and rho
        self._cache: dict[Hashable, tuple[int, Any]] = {}

    def copy(self) -> DetectedMap:
        other = DetectedMap(self.fine, self.coarse, min_shift=self.min_shift)
        other.detected = self.detected.copy()
        other.explored = self.explored.copy()
        other.version = self.version
        return other

    def update(self, report: SensorReport) -> None:
        """Fold one report into the maps."""
        self.update_many([report])

    def update_many(self, reports: Sequence[SensorReport]) -> None:
        """Fold a batch of reports into the maps, all at once.

        Per report: coarse cells inside the footprint become explored; fine
        cells inside its polygons (even-odd rule, clipped to the footprint)
        are *set*, cells inside the footprint shrunk by one fine cell but
        outside the polygons are *cleared*.  Clears are applied before sets,
        so the result does not depend on the order of overlapping reports.
        Reports from agents that moved less than ``min_shift`` since their
        last folded report, with the same rho, are skipped.
        """
        todo = []
        for rep in reports:
            xy = _origin(rep.origin)
            r = float(rep.radius)
            if xy is None or not (math.isfinite(r) and r > 0):
                continue
            det = bool(rep.detected)
            last = self._last.get(rep.agent)
            if last is not None and last[2] == det and math.hypot(xy[0] - last[0], xy[1] - last[1]) < self.min_shift:
                continue
            self._last[rep.agent] = (xy[0], xy[1], det)
            todo.append((xy, r, rep))
        if not todo:
            return
        origins = np.array([o for o, _, _ in todo], dtype=float)
        radii = np.array([r for _, r, _ in todo])
        self._explore(origins, radii)
        # on the fine raster, a report that claims nothing can only clear detected cells: skip those whose window
        # holds none (tested on the map before this batch, which is exact: a batch clears before it sets)
        claims = np.array([bool(rep.detected and rep.polygons) for _, _, rep in todo])
        fine = claims | self._any_detected_near(origins, radii)
        if fine.any():
            keep = np.flatnonzero(fine)
            self._detect(origins[keep], radii[keep], [todo[k][2] for k in keep])

    #: side (fine cells) of the blocks whose detected-cell counts tell quickly whether a window holds any
    #: (8: a block row is one 64-bit word)
    BLOCK = 8

    def _any_detected_near(self, origins: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """(K,) bool: whether the square window around each footprint holds a detected cell (conservative)."""
        table = self._cached("blocks", self._block_table)
        h = self.fine.resolution * self.BLOCK
        nby, nbx = table.shape[0] - 1, table.shape[1] - 1
        lo = np.floor((origins - radii[:, None] - self.fine.origin) / h).astype(np.int64) - 1
        hi = np.floor((origins + radii[:, None] - self.fine.origin) / h).astype(np.int64) + 2
        # np.minimum(np.maximum()) rather than np.clip, whose Python wrapper costs ~5 us a call on these few values
        lo = np.maximum(lo, 0)
        c0, c1 = np.minimum(lo[:, 0], nbx), np.minimum(np.maximum(hi[:, 0], 0), nbx)
        r0, r1 = np.minimum(lo[:, 1], nby), np.minimum(np.maximum(hi[:, 1], 0), nby)
        total = table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]
        return total > 0

    def _block_table(self) -> np.ndarray:
        """Summed-area table of the ``BLOCK`` x ``BLOCK`` blocks holding a detected cell, ``(nby + 1, nbx + 1)``.

        Only "none" versus "some" is ever asked of a window, so a block counts
        1 when it holds any detected cell; a block row of 8 bools is read as
        one 64-bit word (OR of the words of its rows: 16 times faster than
        summing the bools at 1M cells).
        """
        b = self.BLOCK
        ny, nx = self.fine.shape
        pad = np.zeros((-(-ny // b) * b, -(-nx // b) * b), dtype=bool)
        pad[:ny, :nx] = self.detected
        words = pad.view(np.uint64).reshape(pad.shape[0] // b, b, pad.shape[1] // b)   # BLOCK == 8 bytes
        counts = np.bitwise_or.reduce(words, axis=1) != 0
        table = np.zeros((counts.shape[0] + 1, counts.shape[1] + 1), dtype=np.int64)
        table[1:, 1:] = counts.cumsum(0, dtype=np.int64).cumsum(1)
        return table

    def _windows(self, raster: Raster, origins: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Row and column indices (K, W) of a square window of half-width ``radius`` around each origin."""
        h = raster.resolution
        w = 2 * int(np.ceil(radius / h)) + 2
        c0 = np.floor((origins[:, 0] - radius - raster.origin[0]) / h).astype(np.int64)
        r0 = np.floor((origins[:, 1] - radius - raster.origin[1]) / h).astype(np.int64)
        steps = np.arange(w)
        return r0[:, None] + steps[None, :], c0[:, None] + steps[None, :]

    def _explore(self, origins: np.ndarray, radii: np.ndarray) -> None:
        raster = self.coarse
        rows, cols = self._windows(raster, origins, float(radii.max()))
        ys = raster.origin[1] + (rows + 0.5) * raster.resolution
        xs = raster.origin[0] + (cols + 0.5) * raster.resolution
        d2 = (ys - origins[:, 1:2])[:, :, None] ** 2 + (xs - origins[:, 0:1])[:, None, :] ** 2
        ny, nx = raster.shape
        ok = ((rows >= 0) & (rows < ny))[:, :, None] & ((cols >= 0) & (cols < nx))[:, None, :]
        hit = ok & (d2 <= (radii ** 2)[:, None, None])
        k, i, j = np.nonzero(hit)
        flat = rows[k, i] * nx + cols[k, j]
        self.explored.ravel()[flat] = True
        self.explored &= raster.inside

    def _detect(self, origins: np.ndarray, radii: np.ndarray, reports: list[SensorReport]) -> None:
        raster = self.fine
        h = raster.resolution
        rows, cols = self._windows(raster, origins, float(radii.max()))
        kk, w = rows.shape
        ys = raster.origin[1] + (rows + 0.5) * h                      # (K, W)
        xs = raster.origin[0] + (cols + 0.5) * h
        d2 = (ys - origins[:, 1:2])[:, :, None] ** 2 + (xs - origins[:, 0:1])[:, None, :] ** 2
        foot = d2 <= (radii ** 2)[:, None, None]
        core = d2 <= (np.maximum(radii - h, 0.0) ** 2)[:, None, None]
        # polygons: every ring edge with its report, crossings of every window row (even-odd rule)
        rings, ring_owner = [], []
        for k, rep in enumerate(reports):
            if not (rep.detected and rep.polygons):
                continue
            for ring in rep.polygons:
                arr = np.asarray(ring, dtype=float)
                if arr.ndim == 2 and arr.shape[1] == 2 and len(arr) >= 3:
                    rings.append(arr)
                    ring_owner.append(k)
        seen = np.zeros((kk, w, w), dtype=bool)
        edges = None
        if rings:
            # all rings at once: each vertex's successor wraps to its ring's first vertex; rings with a
            # non-finite vertex are dropped whole
            lens = np.array([len(r) for r in rings])
            pts = np.concatenate(rings)
            ring_id = np.repeat(np.arange(len(rings)), lens)
            starts = np.cumsum(lens) - lens
            succ = np.arange(len(pts)) + 1
            succ[starts + lens - 1] = starts
            bad = np.zeros(len(rings), dtype=bool)
            bad[ring_id[~np.all(np.isfinite(pts), axis=1)]] = True
            ok_v = ~bad[ring_id]
            if ok_v.any():
                edges = (pts[ok_v, 0], pts[ok_v, 1], pts[succ[ok_v], 0], pts[succ[ok_v], 1],
                         np.asarray(ring_owner)[ring_id[ok_v]])
        if edges is not None:
            x0, y0, x1, y1, own = edges
            yy = ys[own]                                              # (E, W): the rows of each edge's window
            crosses = (y0[:, None] <= yy) != (y1[:, None] <= yy)
            e, i = np.nonzero(crosses)
            dy = y1[e] - y0[e]
            xc = x0[e] + (yy[e, i] - y0[e]) * (x1[e] - x0[e]) / dy
            # a crossing toggles every cell centre to its right: count crossings left of each cell, keep odd
            col = np.minimum(np.maximum(np.ceil((xc - xs[own[e], 0]) / h - 1e-9), 0), w).astype(np.int64)
            flat = (own[e] * w + i) * (w + 1) + col
            counts = np.bincount(flat, minlength=kk * w * (w + 1)).reshape(kk, w, w + 1)
            seen = (np.cumsum(counts[:, :, :-1], axis=2) & 1).astype(bool)
            seen &= foot                                              # a sensor cannot claim beyond its footprint
        ny, nx = raster.shape
        ok = ((rows >= 0) & (rows < ny))[:, :, None] & ((cols >= 0) & (cols < nx))[:, None, :]
        flat_rc = (np.minimum(np.maximum(rows, 0), ny - 1)[:, :, None] * nx
                   + np.minimum(np.maximum(cols, 0), nx - 1)[:, None, :])
        inside = raster.inside.ravel()[flat_rc] & ok
        clear = flat_rc[core & ~seen & inside]
        put = flat_rc[seen & inside]
        det = self.detected.ravel()
        changed = bool(det[clear].any()) or not bool(det[put].all())
        if changed:
            det[clear] = False
            det[put] = True
            self.version += 1

    # ------------------------------------------------------------------ derived quantities

    def unexplored_area(self) -> float:
        return float(np.count_nonzero(self.coarse.inside & ~self.explored)) * self.coarse.cell_area

    def _cached(self, key: Hashable, make: Callable[[], Any]) -> Any:
        """``make()``, computed once per version of the map."""
        hit = self._cache.get(key)
        if hit is None or hit[0] != self.version:
            hit = (self.version, make())
            self._cache[key] = hit
        return hit[1]

    def detected_index(self) -> np.ndarray:
        """Flat (row-major) indices of the detected cells, sorted (cached until the map changes)."""
        return self._cached("index", lambda: np.flatnonzero(self.detected.ravel()))

    def bounds(self) -> tuple[int, int, int, int] | None:
        """``(r0, r1, c0, c1)``: the rows and columns holding detected cells (half-open), None when none."""
        def make():
            rows = np.flatnonzero(self.detected.any(axis=1))
            if len(rows) == 0:
                return None
            cols = np.flatnonzero(self.detected.any(axis=0))
            return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        return self._cached("bounds", make)

    def boundary_index(self) -> np.ndarray:
        """Flat indices of :meth:`boundary` cells, sorted (cached until the map changes)."""
        return self._cached("boundary_index", lambda: np.flatnonzero(self.boundary().ravel()))

    def clusters(self, merge_distance: float) -> tuple[np.ndarray, int]:
        """Label connected pieces of the detected region.

        Pieces closer than ``merge_distance`` are one cluster.  Returns the
        label raster (0 = not detected, 1..K) and K.
        """
        return self._cached(("clusters", merge_distance), lambda: self._clusters(merge_distance))

    def _clusters(self, merge_distance: float) -> tuple[np.ndarray, int]:
        box = self.bounds()
        if box is None:
            return np.zeros(self.fine.shape, dtype=np.int32), 0
        grow = int(np.ceil(0.5 * merge_distance / self.fine.resolution))
        # work on the bounding box of the detected cells, padded by the growth
        r0, r1 = max(box[0] - grow - 1, 0), min(box[1] + grow + 1, self.fine.shape[0])
        c0, c1 = max(box[2] - grow - 1, 0), min(box[3] + grow + 1, self.fine.shape[1])
        det = self.detected[r0:r1, c0:c1]
        mask = _dilate_square(det, grow)
        labels, k = ndimage.label(mask, structure=np.ones((3, 3), bool))
        labels[~det] = 0
        if (r0, r1, c0, c1) == (0, self.fine.shape[0], 0, self.fine.shape[1]):
            return labels, int(k)
        out = np.zeros(self.fine.shape, dtype=labels.dtype)
        out[r0:r1, c0:c1] = labels
        return out, int(k)

    def boundary(self) -> np.ndarray:
        """Detected cells with a 4-neighbour that is not detected (where the nearest point from outside lies)."""
        return self._cached("boundary", self._boundary)

    def _boundary(self) -> np.ndarray:
        out = np.zeros_like(self.detected)
        box = self.bounds()
        if box is not None:
            # on the bounding box of the detected cells (padded by one, so the erosion sees their outside)
            r0, r1 = max(box[0] - 1, 0), min(box[1] + 1, self.fine.shape[0])
            c0, c1 = max(box[2] - 1, 0), min(box[3] + 1, self.fine.shape[1])
            det = self.detected[r0:r1, c0:c1]
            out[r0:r1, c0:c1] = det & ~_erode_cross(det)
        return out


def _dilate_square(mask: np.ndarray, grow: int) -> np.ndarray:
    """Dilation of a bool raster by the ``(2 grow + 1)``-square (outside counts as False).

    Separable: OR of shifted copies along each axis, with shifts doubling
    (``[-1, 1]``, then ``[-3, 3]``, ...), so O(cells log grow); the same as
    ``grow`` binary dilations by the 3 x 3 square, and 3 times faster than
    two running-maximum filters at 1M cells.
    """
    out = mask.copy()
    for axis in (0, 1):
        reach = 0                                   # out holds the dilation by [-reach, reach] along this axis
        while reach < grow:
            s = min(reach + 1, grow - reach)        # [-reach, reach] + [-s, s] = [-(reach + s), reach + s]
            prev = out.copy()
            if axis == 0:
                out[s:] |= prev[:-s]
                out[:-s] |= prev[s:]
            else:
                out[:, s:] |= prev[:, :-s]
                out[:, :-s] |= prev[:, s:]
            reach += s
    return out


def _erode_cross(mask: np.ndarray) -> np.ndarray:
    """Erosion of a bool raster by the 4-neighbour cross (outside counts as False)."""
    inner = mask.copy()
    inner[0, :] = inner[-1, :] = False
    inner[:, 0] = inner[:, -1] = False
    inner[1:-1, 1:-1] &= mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    return inner
