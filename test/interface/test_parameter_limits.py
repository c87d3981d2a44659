"""A run-time tightening has limits too (interface/params.py ``limit_problem``): a team that cannot move is refused."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from coverage_controller.interface.params import limit_problem
from coverage_controller.scenarios import load_scenario


@pytest.fixture
def cfg():
    return load_scenario("paper_two_areas").controller


def test_a_d_min_the_workspace_cannot_hold_is_refused_with_the_area_it_needs(cfg) -> None:
    reason = limit_problem(replace(cfg, d_min=1e9), cfg)
    assert reason.startswith("d_min: 1e+09 m (with cbf.margin 0.001) between 10 agents needs") and "\n" not in reason
    assert "the team could not move" in reason
    assert limit_problem(replace(cfg, d_min=0.8), cfg) == ""


def test_a_d_min_above_the_closest_pair_now_is_refused_and_one_below_taken(cfg) -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(1.0, 9.0, size=(cfg.n_agents, 2))
    pos[4] = pos[7] + [0.7, 0.0]
    d = float(np.min([np.hypot(*(pos[i] - pos[j])) for i in range(10) for j in range(i + 1, 10)]))
    assert d <= 0.7 + 1e-12
    reason = limit_problem(replace(cfg, d_min=d + 0.01), cfg, positions=pos)
    assert reason.startswith(f"d_min: {d + 0.01:g} m is more than the closest pair's distance now ({d:.3f} m")
    assert limit_problem(replace(cfg, d_min=d - 0.01), cfg, positions=pos) == ""
    # unknown positions say nothing; an unrelated change is never refused for how close the agents are now
    assert limit_problem(replace(cfg, d_min=d + 0.01), cfg, positions=np.full((10, 2), np.nan)) == ""
    close = replace(cfg, d_min=d + 0.05)
    assert limit_problem(replace(close, gain=2.0), close, positions=pos) == ""


@pytest.mark.parametrize("change, words", [
    ({"gain": 1e6}, "gain: 1e+06 x control period 0.05 s = 50000 > 1"),
    ({"stale_timeout": 0.01}, "stale_timeout: 0.01 s is less than 2 control periods"),
    ({"dropout_timeout": 1e9}, "dropout_timeout: 1e+09 s lets a lost agent's obstacle grow"),
    ({"rate_hz": 1.0, "gamma": 1.0}, "rate_hz: a command every 1 s outlives stale_timeout (0.5 s)"),
])
def test_a_gain_rate_or_timeout_no_robot_can_follow_is_refused(cfg, change, words) -> None:
    assert limit_problem(replace(cfg, **change), cfg).startswith(words)


def test_the_start_up_values_of_every_scenario_are_within_the_limits() -> None:
    for name in ("paper_two_areas", "paper_three_areas", "paper_three_sizes", "grid_4x4", "swarm_200"):
        cfg = load_scenario(name).controller
        base = replace(cfg, d_min=cfg.d_min / 2, gain=cfg.gain / 2, stale_timeout=cfg.stale_timeout * 2,
                       dropout_timeout=cfg.dropout_timeout / 2, rate_hz=cfg.rate_hz * 2)
        assert limit_problem(cfg, base) == "", name
