"""Noisy sensors and false claims, headless (issue 26): no phantom target outlives its evidence.

A second publisher on ``agent_3/detection`` claims agent_3's whole footprint for 40 s on paper_two_areas
(:class:`~coverage_controller.tools.headless.Fault` ``false_claim``: after the agent's own report every control
step, so it is the one folded).  Measured on main's latch (``tools/noise_campaign.run_phantom``): 17 phantom
cells 10 s after the last claim, the map clean only 16.6 s after it, and the run ended 9/10, [4, 5].
"""

import io

import pytest

from coverage_controller.scenarios import load_scenario
from coverage_controller.tools.noise_campaign import run_noise_campaign, run_phantom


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
