"""The `coverage` command line: outputs, one-line errors, exit status 2, nothing half-written."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def coverage(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "coverage_controller.cli", *map(str, args)], cwd=cwd or ROOT,
                          capture_output=True, text=True, timeout=600,
                          env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})


def test_simulate_writes_metrics_and_figures(tmp_path):
    out = tmp_path / "run"
    res = coverage("simulate", "paper_two_areas", "--duration", "2", "--out", out, "--quiet")
    assert res.returncode == 0, res.stderr
    m = json.loads((out / "metrics.json").read_text())
    for key in ("scenario", "agents", "dt_s", "duration_s", "steps", "all_sensing", "time_all_sensing_s",
                "min_pairwise_distance_m", "d_min_m", "agents_per_target", "final_cost",
                "controller_step_ms_median"):
        assert key in m, key
    assert m["agents"] == 10 and m["steps"] == 41 and m["d_min_m"] == 0.64
    for fig in ("snapshots.png", "min_distance.png", "trajectories.png"):
        assert (out / fig).stat().st_size > 10_000
    assert not list(tmp_path.glob(".run.partial-*"))


BAD_FILES = {
    "unknown_key.yaml": ("workspace: [[0,0],[1,0],[1,1],[0,1]]\ntargets: []\nagents: {positions: [[0.5,0.5]]}\n"
                         "controller: {d_mni: 0.5}\n", "controller.d_mni"),
    "bad_gamma.yaml": ("workspace: [[0,0],[9,0],[9,9],[0,9]]\ntargets: []\nagents: {positions: [[1,1]]}\n"
                       "controller: {d_min: 0.5, gamma: 100}\n", "controller.gamma"),
    "not_yaml.yaml": ("workspace: [[0,0], [1,0\n", "not valid YAML"),
    "missing.yaml": ("targets: []\n", "workspace"),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_scenario_file_is_one_line_exit_2_and_writes_nothing(tmp_path, name):
    text, needle = BAD_FILES[name]
    path = tmp_path / name
    path.write_text(text)
    out = tmp_path / "out"
    res = coverage("simulate", path, "--out", out)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in res.stderr
    assert not out.exists()


@pytest.mark.parametrize("args,needle", [
    (["simulate", "no_such_scenario"], "unknown scenario"),
    (["simulate", "paper_two_areas", "--duration", "-1"], "--duration"),
    (["simulate", "paper_two_areas", "--seed", "x"], "--seed"),
    (["simulate", "/nonexistent/dir/s.yaml"], "cannot read"),
    (["simulate", "paper_two_areas", "--max-accel", "1"], "--max-accel is a body value of --sim mujoco"),
    (["run", "paper_two_areas", "--sim", "bullet"], "--sim"),
    (["frobnicate"], "invalid choice"),
    ([], "required"),
])
def test_bad_command_lines_are_one_line_exit_2(args, needle):
    res = coverage(*args)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr


def test_scenarios_lists_the_builtins():
    res = coverage("scenarios")
    assert res.returncode == 0
    for name in ("paper_two_areas", "paper_three_areas", "paper_three_sizes", "swarm_200", "grid_4x4"):
        assert name in res.stdout
