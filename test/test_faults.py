"""Faults in headless runs (the policy is the one the ROS node uses) and a short safety campaign."""

import io
import json

import numpy as np
import pytest

from coverage_controller.results import compute_metrics
from coverage_controller.scenarios import load_scenario
from coverage_controller.tools.campaign import run_campaign
from coverage_controller.tools.headless import Fault, run_headless


@pytest.mark.slow
def test_an_agent_lost_mid_run_leaves_the_others_covering():
    sc = load_scenario("paper_three_areas")
    run = run_headless(sc, faults=(Fault("kill", 7, 15.0),))
    alive = np.ones(15, dtype=bool)
    alive[7] = False
    assert run.sensing[-1][alive].all(), run.sensing[-1]
    assert compute_metrics(run)["min_pairwise_distance_m"] >= 0.52


def test_silent_and_nan_pose_agents_stop_and_are_avoided():
    sc = load_scenario("paper_two_areas").with_overrides(duration=8.0)
    run = run_headless(sc, faults=(Fault("silent", 2, 2.0, 4.0), Fault("nan_pose", 5, 1.0, 3.0),
                                   Fault("garbage_detection", 1, 0.0, 8.0)))
    m = compute_metrics(run)
    assert m["min_pairwise_distance_m"] >= 0.64
    assert run.extra["non_finite_commands"] == 0
    k0, k1 = int(2.6 / run.dt), int(3.9 / run.dt)            # silent for longer than stale_timeout
    assert np.all(run.commands[k0:k1, 2] == 0.0)
    assert np.linalg.norm(run.positions[k1, 2] - run.positions[k0, 2]) < 1e-9     # it stood still
    assert run.extra["dropped_poses"] > 0


def test_short_campaign_has_no_violation_and_no_non_finite_output():
    out = io.StringIO()
    totals = run_campaign(runs=4, seed=3, json_lines=True, jobs=1, out=out)
    lines = [json.loads(ln) for ln in out.getvalue().splitlines()]
    assert len(lines) == 5 and lines[-1] == totals
    assert totals["runs"] == 4
    assert totals["violations"] == 0 and totals["non_finite"] == 0
    assert totals["min_margin_m"] >= -1e-3
    for r in lines[:-1]:
        assert 5 <= r["agents"] <= 40
