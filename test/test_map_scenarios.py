"""The built-in scenarios with walls, end to end (issue 25's table): office, warehouse and maze headless, the
lab (the shortest) on the live graph, its bag checked exactly and plotted with its walls.

In every one: every agent ends sensing a target, no pair comes below d_min, no robot comes nearer a wall
than ``map.obstacle_margin`` and none touches one.  Bad maps and impossible scenarios are refused in one
line, by ``covctl run`` before anything starts.  A map run's bag holds its map: ``covctl check`` rebuilds
the walls from it (a synthetic headless bag, in the fast layer).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from coverage_controller.core.errors import ScenarioError
from coverage_controller.interface.dds import graph_env
from coverage_controller.recording import HeadlessBagWriter
from coverage_controller.recording.reader import read_recorded
from coverage_controller.results import load_run
from coverage_controller.scenarios import load_scenario, scenario_text
from coverage_controller.tools.check import check_recorded
from coverage_controller.tools.headless import run_headless
from coverage_controller.tools.map_scenario import scenario_walls

ROOT = Path(__file__).resolve().parents[1]
#: headless here; lab_map runs on the live graph (test_lab_map_on_the_live_graph)
MAP_SCENARIOS = ["office_rooms", "warehouse_aisles", "maze_corridors"]


@pytest.mark.slow
@pytest.mark.parametrize("name", MAP_SCENARIOS)
def test_map_scenario_every_agent_senses_and_nothing_touches(name: str) -> None:
    sc = load_scenario(name)
    run = run_headless(sc)
    assert run.sensing[-1].all(), (name, run.sensing[-1])
    assert float(np.min(run.min_distance)) >= sc.controller.d_min
    assert run.extra["wall_collisions"] == 0
    assert run.extra["min_wall_clearance"] >= sc.map_settings.obstacle_margin - 1e-6
    assert run.extra["step_errors"] == 0 and run.extra["non_finite_commands"] == 0


def test_the_shipped_map_file_loads_as_map_server_reads_it() -> None:
    sc = load_scenario("lab_map")
    walls = scenario_walls(sc)
    assert walls is not None
    w = walls.world
    # the shortest decimal of the float32 that nav_msgs/MapMetaData carries: the map its message carries
    assert w.resolution == 0.05 and w.origin.tolist() == [-1.0, -0.5]
    assert (w.occupancy == -1).sum() == 70 and not w.free[w.occupancy == -1].any()


def _scenario(tmp_path: Path, **change: object) -> Path:
    data = yaml.safe_load(scenario_text("office_rooms")[0])
    data.update(change)
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_a_start_inside_a_wall_and_an_unreachable_target_are_refused(tmp_path: Path) -> None:
    data_pos = [[4.0, 1.0], [1.6, 0.8]]
    sc = load_scenario(_scenario(tmp_path, agents={"positions": data_pos}))
    with pytest.raises(ScenarioError, match="agent 0 starts inside a wall"):
        scenario_walls(sc)
    # a wall across the corridor: the rooms right of it cannot be reached from the agents' room
    across = [[5.0, 3.2], [5.2, 3.2], [5.2, 4.8], [5.0, 4.8]]
    walls = [[list(p) for p in o] for o in load_scenario("office_rooms").obstacles] + [across]
    sc = load_scenario(_scenario(tmp_path, obstacles=walls))
    with pytest.raises(ScenarioError, match=r"targets\[0\]: no agent can reach"):
        scenario_walls(sc)


def test_a_bad_map_file_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text("image: absent.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                                     "occupied_thresh: 0.65\nfree_thresh: 0.25\n")
    sc = load_scenario(_scenario(tmp_path, obstacles=[], map={"file": str(tmp_path / "m.yaml")}))
    with pytest.raises(ScenarioError) as e:
        scenario_walls(sc)
    assert "no such file" in str(e.value) and "\n" not in str(e.value)


def _covctl(args: list[str], cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "coverage_controller.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=900, env=env)


def test_covctl_run_refuses_a_bad_map_before_anything_starts(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text("image: absent.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                                     "occupied_thresh: 0.65\nfree_thresh: 0.25\n")
    (tmp_path / "zero.yaml").write_text((ROOT / "coverage_controller/scenarios/maps/lab.yaml").read_text()
                                        .replace("resolution: 0.05", "resolution: 0"))
    (tmp_path / "nan.yaml").write_text("image: absent.pgm\nresolution: 0.05\norigin: [.nan, 0, 0]\n")
    for name, words in (("m.yaml", "no such file"), ("zero.yaml", "resolution"), ("nan.yaml", "origin")):
        out = tmp_path / f"out_{name}"
        proc = _covctl(["run", "lab_map", "--map", str(tmp_path / name), "--out", str(out), "--quiet"], tmp_path)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and words in lines[0], proc.stderr
        assert not out.exists() and "Traceback" not in proc.stderr
    lab = ROOT / "coverage_controller/scenarios/maps/lab.yaml"
    # the lab's map under the office's targets: a target no agent can reach
    proc = _covctl(["run", "office_rooms", "--map", str(lab), "--out", str(tmp_path / "o"), "--quiet"], tmp_path)
    assert proc.returncode == 2 and "targets[0]: no agent can reach" in proc.stderr, proc.stderr
    assert not (tmp_path / "o").exists()
    # an agent that starts inside the lab's left wall
    data = yaml.safe_load(scenario_text("lab_map")[0])
    data["map"]["file"] = str(lab)
    data["agents"]["positions"][0] = [-0.95, 3.0]
    (tmp_path / "in_wall.yaml").write_text(yaml.safe_dump(data))
    proc = _covctl(["run", str(tmp_path / "in_wall.yaml"), "--out", str(tmp_path / "w"), "--quiet"], tmp_path)
    assert proc.returncode == 2 and "agent 0 starts inside a wall" in proc.stderr, proc.stderr
    assert not (tmp_path / "w").exists()


def test_check_rebuilds_the_walls_from_the_bags_map(tmp_path: Path) -> None:
    """A (synthetic) headless bag of a map run holds the map as the live recorder has it; the re-run takes the
    walls from it and is exact.  Without the map it is not: the walls are what the commands depend on."""
    sc = load_scenario("lab_map").with_overrides(duration=3.0)
    text, _ = scenario_text("lab_map")
    with HeadlessBagWriter(tmp_path / "bag", scenario=sc, scenario_text=text) as writer:
        run_headless(sc, scenario_text=text, on_step=lambda rec: writer.write_step(
            rec.step, positions=rec.positions, truth=rec.truth, truth_yaws=rec.truth_yaws))
    rec = read_recorded(tmp_path / "bag")
    assert rec.topics["/map"][1] == 1 and [k for k, _ in rec.maps] == [rec.steps[0].step]
    report = check_recorded(rec)
    assert report.ok and report.max_difference == 0.0, report.summary()
    rec.maps = []
    blind = check_recorded(rec)
    assert not blind.ok and blind.max_difference > 1e-3, blind.summary()


@pytest.mark.slow
def test_lab_map_on_the_live_graph(tmp_path: Path) -> None:
    """``covctl run lab_map`` on the live graph (simulator, controller, recorder: three processes): every agent
    ends sensing a target, d_min holds, no wall is touched and the clearance holds; the bag, whose map the
    controller re-published, checks exactly and plots with its walls."""
    out = tmp_path / "run"
    env = graph_env(100 + os.getpid() % 90)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    # 36 s: headless, every agent senses from 32.3 s on (26.1 s first, one leaves at 28.1 s); lockstep, so the
    # live run is the headless one
    proc = _covctl(["run", "lab_map", "--duration", "36", "--real-time-factor", "4", "--out", str(out), "--quiet"],
                   tmp_path, env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    sc = load_scenario("lab_map")
    summary = {k: m.get(k) for k in ("all_sensing", "sensing_at_end", "time_all_sensing_s", "min_pairwise_distance_m",
                                     "wall_collisions", "min_wall_clearance", "exit_codes")}
    assert m["sensing_at_end"] == sc.agents.n and m["all_sensing"], summary
    assert m["min_pairwise_distance_m"] >= sc.controller.d_min and m["d_min_violations"] == 0, summary
    assert m["wall_collisions"] == 0, summary
    assert m["min_wall_clearance"] >= sc.map_settings.obstacle_margin - 1e-6, summary
    assert m["exit_codes"] == {"controller": 0, "sim_agents": 0, "recorder": 0}, summary
    log = (out / "logs" / "controller.log").read_text()
    assert "map from scenario lab_map: 180 x 140 cells at 0.05 m" in log, log[-2000:]
    check = _covctl(["check", str(out / "bag")], tmp_path, env)
    assert check.returncode == 0 and "max 0 " in check.stdout and "steps identical" in check.stdout, \
        check.stdout[-3000:] + check.stderr
    plot = _covctl(["plot", str(out / "bag"), "--out", str(tmp_path / "plot")], tmp_path, env)
    assert plot.returncode == 0, plot.stderr[-2000:]
    assert (tmp_path / "plot" / "trajectories.png").is_file()
    walls = load_run(tmp_path / "plot").walls
    assert walls is not None and walls.solid.shape == (140, 180) and walls.solid.sum() == 140 * 180 - 20842
