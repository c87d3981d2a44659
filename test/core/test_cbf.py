"""The CBF-QP safety filter: known answers, every constraint, and properties under random input."""

import math

import numpy as np
import osqp
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coverage_controller.core.cbf import CBFFilter, pairs_within, project_polygons, status_name
from coverage_controller.core.config import CBFConfig

WS = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))
T = 0.05


def make(n, d_min=0.5, gamma=1.0, vmax=0.5, **kw):
    return CBFFilter(n_agents=n, d_min=d_min, gamma=gamma, max_speed=vmax, period=T, workspace=WS,
                     settings=CBFConfig(time_limit_fraction=0.0), **kw)   # no wall-clock limit: deterministic


def min_dist(p):
    d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
    d[np.diag_indices(len(p))] = np.inf
    return d.min()


def test_head_on_agents_slow_symmetrically_and_never_pass_d_min():
    f = make(2, d_min=0.64)
    p = np.array([[3.0, 5.0], [7.0, 5.0]])
    dists = []
    for _ in range(400):
        u_nom = np.array([[0.5, 0.0], [-0.5, 0.0]])
        res = f.filter(p, u_nom)
        assert res.ok, res.status
        np.testing.assert_allclose(res.u[0], -res.u[1], atol=1e-6)      # symmetric
        assert abs(res.u[0, 1]) < 1e-6                                   # no sideways drift
        p = p + T * res.u
        dists.append(np.linalg.norm(p[0] - p[1]))
    assert min(dists) >= 0.64
    assert dists[-1] == pytest.approx(0.64 + CBFConfig().margin, abs=2e-3)   # they do close in
    assert np.all(np.diff(dists) <= 1e-12)                                   # monotone approach, no bounce


def test_safe_nominal_comes_back_unchanged():
    f = make(3)
    p = np.array([[1.0, 1.0], [5.0, 5.0], [8.0, 2.0]])
    u_nom = np.array([[0.2, 0.1], [-0.3, 0.2], [0.0, -0.4]])
    res = f.filter(p, u_nom)
    assert res.ok
    np.testing.assert_allclose(res.u, u_nom, atol=1e-6)


def test_speed_limit_is_inside_the_qp():
    f = make(2, vmax=0.5)
    res = f.filter(np.array([[2.0, 2.0], [8.0, 8.0]]), np.array([[50.0, 0.0], [30.0, -40.0]]))
    assert res.ok
    speeds = np.linalg.norm(res.u, axis=1)
    assert np.all(speeds <= 0.5 + 1e-9)
    assert np.all(speeds >= 0.5 * math.cos(math.pi / CBFConfig().speed_sides) - 1e-6)   # not needlessly slow


def test_boundary_barrier_keeps_agents_inside():
    f = make(1)
    p = np.array([[0.3, 5.0]])
    for _ in range(200):
        res = f.filter(p, np.array([[-0.5, 0.0]]))
        assert res.ok
        p = p + T * res.u
        assert p[0, 0] >= 0.0
    assert p[0, 0] < 0.01


def test_agent_outside_the_workspace_is_only_commanded_back_in():
    f = make(1)
    res = f.filter(np.array([[-0.5, 5.0]]), np.array([[-1.0, 0.3]]))
    assert res.ok
    assert res.u[0, 0] > 0


def test_agents_closer_than_d_min_are_separated():
    f = make(2, d_min=0.5)
    res = f.filter(np.array([[5.0, 5.0], [5.3, 5.0]]), np.zeros((2, 2)))
    assert res.ok
    assert res.u[0, 0] < 0 < res.u[1, 0]


def test_gamma_times_period_above_one_is_refused():
    with pytest.raises(ValueError, match="gamma"):
        CBFFilter(n_agents=2, d_min=0.5, gamma=30.0, max_speed=0.5, period=0.05, workspace=WS, settings=CBFConfig())


def test_status_names_are_looked_up_by_name():
    assert status_name(osqp.SolverStatus.OSQP_SOLVED) == "solved"
    assert status_name(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE) == "primal_infeasible"
    assert status_name(osqp.SolverStatus.OSQP_MAX_ITER_REACHED) == "max_iter_reached"


def test_pruned_and_all_pairs_solutions_agree_on_random_layouts():
    rng = np.random.default_rng(7)
    for _ in range(20):
        n = int(rng.integers(5, 30))
        p = _layout(rng, n, 0.5)
        u_nom = rng.normal(0, 1.0, (n, 2))
        a = make(n).filter(p, u_nom)
        b = make(n, prune=False).filter(p, u_nom)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.u, b.u, atol=1e-5)
        assert a.n_pairs <= b.n_pairs == n * (n - 1) // 2


@pytest.mark.parametrize("gamma", [0.5, 1.0, 20.0])
def test_pruning_radius_is_complete(gamma):
    f = make(2, d_min=0.5, gamma=gamma)
    gap = f.prune_radius + 1e-6
    # a pair left out cannot come within d in one period even at full speed head-on ...
    assert gap - 2 * f.vmax * T > f.d
    # ... and its row cannot bind: even closing at 2 v it is satisfied
    assert -2 * f.vmax + f.gamma * (gap**2 - f.d**2) / (2 * gap) >= 0
    assert len(pairs_within(np.array([[0.0, 0.0], [gap, 0.0]]), f.prune_radius)) == 0


def _layout(rng, n, d_min):
    pts = []
    while len(pts) < n:
        c = rng.uniform(0.2, 9.8, 2)
        if all(np.linalg.norm(c - q) >= d_min + 0.01 for q in pts):
            pts.append(c)
    return np.array(pts)


def _check_all_constraints(p, u, d, gamma, vmax):
    n = len(p)
    for i in range(n):
        assert np.linalg.norm(u[i]) <= vmax + 1e-9
        for j in range(i + 1, n):
            dp = p[i] - p[j]
            h = dp @ dp - d * d
            assert 2 * dp @ (u[i] - u[j]) + gamma * h >= -1e-6 * max(1.0, np.linalg.norm(dp))


def test_qp_output_satisfies_every_constraint():
    rng = np.random.default_rng(11)
    for _ in range(10):
        n = 12
        p = _layout(rng, n, 0.6)
        f = make(n, d_min=0.5)
        res = f.filter(p, rng.normal(0, 2.0, (n, 2)))
        assert res.ok
        _check_all_constraints(p, res.u, f.d, f.gamma, f.vmax)


@st.composite
def scenes(draw):
    n = draw(st.integers(2, 8))
    seed = draw(st.integers(0, 2**31 - 1))
    scale = draw(st.sampled_from([0.1, 1.0, 10.0, 100.0]))
    d_min = draw(st.floats(0.2, 0.8))
    gamma_t = draw(st.floats(0.05, 1.0))
    return n, seed, scale, d_min, gamma_t


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_random_layouts_never_step_below_d_min_and_stay_finite(scene):
    n, seed, scale, d_min, gamma_t = scene
    rng = np.random.default_rng(seed)
    p = _layout(rng, n, d_min)
    f = make(n, d_min=d_min, gamma=gamma_t / T)
    for _ in range(15):
        u_nom = rng.normal(0, scale, (n, 2))
        res = f.filter(p, u_nom)
        u = res.u if res.ok else np.zeros((n, 2))          # the documented fallback: stop
        assert np.all(np.isfinite(u))
        assert np.all(np.linalg.norm(u, axis=1) <= f.vmax + 1e-9)
        p = p + T * u
        assert min_dist(p) >= d_min
        assert np.all((p >= -1e-9) & (p <= 10 + 1e-9))


def test_inputs_are_not_mutated():
    f = make(3)
    p = np.array([[1.0, 1.0], [1.6, 1.0], [5.0, 5.0]])
    u = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.0]])
    p0, u0 = p.copy(), u.copy()
    f.filter(p, u)
    np.testing.assert_array_equal(p, p0)
    np.testing.assert_array_equal(u, u0)


def test_split_sharing_never_hits_a_partner_that_stops_without_warning():
    # agent 0 is told to chase agent 1, which is told to run away; agent 1 then dies and stops,
    # while the controller still believes it obeys (the moment before its odometry goes stale)
    for sharing, must_hold in (("split", True), ("joint", False)):
        f = CBFFilter(n_agents=2, d_min=0.5, gamma=5.0, max_speed=0.5, period=T, workspace=WS,
                      settings=CBFConfig(time_limit_fraction=0.0, sharing=sharing))
        p = np.array([[4.0, 5.0], [4.6, 5.0]])
        worst = np.inf
        for _ in range(40):
            res = f.filter(p, np.array([[5.0, 0.0], [5.0, 0.0]]))
            assert res.ok
            p = p + T * np.array([res.u[0], [0.0, 0.0]])      # agent 1 does not move
            worst = min(worst, np.linalg.norm(p[0] - p[1]))
        if must_hold:
            assert worst >= 0.5
        else:
            assert worst < 0.5      # the paper's joint row lets agent 0 rely on agent 1 moving away


def test_unicycle_turn_rate_limit_is_inside_the_qp():
    from coverage_controller.core.robot_model import turn_rate_rows

    f = CBFFilter(n_agents=2, d_min=0.5, gamma=5.0, max_speed=0.5, period=T, workspace=WS,
                  settings=CBFConfig(time_limit_fraction=0.0), extra_rows=2)
    headings = np.array([0.0, np.pi / 2])
    rows = turn_rate_rows(headings, lookahead=0.1, max_angular_speed=1.0)
    res = f.filter(np.array([[2.0, 2.0], [7.0, 7.0]]), np.array([[0.0, 0.5], [0.5, 0.0]]), agent_rows=rows)
    assert res.ok
    lateral = -np.sin(headings) * res.u[:, 0] + np.cos(headings) * res.u[:, 1]
    assert np.all(np.abs(lateral / 0.1) <= 1.0 + 1e-9)          # |w| <= w_max for both
    assert abs(lateral[0]) > 0.09                                # and the limit is used, not undershot
    with pytest.raises(ValueError, match="agent_rows"):
        f.filter(np.array([[2.0, 2.0], [7.0, 7.0]]), np.zeros((2, 2)))


def _crowd():
    # a line of agents 0.7 m apart with d_min 0.6: every pair is inside a 0.2 m growth of its safety distance
    pos = np.array([[3.0, 5.0], [3.7, 5.0], [4.4, 5.0], [5.1, 5.0]])
    u_nom = np.array([[0.3, 0.0], [0.0, 0.0], [0.0, 0.0], [-0.3, 0.0]])   # the ends push inwards
    return pos, u_nom, np.full(4, 0.1)


def test_widened_rows_with_no_solution_are_retried_with_the_growth_cut_to_the_room_there_is():
    from dataclasses import replace
    pos, u_nom, extra = _crowd()
    f = CBFFilter(n_agents=4, d_min=0.6, gamma=1.0, max_speed=0.5, period=T, workspace=WS,
                  settings=CBFConfig(time_limit_fraction=0.0, clip_widening=False))
    res = f.filter(pos, u_nom, extra_radius=extra)
    assert not res.ok and res.status.startswith("primal_infeasible")   # the inner agents are pushed both ways
    f = make(4, d_min=0.6)
    res = f.filter(pos, u_nom, extra_radius=extra)
    assert res.ok and res.status.endswith("+clipped"), res.status
    # no pair closes over the period: each keeps at least the room it had
    nxt = pos + T * res.u
    gaps = np.linalg.norm(np.diff(nxt, axis=0), axis=1)
    assert np.all(gaps >= 0.7 - 1e-6), gaps
    assert np.all(np.linalg.norm(res.u, axis=1) <= 0.5 + 1e-9)
    # split, each agent's rows are its own problem: only the inner agents, whose rows had no common point,
    # were cut; the ends still move away at the pace the full growth asks of them
    nrm, full = f._pair_rows(pos, np.array([[0, 1], [1, 2], [2, 3]]), extra, np.zeros(4, dtype=bool))
    full = full.reshape(3, 2)
    assert full[0, 0] > 0 and full[2, 1] > 0
    assert nrm[0] @ res.u[0] >= full[0, 0] and -nrm[2] @ res.u[3] >= full[2, 1]
    # feasible without the growth: no retry, no cut
    res = f.filter(pos, np.zeros((4, 2)), extra_radius=np.zeros(4))
    assert res.ok and "clipped" not in res.status
    assert replace(CBFConfig(), clip_widening=True).clip_widening


def test_a_fixed_partner_keeps_its_full_growth_when_the_rows_are_cut():
    pos, _, extra = _crowd()
    f = make(4, d_min=0.6)
    fixed = np.array([False, False, False, True])            # agent 3 stale: it may be anywhere within its radius
    pairs = np.array([[0, 1], [1, 2], [2, 3]])
    _, full = f._pair_rows(pos, pairs, extra, fixed)
    _, cut = f._pair_rows(pos, pairs, extra, fixed, clip=True)
    full, cut = full.reshape(3, 2), cut.reshape(3, 2)
    assert np.all(full[:2] > 0)                               # free pairs inside the growth: pushed apart
    assert np.all(cut[:2] + f.settings.max_violation <= 0)    # cut: u = 0 meets the tightened rows
    np.testing.assert_array_equal(cut[2], full[2])            # the stale agent's pair: the full growth
    assert cut[2, 0] > 0                                      # agent 2 is still pushed out of its disk


# ---------------------------------------------------------------- the closed form of a lone agent's QP

def _square(s):
    """Rows of the square |x| <= 1, |y| <= 1, for each of s agents."""
    a = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    return np.broadcast_to(a, (s, 4, 2)), np.ones((s, 4))


def test_projection_onto_a_square_known_answers():
    a, b = _square(5)
    pts = np.array([[0.3, -0.2], [2.0, 0.5], [2.0, 3.0], [-5.0, -1.0], [0.0, -1.5]])
    x, inside = project_polygons(a, b, pts)
    np.testing.assert_allclose(x, [[0.3, -0.2], [1.0, 0.5], [1.0, 1.0], [-1.0, -1.0], [0.0, -1.0]], atol=1e-15)
    assert inside.all()


def test_projection_reports_an_empty_polygon_and_ignores_rows_with_no_bound():
    a = np.array([[[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]]] * 2)
    b = np.array([[-1.0, -1.0, np.inf],            # x <= -1 and x >= 1: empty
                  [1.0, 1.0, np.inf]])             # |x| <= 1, no bound on y
    x, inside = project_polygons(a, b, np.array([[0.0, 0.0], [3.0, 7.0]]))
    assert not inside[0] and inside[1]
    np.testing.assert_allclose(x[1], [1.0, 7.0])


def test_projection_equals_osqp_on_random_polygons():
    """Against OSQP at tight tolerances: speed polygons cut by random half-planes, points inside and out."""
    rng = np.random.default_rng(3)
    import scipy.sparse as sp
    m = 8
    ang = (2 * np.arange(m) + 1) * math.pi / m
    speed = np.column_stack([np.cos(ang), np.sin(ang)])
    checked = vertices = 0
    for _ in range(300):
        cut = rng.normal(size=(3, 2))
        cut /= np.linalg.norm(cut, axis=1, keepdims=True)
        a = np.vstack([speed, cut])
        b = np.concatenate([np.full(m, 0.46), rng.uniform(-0.3, 0.5, 3)])
        pt = rng.normal(0, 0.8, 2)
        x, inside = project_polygons(a[None], b[None], pt[None])
        solver = osqp.OSQP()
        solver.setup(sp.identity(2, format="csc"), -pt, sp.csc_matrix(a), np.full(len(b), -np.inf), b,
                     verbose=False, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True)
        res = solver.solve(raise_error=False)
        if status_name(res.info.status_val).startswith("primal_infeasible"):
            assert not inside[0]
            continue
        assert inside[0]
        np.testing.assert_allclose(x[0], res.x, atol=1e-7)
        checked += 1
        vertices += int(np.sum(np.abs(a @ x[0] - b) < 1e-9) >= 2)
    assert checked > 200 and vertices > 10          # both the edge and the vertex cases were met


def _many_rows(rng, s, cuts):
    m = 8
    ang = (2 * np.arange(m) + 1) * math.pi / m
    speed = np.column_stack([np.cos(ang), np.sin(ang)])
    cut = rng.normal(size=(s, cuts, 2))
    cut /= np.linalg.norm(cut, axis=2, keepdims=True)
    a = np.concatenate([np.broadcast_to(speed, (s, m, 2)), cut], axis=1)
    b = np.concatenate([np.full((s, m), 0.46), rng.uniform(-0.05, 0.6, (s, cuts))], axis=1)
    return a, b, rng.normal(0, 0.8, (s, 2))


def test_projection_on_a_working_set_of_rows_equals_all_rows_at_once(monkeypatch):
    """A polygon of many rows (a crowd: one row per neighbour) is projected on a growing working set of
    rows; the answer, and which polygons are empty, are those of the search over every row; in chunks of
    polygons (bounded memory) too."""
    from coverage_controller.core import cbf
    rng = np.random.default_rng(11)
    a, b, pts = _many_rows(rng, 300, 52)
    assert a.shape[1] > cbf._DIRECT_ROWS
    x, inside = project_polygons(a, b, pts)
    ref, ref_inside = cbf._project_some(a, b, pts, 1e-12)
    np.testing.assert_array_equal(inside, ref_inside)
    np.testing.assert_allclose(x[inside], ref[inside], atol=1e-12)
    assert 20 < inside.sum() < 290                      # both empty and non-empty polygons met
    monkeypatch.setattr(cbf, "_CHUNK_ELEMENTS", 5000)
    xc, inside_c = project_polygons(a, b, pts)
    np.testing.assert_array_equal(inside_c, inside)
    np.testing.assert_array_equal(xc, x)


@pytest.mark.parametrize("sharing", ["split", "joint"])
def test_decomposed_and_single_qp_solutions_agree(sharing):
    """Agents no row links are solved in closed form (split: every agent, its halves among its own rows;
    joint: the agents of no pair); the result equals one OSQP problem over everyone, with fixed agents,
    grown radii and agents out of every pair's range among them."""
    from dataclasses import replace
    rng = np.random.default_rng(19)
    base = replace(CBFConfig(time_limit_fraction=0.0), sharing=sharing)
    whole = replace(base, decompose=False)
    alone_seen = coupled_seen = solved = 0
    for _ in range(25):
        n = int(rng.integers(4, 25))
        p = _layout(rng, n, 0.5)
        u_nom = rng.normal(0, 1.0, (n, 2))
        fixed = rng.random(n) < 0.15
        extra = np.where(rng.random(n) < 0.2, rng.uniform(0, 0.2, n), 0.0)
        a = CBFFilter(n_agents=n, d_min=0.5, gamma=1.0, max_speed=0.5, period=T, workspace=WS, settings=base)
        ra = a.filter(p, u_nom, fixed=fixed, extra_radius=extra)
        rb = CBFFilter(n_agents=n, d_min=0.5, gamma=1.0, max_speed=0.5, period=T, workspace=WS,
                       settings=whole).filter(p, u_nom, fixed=fixed, extra_radius=extra)
        assert ra.ok == rb.ok
        if ra.ok:
            np.testing.assert_allclose(ra.u, rb.u, atol=1e-5)
            solved += 1
        if sharing == "split":
            assert a._solver is None and ra.iterations == 0      # no OSQP problem at all
        radius = a.prune_radius + 2 * extra.max()
        in_pair = np.zeros(n, bool)
        in_pair[pairs_within(p, radius).ravel()] = True
        alone_seen += int((~in_pair).sum())
        coupled_seen += int(in_pair.sum())
    assert alone_seen > 20 and coupled_seen > 20 and solved > 15


def test_with_every_agent_alone_no_osqp_problem_is_set_up():
    f = make(3)
    res = f.filter(np.array([[1.0, 1.0], [5.0, 5.0], [9.0, 9.0]]), np.array([[3.0, 0.0], [0.1, 0.1], [0.0, 0.0]]))
    assert res.ok and res.status == "solved" and res.iterations == 0 and res.n_pairs == 0
    assert f._solver is None
    # the 8-gon has a vertex on the x axis, on the speed circle (less the rows' tightening)
    np.testing.assert_allclose(res.u[0], [f.vmax - f.settings.max_violation / math.cos(math.pi / 8), 0.0],
                               atol=1e-12)
    np.testing.assert_allclose(res.u[1], [0.1, 0.1])


def test_the_osqp_problem_of_the_linked_agents_has_the_time_limit():
    f = CBFFilter(n_agents=3, d_min=0.5, gamma=1.0, max_speed=0.5, period=T, workspace=WS,
                  settings=CBFConfig(time_limit_fraction=0.5, sharing="joint"))   # split: no OSQP problem
    res = f.filter(np.array([[4.0, 5.0], [4.8, 5.0], [9.0, 9.0]]), np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.0]]))
    assert res.ok and res.n_pairs == 1 and res.iterations > 0
    assert f.time_limit == pytest.approx(0.5 * T)
    assert f._solver.settings.time_limit == pytest.approx(f.time_limit)
    assert f._solver.settings.time_limit > 0


def test_an_admm_stall_is_restarted_with_another_step_size_interval():
    """A crowd from swarm_200 on which ADMM stalls at the adaptation interval of 25 (iteration cap reached):
    the restart solves it, and the point meets every row; with the restart off the step falls back."""
    import json
    from dataclasses import replace
    from pathlib import Path

    data = json.loads((Path(__file__).parent / "data" / "stalled_crowd_32.json").read_text())
    p, u_nom = np.array(data["positions"]), np.array(data["u_nom"])
    extra = np.full(len(p), data["extra_radius"])
    ws = ((0.0, 0.0), (40.0, 0.0), (40.0, 40.0), (0.0, 40.0))

    def solve(**kw):     # the recorded problem: every agent in one OSQP problem (split is separable)
        f = CBFFilter(n_agents=len(p), d_min=0.5, gamma=5.0, max_speed=0.5, period=0.05, workspace=ws,
                      settings=replace(CBFConfig(time_limit_fraction=0.0, decompose=False), **kw))
        return f, f.filter(p, u_nom, extra_radius=extra)

    _, off = solve(restart_rho_interval=0)
    assert not off.ok and off.status == "max_iter_reached" and off.iterations == 20000
    f, res = solve()
    assert res.ok and res.status == "solved+restarted" and res.max_violation <= 1e-5
    assert 20000 < res.iterations < 40000
    # the same point as ADMM converging at the other interval from the start
    _, ref = solve(adaptive_rho_interval=50)
    assert ref.ok
    np.testing.assert_allclose(res.u, ref.u, atol=1e-5)
    # split sharing separates per agent: decomposed, the crowd is 32 exact projections, and no ADMM
    f, exact = solve(decompose=True)
    assert exact.ok and exact.status == "solved" and exact.iterations == 0 and f._solver is None
    assert exact.n_pairs == res.n_pairs > 0
    np.testing.assert_allclose(exact.u, ref.u, atol=1e-5)


def _squeezed():
    """Agent 0 stale (fixed) with a 0.4 m growth, agent 1 inside that disk and 0.6 m from agent 2: pushed
    away from 0 at 0.375 m/s and kept from closing on 2 at more than 0.046 m/s, its own rows have no common
    point; agent 3 is far from everyone."""
    pos = np.array([[5.0, 5.0], [5.6, 5.0], [6.2, 5.0], [1.0, 1.0]])
    u_nom = np.array([[0.0, 0.0], [0.0, 0.2], [-0.3, 0.1], [0.2, -0.1]])    # agent 2 closes on agent 1
    fixed = np.array([True, False, False, False])
    extra = np.array([0.4, 0.0, 0.0, 0.0])
    return pos, u_nom, fixed, extra


def test_an_agent_whose_own_rows_have_no_common_point_is_held_and_the_others_keep_their_commands():
    pos, u_nom, fixed, extra = _squeezed()
    f = make(4)
    res = f.filter(pos, u_nom, fixed=fixed, extra_radius=extra)
    assert not res.ok and res.status.startswith("primal_infeasible")
    np.testing.assert_array_equal(res.held, [False, True, False, False])
    np.testing.assert_array_equal(res.u[:2], 0.0)                  # the fixed agent and the held one
    np.testing.assert_allclose(res.u[3], u_nom[3])                  # alone and inside its polygon
    assert res.max_violation <= f.settings.max_violation
    # agent 2 still guarantees its half of the pair (1, 2), which binds: it closes no faster than that half
    # allows, whether agent 1 moves or (held) not
    nrm, low = f._pair_rows(pos, np.array([[1, 2]]), extra, fixed)
    assert -nrm[0] @ res.u[2] == pytest.approx(low[1] + f.settings.max_violation, abs=1e-12)
    np.testing.assert_allclose(res.u[2, 1], u_nom[2, 1])
    # the paper's joint rows link the agents: there agent 2 makes room for agent 1, and nobody is held
    joint = CBFFilter(n_agents=4, d_min=0.5, gamma=1.0, max_speed=0.5, period=T, workspace=WS,
                      settings=CBFConfig(time_limit_fraction=0.0, sharing="joint"))
    rj = joint.filter(pos, u_nom, fixed=fixed, extra_radius=extra)
    assert rj.ok and rj.held is None and rj.u[1, 0] > 0.3 and rj.u[2, 0] > 0.2
