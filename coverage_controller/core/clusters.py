"""Clusters of the detected region, kept up to date from the cells that changed.

Two detected cells are in one cluster when their ``(2 grow + 1)``-squares
touch or overlap (8-connectivity of the grown region), that is when a chain
of detected cells joins them with Chebyshev steps of at most ``2 grow + 1``
cells.  Labels are numbered as ``ndimage.label`` numbers the grown region:
by the first grown cell of each cluster in row-major order, which follows
from the cluster's cells alone (:func:`_first_keys`).

New cells only (the common change while agents discover) are labelled on
small crops around them and joined to the clusters they reach (union-find
over the few clusters and local pieces involved; a merged cluster's key is
the least of its parts' keys); a change that clears cells re-labels the
clusters within reach of the changed cells, on the crops of the groups of
tiles they cover.  Either way the other clusters keep their labels,
renumbered in place only when a cluster before them appeared or went.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["ClusterState", "dilate_square", "label_full"]

_EIGHT = np.ones((3, 3), bool)


def dilate_square(mask: np.ndarray, grow: int) -> np.ndarray:
    """Dilation of a bool raster by the ``(2 grow + 1)``-square (outside counts as False).

    Separable: OR of shifted copies along each axis, with shifts doubling
    (``[-1, 1]``, then ``[-3, 3]``, ...), so O(cells log grow); the same as
    ``grow`` binary dilations by the 3 x 3 square.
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


def label_full(detected: np.ndarray, grow: int, box: tuple[int, int, int, int] | None) -> tuple[np.ndarray, int]:
    """Labels of the clusters from scratch, on the bounding box ``box`` of the detected cells (the reference).

    Returns
    -------
    labels : (ny, nx) int32
        0 off the detected region, 1..K on it.
    k : int
    """
    shape = detected.shape
    if box is None:
        return np.zeros(shape, dtype=np.int32), 0
    r0, r1 = max(box[0] - grow - 1, 0), min(box[1] + grow + 1, shape[0])
    c0, c1 = max(box[2] - grow - 1, 0), min(box[3] + grow + 1, shape[1])
    det = detected[r0:r1, c0:c1]
    labels, k = ndimage.label(dilate_square(det, grow), structure=_EIGHT)
    labels[~det] = 0
    out = np.zeros(shape, dtype=np.int32)
    out[r0:r1, c0:c1] = labels
    return out, int(k)


def _first_keys(lab: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: int, grow: int) -> np.ndarray:
    """Row-major flat key of each cluster's first grown cell, ``(k,)`` int64 (``ncols`` folded in by the caller).

    The grown region's top row is ``max(rmin - grow, 0)``; in it, the leftmost grown cell is ``grow`` left of
    the leftmost detected cell within ``grow`` rows below it (clipped at 0).

    Parameters
    ----------
    lab : (M,) int
        Cluster 0..k-1 of each detected cell.
    rows, cols : (M,) int
        Its row and column.
    """
    rmin = np.full(k, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(rmin, lab, rows)
    top = np.maximum(rmin - grow, 0)
    near = rows <= top[lab] + grow
    cmin = np.full(k, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(cmin, lab[near], cols[near])
    return np.stack([top, np.maximum(cmin - grow, 0)], axis=1)


class ClusterState:
    """Cluster labels of one growth, with each cluster's first-cell key, box and cell count.

    Parameters
    ----------
    shape : (ny, nx)
        The fine raster's.
    grow : int
        Growth in cells (``ceil(merge_distance / 2 / h)``).
    tile : int
        Side in cells of the tiles that group the changes.
    """

    def __init__(self, shape: tuple[int, int], grow: int, tile: int = 16) -> None:
        self.shape = (int(shape[0]), int(shape[1]))
        self.grow = int(grow)
        self.tile = int(tile)
        self.labels = np.zeros(self.shape, dtype=np.int32)
        self.k = 0
        self.keys = np.zeros((0, 2), dtype=np.int64)      # (top, left) of the first grown cell
        self.box = np.zeros((0, 4), dtype=np.int64)       # r0, r1, c0, c1 (half-open) of the detected cells
        self.count = np.zeros(0, dtype=np.int64)

    # ------------------------------------------------------------------ from scratch

    def rebuild(self, detected: np.ndarray, index: np.ndarray, box: tuple[int, int, int, int] | None) -> None:
        """Label everything again (:func:`label_full`) and take each cluster's key, box and count."""
        self.labels, self.k = label_full(detected, self.grow, box)
        rows, cols = np.divmod(index, self.shape[1])
        self._take_meta(self.labels.ravel()[index] - 1, rows, cols, self.k)

    def _take_meta(self, lab: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: int) -> None:
        self.keys, self.box, self.count = self._meta(lab, rows, cols, k)

    def _meta(self, lab: np.ndarray, rows: np.ndarray, cols: np.ndarray,
              k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if k == 0:
            return np.zeros((0, 2), dtype=np.int64), np.zeros((0, 4), dtype=np.int64), np.zeros(0, dtype=np.int64)
        big = np.iinfo(np.int64).max
        box = np.empty((k, 4), dtype=np.int64)
        lo_r, lo_c = np.full(k, big, dtype=np.int64), np.full(k, big, dtype=np.int64)
        hi_r, hi_c = np.full(k, -1, dtype=np.int64), np.full(k, -1, dtype=np.int64)
        np.minimum.at(lo_r, lab, rows)
        np.maximum.at(hi_r, lab, rows)
        np.minimum.at(lo_c, lab, cols)
        np.maximum.at(hi_c, lab, cols)
        box[:, 0], box[:, 1], box[:, 2], box[:, 3] = lo_r, hi_r + 1, lo_c, hi_c + 1
        return _first_keys(lab, rows, cols, k, self.grow), box, np.bincount(lab, minlength=k)[:k].astype(np.int64)

    # ------------------------------------------------------------------ from the changed cells

    def update(self, detected: np.ndarray, index: np.ndarray, dirty: np.ndarray) -> None:
        """Re-label the clusters within reach of the ``dirty`` cells (flat indices that changed either way).

        Parameters
        ----------
        detected : (ny, nx) bool
            The map after the change.
        index : (D,) int
            Its detected cells, sorted (flat).
        dirty : (F,) int
            Cells whose state changed since the labels were last right.
        """
        if len(dirty) == 0:
            return
        if self.k and bool(detected.ravel()[dirty].all()):
            # only new cells (a dirty cell labelled already went and came back: unchanged)
            added = dirty[self.labels.ravel()[dirty] == 0]
            if len(added):
                self._add(detected, index, added)
            return
        ny, nx = self.shape
        t, g = self.tile, self.grow
        reach = 2 * g + 1                                  # Chebyshev distance that joins two cells
        tny, tnx = -(-ny // t), -(-nx // t)
        dr, dc = np.divmod(dirty, nx)
        tiles = np.unique((dr // t) * tnx + dc // t)
        ty, tx = np.divmod(tiles, tnx)
        # a dirty tile's cells, grown by the reach (cell coordinates, half-open)
        d_r0, d_r1 = ty * t - reach, (ty + 1) * t + reach
        d_c0, d_c1 = tx * t - reach, (tx + 1) * t + reach
        # clusters whose box meets a grown dirty tile (conservative: re-labelling an untouched one is harmless)
        affected = np.zeros(self.k, dtype=bool)
        if self.k:
            b = self.box
            meet = ((b[:, 0:1] < d_r1[None, :]) & (b[:, 1:2] > d_r0[None, :])
                    & (b[:, 2:3] < d_c1[None, :]) & (b[:, 3:4] > d_c0[None, :]))
            affected = np.asarray(meet.any(axis=1))
        # groups: tiles covered by the grown dirty tiles and the affected clusters' boxes, 8-connected
        cover = np.zeros((tny, tnx), dtype=bool)
        boxes = [np.column_stack([d_r0, d_r1, d_c0, d_c1])]
        if affected.any():
            boxes.append(self.box[affected])
        rects = np.concatenate(boxes)
        tr0 = np.clip(rects[:, 0], 0, ny - 1) // t
        tr1 = np.clip(rects[:, 1] - 1, 0, ny - 1) // t + 1
        tc0 = np.clip(rects[:, 2], 0, nx - 1) // t
        tc1 = np.clip(rects[:, 3] - 1, 0, nx - 1) // t + 1
        for a, b_, c, d in zip(tr0.tolist(), tr1.tolist(), tc0.tolist(), tc1.tolist()):
            cover[a:b_, c:d] = True
        groups, _ = ndimage.label(cover, structure=_EIGHT)
        lut = np.zeros(self.k + 1, dtype=bool)             # old label -> re-labelled now (0: not detected before)
        lut[1:] = affected
        lut[0] = True
        flat = self.labels.ravel()
        new_lab, new_rows, new_cols = [], [], []
        n_new = 0
        for gi, sl in enumerate(ndimage.find_objects(groups)):         # ndimage.label's labels: no gaps
            r0, r1 = sl[0].start * t, min(sl[0].stop * t, ny)
            c0, c1 = sl[1].start * t, min(sl[1].stop * t, nx)
            crop = self.labels[r0:r1, c0:c1]
            ing = np.repeat(np.repeat(groups[sl] == gi + 1, t, axis=0), t, axis=1)[: r1 - r0, : c1 - c0]
            mine = ing & lut[crop]                          # cells re-labelled here (or not detected before)
            mask = detected[r0:r1, c0:c1] & mine
            crop[mine] = 0
            sub, m = ndimage.label(dilate_square(mask, g), structure=_EIGHT)
            if m == 0:
                continue
            sub[~mask] = 0
            rr, cc = np.nonzero(sub)
            new_lab.append(sub[rr, cc].astype(np.int64) - 1 + n_new)
            new_rows.append(rr + r0)
            new_cols.append(cc + c0)
            n_new += m
        if n_new:
            lab = np.concatenate(new_lab)
            rows, cols = np.concatenate(new_rows), np.concatenate(new_cols)
        else:
            lab = rows = cols = np.zeros(0, dtype=np.int64)
        keys_n, box_n, count_n = self._meta(lab, rows, cols, n_new)
        keep = np.flatnonzero(~affected)
        keys = np.concatenate([self.keys[keep], keys_n])
        order = np.lexsort((keys[:, 1], keys[:, 0]))        # row-major order of the first grown cells
        rank = np.empty(len(order), dtype=np.int32)
        rank[order] = np.arange(1, len(order) + 1, dtype=np.int32)
        # the clusters kept: renumbered in place only when one of them moved
        kept_new = rank[: len(keep)]
        if not np.array_equal(kept_new, keep + 1):
            remap = np.zeros(self.k + 1, dtype=np.int32)
            remap[keep + 1] = kept_new
            flat[index] = remap[flat[index]]
        if n_new:
            flat[rows * nx + cols] = rank[len(keep) + lab]
        self.keys = keys[order]
        self.box = np.concatenate([self.box[keep], box_n])[order]
        self.count = np.concatenate([self.count[keep], count_n])[order]
        self.k = len(order)

    def _add(self, detected: np.ndarray, index: np.ndarray, added: np.ndarray) -> None:
        """:meth:`update` when every dirty cell is a new detected cell: label them locally, join what they reach."""
        ny, nx = self.shape
        g = self.grow
        reach = 2 * g + 1                                  # Chebyshev distance that joins two cells
        k = self.k
        flat = self.labels.ravel()
        ar, ac = np.divmod(added, nx)
        m = len(added)
        # new cell -> new cell within reach (integer coordinates: the k-d tree's Chebyshev test is exact)
        pairs = cKDTree(np.column_stack([ar, ac]).astype(float)).query_pairs(reach, p=np.inf, output_type="ndarray")
        # new cell -> the old clusters within reach (new cells are still 0 in the raster)
        off = np.arange(-reach, reach + 1)
        rr = ar[:, None, None] + off[None, :, None]
        cc = ac[:, None, None] + off[None, None, :]
        ok = (rr >= 0) & (rr < ny) & (cc >= 0) & (cc < nx)
        near = np.where(ok, flat[np.where(ok, rr * nx + cc, 0)], 0).reshape(m, -1)
        seen = np.zeros((m, k + 1), dtype=bool)
        seen[np.repeat(np.arange(m), near.shape[1]), near.ravel()] = True
        ci, lab = np.nonzero(seen[:, 1:])
        # nodes: 0 (unused), old clusters 1..k, new cells k + 1 + i
        a = np.concatenate([pairs[:, 0] + k + 1, ci + k + 1, np.arange(m) + k + 1])
        b = np.concatenate([pairs[:, 1] + k + 1, lab + 1, np.arange(m) + k + 1])
        graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(k + 1 + m, k + 1 + m))
        _, comp = connected_components(graph, directed=False)
        cell_flat = added
        cell_comp = comp[k + 1:]
        # per joined component holding new cells: its old clusters (the largest survives), the new part
        old_ids = np.arange(1, k + 1)
        old_comp = comp[old_ids]
        keys, box, count = self.keys.copy(), self.box.copy(), self.count.copy()
        alive = np.ones(k, dtype=bool)
        fresh_keys: list[int] = []
        fresh_box: list[np.ndarray] = []
        fresh_count: list[int] = []
        uc, inv = np.unique(cell_comp, return_inverse=True)
        rows, cols = np.divmod(cell_flat, nx)
        keys_p, box_p, count_p = self._meta(inv, rows, cols, len(uc))
        target = np.empty(len(uc), dtype=np.int64)
        for j, c in enumerate(uc.tolist()):
            members = old_ids[old_comp == c]
            if len(members) == 0:
                target[j] = -1 - len(fresh_keys)           # a new cluster (numbered below)
                fresh_keys.append(keys_p[j])
                fresh_box.append(box_p[j])
                fresh_count.append(count_p[j])
                continue
            m0 = members - 1
            keep = int(m0[np.argmax(count[m0])])
            parts_k = np.vstack([keys[m0], keys_p[j:j + 1]])
            best = np.lexsort((parts_k[:, 1], parts_k[:, 0]))[0]
            keys[keep] = parts_k[best]
            bx = np.vstack([box[m0], box_p[j:j + 1]])
            box[keep] = (bx[:, 0].min(), bx[:, 1].max(), bx[:, 2].min(), bx[:, 3].max())
            count[keep] = count[m0].sum() + count_p[j]
            for o in m0.tolist():
                if o != keep:
                    r0, r1, c0, c1 = self.box[o]
                    crop = self.labels[r0:r1, c0:c1]
                    crop[crop == o + 1] = keep + 1
                    alive[o] = False
            target[j] = keep + 1
        n_fresh = len(fresh_keys)
        live = np.flatnonzero(alive)
        all_keys = np.concatenate([keys[live], np.array(fresh_keys, dtype=np.int64).reshape(-1, 2)])
        order = np.lexsort((all_keys[:, 1], all_keys[:, 0]))
        rank = np.empty(len(order), dtype=np.int32)
        rank[order] = np.arange(1, len(order) + 1, dtype=np.int32)
        remap = np.zeros(k + 1, dtype=np.int32)
        remap[live + 1] = rank[: len(live)]
        # new cells' labels: a surviving old id, or a fresh one (-1 - j)
        tgt = target[inv]
        cell_lab = remap[np.maximum(tgt, 0)]
        if n_fresh:
            cell_lab = np.where(tgt > 0, cell_lab, rank[len(live) + np.maximum(-1 - tgt, 0)])
        if not np.array_equal(remap[live + 1], live + 1):
            flat[index] = remap[flat[index]]                # cells of the new part are still 0 there
        flat[cell_flat] = cell_lab
        self.keys = all_keys[order]
        self.box = np.concatenate([box[live], np.array(fresh_box, dtype=np.int64).reshape(-1, 4)])[order]
        self.count = np.concatenate([count[live], np.array(fresh_count, dtype=np.int64)])[order]
        self.k = len(order)
