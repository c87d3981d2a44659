"""The workspace barrier for any simple polygon (``cbf.workspace_barrier``): known answers and properties.

The property: in random non-convex polygons (star-shaped ones with spikes, combs, thin corridors), random
agents under random commands (up to 40 times the speed limit, pushed into the walls) never leave the
workspace over many steps, neither at the sampled positions nor along the straight steps between them,
and never come nearer the boundary than ``boundary_margin`` (beyond the solver's tolerance).
"""

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coverage_controller.core.cbf import CBFFilter
from coverage_controller.core.config import CBFConfig, ControllerConfig, ccw, scenario_from_mapping
from coverage_controller.core.controller import CoverageController
from coverage_controller.core.errors import ConfigError, ScenarioError
from coverage_controller.core.workspace import Workspace
from coverage_controller.tools.headless import run_headless

T = 0.05
SQUARE = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))
L_SHAPE = ((0.0, 0.0), (10.0, 0.0), (10.0, 4.0), (4.0, 4.0), (4.0, 10.0), (0.0, 10.0))
U_SHAPE = ((0.0, 0.0), (9.0, 0.0), (9.0, 9.0), (6.0, 9.0), (6.0, 3.0), (3.0, 3.0), (3.0, 9.0), (0.0, 9.0))


def make(ws, n, *, d_min=0.5, gamma=5.0, vmax=0.5, **cbf):
    return CBFFilter(n_agents=n, d_min=d_min, gamma=gamma, max_speed=vmax, period=T, workspace=ccw(ws),
                     settings=CBFConfig(time_limit_fraction=0.0, **cbf))


def boundary_distance(ws: Workspace, p: np.ndarray) -> np.ndarray:
    return ws.segment_distances(p)[0].min(axis=1)


# ---------------------------------------------------------------------------------------------- known answers


def test_auto_picks_edges_for_a_convex_workspace_and_segments_otherwise():
    assert make(SQUARE, 1).barrier == "edges"
    assert make(L_SHAPE, 1).barrier == "segments"
    assert make(SQUARE, 1, workspace_barrier="segments").barrier == "segments"
    assert make(L_SHAPE, 1, boundary=False).barrier == "off"


def test_edges_on_a_non_convex_workspace_is_refused_naming_the_key():
    data = {"workspace": [list(v) for v in L_SHAPE], "targets": [], "agents": {"positions": [[1, 1]]},
            "controller": {"cbf": {"workspace_barrier": "edges"}}}
    with pytest.raises(ScenarioError) as exc:
        scenario_from_mapping(data)
    assert exc.value.key == "controller.cbf.workspace_barrier"
    data["controller"]["cbf"]["workspace_barrier"] = "auto"
    assert scenario_from_mapping(data).controller.cbf.workspace_barrier == "auto"
    with pytest.raises(ConfigError, match="workspace_barrier"):
        ControllerConfig(workspace=ccw(L_SHAPE), n_agents=1, cbf=CBFConfig(workspace_barrier="nope"))


def test_an_agent_driven_through_the_reflex_corner_of_an_l_stops_at_the_margin():
    f = make(L_SHAPE, 1)
    goal = np.array([5.0, 5.0])                # in the L's notch (x > 4 and y > 4): outside
    assert not f.workspace.contains(goal[None])[0]
    p = np.array([[3.0, 3.0]])                 # on the bisector of the reflex vertex (4, 4), inside
    for _ in range(300):
        res = f.filter(p, 40.0 * (goal - p))   # straight through the corner, far above the speed limit
        assert res.ok
        step = p + T * res.u
        assert shapely.covers(f.workspace.polygon, shapely.LineString([p[0], step[0]]))
        p = step
    # at the margin, plus what the rows' tightening by max_violation leaves (tol / gamma = 2 um)
    assert np.linalg.norm(p[0] - (4.0, 4.0)) == pytest.approx(f.boundary_margin, abs=1e-5)


def test_agents_can_slide_along_a_wall_and_round_a_reflex_corner():
    # from the L's lower arm to its upper arm: the straight command points into the wall; the barrier keeps
    # the tangential part, so the agent slides up the wall x = 4 ... and rounds the corner (4, 4) towards it
    f = make(L_SHAPE, 1)
    p = np.array([[8.0, 2.0]])
    goal = np.array([2.0, 8.0])
    for _ in range(1200):
        res = f.filter(p, -1.0 * (p - goal))
        assert res.ok
        p = p + T * res.u
        assert f.workspace.contains(p)[0]
    assert p[0, 0] < 4.0 and p[0, 1] > 4.0          # it got round the corner into the upper arm


def test_an_agent_outside_a_non_convex_workspace_is_only_commanded_back_in():
    f = make(U_SHAPE, 1)
    ws = f.workspace
    for start in ([4.5, 6.0], [4.5, 3.0], [-0.3, 4.0], [9.5, 9.5], [4.5, 9.5]):   # in the U's gap, on it, ...
        p = np.array([start])
        inside_at = None
        for k in range(200):
            res = f.filter(p, np.array([[3.0, -4.0]]))       # a command that pulls somewhere else
            assert res.ok, res.status
            p = p + T * res.u
            if ws.contains(p)[0] and inside_at is None:
                inside_at = k
            if inside_at is not None:
                assert ws.contains(p)[0]                     # once in, it stays in
        assert inside_at is not None, start


def test_a_convex_workspace_keeps_the_edge_rows_exactly():
    # auto on a convex workspace is the edge barrier of before: the same rows, hence the same commands
    rng = np.random.default_rng(3)
    p = rng.uniform(0.2, 9.8, (12, 2))
    u = rng.normal(0, 2.0, (12, 2))
    a = make(SQUARE, 12, d_min=0.1).filter(p, u)
    b = make(SQUARE, 12, d_min=0.1, workspace_barrier="edges").filter(p, u)
    np.testing.assert_array_equal(a.u, b.u)


def test_goals_outside_a_non_convex_workspace_are_brought_inside():
    ws = Workspace(ccw(U_SHAPE))
    goals = np.array([[4.5, 6.0], [1.0, 1.0], [np.nan, np.nan], [4.5, 20.0]])
    moved = ws.bring_inside(goals, 0.05)
    np.testing.assert_array_equal(moved[1], goals[1])               # inside: unchanged
    assert np.all(np.isnan(moved[2]))
    for g in (moved[0], moved[3]):
        assert ws.contains(g[None])[0]
        assert boundary_distance(ws, g[None])[0] == pytest.approx(0.05, abs=1e-6)
    assert moved[0][0] == pytest.approx(2.95, abs=1e-6) or moved[0][0] == pytest.approx(6.05, abs=1e-6)


def test_the_controller_keeps_every_goal_inside_a_u_workspace():
    sc = scenario_from_mapping({
        "workspace": [list(v) for v in U_SHAPE],
        "targets": [[[0.5, 7.0], [2.5, 7.0], [2.5, 8.5], [0.5, 8.5]], [[6.5, 7.0], [8.5, 7.0], [8.5, 8.5]]],
        "agents": {"positions": [[1.0 + 0.8 * i, 1.0 + 0.8 * j] for i in range(9) for j in range(2)]},
        "controller": {"d_min": 0.5},
        "simulation": {"duration": 20.0, "snapshot_times": []},
    })
    ctl = CoverageController(sc.controller)
    goals = []
    real = ctl._finish

    def spy(*args, **kw):
        goals.append(np.array(args[5]))
        return real(*args, **kw)

    ctl._finish = spy
    ctl.step(np.array(sc.agents.positions), (), 0.0)
    assert np.all(ctl.workspace.contains(goals[-1]))
    # and a whole run: every agent inside at every step
    run = run_headless(sc)
    ws = Workspace(sc.workspace)
    assert np.all(ws.contains(run.positions.reshape(-1, 2)))
    assert boundary_distance(ws, run.positions.reshape(-1, 2)).min() >= sc.controller.cbf.boundary_margin - 1e-9


def test_a_hidden_goal_is_routed_through_the_corner_and_a_visible_one_kept():
    ws = Workspace(ccw(L_SHAPE))
    assert ws.reflex.tolist() == [3]                                   # the vertex (4, 4)
    p = np.array([[8.0, 2.0], [8.0, 2.0], [1.0, 1.0], [np.nan, 0.0], [6.0, 6.0]])
    g = np.array([[2.0, 8.0], [1.0, 2.0], [2.0, 8.0], [2.0, 8.0], [2.0, 8.0]])
    got = ws.route(p, g, 0.05)
    corner = np.array([4.0, 4.0]) + 0.05 * np.array([-1.0, -1.0]) / math.sqrt(2)   # off the corner, inwards
    np.testing.assert_allclose(got[0], corner, atol=1e-12)
    np.testing.assert_array_equal(got[1:], g[1:])     # seen straight; seen straight; unknown; from outside


def test_routing_goes_round_several_corners_by_the_shortest_path():
    # a U: from the bottom of the left arm's top to the right arm's top, round both inner corners
    ws = Workspace(ccw(U_SHAPE))
    got = ws.route(np.array([[1.5, 8.0]]), np.array([[7.5, 8.0]]), 0.1)[0]
    np.testing.assert_allclose(got, np.array([3.0, 3.0]) + 0.1 * np.array([-1.0, -1.0]) / math.sqrt(2), atol=1e-12)


@pytest.mark.slow
def test_agents_whose_cells_reach_behind_a_wall_go_round_it_instead_of_stopping_at_it():
    # six agents at the top of a U's left arm, a target at the top of the right arm: the Euclidean Voronoi
    # cells of some of them reach across the wall; straight, those stop against it
    def run(route):
        sc = scenario_from_mapping({
            "workspace": [list(v) for v in U_SHAPE], "targets": [[[6.5, 7], [8.5, 7], [8.5, 8.5], [6.5, 8.5]]],
            "agents": {"positions": [[0.8 + 0.7 * i, 7.0 + 0.7 * j] for i in range(3) for j in range(2)]},
            "controller": {"d_min": 0.5, "route_goals": route},
            "simulation": {"duration": 50.0, "snapshot_times": []}})
        return run_headless(sc)

    routed, straight = run(True), run(False)
    assert routed.sensing[-1].all()                        # measured: all six from 48.45 s
    assert not straight.sensing[-1].all()
    stuck = np.abs(straight.positions[-1, :, 0] - 3.0) < 0.01   # against the left arm's wall x = 3
    assert stuck.sum() >= 1 and np.all(straight.positions[-1, stuck, 1] > 3.0)


# ---------------------------------------------------------------------------------------------- properties


def _star(rng, k):
    """Star-shaped about (5, 5): spikes and deep notches make many reflex vertices."""
    ang = 2 * math.pi * (np.arange(k) + rng.uniform(0, 0.8, k)) / k
    rad = rng.uniform(0.8, 5.0, k)
    return np.column_stack([5 + rad * np.cos(ang), 5 + rad * np.sin(ang)])


def _comb(rng):
    """A base bar with 2-4 teeth: walls on both sides of each tooth, reflex corners at their roots."""
    teeth = int(rng.integers(2, 5))
    w = rng.uniform(0.6, 1.5)
    gap = rng.uniform(0.4, 1.5)
    base = rng.uniform(0.8, 2.0)
    height = rng.uniform(2.0, 6.0)
    pts = [(0.0, 0.0), (teeth * w + (teeth - 1) * gap, 0.0)]
    x = teeth * w + (teeth - 1) * gap
    for i in range(teeth):
        right = x - i * (w + gap)
        left = right - w
        pts += [(right, base + height), (left, base + height)]
        if i < teeth - 1:
            pts += [(left, base), (left - gap, base)]
    return np.array(pts)


def _corridor(rng):
    """A thin zig-zag corridor (width 0.6-1.2 m): walls close on both sides everywhere."""
    wid = rng.uniform(0.6, 1.2)
    line = shapely.LineString(np.cumsum(rng.uniform([1.5, -2.0], [3.0, 2.0], (4, 2)), axis=0))
    poly = line.buffer(wid / 2, cap_style="flat", join_style="mitre", mitre_limit=3.0)
    return np.asarray(shapely.simplify(poly, 1e-3).exterior.coords)[:-1]


def _polygon(kind, rng):
    pts = {"star": lambda: _star(rng, int(rng.integers(5, 14))), "comb": lambda: _comb(rng),
           "corridor": lambda: _corridor(rng)}[kind]()
    poly = shapely.Polygon(pts)
    assert poly.is_valid and poly.area > 0.5
    return ccw(pts)


def _agents(rng, ws: Workspace, n, d_min, margin):
    """Up to ``n`` points inside, at least ``margin`` from the boundary and ``d_min`` from each other."""
    lo, hi = ws.vertices.min(axis=0), ws.vertices.max(axis=0)
    pts: list[np.ndarray] = []
    for _ in range(400):
        q = rng.uniform(lo, hi)
        if not ws.contains(q[None])[0] or boundary_distance(ws, q[None])[0] < margin:
            continue
        if all(np.linalg.norm(q - r) >= d_min for r in pts):
            pts.append(q)
            if len(pts) == n:
                break
    return np.array(pts).reshape(-1, 2)


@st.composite
def barrier_scenes(draw):
    kind = draw(st.sampled_from(["star", "comb", "corridor"]))
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(1, 10))
    d_min = draw(st.floats(0.2, 0.6))
    gamma_t = draw(st.floats(0.05, 1.0))
    scale = draw(st.sampled_from([0.3, 2.0, 20.0]))
    sharing = draw(st.sampled_from(["split", "split", "joint"]))
    return kind, seed, n, d_min, gamma_t, scale, sharing


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(barrier_scenes())
def test_no_agent_ever_leaves_a_random_non_convex_workspace(scene):
    kind, seed, n, d_min, gamma_t, scale, sharing = scene
    rng = np.random.default_rng(seed)
    verts = _polygon(kind, rng)
    f = make(verts, 1, workspace_barrier="segments")
    ws = f.workspace
    margin = f.boundary_margin
    p = _agents(rng, ws, n, d_min, margin)
    n = len(p)
    if n == 0:
        return
    f = make(verts, n, d_min=d_min, gamma=gamma_t / T, workspace_barrier="segments", sharing=sharing)
    for step in range(120):
        # random commands, and every third step straight out through the nearest wall
        u_nom = rng.normal(0, scale, (n, 2))
        if step % 3 == 0:
            dist, near = ws.segment_distances(p)
            k = np.argmin(dist, axis=1)
            u_nom = 10 * scale * (near[np.arange(n), k] - p)
        res = f.filter(p, u_nom)
        u = res.u if res.u is not None else np.zeros((n, 2))   # the controller's fallback: held, or all stop
        assert np.all(np.isfinite(u))
        assert np.all(np.linalg.norm(u, axis=1) <= f.vmax + 1e-9)
        nxt = p + T * u
        assert np.all(ws.contains(nxt)), (kind, step)
        assert np.all(shapely.covers(ws.polygon, shapely.linestrings(np.stack([p, nxt], axis=1))))
        assert boundary_distance(ws, nxt).min() >= margin - 1e-9
        p = nxt
