"""``covctl campaign --scenarios N``: random scenarios from their seeds, through simulate, validate and check."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import shapely
import yaml

from coverage_controller.cli import scenario_campaign
from coverage_controller.cli.main import main
from coverage_controller.core.config import scenario_from_mapping
from coverage_controller.core.workspace import Workspace
from coverage_controller.interface.detection import detection_cdr, report_from_cdr
from coverage_controller.interface.frames import time_message
from coverage_controller.tools.scenario_fuzz import (
    LAYOUTS,
    TARGET_KINDS,
    WORKSPACE_KINDS,
    judge_run,
    random_scenario,
    scenario_seed,
)
from sim_agents.world import World

REPO = Path(__file__).resolve().parents[1]


def test_every_seed_gives_one_valid_scenario_and_the_draws_cover_every_kind():
    kinds, layouts, targets, convex = Counter(), Counter(), Counter(), Counter()
    for i in range(300):
        seed = scenario_seed(3, i)
        data, info = random_scenario(seed)
        assert random_scenario(seed) == (data, info)                  # a run replays from its seed alone
        sc = scenario_from_mapping(data)
        ws = Workspace(sc.workspace)
        pos = np.array(sc.agents.positions)
        assert np.all(ws.contains(pos)) and len(pos) == info["agents"] >= 2
        kinds[info["workspace"]] += 1
        layouts[info["layout"]] += 1
        convex[info["convex"]] += 1
        for t in info["targets"]:
            targets[t] += 1
    assert set(kinds) == set(WORKSPACE_KINDS) and set(layouts) == set(LAYOUTS)
    assert {t.split(":")[0] for t in targets} == set(TARGET_KINDS)
    assert {t.split(":")[1] for t in targets if ":" in t} == {"boundary", "sticking_out", "touching"}
    assert convex[False] > convex[True] > 50                          # both kinds, non-convex ones the more


def test_targets_touch_the_boundary_and_each_other_as_described():
    seen = Counter()
    for i in range(200):
        data, info = random_scenario(scenario_seed(5, i))
        ws = shapely.Polygon(data["workspace"])
        polys = [shapely.Polygon(t) for t in data["targets"]]
        for k, (kind, poly) in enumerate(zip(info["targets"], polys)):
            how = kind.split(":")[1] if ":" in kind else "inside"
            if how == "sticking_out":
                assert not ws.buffer(1e-3).contains(poly)                 # partly outside the workspace
                seen[how] += 1
            elif how == "boundary":
                assert poly.distance(ws.exterior) < 1e-3                  # clipped to the workspace: touches it
                seen[how] += 1
            elif how == "touching":
                assert poly.distance(polys[k - 1]) < 1e-3
                seen[how] += 1
    assert min(seen.values()) >= 10


def test_a_traceback_and_the_exit_status_are_observed_through_the_entry_point(monkeypatch, tmp_path):
    ok = scenario_campaign.run_cli(["scenarios"])
    assert ok.returncode == 0 and "paper_two_areas" in ok.stdout and not ok.traceback
    bad = scenario_campaign.run_cli(["simulate", "no_such_scenario"])
    assert bad.returncode == 2 and bad.stderr.startswith("covctl: error: unknown scenario") and not bad.traceback

    def broken(argv):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(scenario_campaign, "main", broken)
    crash = scenario_campaign.run_cli(["simulate", "paper_two_areas"])
    assert crash.returncode == 1 and crash.traceback and "ZeroDivisionError: a bug" in crash.stderr
    # in its own interpreter the same command line gives the same exit status
    alone = scenario_campaign.run_cli(["simulate", "no_such_scenario"], isolated=True)
    assert alone.returncode == 2 and not alone.traceback


def test_judge_run_counts_samples_outside_the_workspace(tmp_path):
    # a run whose agent 1 leaves the L: counted, and its distance to the boundary shown
    ws = np.array([[0, 0], [4, 0], [4, 2], [2, 2], [2, 4], [0, 4]], dtype=float)
    pos = np.array([[[1.0, 1.0], [3.0, 1.0]], [[1.0, 1.1], [3.0, 2.5]]])
    np.savez(tmp_path / "run.npz", positions=pos)
    (tmp_path / "metrics.json").write_text(json.dumps({"d_min_violations": 0, "min_pairwise_distance_m": 2.0,
                                                      "d_min_m": 0.5, "agents": 2, "sensing_at_end": 1}))
    got = judge_run(tmp_path, ws)
    assert got["outside_workspace"] == 1 and got["figures"] == 0 and got["metrics"]
    assert got["min_margin_m"] == 1.5 and got["sensing_at_end"] == 1


def test_a_short_scenario_campaign_runs_every_command_and_replays_a_seed(tmp_path, capsys):
    out = tmp_path / "camp"
    assert main(["campaign", "--scenarios", "3", "--seed", "2", "--jobs", "2", "--duration", "1.5",
                 "--out", str(out), "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    runs, totals = lines[:-1], lines[-1]
    assert [r["seed"] for r in runs] == [scenario_seed(2, i) for i in range(3)]
    for r in runs:
        assert r["exit"] == {"simulate": 0, "validate": 0, "check": 0} and not r["traceback"]
        assert r["figures"] == 3 and r["bag_valid"] and r["check_exact"] and r["max_difference"] == 0.0
        assert r["d_min_violations"] == 0 and r["outside_workspace"] == 0 and r["failed"] == []
    assert totals["runs"] == 3 and totals["failed_seeds"] == [] and totals["nonzero_exits"] == 0
    assert not out.exists()                                  # nothing failed, nothing kept
    # one run again from its seed alone, its directory kept
    seed = runs[1]["seed"]
    assert main(["campaign", "--scenario-seed", str(seed), "--duration", "1.5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"seed {seed}:" in text and "ok" in text
    run_dir = out / f"run_{seed}"
    assert {p.name for p in run_dir.iterdir()} == {"scenario.yaml", "sim", "commands.log"}
    again = scenario_from_mapping(yaml.safe_load((run_dir / "scenario.yaml").read_text()))
    assert again.agents.n == runs[1]["agents"]


def test_fuzz_and_scenarios_together_are_refused_in_one_line():
    proc = subprocess.run([sys.executable, "-m", "coverage_controller.cli", "campaign", "--fuzz", "5",
                           "--scenarios", "2"], capture_output=True, text=True, cwd=REPO,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "different campaigns" in proc.stderr


@pytest.mark.parametrize("flag", ["--duration", "--out"])
def test_scenario_options_without_scenarios_are_refused(flag, capsys):
    assert main(["campaign", "--runs", "1", flag, "3"]) == 2
    assert "belongs to --scenarios" in capsys.readouterr().err


def test_a_run_the_campaign_itself_fails_on_is_a_failure_and_a_traceback():
    r = scenario_campaign._harness_failure(7, None, RuntimeError("no valid scenario"))
    assert "FAILED: the campaign itself failed on this run: RuntimeError" in scenario_campaign._line(0, r)
    totals = scenario_campaign._totals([r], 1.0, 1)
    assert totals["tracebacks"] == totals["nonzero_exits"] == 1 and totals["failed_seeds"] == [7]


def test_the_reports_a_headless_controller_folds_are_what_its_bag_holds(tmp_path):
    """Found by the campaign (seed 14000229, 200 runs of seed 14): the simulated sensor's polygons were float64,
    the Detection message's Point32 float32, so at t = 9.95 s one cell on a target's edge was detected in the
    run and not in its bag's re-run, and check differed by 8e-4 m/s.  The sensor now reports in float32."""
    data, _ = random_scenario(14000229, duration=10.5)
    sc = scenario_from_mapping(data)
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions), sensor_radius=1.0, max_speed=0.5)
    reports = [r for r in world.sense() if r.polygons]
    assert reports
    for rep in reports:
        wire = detection_cdr(rep, agent="a", stamp=time_message(1.0), frame_id="world")
        back = report_from_cdr(wire, agent_index=rep.agent)[0]
        assert all(np.array_equal(a, b) for a, b in zip(rep.polygons, back.polygons))
    out = tmp_path / "sim"
    assert main(["simulate", _write(tmp_path, data), "--out", str(out), "--quiet"]) == 0
    assert main(["check", str(out / "bag"), "--quiet", "--tolerance", "0"]) == 0


def _write(tmp_path, data) -> str:
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)
