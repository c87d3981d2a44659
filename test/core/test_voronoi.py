"""Exact Voronoi cells (``voronoi_cells``) on every layout: known answers, a property test over degenerate
layouts and workspaces, and the 4 x 4 grid of issue #14 that GEOS's Voronoi builder could not draw."""

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from coverage_controller.core.partition import voronoi_cells

SQUARE = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]
L_SHAPE = [[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [4.0, 4.0], [4.0, 10.0], [0.0, 10.0]]
U_SHAPE = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [7.0, 10.0], [7.0, 3.0], [3.0, 3.0], [3.0, 10.0], [0.0, 10.0]]


def _first_of_equal(sites: np.ndarray) -> np.ndarray:
    """True for a site no earlier site equals (the one that gets the cell)."""
    first = np.zeros(len(sites), dtype=bool)
    for i, p in enumerate(sites):
        first[i] = not np.any(np.all(sites[:i] == p, axis=1))
    return first


#: distances equal to within this count as ties (m): coordinates of ~10 m round at ~1e-15 m, and the closest
#: distinct sites drawn are 1e-9 m apart, so a cell given to the wrong one of such a pair is still caught
TIE = 1e-10


def check_cells(sites: np.ndarray, workspace, cells: list, rng: np.random.Generator, samples: int = 12,
                spread: int = 1500) -> None:
    """The cells are the exact nearest-site partition of the workspace.

    Overlap and coverage are measured with exact point-in-polygon predicates and shoelace areas, never with
    GEOS's overlay (``union_all``, ``intersection``): adjacent cells share edges that agree only up to
    rounding, and GEOS's overlay returns wrong areas on such nearly coincident edges (for two adjacent cells of
    a hexagonal grid it gave one whole cell as their intersection, and dropped it from their union).

    * one valid Polygon or MultiPolygon per site; empty for a site equal to an earlier one;
    * the cells' areas add up to the workspace's (relative 1e-9), and every vertex of a cell is in the
      workspace (to within ``TIE``);
    * ``spread`` points uniform over the workspace's box: one in the workspace lies in exactly one cell (no
      gap, no overlap), one outside it in none, and its cell's site is nearest to it (ties to ``TIE``);
    * a site in (or on) the workspace is in (or on, to within ``TIE``) its own cell, unless another site is
      closer than 1e-12 m (sites a few ulps apart have a bisector that floats cannot place between them);
    * every vertex of a cell, a representative point and ``samples`` random points inside it are nearest to
      the cell's site (ties to ``TIE``).
    """
    ws = shapely.Polygon(workspace)
    assert len(cells) == len(sites)
    assert all(isinstance(c, (shapely.Polygon, shapely.MultiPolygon)) for c in cells)
    assert all(c.is_valid for c in cells), [shapely.is_valid_reason(c) for c in cells if not c.is_valid]
    first = _first_of_equal(sites)
    assert all(cells[i].is_empty for i in np.flatnonzero(~first))
    areas = np.array([c.area for c in cells])
    assert areas.sum() == pytest.approx(ws.area, rel=1e-9)
    verts = np.vstack([np.zeros((0, 2))] + [shapely.get_coordinates(c) for c in cells])
    assert np.all(shapely.distance(ws, shapely.points(verts)) <= TIE)

    def nearest_ok(pts: np.ndarray, i: np.ndarray) -> np.ndarray:
        d = np.hypot(pts[:, None, 0] - sites[None, :, 0], pts[:, None, 1] - sites[None, :, 1])
        return d[np.arange(len(pts)), i] <= d.min(axis=1) + TIE

    x0, y0, x1, y1 = ws.bounds
    pts = rng.uniform([x0, y0], [x1, y1], (spread, 2))
    arr = np.array(cells, dtype=object)
    shapely.prepare(arr)
    holds = np.stack([shapely.contains_xy(c, pts[:, 0], pts[:, 1]) for c in arr], axis=1)  # (spread, N)
    in_ws = shapely.contains_xy(ws, pts[:, 0], pts[:, 1])
    per_point = holds.sum(axis=1)
    assert np.all(per_point[in_ws] == 1), np.unique(per_point[in_ws], return_counts=True)
    assert np.all(per_point[~in_ws] == 0)
    assert np.all(nearest_ok(pts[in_ws], np.argmax(holds[in_ws], axis=1)))
    gap = np.hypot(sites[:, None, 0] - sites[None, :, 0], sites[:, None, 1] - sites[None, :, 1])
    gap[gap == 0.0] = np.inf                                # itself, and sites equal to it
    for i in np.flatnonzero(first & (gap.min(axis=1) >= 1e-12)):
        p = shapely.Point(sites[i])
        if ws.covers(p):
            assert cells[i].distance(p) <= TIE, (i, sites[i])
    for i, c in enumerate(cells):
        if c.is_empty:
            continue
        bx0, by0, bx1, by1 = c.bounds
        cand = rng.uniform([bx0, by0], [bx1, by1], (8 * samples, 2))
        inner = cand[shapely.contains_xy(c, cand[:, 0], cand[:, 1])][:samples]
        own = np.vstack([shapely.get_coordinates(c), shapely.get_coordinates(c.representative_point()), inner])
        ok = nearest_ok(own, np.full(len(own), i))
        assert np.all(ok), (i, own[~ok])


# ---------------------------------------------------------------------------------------------- known answers


def test_a_two_by_two_grid_gives_the_four_quadrants_exactly():
    sites = np.array([[2.5, 2.5], [7.5, 2.5], [2.5, 7.5], [7.5, 7.5]])
    cells = voronoi_cells(sites, SQUARE)
    expect = [shapely.box(0, 0, 5, 5), shapely.box(5, 0, 10, 5), shapely.box(0, 5, 5, 10), shapely.box(5, 5, 10, 10)]
    for c, e in zip(cells, expect):
        assert c.equals(e), c


def test_collinear_sites_give_strips_between_their_bisectors():
    sites = np.array([[1.0, 5.0], [3.0, 5.0], [9.0, 5.0]])       # Qhull cannot triangulate these
    cells = voronoi_cells(sites, SQUARE)
    for c, e in zip(cells, [shapely.box(0, 0, 2, 10), shapely.box(2, 0, 6, 10), shapely.box(6, 0, 10, 10)]):
        assert c.equals(e), c


def test_identical_sites_one_cell_for_the_first_empty_for_the_others():
    sites = np.array([[7.5, 2.5], [2.5, 2.5], [7.5, 2.5], [2.5, 7.5], [7.5, 7.5], [2.5, 2.5]])
    cells = voronoi_cells(sites, SQUARE)
    distinct = voronoi_cells(sites[[0, 1, 3, 4]], SQUARE)
    for i, j in zip([0, 1, 3, 4], range(4)):
        assert cells[i].equals(distinct[j])
    assert cells[2].is_empty and cells[5].is_empty
    assert isinstance(cells[2], shapely.Polygon)
    # -0.0 is the same point as 0.0
    signed = voronoi_cells(np.array([[0.0, 5.0], [-0.0, 5.0], [9.0, 5.0]]), SQUARE)
    assert not signed[0].is_empty and signed[1].is_empty


def test_no_site_no_cell_and_one_site_owns_the_workspace_wherever_it_is():
    assert voronoi_cells(np.zeros((0, 2)), SQUARE) == []
    for p in ([3.0, 4.0], [10.0, 0.0], [-50.0, 20.0]):
        (cell,) = voronoi_cells(np.array([p]), L_SHAPE)
        assert cell.equals(shapely.Polygon(L_SHAPE))


def test_sites_1e_9_apart_split_their_region_on_their_bisector():
    sites = np.array([[5.0, 5.0], [5.0 + 1e-9, 5.0]])
    left, right = voronoi_cells(sites, SQUARE)
    assert left.area == pytest.approx(10.0 * (5.0 + 0.5e-9), rel=0, abs=1e-12)
    assert right.area == pytest.approx(10.0 * (5.0 - 0.5e-9), rel=0, abs=1e-12)
    assert left.covers(shapely.Point(sites[0])) and not left.contains(shapely.Point(sites[1]))


def test_a_cell_in_a_u_shaped_workspace_can_be_two_pieces():
    sites = np.array([[5.0, 1.0], [5.0, 9.0]])                   # the second sits in the notch, outside
    low, high = voronoi_cells(sites, U_SHAPE)
    assert isinstance(high, shapely.MultiPolygon)
    assert high.equals(shapely.box(0, 5, 3, 10).union(shapely.box(7, 5, 10, 10)))
    assert low.equals(shapely.Polygon(U_SHAPE).intersection(shapely.box(0, 0, 10, 5)))


NOTCHED = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [6.0, 10.0], [5.0, 5.0], [4.0, 10.0], [0.0, 10.0]]


@pytest.mark.parametrize("orientation", [1, -1])
def test_pieces_that_touch_where_a_bisector_meets_a_notch_apex(orientation):
    """The bisector y = 5 runs through the apex of a V notch: the upper cell is two pieces touching at the
    apex (the crossings there coincide; their order along the bisector decides which piece is which)."""
    ws = NOTCHED[::orientation]
    low, high = voronoi_cells(np.array([[5.0, 2.0], [5.0, 8.0]]), ws)    # the second sits in the notch
    assert low.equals(shapely.box(0, 0, 10, 5))
    assert isinstance(high, shapely.MultiPolygon) and high.is_valid
    left = shapely.Polygon([[0, 5], [5, 5], [4, 10], [0, 10]])
    right = shapely.Polygon([[5, 5], [10, 5], [10, 10], [6, 10]])
    assert sorted(shapely.get_parts(high), key=lambda g: g.centroid.x)[0].equals(left)
    assert sorted(shapely.get_parts(high), key=lambda g: g.centroid.x)[1].equals(right)


def test_twelve_sites_about_a_point_of_a_non_convex_boundary_give_valid_cells():
    """Twelve bisectors meet (up to rounding) on the L's edge: the rounded crossings there would leave a ring
    that crosses itself by 1e-16 m; every cell still comes out valid and exact."""
    ang = 2.0 * np.pi * np.arange(12) / 12
    sites = np.column_stack([0.625 * np.cos(ang), 2.0 + 0.625 * np.sin(ang)])
    cells = voronoi_cells(sites, L_SHAPE)
    check_cells(sites, L_SHAPE, cells, np.random.default_rng(12))
    areas = np.array([c.area for c in cells])
    assert np.all(areas[sites[:, 0] > -1e-15] > 0.5)          # the sites at x >= 0, and the two on x = 0
    assert np.all(areas[sites[:, 0] < -0.3] <= 1e-20)         # outside: at most a rounding sliver at the apex


def test_a_site_far_outside_gets_nothing():
    cells = voronoi_cells(np.array([[5.0, 5.0], [40.0, 5.0]]), SQUARE)
    assert cells[0].equals(shapely.Polygon(SQUARE)) and cells[1].is_empty


@pytest.mark.parametrize("sites, message", [
    (np.array([[1.0, 2.0], [np.nan, 3.0]]), "site 1"),
    (np.array([[np.inf, 2.0]]), "finite"),
    (np.zeros((3, 3)), "shape"),
])
def test_bad_sites_are_refused_in_one_line(sites, message):
    with pytest.raises(ValueError, match=message) as err:
        voronoi_cells(sites, SQUARE)
    assert "\n" not in str(err.value)


def test_a_self_intersecting_workspace_is_refused():
    with pytest.raises(ValueError, match="simple polygon"):
        voronoi_cells(np.array([[1.0, 1.0]]), [[0, 0], [10, 10], [10, 0], [0, 10]])


# ---------------------------------------------------------------------------------------------- property test


def floats(lo: float, hi: float):
    """Floats in [lo, hi] (which holds 0 or nothing below 1e-12), 0 or at least 1e-12 in size: positions in
    metres (hypothesis would otherwise try 1e-305, whose cells' areas underflow; no robot reports such a layout)."""
    return st.floats(lo, hi, allow_subnormal=False).map(lambda x: 0.0 if abs(x) < 1e-12 else x)


def _star_polygon(draw) -> list[list[float]]:
    """A random simple polygon: vertices at increasing angles about (5, 5), radii 1..5 (star-shaped)."""
    k = draw(st.integers(5, 12))
    jitter = draw(st.lists(floats(0.0, 0.8), min_size=k, max_size=k))
    radii = draw(st.lists(floats(1.0, 5.0), min_size=k, max_size=k))
    ang = 2.0 * np.pi * (np.arange(k) + np.array(jitter)) / k
    return np.column_stack([5.0 + np.array(radii) * np.cos(ang), 5.0 + np.array(radii) * np.sin(ang)]).tolist()


@st.composite
def workspaces(draw):
    """(vertices, kind): the 10 m square, a rectangle, a random convex polygon, L, U, a random simple polygon."""
    kind = draw(st.sampled_from(["square", "rectangle", "convex", "L", "U", "star"]))
    if kind == "square":
        return SQUARE, kind
    if kind == "rectangle":
        w, h = draw(floats(0.5, 20.0)), draw(floats(0.5, 20.0))
        return [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]], kind
    if kind == "convex":
        pts = np.array(draw(st.lists(st.tuples(floats(0, 10), floats(0, 10)), min_size=3, max_size=12)))
        hull = shapely.MultiPoint(pts).convex_hull
        if not isinstance(hull, shapely.Polygon) or hull.area < 1.0:
            return SQUARE, "square"
        return np.asarray(hull.exterior.coords)[:-1].tolist(), kind
    if kind == "L":
        return L_SHAPE, kind
    if kind == "U":
        return U_SHAPE, kind
    return _star_polygon(draw), kind


@st.composite
def oriented_workspaces(draw):
    """A workspace, its vertices in either order (clockwise or counter-clockwise)."""
    ws, kind = draw(workspaces())
    return (ws[::-1], f"{kind} (cw)") if draw(st.booleans()) else (ws, kind)


def _grid(draw, x0, y0, span, hexagonal):
    a = draw(floats(0.05, 0.5)) * span
    rows, cols = draw(st.integers(2, 7)), draw(st.integers(2, 7))
    ox, oy = draw(floats(x0 - 0.2 * span, x0 + 0.6 * span)), draw(floats(y0 - 0.2 * span, y0 + 0.6 * span))
    i, j = np.meshgrid(np.arange(cols), np.arange(rows))
    if hexagonal:                                     # six equidistant neighbours: 6 cocircular around each site
        x, y = ox + (i + 0.5 * (j % 2)) * a, oy + j * a * math.sqrt(3.0) / 2.0
    else:                                             # four cocircular at every cell corner
        x, y = ox + i * a, oy + j * a
    pts = np.column_stack([x.ravel(), y.ravel()])
    if draw(st.booleans()):                           # a rotated grid: cocircular only up to rounding
        t = draw(floats(0.0, 2.0 * math.pi))
        c = pts.mean(axis=0)
        rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        pts = c + (pts - c) @ rot.T
    return pts


@st.composite
def layouts(draw):
    """(sites, workspace, label): a base layout, then maybe duplicates, 1e-9 m neighbours, boundary and outside
    sites, in a random order."""
    ws, ws_kind = draw(oriented_workspaces())
    w = np.asarray(ws)
    (x0, y0), (x1, y1) = w.min(axis=0), w.max(axis=0)
    span = max(x1 - x0, y1 - y0)
    base = draw(st.sampled_from(["random", "square grid", "hex grid", "line", "circle", "one"]))
    if base == "random":
        n = draw(st.integers(2, 40))
        pts = np.array(draw(st.lists(st.tuples(floats(x0, x1), floats(y0, y1)), min_size=n, max_size=n)))
    elif base in ("square grid", "hex grid"):
        pts = _grid(draw, x0, y0, span, base == "hex grid")
    elif base == "line":
        n = draw(st.integers(2, 20))
        steps = np.array(draw(st.lists(st.sampled_from([0.1, 0.5, 1.0]) | floats(0.01, 2.0),
                                       min_size=n, max_size=n)))
        direction = draw(st.sampled_from([(1.0, 0.0), (0.0, 1.0), (1.0, 1.0), None]))
        if direction is None:
            t = draw(floats(0.0, 2.0 * math.pi))
            direction = (math.cos(t), math.sin(t))
        start = np.array([draw(floats(x0, x1)), draw(floats(y0, y1))])
        pts = start + np.cumsum(steps)[:, None] * np.array(direction) * span / 10.0
    elif base == "circle":
        k = draw(st.sampled_from([4, 6, 8, 12, 24]) | st.integers(3, 30))
        r = draw(floats(0.05, 0.6)) * span
        c = np.array([draw(floats(x0, x1)), draw(floats(y0, y1))])
        ang = 2.0 * np.pi * np.arange(k) / k
        pts = c + r * np.column_stack([np.cos(ang), np.sin(ang)])
        if draw(st.booleans()):
            pts = np.vstack([pts, c])
    else:
        pts = np.array([[draw(floats(x0 - span, x1 + span)), draw(floats(y0 - span, y1 + span))]])
    extra = [pts]
    n = len(pts)
    dup = draw(st.lists(st.integers(0, n - 1), max_size=4))
    extra.append(pts[dup])
    near = draw(st.lists(st.tuples(st.integers(0, n - 1), floats(0.0, 2.0 * math.pi)), max_size=3))
    extra.extend(pts[i] + 1e-9 * np.array([[math.cos(t), math.sin(t)]]) for i, t in near)
    on = draw(st.lists(st.integers(0, len(w) - 1), max_size=3))
    extra.append(w[on])                                                # workspace vertices
    mids = draw(st.lists(st.integers(0, len(w) - 1), max_size=2))
    extra.extend(((w[k] + w[(k + 1) % len(w)]) / 2.0)[None] for k in mids)       # edge midpoints
    out = draw(st.lists(st.tuples(floats(-1.0, 2.0), floats(-1.0, 2.0)), max_size=2))
    extra.extend(np.array([[x0 + u * span, y0 + v * span]]) for u, v in out)  # maybe outside the box
    sites = np.vstack(extra)
    order = draw(st.permutations(range(len(sites))))
    added = [name for name, k in (("duplicates", len(dup)), ("1e-9 m pairs", len(near)), ("on the boundary",
                                                                                          len(on) + len(mids)),
                                  ("outside", len(out))) if k]
    return sites[list(order)], ws, f"{base} in {ws_kind}" + (f" + {', '.join(added)}" if added else "")


@settings(derandomize=True, database=None, max_examples=500, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(layouts())
def test_cells_are_the_exact_nearest_site_partition_for_any_layout(layout):
    """Whatever the layout (grids and circles with 4+ cocircular sites, lines, duplicates, sites 1e-9 m apart, on
    the boundary, outside) and workspace (convex, L, U, a random simple polygon): the cells cover the workspace,
    do not overlap, hold their own sites, and every sampled point of a cell is nearest to the cell's site."""
    sites, ws, label = layout
    event(label.split(" + ")[0])
    for extra in label.split(" + ")[1:2]:
        for name in extra.split(", "):
            event(f"+ {name}")
    check_cells(sites, ws, voronoi_cells(sites, ws), np.random.default_rng(len(sites)))


# ---------------------------------------------------------------------------------------------- issue 14


def grid_4x4(noise_seed: int | None = None) -> np.ndarray:
    """The layout of issue #14: 16 agents on a 4 x 4 grid, 0.7 m apart, centred in [0, 10]^2; with a seed, the
    same grid as a running system holds it (off by rounding, 1e-15 m), which is what broke GEOS's Voronoi."""
    g = 5.0 + (np.arange(4) - 1.5) * 0.7
    x, y = np.meshgrid(g, g)
    sites = np.column_stack([x.ravel(), y.ravel()])
    if noise_seed is not None:
        sites = sites + np.random.default_rng(noise_seed).uniform(-1e-15, 1e-15, sites.shape)
    return sites


@pytest.mark.parametrize("noise_seed", [None, *range(40)])
def test_the_4x4_grid_of_issue_14_gives_16_cells_covering_the_workspace(noise_seed):
    sites = grid_4x4(noise_seed)
    cells = voronoi_cells(sites, SQUARE)
    assert len(cells) == 16
    assert all(isinstance(c, shapely.Polygon) and not c.is_empty for c in cells)
    # corner cells 4.3 x 4.3, edge cells 4.3 x 0.7, inner cells 0.7 x 0.7 (4.3 = 5 - 0.7)
    sides = np.where(np.abs(sites - 5.0) < 0.7, 0.7, 4.3)
    np.testing.assert_allclose([c.area for c in cells], sides.prod(axis=1), rtol=1e-9)
    check_cells(sites, SQUARE, cells, np.random.default_rng(14))
