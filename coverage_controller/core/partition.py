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
clipped polygons (:func:`voronoi_cells`, for figures, markers and tests; not
the control step) clip the workspace by the bisector half-planes of each
site's Delaunay neighbours, checked at every cell vertex, because GEOS's
Voronoi builder fails or errs on cocircular layouts (grids, issue #14).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import shapely
from scipy import ndimage
from scipy.spatial import Delaunay, QhullError, cKDTree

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
    dk, cand = (np.asarray(a) for a in tree.query(centre, k=k, workers=workers))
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

    Cell ``i`` is the part of the workspace nearest to site ``i`` (Euclidean
    distance, as :func:`nearest_site`): the workspace clipped by the
    half-planes of the perpendicular bisectors between site ``i`` and other
    sites.  The bisectors first clipped with are those of the Delaunay
    neighbours (Qhull), or of the nearest few sites where Qhull gives none
    (collinear sites, two sites, a site Qhull drops as coplanar).  Then
    every vertex of every (convex) cell is looked up in a k-d tree: a site
    at least as near to a vertex as the cell's own site is added to that
    cell's bisectors and the cell clipped again, until no vertex has one.  A
    convex polygon whose vertices all lie in a half-plane lies in it, so the
    result does not depend on Qhull triangulating a degenerate layout (a
    grid, a circle, pairs 1e-9 m apart) right.

    The clipping is done here, not by GEOS: a cell's new vertices are where
    a bisector crosses its edges, so adjacent cells share edges that agree
    only up to rounding, and GEOS's overlay is known to return wildly wrong
    results on such nearly coincident edges (locationtech/jts#1000,
    libgeos/geos#1344; with GEOS 3.14 the intersection of two such adjacent
    cells came out as the whole of one of them).  A convex cell is clipped
    by Sutherland-Hodgman, all cells at once; in a non-convex workspace the
    workspace polygon is then split along each of the cell's bisectors
    (:func:`_clip_rings`).  No tolerance anywhere: the cells are exact up to
    floating rounding (a vertex on a bisector or workspace edge is off it by
    rounding only).  That is also the limit: the bisector of sites a few
    ulps apart (1e-15 m at 10 m) cannot be placed between them, and a cell
    thinner than ~1e-150 m has an area that underflows; such a cell may come
    out empty.

    Parameters
    ----------
    sites : (N, 2) float
        Any finite positions: inside, on or outside the workspace, repeated
        or not.  ``N = 0`` gives an empty list (no site, no cell).
    workspace : (V, 2) float
        Vertices of a simple polygon (convex or not, either orientation).

    Returns
    -------
    list of N shapely Polygon or MultiPolygon
        One geometry per site, in input order.  In a non-convex workspace a
        cell may be a MultiPolygon: the part of the workspace nearest to a
        site need not be connected.  A site outside the workspace gets the
        part it is nearest to, possibly none (an empty Polygon).  Identical
        sites (equal coordinates) have one region between them; it goes to
        the first of them and the later ones get an empty Polygon, so the
        cells always partition the workspace (their areas add up to its
        area, no region is counted twice) and the list stays aligned with
        the sites; a figure or marker of the later agent would only redraw
        the same outline.  Sites any distance apart, however small, are
        distinct and split their region along their bisector.

    Raises
    ------
    ValueError
        Sites not of shape (N, 2) or not finite; a workspace that is not a
        valid simple polygon with finite vertices and positive area.
    """
    s = _checked_sites(sites)
    ws = _checked_workspace(workspace)
    out: list[shapely.Geometry] = [shapely.Polygon()] * len(s)
    if len(s) == 0:
        return out
    # identical sites: one cell, for the first of them (+ 0.0 turns -0.0 into 0.0, so they compare equal)
    _, first = np.unique(s + 0.0, axis=0, return_index=True)
    first = np.sort(first)
    u = s[first]
    hull = ws.convex_hull                       # its vertices are workspace vertices, exactly
    convex = ws.equals(hull)
    start = np.asarray(shapely.get_coordinates(ws if convex else hull))[:-1]
    if not shapely.LinearRing(start).is_ccw:
        start = start[::-1]                     # counter-clockwise, as Sutherland-Hodgman keeps it
    xy, owner, pairs = _convex_cells(u, start)
    # a cell is convex: its polygon is the convex hull of its vertices (exact predicates, a subset of them),
    # which is where rounding of vertices met by many bisectors (a circle of sites) leaves a ring that crosses
    # itself by 1e-16 m; no vertices, or all on a line: no area, an empty cell
    hulls = np.full(len(u), None, dtype=object)
    have = np.flatnonzero(np.bincount(owner, minlength=len(u)) >= 3)
    take = np.isin(owner, have)
    hulls[have] = shapely.convex_hull(shapely.multipoints(xy[take], indices=np.searchsorted(have, owner[take])))
    cells = np.flatnonzero([isinstance(h, shapely.Polygon) and not h.is_empty for h in hulls])
    if convex:
        for k in cells:
            out[first[k]] = hulls[k]
        return out
    ring = np.asarray(ws.exterior.coords)[:-1]
    i_of, j_of = pairs // len(u), pairs % len(u)               # pairs are sorted: by cell, then other site
    for k in cells:
        rings = [ring]
        js = j_of[np.searchsorted(i_of, k, side="left"):np.searchsorted(i_of, k, side="right")]
        for j in js[np.argsort(np.hypot(*(u[js] - u[k]).T), kind="stable")]:
            rings = _clip_rings(rings, _normal(u[j] - u[k]), (u[k] + u[j]) / 2.0)
            if not rings:
                break
        if not rings:
            continue
        polys = [shapely.Polygon(r) for r in rings]
        cell = polys[0] if len(polys) == 1 else shapely.MultiPolygon(polys)
        if not cell.is_valid:
            # where several bisectors meet the workspace boundary in one point, the rounded crossings can leave
            # a ring crossing itself by 1e-16 m; GEOS rebuilds it from its own rings (no overlay of two shapes)
            cell = _polygonal(shapely.make_valid(cell, method="structure", keep_collapsed=False))
        out[first[k]] = cell
    return out


def _polygonal(geom: shapely.Geometry) -> shapely.Polygon | shapely.MultiPolygon:
    """The polygons of ``geom`` as a Polygon, a MultiPolygon or an empty Polygon."""
    polys = [g for g in shapely.get_parts(geom) if isinstance(g, shapely.Polygon) and not g.is_empty]
    multi = [g for g in shapely.get_parts(geom) if isinstance(g, shapely.MultiPolygon)]
    polys += [g for m in multi for g in shapely.get_parts(m) if not g.is_empty]
    if not polys:
        return shapely.Polygon()
    return polys[0] if len(polys) == 1 else shapely.MultiPolygon(polys)


def _checked_sites(sites: np.ndarray) -> np.ndarray:
    s = np.asarray(sites, dtype=float)
    if s.size == 0:
        return s.reshape(0, 2)
    if s.ndim != 2 or s.shape[1] != 2:
        raise ValueError(f"sites must have shape (N, 2), got {s.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(s), axis=1))
    if len(bad):
        raise ValueError(f"sites must be finite: site {bad[0]} is {s[bad[0]].tolist()}")
    return s


def _checked_workspace(workspace: Sequence[Sequence[float]]) -> shapely.Polygon:
    w = np.asarray(workspace, dtype=float)
    if w.ndim != 2 or w.shape[1] != 2 or len(w) < 3:
        raise ValueError(f"workspace must be (V, 2) vertices with V >= 3, got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("workspace vertices must be finite")
    poly = shapely.Polygon(w)
    if not poly.is_valid or poly.area <= 0.0:
        raise ValueError(f"workspace is not a simple polygon with positive area ({shapely.is_valid_reason(poly)})")
    return poly


#: nearest sites clipped with when Qhull cannot triangulate, and looked up per vertex before a ball query
_NEAREST = 8


def _convex_cells(s: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voronoi cells of distinct sites ``s`` ((M, 2)) within the convex polygon ``start`` ((V, 2), open ring).

    Returns
    -------
    xy : (K, 2) float
        The cells' vertices, cell after cell, each an open ring (possibly degenerate; no vertex: empty).
    owner : (K,) intp
        Cell of each vertex, non-decreasing.
    pairs : (P,) int64
        ``i * M + j`` for every bisector cell ``i`` was clipped with.
    """
    m = len(s)
    xy = np.tile(start, (m, 1))
    owner = np.repeat(np.arange(m), len(start))
    known = np.zeros(0, dtype=np.int64)
    if m == 1:
        return xy, owner, known
    tree = cKDTree(s)
    i, j = _candidate_pairs(s, tree)
    while len(i):
        known = np.union1d(known, i * m + j)
        xy, owner = _clip_convex(xy, owner, s, i, j)
        i, j = _unchecked_sites(xy, owner, s, tree, known)
    return xy, owner, known


def _candidate_pairs(s: np.ndarray, tree: cKDTree) -> tuple[np.ndarray, np.ndarray]:
    """(site, other site) pairs to clip with first: Delaunay edges, or the nearest sites where there are none."""
    m = len(s)
    i = j = np.zeros(0, dtype=np.int64)
    if m >= 3:
        try:
            indptr, nbr = Delaunay(s).vertex_neighbor_vertices
        except QhullError:                      # collinear: no triangle (the nearest sites, below, then the check)
            pass
        else:
            i = np.repeat(np.arange(m, dtype=np.int64), np.diff(indptr))
            j = nbr.astype(np.int64)
    # sites in no triangle (no triangulation, or Qhull took a site for a coplanar point): their nearest sites
    lone = np.setdiff1d(np.arange(m), i)
    if len(lone):
        k = min(m - 1, _NEAREST)
        _, near = tree.query(s[lone], k=k + 1)
        near = near.reshape(len(lone), k + 1)
        li = np.repeat(lone, k + 1).astype(np.int64)
        lj = near.ravel().astype(np.int64)
        keep = li != lj
        i, j = np.concatenate([i, li[keep]]), np.concatenate([j, lj[keep]])
    return i, j


def _clip_convex(xy: np.ndarray, owner: np.ndarray, s: np.ndarray, i: np.ndarray,
                 j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clip cell ``i[k]`` to the points nearer to ``s[i[k]]`` than to ``s[j[k]]``, for every k.

    Each cell's bisectors go in rounds, nearest other site first (the cell shrinks fastest); a round clips
    every cell by at most one bisector (:func:`_clip_round`).
    """
    m = len(s)
    a, b = s[i], s[j]
    normal, mid = _normal(b - a), (a + b) / 2.0
    order = np.lexsort((np.hypot(*(b - a).T), i))
    sorted_i = i[order]
    rank = np.arange(len(order)) - np.searchsorted(sorted_i, sorted_i, side="left")
    for r in range(int(rank.max()) + 1 if len(rank) else 0):
        sel = order[rank == r]
        has = np.zeros(m, dtype=bool)
        pn, pm = np.zeros((m, 2)), np.zeros((m, 2))
        has[i[sel]], pn[i[sel]], pm[i[sel]] = True, normal[sel], mid[sel]
        xy, owner = _clip_round(xy, owner, m, has, pn, pm)
    return xy, owner


def _clip_round(xy: np.ndarray, owner: np.ndarray, m: int, has: np.ndarray, pn: np.ndarray,
                pm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One Sutherland-Hodgman pass: cell ``c`` (if ``has[c]``) keeps its part where
    ``pn[c] . (x - pm[c]) < 0``, with the points where its edges cross that line.

    Strictly less: a vertex on the line counts as outside, and an edge from inside to it ends exactly at it;
    a cell that only touches the line from outside keeps nothing (no zero-area remnant).
    """
    if len(xy) == 0:
        return xy, owner
    count = np.bincount(owner, minlength=m)
    first = (np.cumsum(count) - count)[owner]
    pos = np.arange(len(xy))
    nxt = first + (pos - first + 1) % count[owner]
    d = np.where(has[owner], np.einsum("ij,ij->i", xy - pm[owner], pn[owner]), -1.0)
    inside = d < 0.0
    cross = inside != inside[nxt]
    emit = inside.astype(np.intp) + cross
    off = np.cumsum(emit) - emit
    out = np.empty((int(emit.sum()), 2))
    out[off[inside]] = xy[inside]
    k = np.flatnonzero(cross)
    out[off[k] + inside[k]] = _crossing(xy[k], d[k], xy[nxt[k]], d[nxt[k]])
    return out, np.repeat(owner, emit)


def _normal(d: np.ndarray) -> np.ndarray:
    """``d`` ((..., 2), not zero) scaled by a power of two (exactly) to a largest component in [0.5, 1): a
    distance along it neither underflows for sites 1e-200 m apart nor overflows."""
    _, e = np.frexp(np.max(np.abs(d), axis=-1))
    return np.ldexp(d, -e[..., None])


def _crossing(p: np.ndarray, dp: np.ndarray, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Where segments ``p -> q`` ((K, 2)) cross the line of signed distances ``dp``, ``dq`` (opposite sides, one
    possibly 0), interpolated from the end nearer the line by its own fraction (so an end on the line is returned
    exactly, and a fraction like 0.2 is not rounded as 1 - 0.8)."""
    dp, dq = np.asarray(dp)[..., None], np.asarray(dq)[..., None]
    return np.where(np.abs(dp) <= np.abs(dq), p + dp / (dp - dq) * (q - p), q + dq / (dq - dp) * (p - q))


def _unchecked_sites(xy: np.ndarray, owner: np.ndarray, s: np.ndarray, tree: cKDTree,
                     known: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(site, other site) pairs not yet clipped with where the other is at least as near to a vertex of the
    site's cell as the site is (none: every cell is exact)."""
    m = len(s)
    if len(xy) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    r = np.hypot(xy[:, 0] - s[owner, 0], xy[:, 1] - s[owner, 1])
    k = min(m, _NEAREST)
    dist, near = (np.asarray(a) for a in tree.query(xy, k=k))
    dist, near = dist.reshape(len(xy), k), near.reshape(len(xy), k)
    close = dist <= r[:, None]
    pi = [np.repeat(owner, k)[close.ravel()]]
    pj = [near.ravel()[close.ravel()]]
    if k < m:
        # all k looked up are within reach: there may be more, take them all
        more = np.flatnonzero(close[:, -1])
        for v, ball in zip(more, tree.query_ball_point(xy[more], r[more])):
            pi.append(np.full(len(ball), owner[v]))
            pj.append(np.asarray(ball, dtype=np.int64))
    ci, cj = np.concatenate(pi).astype(np.int64), np.concatenate(pj).astype(np.int64)
    keys = (ci * m + cj)[ci != cj]
    keys = np.unique(keys[~np.isin(keys, known)])
    return keys // m, keys % m


def _clip_rings(rings: list[np.ndarray], normal: np.ndarray, point: np.ndarray) -> list[np.ndarray]:
    """The part of disjoint simple polygons (open rings, no holes) where ``normal . (x - point) < 0``.

    Each ring is cut into chains of inside vertices, each from the point where the ring enters the half-plane
    to where it leaves it; along the line these points bound the intervals inside the polygons, so sorting
    them along the line and pairing them off (1st with 2nd, 3rd with 4th, ...) says which chain follows which.
    Vertices on the line count as outside (the open half-plane, so the pieces are the closure of their
    interior: no zero-width remnant).  Points at the same place on the line (a vertex on it, where two
    pieces touch) are ordered as the line moved an infinitesimal distance into the half-plane would cross
    their edges.

    Returns
    -------
    list of (K, 2) float
        Open rings of the pieces, in the input's orientation; simple up to rounding (see
        :func:`voronoi_cells` for where rounding can make one cross itself).
    """
    tan = np.array([-normal[1], normal[0]])
    out: list[np.ndarray] = []
    chains: list[np.ndarray] = []
    ends: list[tuple[float, float, int, bool]] = []        # (along the line, tie-break, chain, is it an exit)
    for ring in rings:
        d = (ring - point) @ normal
        inside = d < 0.0
        if inside.all():
            out.append(ring)
            continue
        if not inside.any():
            continue
        k0 = int(np.argmin(inside))                         # start at an outside vertex: no chain wraps
        ring, d, inside = np.roll(ring, -k0, axis=0), np.roll(d, -k0), np.roll(inside, -k0)
        n = len(ring)
        starts = np.flatnonzero(inside & ~np.roll(inside, 1))
        stops = np.flatnonzero(inside & ~np.roll(inside, -1))
        for a, b in zip(starts, stops):
            o1, o2 = a - 1, (b + 1) % n
            enter = _crossing(ring[o1], d[o1], ring[a], d[a])
            leave = _crossing(ring[b], d[b], ring[o2], d[o2])
            c = len(chains)
            chains.append(np.vstack([enter, ring[a:b + 1], leave]))
            ends.append((float(tan @ enter), float(-(tan @ (ring[o1] - ring[a])) / (d[o1] - d[a])), c, False))
            ends.append((float(tan @ leave), float(-(tan @ (ring[o2] - ring[b])) / (d[o2] - d[b])), c, True))
    if not chains:
        return out
    ends.sort(key=lambda e: (e[0], e[1]))
    follow = np.full(len(chains), -1)
    for (_, _, c1, x1), (_, _, c2, x2) in zip(ends[0::2], ends[1::2]):
        if x1 == x2:
            raise RuntimeError("voronoi_cells: a polygon's crossings with a bisector do not pair up "
                               "(the workspace ring is not simple?)")
        follow[c1 if x1 else c2] = c2 if x1 else c1
    done = np.zeros(len(chains), dtype=bool)
    for c in range(len(chains)):
        if done[c]:
            continue
        parts = []
        while not done[c]:
            done[c] = True
            parts.append(chains[c])
            c = follow[c]
        out.append(np.vstack(parts))
    return out
