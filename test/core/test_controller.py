"""The controller step: contracts, the exploration behaviour, and no knowledge of the targets."""

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coverage_controller.core import CoverageController, SensorReport, StateError
from coverage_controller.core.config import scenario_from_mapping

BASE = {
    "name": "t",
    "workspace": [[0, 0], [10, 0], [10, 10], [0, 10]],
    "targets": [[[1, 1], [3, 1], [3, 3], [1, 3]]],
    "agents": {"positions": [[4, 5], [5, 5], [6, 5], [5, 6]], "sensor_radius": 1.0, "max_speed": 0.5},
    "controller": {"d_min": 0.5},
}


def controller():
    return CoverageController(scenario_from_mapping(BASE).controller)


def test_commands_are_finite_and_within_the_speed_limit_and_inputs_untouched():
    ctl = controller()
    pos = np.array(BASE["agents"]["positions"], dtype=float)
    poly = np.array([[3.0, 4.0], [4.0, 4.0], [4.0, 4.5], [3.0, 4.5]])
    reports = [SensorReport(agent=0, origin=(4.0, 5.0), radius=1.0, detected=True, polygons=(poly,))]
    p0, q0 = pos.copy(), poly.copy()
    u, diag = ctl.step(pos, reports, 0.0)
    np.testing.assert_array_equal(pos, p0)
    np.testing.assert_array_equal(poly, q0)
    assert u.shape == (4, 2) and np.all(np.isfinite(u))
    assert np.all(np.linalg.norm(u, axis=1) <= 0.5 + 1e-12)
    assert diag.qp_ok and diag.n_clusters == 1 and diag.sensing[0]
    assert np.isfinite(diag.cost) and diag.mass[0] > 0


def test_bad_state_is_refused_with_a_clear_error():
    ctl = controller()
    with pytest.raises(StateError, match="shape"):
        ctl.step(np.zeros((3, 2)))
    with pytest.raises(StateError, match="finite"):
        ctl.step(np.array([[np.nan, 0], [1, 1], [2, 2], [3, 3]]))
    with pytest.raises(StateError, match="agent 9"):
        ctl.step(np.array(BASE["agents"]["positions"], float),
                 [SensorReport(agent=9, origin=(0, 0), radius=1.0, detected=False)])


def test_with_nothing_detected_agents_spread_out():
    ctl = controller()
    pos = np.array(BASE["agents"]["positions"], dtype=float)

    def spread(p):
        return np.mean([np.linalg.norm(a - b) for i, a in enumerate(p) for b in p[i + 1:]])

    start = spread(pos)
    for k in range(100):
        reports = [SensorReport(agent=i, origin=tuple(p), radius=1.0, detected=False) for i, p in enumerate(pos)]
        u, _ = ctl.step(pos, reports, k * 0.05)
        pos = pos + 0.05 * u
    assert spread(pos) > start + 1.0


def test_detected_region_comes_only_from_reports():
    ctl = controller()
    pos = np.array(BASE["agents"]["positions"], dtype=float)
    claimed = shapely.box(4.2, 4.2, 4.8, 4.6)
    rep = SensorReport(agent=0, origin=(4.0, 5.0), radius=1.0, detected=True,
                       polygons=(np.asarray(claimed.exterior.coords)[:-1],))
    ctl.step(pos, [rep], 0.0)
    cells = ctl.fine.centres(np.flatnonzero(ctl.map.detected.ravel()))
    assert len(cells) > 0
    assert np.all(shapely.contains_xy(claimed.buffer(ctl.fine.resolution), cells[:, 0], cells[:, 1]))


def _reports(rng, n):
    out = []
    for i in range(n):
        o = tuple(rng.uniform(-1, 11, 2))
        k = int(rng.integers(0, 3))
        polys = tuple(rng.uniform(-2, 12, (int(rng.integers(0, 7)), 2)) for _ in range(k))
        out.append(SensorReport(agent=i, origin=o, radius=float(rng.choice([0.0, 1.0, np.nan, 2.0])),
                                detected=bool(k), polygons=polys))
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1))
def test_random_reports_never_give_a_non_finite_output(seed):
    rng = np.random.default_rng(seed)
    ctl = controller()
    pos = np.array(BASE["agents"]["positions"], dtype=float)
    for k in range(5):
        u, diag = ctl.step(pos, _reports(rng, 4), 0.05 * k)
        assert np.all(np.isfinite(u))
        assert np.all(np.linalg.norm(u, axis=1) <= 0.5 + 1e-12)
        pos = pos + 0.05 * u


def test_reconfigure_keeps_the_map_and_refuses_fixed_settings():
    from dataclasses import replace

    from coverage_controller.core import ConfigError

    ctl = controller()
    pos = np.array(BASE["agents"]["positions"], dtype=float)
    poly = np.array([[3.0, 4.0], [4.0, 4.0], [4.0, 4.5], [3.0, 4.5]])
    ctl.step(pos, [SensorReport(agent=0, origin=(4.0, 5.0), radius=1.0, detected=True, polygons=(poly,))], 0.0)
    before = ctl.map.detected.sum()
    ctl.reconfigure(replace(ctl.config, d_min=0.6, gain=2.0))
    assert ctl.config.d_min == 0.6 and ctl.cbf.d_min == 0.6
    assert ctl.map.detected.sum() == before
    with pytest.raises(ConfigError, match="grid_resolution"):
        ctl.reconfigure(replace(ctl.config, grid_resolution=0.1))
    assert ctl.config.d_min == 0.6


def test_cell_mass_centroid_and_cost_are_those_of_eq_2_over_the_detected_region():
    """The diagnostics' per-cell moments (summed from per-cluster ones) equal cell_moments of eq. (4)."""
    from coverage_controller.core.centroids import cell_moments
    from coverage_controller.core.partition import nearest_site

    data = dict(BASE, targets=[[[1, 1], [3, 1], [3, 3], [1, 3]], [[6, 6], [9, 6], [9, 8], [6, 8]]])
    data["agents"] = dict(BASE["agents"], positions=[[2, 2], [2.8, 1.5], [7, 7], [8.5, 6.5], [5, 5]])
    sc = scenario_from_mapping(data)
    ctl = CoverageController(sc.controller)
    from sim_agents.world import World
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions, float), sensor_radius=1.0,
                  max_speed=0.5)
    for k in range(30):
        pos = world.positions.copy()
        u, diag = ctl.step(pos, world.sense(), k * 0.05)
        world.step(u, 0.05)
    d_flat = ctl.map.detected_index()
    pts = ctl.fine.centres(d_flat)
    phi = ctl.density_raster(pos).ravel()[d_flat]
    ref = cell_moments(pts, phi, nearest_site(pts, pos), pos, cell_area=ctl.fine.cell_area)
    assert diag.n_clusters == 2 and np.count_nonzero(ref.mass) >= 3
    np.testing.assert_allclose(diag.mass, ref.mass, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(diag.centroid, ref.centroid, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(diag.cost, ref.cost.sum(), rtol=1e-9)


def test_cluster_distances_equal_a_search_over_every_cell_while_the_map_grows():
    """Boundary-cell k-d trees (kept across steps for unchanged clusters) give each agent's exact distance."""
    data = dict(BASE, targets=[[[1, 1], [3, 1], [3, 3], [1, 3]], [[6, 6], [9, 6], [9, 8], [6, 8]],
                               [[1, 7], [2, 7], [2, 9], [1, 9]]])
    data["agents"] = dict(BASE["agents"], positions=[[2, 2], [2.8, 1.5], [7, 7], [8.5, 6.5], [5, 5], [1.5, 6]])
    sc = scenario_from_mapping(data)
    ctl = CoverageController(sc.controller)
    from sim_agents.world import World
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions, float), sensor_radius=1.0,
                  max_speed=0.5)
    reused = 0
    for k in range(40):
        pos = world.positions.copy()
        u, _ = ctl.step(pos, world.sense(), k * 0.05)
        world.step(u, 0.05)
        labels, nk = ctl.map.clusters(sc.controller.allocation.merge_distance)
        before = set(ctl._boundary_trees)
        dist, near = ctl._cluster_distances(pos, labels, nk)
        reused += len(before & set(ctl._boundary_trees))
        flat = labels.ravel()
        own = flat[ctl.fine.index_of(pos)] - 1
        for c in range(nk):
            pts = ctl.fine.centres(np.flatnonzero(flat == c + 1))
            ref = np.sqrt(((pos[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
            ref[own == c] = 0.0
            np.testing.assert_allclose(dist[:, c], ref, rtol=0, atol=1e-12)
            outside = own != c
            np.testing.assert_allclose(np.linalg.norm(near[outside, c] - pos[outside], axis=1), ref[outside],
                                       rtol=0, atol=1e-12)
            assert np.all(flat[ctl.fine.index_of(near[:, c])] == c + 1)
    assert reused > 0 and nk == 3


@pytest.mark.parametrize("fallback", ["agents", "all"])
def test_an_agent_squeezed_by_a_stale_obstacle_is_held_alone_or_everyone_stops(fallback):
    """Agent 0 is stale (inactive) with a 0.4 m growth and agent 1 sits inside that disk, 0.6 m from agent 2:
    agent 1's own rows have no common point.  ``agents``: only agent 1 is held, the others move and the
    step counts as the QP's; ``all``: everyone stops."""
    data = {**BASE, "agents": {**BASE["agents"], "positions": [[5, 5], [5.6, 5], [6.2, 5], [2, 8]]},
            "controller": {"d_min": 0.5, "gamma": 1.0, "cbf": {"fallback": fallback}}}
    ctl = CoverageController(scenario_from_mapping(data).controller)
    pos = np.array(data["agents"]["positions"], dtype=float)
    active = np.array([False, True, True, True])
    u, diag = ctl.step(pos, [], 0.0, active=active, extra_radius=np.array([0.4, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(u[:2], 0.0)
    if fallback == "agents":
        assert diag.qp_ok and diag.qp_status.startswith("held:primal_infeasible")
        np.testing.assert_array_equal(diag.held, [False, True, False, False])
        assert np.linalg.norm(u[3]) > 0.1                       # the far agent explores on
    else:
        assert not diag.qp_ok and diag.qp_status.startswith("fallback:primal_infeasible")
        assert not diag.held.any()
        np.testing.assert_array_equal(u, 0.0)


def test_fallback_setting_is_checked():
    from coverage_controller.core.errors import ConfigError
    with pytest.raises(ConfigError, match="cbf.fallback"):
        scenario_from_mapping({**BASE, "controller": {"d_min": 0.5, "cbf": {"fallback": "some"}}})
