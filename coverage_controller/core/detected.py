"""The detected region and the explored space, built from sensor reports only.

The controller never sees the targets.  Each agent reports, for its disk
footprint, whether it sees a target (the paper's ``rho_i``) and the polygons
of what it sees (footprint intersected with the targets).  This module keeps

* ``evidence``: per fine-raster cell, an integer count of hits and misses,
* ``detected``: the fine cells whose evidence reaches the threshold, and
* ``explored``: coarse-raster cells that have been inside some footprint.

Evidence, not a latch (:class:`~.config.EvidenceConfig`, docs/design.md
"Evidence"): a cell inside a report's polygons gains ``hit``, a cell inside
the footprint but outside them loses ``miss``, clamped to ``[floor, cap]``.
On the footprint's rim (within one fine cell of its edge) a cell next to
what the same report claims is left as it is, so a polygonised disk edge
does not erase what was seen; any other rim cell counts as a miss, so a
footprint's edge clears a false claim as well as it sets a true one.  With
the defaults a noise-free run gives the map the old latch gave (a hit
detects at once; misses reach detected cells only where a report
contradicts an earlier one).

With a map's walls (``sight``, :class:`.visibility.LineOfSight`) a
footprint is only what lies in line of sight of its origin: a cell behind
a wall is neither explored nor a miss, and a cell beside a shadow is rim.

Folding a report touches only the cells of its footprint window, and what
is derived from the map (the sorted detected cells, their bounds, the
boundary, the per-block counts, the unexplored count and the clusters,
:mod:`.clusters`) is updated from the cells that changed, not recomputed
over the workspace.  Assigning ``detected`` or ``explored`` whole starts
them again from scratch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely

from .clusters import ClusterState, label_full
from .config import EvidenceConfig
from .grid import Raster

if TYPE_CHECKING:
    from .visibility import LineOfSight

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
        poly: shapely.Geometry = shapely.Polygon(arr)
        if not shapely.is_valid(poly):
            poly = shapely.make_valid(poly)
        if shapely.area(poly) > 0:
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
    """Accumulated detected region (fine raster) and explored space (coarse raster).

    Parameters
    ----------
    fine, coarse : Raster
    min_shift : float
        Metres: a report of an agent that moved less than this since its last folded one, with the same
        rho and as many regions, is skipped, unless that last one left a cell it saw empty still detected
        (a blob that came and went, a claim its own look contradicts, is folded).
    evidence : EvidenceConfig, optional
        The evidence rule (default :class:`~.config.EvidenceConfig`).
    sight : LineOfSight, optional
        A map's walls: a footprint is the part of the disk in line of sight (None: the whole disk).
    """

    def __init__(self, fine: Raster, coarse: Raster, *, min_shift: float = 0.0,
                 evidence: EvidenceConfig | None = None, sight: LineOfSight | None = None) -> None:
        self.fine = fine
        self.coarse = coarse
        self.sight = sight
        self.min_shift = float(min_shift)
        self.evidence_rule = evidence if evidence is not None else EvidenceConfig()
        self._version = 0
        self._last: dict[int, tuple[float, float, bool, int]] = {}   # agent -> last folded origin, rho, regions
        self._unsettled: set[int] = set()     # agents whose last fold left a cell it saw empty still detected
        self._clusters_of: dict[int, tuple[ClusterState, int]] = {}   # grow -> state, log position it is at
        self.detected = np.zeros(fine.shape, dtype=bool)
        self.explored = np.zeros(coarse.shape, dtype=bool)

    def copy(self) -> DetectedMap:
        other = DetectedMap(self.fine, self.coarse, min_shift=self.min_shift, evidence=self.evidence_rule,
                            sight=self.sight)
        other.set_evidence(self.evidence)
        other.explored = self.explored.copy()
        other.version = self.version
        return other

    @property
    def evidence(self) -> np.ndarray:
        """(ny, nx) int16: each fine cell's evidence (detected where it is at least the threshold).  Do not
        modify; :meth:`set_evidence` replaces it whole."""
        return self._ev

    def set_evidence(self, value: np.ndarray) -> None:
        """Replace the evidence raster whole (a checkpoint's), clamped to the rule's range; ``detected`` follows.

        Raises
        ------
        ValueError
            Not of the fine raster's shape, or not integers.
        """
        arr = np.asarray(value)
        if arr.shape != self.fine.shape or not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"evidence must be integers of shape {self.fine.shape}, got {arr.dtype} {arr.shape}")
        rule = self.evidence_rule
        ev = np.clip(arr, rule.floor, rule.cap).astype(np.int16)
        self.detected = ev >= rule.detect_at
        self._ev = ev

    @property
    def detected(self) -> np.ndarray:
        """(ny, nx) bool: fine cells reported as target.  Change it only by assigning it whole (or by reports)."""
        return self._det

    @detected.setter
    def detected(self, value: np.ndarray) -> None:
        det = np.array(value, dtype=bool)
        if det.shape != self.fine.shape:
            raise ValueError(f"detected must have shape {self.fine.shape}, got {det.shape}")
        self._det = det
        # a map given whole: each detected cell as if hit once (at least the threshold), the others at 0
        rule = self.evidence_rule
        self._ev = np.where(det, max(rule.hit, rule.detect_at), 0).astype(np.int16)
        self._unsettled.clear()
        self.version = self._version + 1

    @property
    def version(self) -> int:
        """Bumped whenever ``detected`` changes.  Bumping it from outside (after changing ``detected`` in
        place) makes the derived state start again from scratch."""
        return self._version

    @version.setter
    def version(self, value: int) -> None:
        self._version = int(value)
        self._stale = True

    def _fresh(self) -> None:
        """Rebuild the derived state from scratch if ``detected`` was assigned or ``version`` set from outside."""
        if self._stale:
            self._rebuild_index()
            self._clusters_of.clear()
            self._log: list[np.ndarray] = []          # cells changed since log position _log_start, per change
            self._log_start = 0
            self._stale = False

    @property
    def explored(self) -> np.ndarray:
        """(cy, cx) bool: coarse workspace cells that have been inside a footprint."""
        return self._expl

    @explored.setter
    def explored(self, value: np.ndarray) -> None:
        ex = np.array(value, dtype=bool)
        if ex.shape != self.coarse.shape:
            raise ValueError(f"explored must have shape {self.coarse.shape}, got {ex.shape}")
        self._expl = ex & self.coarse.inside
        self._n_unexplored = int(np.count_nonzero(self.coarse.inside & ~self._expl))

    def _rebuild_index(self) -> None:
        """The sorted detected cells, the row, column and block counts and the boundary, from scratch."""
        det = self._det
        ny, nx = self.fine.shape
        self._index = np.flatnonzero(det.ravel())
        rows, cols = np.divmod(self._index, nx)
        self._row_count = np.bincount(rows, minlength=ny)
        self._col_count = np.bincount(cols, minlength=nx)
        b = self.BLOCK
        self._nbx = -(-nx // b)
        self._block_count = np.bincount((rows // b) * self._nbx + cols // b,
                                        minlength=-(-ny // b) * self._nbx).reshape(-1, self._nbx)
        self._bnd = self._boundary_full()
        self._bnd_index = np.flatnonzero(self._bnd.ravel())

    def update(self, report: SensorReport) -> None:
        """Fold one report into the maps."""
        self.update_many([report])

    def update_many(self, reports: Sequence[SensorReport]) -> None:
        """Fold a batch of reports into the maps, all at once.

        Per report: coarse cells inside the footprint become explored; fine
        cells inside its polygons (even-odd rule, clipped to the footprint)
        gain ``hit``, cells inside the footprint but outside the polygons
        lose ``miss`` (on the rim, only those farther than ``rim_guard``
        cells from a cell the report claims).  Misses are applied before
        hits, so the result does not depend on the order of overlapping
        reports.  Reports from agents that moved less than ``min_shift``
        since their last folded report, with the same rho and as many
        regions, are skipped, unless that last report left a cell it saw
        empty still detected (its next look takes more evidence away).
        """
        todo = []
        for rep in reports:
            xy = _origin(rep.origin)
            r = float(rep.radius)
            if xy is None or not (math.isfinite(r) and r > 0):
                continue
            det = bool(rep.detected)
            regions = len(rep.polygons)
            last = self._last.get(rep.agent)
            if (last is not None and last[2] == det and last[3] == regions and rep.agent not in self._unsettled
                    and math.hypot(xy[0] - last[0], xy[1] - last[1]) < self.min_shift):
                continue
            self._last[rep.agent] = (xy[0], xy[1], det, regions)
            todo.append((xy, r, rep))
        if not todo:
            return
        self._fresh()
        origins = np.array([o for o, _, _ in todo], dtype=float)
        radii = np.array([r for _, r, _ in todo])
        self._explore(origins, radii)
        # on the fine raster, a report that claims nothing can only clear detected cells: skip those whose window
        # holds none (tested on the map before this batch, which is exact: a batch clears before it sets)
        # (with a negative floor, or a threshold above one hit, a miss changes undetected cells too: every report
        # goes to the fine raster)
        claims = np.array([bool(rep.detected and rep.polygons) for _, _, rep in todo])
        rule = self.evidence_rule
        fine = claims | self._any_detected_near(origins, radii) | (rule.floor < 0 or rule.detect_at > rule.hit)
        for k in np.flatnonzero(~fine):
            self._unsettled.discard(todo[k][2].agent)            # no detected cell near: nothing left to clear
        if fine.any():
            keep = np.flatnonzero(fine)
            self._detect(origins[keep], radii[keep], [todo[k][2] for k in keep])

    #: side (fine cells) of the blocks whose detected-cell counts tell quickly whether a window holds any
    #: (8: a block row is one 64-bit word)
    BLOCK = 8

    def _any_detected_near(self, origins: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """(K,) bool: whether the square window around each footprint holds a detected cell (conservative).

        Read from the per-block counts of detected cells (kept as cells change), over the blocks of each
        window and one more on each side.
        """
        self._fresh()
        counts = self._block_count
        h = self.fine.resolution * self.BLOCK
        nby, nbx = counts.shape
        lo = np.floor((origins - radii[:, None] - self.fine.origin) / h).astype(np.int64) - 1
        hi = np.floor((origins + radii[:, None] - self.fine.origin) / h).astype(np.int64) + 2
        w = int(max(int((hi - lo).max()), 1))
        steps = np.arange(w)
        rr, cc = lo[:, 1:2] + steps[None, :], lo[:, 0:1] + steps[None, :]     # (K, w)
        ok_r = (rr >= 0) & (rr < nby) & (rr < hi[:, 1:2])
        ok_c = (cc >= 0) & (cc < nbx) & (cc < hi[:, 0:1])
        rows = np.minimum(np.maximum(rr, 0), nby - 1)[:, :, None]
        vals = counts[rows, np.minimum(np.maximum(cc, 0), nbx - 1)[:, None, :]]
        return ((vals > 0) & ok_r[:, :, None] & ok_c[:, None, :]).any(axis=(1, 2))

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
        if self.sight is not None:
            hit &= self.sight.window_mask(raster, rows, cols, origins, radii)
        k, i, j = np.nonzero(hit)
        flat = rows[k, i] * nx + cols[k, j]
        ex = self._expl.ravel()
        new = flat[raster.inside.ravel()[flat] & ~ex[flat]]
        if len(new):
            new = np.unique(new)
            ex[new] = True
            self._n_unexplored -= len(new)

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
        if self.sight is not None:
            visible = self.sight.window_mask(raster, rows, cols, origins, radii)
            core &= ~_dilate_windows(foot & ~visible, self.evidence_rule.rim_guard)   # a shadow's edge is rim too
            foot &= visible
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
        rule = self.evidence_rule
        unseen = foot & ~seen & inside
        if edges is not None:
            # the rim next to what the report claims is left alone (a polygonised edge cuts a sliver off it)
            unseen &= core | ~_dilate_windows(seen, rule.rim_guard)
        miss_k, miss_i, miss_j = np.nonzero(unseen)
        miss = flat_rc[miss_k, miss_i, miss_j]
        hit_k, hit_i, hit_j = np.nonzero(seen & inside)
        hit = flat_rc[hit_k, hit_i, hit_j]
        cells, inverse = np.unique(np.concatenate([miss, hit]), return_inverse=True)
        if len(cells) == 0:
            return
        n_miss = np.bincount(inverse[: len(miss)], minlength=len(cells))
        n_hit = np.bincount(inverse[len(miss):], minlength=len(cells))
        ev = self._ev.ravel()
        old = ev[cells].astype(np.int64)
        base = old
        reach = int(np.ceil(2.0 * rule.position_sigma / h - 1e-9))
        if reach > 0 and rule.detect_at > rule.hit and len(hit):
            # a claimed cell within the declared position noise of cells already claimed is a claim of that place
            evw = np.where(inside, ev[flat_rc], rule.floor).astype(np.int64)
            near = _max_windows(evw, reach)[hit_k, hit_i, hit_j]
            base = old.copy()
            np.maximum.at(base, inverse[len(miss):], near)
        new = np.minimum(np.maximum(base - rule.miss * n_miss, rule.floor) + rule.hit * n_hit, rule.cap)
        new = np.maximum(new, rule.floor)
        ev[cells] = new
        now = new >= rule.detect_at
        flipped = now != (old >= rule.detect_at)
        # an agent whose report left a cell it saw empty still detected, or a cell it claims not yet detected (a
        # threshold above one hit), looks again even when it stands still
        left = ((np.bincount(miss_k[now[inverse[: len(miss)]]], minlength=kk) > 0)
                | (np.bincount(hit_k[~now[inverse[len(miss):]]], minlength=kk) > 0))
        for k, rep in enumerate(reports):
            if left[k]:
                self._unsettled.add(rep.agent)
            else:
                self._unsettled.discard(rep.agent)
        if flipped.any():
            flips = cells[flipped]                                    # sorted (np.unique)
            self._det.ravel()[flips] = now[flipped]
            self._apply_flips(flips)
            self._version += 1

    def _apply_flips(self, flips: np.ndarray) -> None:
        """Update the derived state for the cells ``flips`` (sorted flat indices whose state just changed)."""
        if len(flips) == 0:
            return
        det = self._det.ravel()
        nx = self.fine.shape[1]
        on = det[flips]
        sign = np.where(on, 1, -1)
        rows, cols = np.divmod(flips, nx)
        np.add.at(self._row_count, rows, sign)
        np.add.at(self._col_count, cols, sign)
        b = self.BLOCK
        np.add.at(self._block_count.ravel(), (rows // b) * self._nbx + cols // b, sign)
        self._index = _sorted_update(self._index, flips[on], flips[~on])
        # the boundary changes only at the flipped cells and their 4-neighbours
        ny = self.fine.shape[0]
        rr = np.concatenate([rows, rows - 1, rows + 1, rows, rows])
        cc = np.concatenate([cols, cols, cols, cols - 1, cols + 1])
        ok = (rr >= 0) & (rr < ny) & (cc >= 0) & (cc < nx)
        near = np.unique(rr[ok] * nx + cc[ok])
        nr, nc = np.divmod(near, nx)

        def at(r: np.ndarray, c: np.ndarray) -> np.ndarray:
            inside = (r >= 0) & (r < ny) & (c >= 0) & (c < nx)
            return inside & det[np.where(inside, r * nx + c, 0)]

        new_b = det[near] & ~(at(nr - 1, nc) & at(nr + 1, nc) & at(nr, nc - 1) & at(nr, nc + 1))
        bnd = self._bnd.ravel()
        moved = new_b != bnd[near]
        if moved.any():
            cells = near[moved]
            bnd[cells] = new_b[moved]
            self._bnd_index = _sorted_update(self._bnd_index, cells[new_b[moved]], cells[~new_b[moved]])
        self._log.append(flips)

    # ------------------------------------------------------------------ derived quantities

    def unexplored_area(self) -> float:
        return float(self._n_unexplored) * self.coarse.cell_area

    def detected_index(self) -> np.ndarray:
        """Flat (row-major) indices of the detected cells, sorted (kept as cells change; do not modify)."""
        self._fresh()
        return self._index

    def bounds(self) -> tuple[int, int, int, int] | None:
        """``(r0, r1, c0, c1)``: the rows and columns holding detected cells (half-open), None when none."""
        self._fresh()
        if len(self._index) == 0:
            return None
        nx = self.fine.shape[1]
        cols = np.flatnonzero(self._col_count)
        return int(self._index[0] // nx), int(self._index[-1] // nx) + 1, int(cols[0]), int(cols[-1]) + 1

    def boundary_index(self) -> np.ndarray:
        """Flat indices of :meth:`boundary` cells, sorted (kept as cells change; do not modify)."""
        self._fresh()
        return self._bnd_index

    #: changes kept in the log for the cluster states that lag (one behind by more is rebuilt)
    LOG_KEEP = 64

    def clusters(self, merge_distance: float) -> tuple[np.ndarray, int]:
        """Label connected pieces of the detected region.

        Pieces closer than ``merge_distance`` are one cluster.  Returns the
        label raster (0 = not detected, 1..K) and K.  The raster is updated
        in place as the map changes (copy it to keep it).
        """
        state = self._cluster_state(merge_distance)
        return state.labels, state.k

    def cluster_cells(self, merge_distance: float) -> np.ndarray:
        """(K,) int: detected cells in each cluster (label order)."""
        return self._cluster_state(merge_distance).count

    def _cluster_state(self, merge_distance: float) -> ClusterState:
        self._fresh()
        grow = int(np.ceil(0.5 * merge_distance / self.fine.resolution))
        end = self._log_start + len(self._log)
        entry = self._clusters_of.get(grow)
        if entry is None or entry[1] < self._log_start:
            state = ClusterState(self.fine.shape, grow)
            state.rebuild(self._det, self._index, self.bounds())
        else:
            state, at = entry
            if at < end:
                todo = self._log[at - self._log_start:]
                state.update(self._det, self._index, np.unique(np.concatenate(todo)))
        self._clusters_of[grow] = (state, end)
        # drop the log entries every state has taken, and the oldest past LOG_KEEP
        low = min(p for _, p in self._clusters_of.values())
        low = max(low, end - self.LOG_KEEP)
        if low > self._log_start:
            del self._log[: low - self._log_start]
            self._log_start = low
        return state

    def _clusters(self, merge_distance: float) -> tuple[np.ndarray, int]:
        """:meth:`clusters` from scratch (the reference of the incremental labels)."""
        grow = int(np.ceil(0.5 * merge_distance / self.fine.resolution))
        return label_full(self._det, grow, self.bounds())

    def boundary(self) -> np.ndarray:
        """Detected cells with a 4-neighbour that is not detected (where the nearest point from outside lies).

        Kept as cells change (do not modify).
        """
        self._fresh()
        return self._bnd

    def _boundary_full(self) -> np.ndarray:
        """:meth:`boundary` from scratch, on the bounding box of the detected cells."""
        out = np.zeros_like(self._det)
        if len(self._index):
            nx = self.fine.shape[1]
            cols = np.flatnonzero(self._col_count)
            box = (int(self._index[0] // nx), int(self._index[-1] // nx) + 1, int(cols[0]), int(cols[-1]) + 1)
            # on the bounding box of the detected cells (padded by one, so the erosion sees their outside)
            r0, r1 = max(box[0] - 1, 0), min(box[1] + 1, self.fine.shape[0])
            c0, c1 = max(box[2] - 1, 0), min(box[3] + 1, self.fine.shape[1])
            det = self._det[r0:r1, c0:c1]
            out[r0:r1, c0:c1] = det & ~_erode_cross(det)
        return out


def _sorted_update(index: np.ndarray, add: np.ndarray, remove: np.ndarray) -> np.ndarray:
    """``index`` (sorted, unique) without ``remove`` (a subset) and with ``add`` (sorted, disjoint from it)."""
    if len(remove):
        keep = np.ones(len(index), dtype=bool)
        keep[np.searchsorted(index, remove)] = False
        index = index[keep]
    if len(add):
        index = np.insert(index, np.searchsorted(index, add), add)
    return index


def _dilate_windows(mask: np.ndarray, grow: int) -> np.ndarray:
    """Dilation of each window of ``mask`` (K, W, W) by the ``(2 grow + 1)``-square (outside counts as False)."""
    out = mask.copy()
    for _ in range(grow):
        prev = out.copy()
        out[:, 1:, :] |= prev[:, :-1, :]
        out[:, :-1, :] |= prev[:, 1:, :]
        prev = out.copy()
        out[:, :, 1:] |= prev[:, :, :-1]
        out[:, :, :-1] |= prev[:, :, 1:]
    return out


def _max_windows(values: np.ndarray, grow: int) -> np.ndarray:
    """Each window of ``values`` (K, W, W) with every entry the largest within the ``(2 grow + 1)``-square."""
    out = values.copy()
    for _ in range(grow):
        prev = out.copy()
        np.maximum(out[:, 1:, :], prev[:, :-1, :], out=out[:, 1:, :])
        np.maximum(out[:, :-1, :], prev[:, 1:, :], out=out[:, :-1, :])
        prev = out.copy()
        np.maximum(out[:, :, 1:], prev[:, :, :-1], out=out[:, :, 1:])
        np.maximum(out[:, :, :-1], prev[:, :, 1:], out=out[:, :, :-1])
    return out


def _erode_cross(mask: np.ndarray) -> np.ndarray:
    """Erosion of a bool raster by the 4-neighbour cross (outside counts as False)."""
    inner = mask.copy()
    inner[0, :] = inner[-1, :] = False
    inner[:, 0] = inner[:, -1] = False
    inner[1:-1, 1:-1] &= mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    return inner
