"""The live graph over DDS, in separate processes.

* ``covctl run paper_two_areas`` (sim_agents + controller processes, this
  CLI process observing) reaches the headless outcome: every agent sensing, a
  5/5 split of the agents between the two areas, no pair closer than d_min.
* A controller process stopped with SIGINT or SIGTERM leaves every agent with a
  zero command.
* ``covctl run --sim mujoco`` runs the same graph on MuJoCo bodies (skipped, with the reason, without MuJoCo).

No test asserts a time; waits are bounded loops on conditions.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from coverage_controller.interface.dds import graph_env
from coverage_controller.interface.frames import base_link, time_message
from coverage_controller.interface.names import COMMAND_QOS as AGENT_QOS
from coverage_controller.interface.pose import odometry_message
from coverage_controller.interface.twist import twist_to_velocity
from coverage_controller.recording.reader import read_recorded
from coverage_controller.results import load_run
from sim_agents.plants import mujoco_missing

ROOT = Path(__file__).resolve().parents[1]
DOMAIN = 160 + os.getpid() % 30  # domains of a test process: DOMAIN and DOMAIN + 31 to + 36


def _env(domain: int) -> dict[str, str]:
    env = graph_env(domain)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


@pytest.mark.slow
@pytest.mark.parametrize("poses", ["odom", "tf-namespaced", "tf-prefixed"])
def test_coverage_run_reaches_the_headless_outcome(tmp_path: Path, poses: str) -> None:
    """Odometry, or each robot's TF the nav2 way (drifting odometry, a localiser's map -> odom with
    relocalisation jumps) in either multi-robot convention: the same outcome, and the bag checks exactly."""
    out = tmp_path / "run"
    tf = ["--pose-source", "tf", "--tf-convention", poses.split("-")[1], "--duration", "32"] if poses != "odom" else []
    domain = DOMAIN + {"odom": 0, "tf-namespaced": 35, "tf-prefixed": 36}[poses]
    # lockstep (the default): the simulator waits for each step's commands, so x4 is an upper bound on speed.
    # The scenario's own 64 s (32 s from TF): headless, every agent senses from 13 s on; from TF at 15-16 s.
    proc = subprocess.run(
        [sys.executable, "-m", "coverage_controller.cli", "run", "paper_two_areas", "--real-time-factor", "4",
         "--out", str(out), "--quiet", "--domain-id", str(domain), *tf],
        cwd=tmp_path, env=_env(domain), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    summary = {k: metrics[k] for k in ("all_sensing", "agents_per_target", "min_pairwise_distance_m",
                                       "d_min_violations", "qp_fallbacks", "controller_steps", "exit_codes")}
    assert metrics["mode"] == "graph" and metrics["agents"] == 10, summary
    assert metrics["all_sensing"] and metrics["sensing_at_end"] == 10, summary
    assert metrics["agents_per_target"] == [5, 5], summary
    assert metrics["min_pairwise_distance_m"] >= 0.64 and metrics["d_min_violations"] == 0, summary
    assert metrics["exit_codes"] == {"controller": 0, "sim_agents": 0, "recorder": 0}, summary
    assert metrics["controller_steps"] > 0 and metrics["odom_to_cmd_latency_ms_p50"] is not None
    for name in ("run.npz", "snapshots.png", "min_distance.png", "trajectories.png", "logs/controller.log",
                 "logs/sim_agents.log", "bag/metadata.yaml"):
        assert (out / name).is_file(), name
    with np.load(out / "run.npz") as z:
        assert z["positions"].shape[1:] == (10, 2)
        assert z["t"][-1] == pytest.approx(64.0 if poses == "odom" else 32.0, abs=0.06)
        assert len(z["snap_t"]) == 4
    assert "all_sensing" in json.loads(proc.stdout.strip().splitlines()[-1])
    if poses != "odom":
        log = (out / "logs" / "controller.log").read_text()
        assert "relocalised" in log and "not following its commands" not in log, log[-3000:]
        assert "farther from its last pose" not in log, log[-3000:]
        check = subprocess.run([sys.executable, "-m", "coverage_controller.cli", "check", str(out / "bag")],
                               cwd=tmp_path, env=_env(domain), capture_output=True, text=True, timeout=900)
        assert check.returncode == 0 and "steps identical" in check.stdout, check.stdout[-3000:] + check.stderr


@pytest.mark.slow
@pytest.mark.parametrize("sig, executor", [(signal.SIGINT, "events"), (signal.SIGTERM, "events"),
                                           (signal.SIGTERM, "single")],
                         ids=["SIGINT", "SIGTERM", "SIGTERM-single-threaded-executor"])
def test_controller_process_stops_agents_on_signal(sig: signal.Signals, executor: str) -> None:
    domain = DOMAIN + 31 + (sig == signal.SIGTERM) + 2 * (executor == "single")
    env = _env(domain)
    for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        os.environ[key] = env[key]
    agents = ["agent_0", "agent_1"]
    ctl = subprocess.Popen(
        [sys.executable, "-m", "coverage_controller.nodes.controller_node", "--ros-args",
         "-p", "scenario:=paper_two_areas", "-p", "agents:=[agent_0, agent_1]", "-p", "publish_markers:=false",
         "-p", f"executor:={executor}"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = Node("fake_agents", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    cmds: dict[str, list[np.ndarray]] = {a: [] for a in agents}
    odom = {a: node.create_publisher(Odometry, f"/{a}/odom", AGENT_QOS) for a in agents}
    subs = [node.create_subscription(Twist, f"/{a}/cmd_vel",
                                     lambda m, a=a: cmds[a].append(twist_to_velocity(m)[0]), AGENT_QOS)
            for a in agents]
    start = {"agent_0": (3.0, 4.5), "agent_1": (5.0, 4.5)}

    def spin_until(cond, limit_s: float = 60.0) -> bool:
        end = time.monotonic() + limit_s
        while time.monotonic() < end and ctl.poll() is None:
            for a in agents:
                odom[a].publish(odometry_message(position=start[a], yaw=0.0, velocity=(0, 0, 0),
                                                    stamp=time_message(0.0), frame_id="world",
                                                    child_frame_id=base_link(a)))
            ex.spin_once(timeout_sec=0.02)
            if cond():
                return True
        return bool(cond())

    try:
        assert spin_until(lambda: all(s.get_publisher_count() for s in subs))
        assert spin_until(lambda: all(cmds[a] and np.linalg.norm(cmds[a][-1]) > 0 for a in agents)), \
            "no moving commands"
        ctl.send_signal(sig)
        code = ctl.wait(timeout=30)
        out = ctl.stdout.read().decode(errors="replace")
        assert code == 0, out
        end = time.monotonic() + 5.0
        while time.monotonic() < end and not all(np.all(cmds[a][-1] == 0) for a in agents):
            ex.spin_once(timeout_sec=0.05)
        assert all(np.all(cmds[a][-1] == 0) for a in agents), out
    finally:
        if ctl.poll() is None:
            ctl.kill()
            ctl.wait()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.slow
def test_unicycle_graph_covers_safely(tmp_path: Path) -> None:
    """Unicycles through the look-ahead point, the turn-rate limit inside the CBF-QP, over DDS."""
    out = tmp_path / "uni"
    proc = subprocess.run(
        # 96 s: unicycles turn before they go (all sensing at 42 s in one run, later in another)
        [sys.executable, "-m", "coverage_controller.cli", "run", "paper_two_areas", "--robot-model", "unicycle",
         "--duration", "96", "--real-time-factor", "4", "--out", str(out), "--quiet", "--no-bag",
         "--domain-id", str(DOMAIN + 33)],
        cwd=tmp_path, env=_env(DOMAIN + 33), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    summary = {k: metrics[k] for k in ("all_sensing", "sensing_at_end", "agents_per_target", "min_pairwise_distance_m",
                                       "exit_codes")}
    # safety is exact; coverage is checked with margin (all 10 sensing by 37-42 s in most runs; one run had only
    # 9 of 10 sensing at 64 s)
    assert metrics["min_pairwise_distance_m"] >= 0.64 and metrics["d_min_violations"] == 0, summary
    assert metrics["sensing_at_end"] >= 8 and min(metrics["agents_per_target"]) >= 4, summary
    assert metrics["exit_codes"]["controller"] == 0 and metrics["exit_codes"]["sim_agents"] == 0, summary


@pytest.mark.slow
@pytest.mark.skipif(mujoco_missing() is not None, reason=mujoco_missing() or "")
def test_mujoco_plant_runs_the_graph_on_the_same_topics(tmp_path: Path) -> None:
    """``covctl run --sim mujoco``: the simulator with MuJoCo bodies publishes what the kinematic one does, and
    its robots accelerate (a kinematic robot is at full speed from the first step)."""
    out = tmp_path / "mj"
    proc = subprocess.run(
        [sys.executable, "-m", "coverage_controller.cli", "run", "paper_two_areas", "--sim", "mujoco",
         "--robot-model", "unicycle", "--duration", "6", "--real-time-factor", "2", "--out", str(out), "--quiet",
         "--domain-id", str(DOMAIN + 34)],
        cwd=tmp_path, env=_env(DOMAIN + 34), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["plant"] == "mujoco" and metrics["lockstep"] and metrics["d_min_violations"] == 0, metrics
    assert "mujoco plant" in (out / "logs" / "sim_agents.log").read_text()
    topics = read_recorded(out / "bag").topics
    for name, msgtype in [("/clock", "rosgraph_msgs/msg/Clock"), ("/sim/ground_truth", "geometry_msgs/msg/PoseArray"),
                          *[(f"/agent_{i}/{k}", t) for i in range(10) for k, t in (
                              ("odom", "nav_msgs/msg/Odometry"), ("detection", "coverage_interfaces/msg/Detection"),
                              ("cmd_vel", "geometry_msgs/msg/Twist"))]]:
        assert topics.get(name, ("", 0))[0] == msgtype and topics[name][1] > 0, (name, topics.get(name))
    run = load_run(out)
    first = np.searchsorted(run.t, 0.5)
    moved = np.linalg.norm(run.positions[first] - run.positions[0], axis=1)
    # at most a t^2 / 2 = 6 cm at the default 0.5 m/s^2 in the first 0.5 s, where 0.5 m/s would give 25 cm
    assert moved.max() < 0.1 and np.linalg.norm(run.positions[-1] - run.positions[0], axis=1).max() > 0.3, moved
