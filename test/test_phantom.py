"""Noisy sensors and false claims, headless (issue 26): no phantom target outlives its evidence.

A second publisher on ``agent_3/detection`` claims agent_3's whole footprint for 40 s on paper_two_areas
(:class:`~coverage_controller.tools.headless.Fault` ``false_claim``: after the agent's own report every control
step, so it is the one folded).  Measured on main's latch (``tools/noise_campaign.run_phantom``): 17 phantom
cells 10 s after the last claim, the map clean only 16.6 s after it, and the run ended 9/10, [4, 5].
"""

import io
from types import SimpleNamespace

import numpy as np
import pytest

from coverage_controller.core.controller import MODES
from coverage_controller.scenarios import load_scenario
from coverage_controller.tools.noise_campaign import _still_exploring, run_noise_campaign, run_phantom


def _clean_ending(r: dict) -> None:
    assert r["phantom_cells_after"] == 0, r
    assert r["clean_after_s"] is not None and r["clean_after_s"] <= 10.0, r
    assert r["all_on_targets"] and r["agents_per_target"] == [5, 5], r
    assert r["d_min_held"] and r["min_pairwise_distance_m"] >= 0.64, r
    assert r["parked_on_phantom_at_end"] == [] and r["phantom_cells_at_end"] == 0, r


@pytest.mark.slow
def test_a_whole_footprint_false_claim_for_40_s_fades_within_10_s_and_every_agent_ends_on_a_real_target() -> None:
    r = run_phantom(load_scenario("paper_two_areas"), agent=3, start=5.0, duration=40.0)
    assert r["phantom_cells_max"] > 300, r            # the claims made it into the map: the map-level test
    _clean_ending(r)


@pytest.mark.slow
def test_the_same_claims_stamped_100_s_ahead_fade_as_well() -> None:
    """The wire may refuse these (a detection stamped ahead of the clock); whether it does or not, the map
    holds only real targets within 10 s of the last claim, and the run ends on the targets."""
    r = run_phantom(load_scenario("paper_two_areas"), agent=3, start=5.0, duration=40.0, stamp_ahead=100.0)
    _clean_ending(r)


@pytest.mark.slow
def test_the_noise_campaign_of_two_runs_is_clean() -> None:
    out = io.StringIO()
    totals = run_noise_campaign(runs=2, seed=0, jobs=1, out=out)
    assert totals["runs"] == 2 and totals["failed"] == [], totals
    assert totals["d_min_broken"] == 0 and totals["parked_on_phantom"] == 0, totals
    # false blobs come every step and go with the next look: none is old at the end
    assert totals["oldest_phantom_at_end_s"] <= 1.0, totals
    lines = out.getvalue().splitlines()
    assert len(lines) == 3 and all(line.endswith(" ok") for line in lines[:2]), lines
    assert lines[2].startswith("total: 2 noisy runs, 0 failed, 2 with every agent on a target"), lines


def test_a_run_is_run_on_only_when_every_agent_off_the_targets_is_still_exploring_space_left() -> None:
    cover, frontier, recruit = (MODES.index(m) for m in ("cover", "frontier", "recruit"))
    run = SimpleNamespace(sensing=np.array([[False, False, False], [True, False, True]]))

    def watch(modes: list[int], unexplored: float) -> SimpleNamespace:
        return SimpleNamespace(last_modes=np.array(modes), last_unexplored=unexplored)

    assert _still_exploring(run, watch([cover, frontier, cover], 1.6))
    assert not _still_exploring(run, watch([cover, frontier, cover], 0.0))     # nothing left to explore
    assert not _still_exploring(run, watch([cover, recruit, cover], 1.6))      # on its way to a cluster: judged now
    assert not _still_exploring(SimpleNamespace(sensing=np.ones((1, 3), dtype=bool)), watch([frontier] * 3, 1.6))
    assert not _still_exploring(run, SimpleNamespace(last_modes=None, last_unexplored=1.6))


def _trace(label: str, cells: list[int], sensing: list[bool]) -> dict:
    ws = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]
    return {"label": label, "scenario": "s", "agent": 0, "start": 1.0, "duration": 2.0, "workspace": ws,
            "targets": [[[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]]], "sensor_radius": 1.0,
            "t": [0.0, 1.0, 2.0, 3.0], "phantom_cells": cells, "last_claim_s": 2.0, "phantom_cells_after": cells[-1],
            "final_positions": [[1.5, 1.5], [6.0, 6.0]][: len(sensing)], "sensing_at_end": sensing,
            "phantom_at_end": [[5.0, 5.0]] if cells[-1] else [], "on_targets": sum(sensing), "agents": len(sensing),
            "agents_per_target": [sum(sensing)], "agents_sent_to_phantoms": [1]}


def test_the_before_and_after_figure_is_drawn_from_two_traces_and_a_bad_trace_is_one_line(tmp_path, capsys) -> None:
    import json

    from coverage_controller.tools.phantom_figure import main

    before, after = tmp_path / "before.json", tmp_path / "after.json"
    before.write_text(json.dumps(_trace("before", [0, 30, 30, 5], [True, False])))
    after.write_text(json.dumps(_trace("after", [0, 30, 30, 0], [True, True])))
    out = tmp_path / "fig.png"
    assert main(["plot", str(before), str(after), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "bad.json").write_text("{}")
    assert main(["plot", str(tmp_path / "bad.json"), str(after), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a trace" in err[0], err
