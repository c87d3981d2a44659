"""Voronoi partition of the workspace among the agents (eq. 1).

Numerically the partition is a nearest-site assignment of raster cell
centres.  :func:`labels_at` labels the cells the controller integrates over
(the detected region) exactly, block by block: a block whose corners share
their nearest site lies inside that site's (convex) Voronoi cell, so only
the cells of blocks a Voronoi edge crosses are looked up, each among the few
sites that can own a point of its block.
:func:`raster_labels` labels a whole raster at once with a Euclidean
distance transform seeded at the agents' cells (O(cells), a site placed at
its cell's centre; used on the coarse exploration raster), and
:func:`nearest_site` is the exact reference for arbitrary points.  Exact
clipped polygons (:func:`voronoi_cells`) are for figures and tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import shapely
from scipy import ndimage
from scipy.spatial import cKDTree

from .grid import Raster

__all__ = ["labels_at", "nearest_site", "raster_labels", "voronoi_cells"]


def nearest_site(points: np.ndarray, sites: np.ndarray) -> np.ndarray:
    """Index of the nearest site for every point (ties go to the lower index).

    Parameters
    ----------
    points : (M, 2) float
    sites : (N, 2) float

    Returns
    -------
    (M,) intp
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    s = np.asarray(sites, dtype=float).reshape(-1, 2)
    if len(s) == 0:
        raise ValueError("nearest_site needs at least one site")
    if len(pts) == 0:
        return np.zeros(0, dtype=np.intp)
    if len(s) == 1:
        return np.zeros(len(pts), dtype=np.intp)
    _, idx = cKDTree(s).query(pts, k=1)
    return np.asarray(idx, dtype=np.intp)


def raster_labels(raster: Raster, sites: np.ndarray) -> np.ndarray:
    """Owner (site index) of every raster cell, shape ``(ny, nx)``.

    Uses the distance transform when every site falls in its own cell of
    the raster; otherwise (sites sharing a cell, or outside the raster) the
    exact :func:`nearest_site` over all cell centres.

    Parameters
    ----------
    raster : Raster
    sites : (N, 2) float

    Returns
    -------
    (ny, nx) intp
    """
    s = np.asarray(sites, dtype=float).reshape(-1, 2)
    ny, nx = raster.shape
    if len(s) == 1:
        return np.zeros((ny, nx), dtype=np.intp)
    rel = (s - raster.origin) / raster.resolution
    ix = np.floor(rel[:, 0]).astype(np.int64)
    iy = np.floor(rel[:, 1]).astype(np.int64)
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    flat = iy * nx + ix
    if not inside.all() or len(np.unique(flat)) != len(s):
        gx, gy = np.meshgrid(raster.xs, raster.ys)
        return nearest_site(np.column_stack([gx.ravel(), gy.ravel()]), s).reshape(ny, nx)
    seeds = np.ones((ny, nx), dtype=bool)
    seeds[iy, ix] = False
    idx = ndimage.distance_transform_edt(seeds, return_distances=False, return_indices=True)
    owner_of_cell = np.full(ny * nx, -1, dtype=np.intp)
    owner_of_cell[flat] = np.arange(len(s))
    return owner_of_cell[idx[0] * nx + idx[1]]


def labels_at(raster: Raster, flat_index: np.ndarray, sites: np.ndarray, *, block: int = 8,
              workers: int = 1) -> np.ndarray:
    """Exact nearest site of selected raster cells, computed block by block.

    The raster is cut into square blocks of ``block`` x ``block`` cells and
    the exact nearest site of every block corner is found (a k-d tree
    query over the corners only).  A Voronoi cell is convex, so a block whose
    four corners have the same nearest site lies entirely in that site's
    cell: its cells take that label with no further work.  Only the cells of
    blocks whose corners disagree (those a Voronoi edge crosses) are looked
    up, each among its block's candidate sites (:func:`_nearest_in_blocks`).
    The labels are exactly :func:`nearest_site`'s (up to ties)
    for any layout, near sites or not; ``block`` only trades corner queries
    (``cells / block^2``) against cell queries along the edges
    (``edge length x block``).

    Parameters
    ----------
    raster : Raster
    flat_index : (M,) int
        Cells of ``raster`` (row-major flat indices).
    sites : (N, 2) float
    block : int
        Cells per block side (>= 1; 1 queries every cell).
    workers : int
        Threads of the k-d tree queries (``cKDTree.query``; -1: all cores).

    Returns
    -------
    (M,) intp
    """
    idx = np.asarray(flat_index)
    s = np.asarray(sites, dtype=float).reshape(-1, 2)
    if len(s) == 0:
        raise ValueError("labels_at needs at least one site")
    if len(idx) == 0 or len(s) == 1:
        return np.zeros(len(idx), dtype=np.intp)
    f = int(block)
    if f < 1:
        raise ValueError(f"block must be >= 1, got {block!r}")
    tree = cKDTree(s)
    if f == 1:
        return np.asarray(tree.query(raster.centres(idx), workers=workers)[1], dtype=np.intp)
    rows, cols = np.divmod(idx, raster.shape[1])
    br, bc = rows // f, cols // f
    # only the blocks holding a selected cell, and their corners, keyed over the box of those blocks (not the
    # whole raster: the work follows the selected cells, whatever the workspace)
    r_off, c_off = int(br.min()), int(bc.min())
    br, bc = br - r_off, bc - c_off
    nbx = int(bc.max()) + 2                                # corners per row
    nby = int(br.max()) + 2
    k00 = br * nbx + bc
    # per block, not per cell: the blocks in use, the corners they need (a block's corners are its own key,
    # +1, +nbx, +nbx+1; the last corner column and row hold no block, so nothing wraps)
    used = np.zeros(nby * nbx, dtype=bool)
    used[k00] = True
    need = used.copy()
    need[1:] |= used[:-1]
    need[nbx:] |= used[:-nbx]
    need[nbx + 1:] |= used[:-nbx - 1]
    corner = np.flatnonzero(need)
    cy, cx = np.divmod(corner, nbx)
    cy, cx = cy + r_off, cx + c_off
    step = raster.resolution * f
    pts = np.column_stack([raster.origin[0] + cx * step, raster.origin[1] + cy * step])
    corner_label = np.zeros(nby * nbx, dtype=np.intp)
    corner_label[corner] = tree.query(pts, workers=workers)[1]
    blocks = np.flatnonzero(used)
    a, b, c, d = (corner_label[blocks + off] for off in (0, 1, nbx, nbx + 1))
    # a block's label is its first corner's; -1 marks a mixed block (the corners disagree)
    block_label = corner_label.copy()
    block_label[blocks] = np.where((a != b) | (a != c) | (a != d), -1, a)
    out = block_label[k00]
    mixed = np.flatnonzero(out < 0)
    if len(mixed):
        pts = np.column_stack([raster.xs[cols[mixed]], raster.ys[rows[mixed]]])
        out[mixed] = _nearest_in_blocks(tree, s, raster, pts, k00[mixed], nbx, f, workers, offset=(r_off, c_off))
    return out


#: candidate sites looked up per mixed block (a block with more within its bound is queried cell by cell)
_CANDIDATES = 8


def _nearest_in_blocks(tree: cKDTree, sites: np.ndarray, raster: Raster, pts: np.ndarray, block_of: np.ndarray,
                       nbx: int, f: int, workers: int, offset: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Exact nearest site of cell centres ``pts`` in the mixed blocks ``block_of`` (corner keys), among few
    candidates.

    For a block of centre ``c`` and half-diagonal ``r`` whose nearest site is at ``d1`` from ``c``, a cell
    centre ``p`` of the block has its nearest site within ``d1 + r`` of ``p`` (``s1`` is), hence within
    ``d1 + 2 r`` of ``c``: every site in that disk is a candidate, so the argmin over the candidates is the
    argmin over all sites.  One k-d tree query per block instead of one per cell, then a few distances per
    cell; a block with ``_CANDIDATES`` or more candidates is queried cell by cell.
    """
    flag = np.zeros(int(block_of.max()) + 1, dtype=bool)
    flag[block_of] = True
    blocks = np.flatnonzero(flag)
    slot = np.zeros(len(flag), dtype=np.intp)
    slot[blocks] = np.arange(len(blocks))
    inv = slot[block_of]                                # block of each cell, 0..len(blocks)-1
    by, bx = np.divmod(blocks, nbx)
    by, bx = by + offset[0], bx + offset[1]                # keys are over a box of blocks from ``offset``
    step = raster.resolution * f
    centre = np.column_stack([raster.origin[0] + (bx + 0.5) * step, raster.origin[1] + (by + 0.5) * step])
    reach = 2.0 * step * math.sqrt(0.5) * (1.0 + 1e-9) + 1e-12
    n = len(sites)
    k = min(_CANDIDATES, n)
    dk, cand = tree.query(centre, k=k, workers=workers)
    dk, cand = dk.reshape(len(blocks), k), cand.reshape(len(blocks), k)
    within = dk <= dk[:, :1] + reach
    count = np.count_nonzero(within, axis=1)            # candidates per block
    if k < n:
        count[count == k] = 0                           # maybe more than looked up: cell by cell
    # each block's candidates by site index, the others (n) after them: argmin takes the first of equal
    # distances, so ties go to the lower index
    cand = np.sort(np.where(within, cand, n), axis=1)
    per_cell = count[inv]
    out = np.empty(len(pts), dtype=np.intp)
    lone = per_cell == 0
    if lone.any():
        out[lone] = tree.query(pts[lone], workers=workers)[1]
    sizes = np.flatnonzero(np.bincount(per_cell, minlength=1))
    for m in sizes[sizes > 0]:
        sel = np.flatnonzero(per_cell == m)
        c = cand[inv[sel], :m]
        dx = sites[c, 0] - pts[sel, 0:1]
        dy = sites[c, 1] - pts[sel, 1:2]
        out[sel] = c[np.arange(len(sel)), np.argmin(dx * dx + dy * dy, axis=1)]
    return out


def voronoi_cells(sites: np.ndarray, workspace: Sequence[Sequence[float]]) -> list[shapely.Geometry]:
    """Exact Voronoi cells of ``sites`` clipped to the workspace polygon, in site order.

    Parameters
    ----------
    sites : (N, 2) float
    workspace : (V, 2) float

    Returns
    -------
    list of N shapely geometries (empty for a site that coincides with an earlier one).
    """
    s = np.asarray(sites, dtype=float).reshape(-1, 2)
    ws = shapely.Polygon(workspace)
    if len(s) == 1:
        return [ws]
    cells = shapely.voronoi_polygons(shapely.MultiPoint(s), extend_to=ws, ordered=True)
    parts = list(shapely.get_parts(cells))
    out: list[shapely.Geometry] = [shapely.Polygon() for _ in range(len(s))]
    # ordered=True keeps input order for distinct sites; match by containment to be safe with duplicates
    taken = np.zeros(len(s), dtype=bool)
    for poly in parts:
        inside = shapely.contains_xy(poly, s[:, 0], s[:, 1]) | shapely.intersects_xy(poly, s[:, 0], s[:, 1])
        for i in np.flatnonzero(inside & ~taken):
            out[i] = shapely.intersection(poly, ws)
            taken[i] = True
            break
    return out
