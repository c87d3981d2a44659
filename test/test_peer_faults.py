"""Issue #16 against the live graph: each peer fault injected from another process while paper_two_areas runs
(simulated agents, controller, recorder; lockstep), judged on /sim/ground_truth and on the run's outputs.

The runs are :func:`~coverage_controller.tools.peer_campaign.peer_fault_run` (the campaign's own judge): no pair
within d_min (d_min - 5 cm for a teleop driving a robot at its victim), the controller running throughout and
saying what happened in one line, every output of the run kept.  And ``covctl run`` with a node that dies keeps
its logs, its bag and the metrics of what was measured, and names the folder.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from outcome import explorers_before, short_of_sensing

from coverage_controller.bag import BagReader, validate
from coverage_controller.cli import run as run_cli
from coverage_controller.cli.main import main
from coverage_controller.scenarios import load_scenario
from coverage_controller.tools import graph
from coverage_controller.tools.peer_campaign import PEER_FAULTS, draw_peer_fault, peer_fault_run

pytestmark = pytest.mark.slow

AGENTS = list(load_scenario("paper_two_areas").agents.names)
DURATION = 25.0
_DOMAIN = 40 + os.getpid() % 40 * 4


def _run(kind: str, tmp_path: Path, seed: int, **changes):
    fault = draw_peer_fault(kind, seed, agents=AGENTS, duration=DURATION)
    if changes:
        fault = type(fault)(**{**fault.__dict__, **changes})
    out = tmp_path / kind
    r = peer_fault_run(fault, out=out, duration=DURATION, domain_id=(_DOMAIN + PEER_FAULTS.index(kind)) % 200 + 1)
    print(f"\n{kind} on {fault.agent} from {fault.start:.2f} s: min distance {r['min_distance_m']:.3f} m "
          f"(limit {r['limit_m']:.3f}), exits {r['controller_exits']}, lost {r['outputs_lost']}, "
          f"sensing {r['sensing_at_end']}/10\n  said: {r['line']}")
    assert not r["error"], r["error"]
    assert not r["violation"], r
    assert r["controller_exits"] == 0 and r["exit_codes"] == {"recorder": 0, "sim_agents": 0, "controller": 0,
                                                               **({} if kind == "kill_restart" else {"peer_fault": 0})}
    assert not r["outputs_lost"], r["outputs_lost"]
    assert r["said"], f"no log line about {kind}"
    return r, out, fault


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8", errors="replace").splitlines()


def test_a_second_odometry_source_is_named_refused_and_its_agent_held(tmp_path) -> None:
    r, out, fault = _run("second_odom", tmp_path, 1)
    log = _lines(out / "logs/controller.log")
    # the genuine stream is never blamed alone: a pose refused for its stamp (one, at the fault's end, in a
    # loaded CI run) names the second publisher beside it
    assert all("2 publishers on" in ln for ln in log if "stamped before its previous pose" in ln), log
    assert any(f"dropped pose of {fault.agent}: farther from its last pose than it can have moved" in ln
               and "2 publishers" in ln for ln in log)
    assert any("held still as obstacles, their poses inconsistent" in ln for ln in log)
    assert not any("taken as its new place" in ln for ln in log)       # never re-anchored on the fake pose


def test_a_negative_clock_holds_every_agent_and_kills_nothing(tmp_path) -> None:
    r, out, fault = _run("clock_back", tmp_path, 2)
    log = _lines(out / "logs/controller.log")
    assert sum("refused /clock at a negative time" in ln for ln in log) == 1
    assert any("commanding again" in ln for ln in log)
    assert not any("Traceback" in ln or "ValueError" in ln for ln in log)


def test_a_teleop_left_running_is_named_and_its_robot_avoided(tmp_path) -> None:
    r, out, fault = _run("teleop", tmp_path, 3)
    log = _lines(out / "logs/controller.log")
    assert any(f"another publisher on /{fault.agent}/cmd_vel besides this controller: /peer_fault" in ln for ln in log)
    assert re.search(r"is not following its commands \(0\.\d\d m off", r["line"])


def test_a_flood_of_1000_region_detections_is_refused_unread_and_the_controller_keeps_its_rate(tmp_path) -> None:
    r, out, fault = _run("detection_flood", tmp_path, 4)
    flood = [ln for ln in _lines(out / "logs/peer_fault.log") if "stopped" in ln]
    print("  injector:", flood[0].split("]: ", 1)[-1] if flood else "?")
    ctl = _lines(out / "logs/controller.log")
    sim = _lines(out / "logs/sim_agents.log")
    # every step's commands came in time: the simulator never stepped without them, and no agent went stale
    assert not [ln for ln in sim if "lockstep: no command" in ln], sim
    assert not [ln for ln in ctl if "stale (no pose" in ln], ctl
    metrics = json.loads((out / "metrics.json").read_text())
    print(f"  controller {metrics['controller_steps']} steps, {metrics['controller_rate_hz_sim']} Hz (simulated)")


def test_a_detection_far_from_its_agent_is_dropped_and_named_once(tmp_path) -> None:
    r, out, fault = _run("false_detection", tmp_path, 5, agent="agent_1")
    log = _lines(out / "logs/controller.log")
    named = [ln for ln in log if "dropped a detection of agent_1: its origin (5.00, 8.50)" in ln]
    assert 1 <= len(named) <= 2, named                       # once (again after 10 s at most)
    assert r["sensing_at_end"] == 10


def test_the_recorder_counts_what_a_detection_flood_kept_from_the_bag(tmp_path) -> None:
    r, out, fault = _run("small_flood", tmp_path, 6)
    topic = f"/{fault.agent}/detection"
    closing = r["line"]
    with BagReader(out / "bag") as bag:
        in_bag = bag.topics[topic].count
        losses = {t: json.loads(v) for t, v in bag.metadata().metadata.get("recording_losses", {}).items()}
    published = int(re.search(r"after (\d+) messages", [ln for ln in _lines(out / "logs/peer_fault.log")
                                                       if "stopped" in ln][0]).group(1))
    print(f"  {topic}: {published} flooded, {in_bag} in the bag, counted {losses.get(topic)}")
    assert "messages not recorded" in closing and topic in closing
    assert losses[topic]["sequence_gaps"] > 0 and in_bag < published


def test_a_controller_killed_and_restarted_resumes_its_map(tmp_path) -> None:
    r, out, fault = _run("kill_restart", tmp_path, 7)
    assert r["events"] and "killed controller (exit -9), restarted it" in r["events"][0]
    assert (out / "logs/controller.log").is_file() and (out / "logs/controller.1.log").is_file()
    resumed = [ln for ln in _lines(out / "logs/controller.1.log") if "resumed the maps of" in ln]
    assert resumed and "agents' seats" in resumed[0], resumed
    # killed mid-allocation, at a wall-clock moment: the restarted controller goes on from the checkpoint before
    # it, and agents still exploring then may be exploring at the end (2 of 4 in one CI run, at 25 s); every agent
    # short of sensing must be one it holds, and no more than were exploring when the controller was killed
    sc = load_scenario("paper_two_areas")
    with np.load(out / "run.npz") as z:
        why = short_of_sensing(out / "bag", agents=AGENTS, t=z["t"], positions=z["positions"], targets=sc.targets,
                               sensor_radius=sc.agents.sensor_radius)
    print(f"  short of sensing at the end: {why}")
    assert len(why) == 10 - r["sensing_at_end"]
    assert len(why) <= explorers_before(out / "bag", fault.start), why


def test_covctl_run_keeps_the_logs_the_bag_and_the_metrics_when_a_node_dies(tmp_path, monkeypatch, capsys) -> None:
    """The controller is killed at t = 4 s (SIGKILL, not restarted): covctl run fails in one line, naming the node,
    and the folder it names holds the logs, a valid bag and the metrics of the 4 s measured."""
    real = graph.run_graph

    def with_a_crash(*args, **kw):
        done = [False]

        def during(t, control):
            if not done[0] and t >= 4.0:
                done[0] = True
                control.kill("controller", t)
        return real(*args, during=during, **kw)

    monkeypatch.setattr(run_cli, "run_graph", with_a_crash)
    out = tmp_path / "run"
    code = main(["run", "paper_two_areas", "--duration", "20", "--out", str(out), "--quiet", "--domain-id",
                 str((_DOMAIN + 9) % 200 + 1)])
    err = capsys.readouterr().err
    print(err)
    assert code == 2
    assert "covctl: error: controller exited with status -9" in err and "(log: logs/controller.log)" in err
    kept = [ln for ln in err.splitlines() if ln.startswith("kept what the run left")]
    assert kept and f"in {out}/" in kept[0] and "metrics.json and run.npz of the 4." in kept[0]
    for name in ("logs/controller.log", "logs/sim_agents.log", "logs/recorder.log", "metrics.json", "run.npz"):
        assert (out / name).is_file(), name
    assert validate(out / "bag").ok
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["failed"].startswith("controller exited with status -9")
    t = np.load(out / "run.npz")["t"]
    assert t[-1] >= 4.0 and metrics["duration_s"] < 20.0      # measured up to the kill (samples from t = 0 or dt)
    assert not list(tmp_path.glob(".run.partial-*"))            # nothing left in a staging folder
