"""Fresh, stale, dropped and missing agents, and what the controller does with them."""

import numpy as np
from peer_scene import BASE

from coverage_controller.core import CoverageController
from coverage_controller.core.config import scenario_from_mapping
from coverage_controller.core.health import AgentTracker


def test_tracker_classifies_by_age():
    tr = AgentTracker(4, stale_timeout=0.5, dropout_timeout=3.0, max_speed=0.5)
    tr.seen(0, 10.0, np.array([1.0, 1.0]))
    tr.seen(1, 9.2, np.array([2.0, 2.0]))
    tr.seen(2, 5.0, np.array([3.0, 3.0]))
    st = tr.state(10.0)
    assert st.active.tolist() == [True, False, False, False]
    assert st.stale == (1,) and st.dropped == (2,) and st.missing == (3,)
    assert abs(st.extra_radius[1] - 0.5 * 0.8) < 1e-12
    assert st.extra_radius[2] == 0.5 * 3.0                 # frozen after dropout
    assert not tr.seen(0, 9.0, np.array([0.0, 0.0]))       # backwards stamp refused, counted
    assert tr.rejected_backwards == 1


def test_stale_agent_gets_zero_and_is_avoided_with_a_grown_radius():
    ctl = CoverageController(scenario_from_mapping(BASE).controller)
    pos = np.array([[4.0, 5.0], [5.0, 5.0], [6.0, 5.0]])
    active = np.array([True, False, True])
    extra = np.array([0.0, 0.4, 0.0])
    u, diag = ctl.step(pos, [], 0.0, active=active, extra_radius=extra)
    assert np.all(u[1] == 0.0)
    assert np.all(np.isnan(diag.centroid[1])) and diag.mass[1] == 0.0
    # the fresh ones may not approach the stale one inside d_min + its radius
    for k in range(200):
        u, diag = ctl.step(pos, [], 0.05 * k, active=active, extra_radius=extra)
        pos = pos + 0.05 * u
        assert np.linalg.norm(pos[0] - pos[1]) >= 0.5 + 0.4 - 1e-9 or np.linalg.norm(pos[0] - pos[1]) >= 1.0


def test_missing_agent_is_ignored_and_the_others_are_controlled():
    ctl = CoverageController(scenario_from_mapping(BASE).controller)
    pos = np.array([[4.0, 5.0], [np.nan, np.nan], [6.0, 5.0]])
    u, diag = ctl.step(pos, [], 0.0, active=np.array([True, False, True]))
    assert diag.qp_ok
    assert np.all(u[1] == 0.0)
    assert np.linalg.norm(u[0]) > 0 and np.linalg.norm(u[2]) > 0
