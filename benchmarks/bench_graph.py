"""Live-graph benchmark: odometry-to-command latency and the largest team that holds 10 Hz.

Run from the repository root::

    .venv/bin/python benchmarks/bench_graph.py [--window 15] [--counts 50,100,200]
        [--scenario swarm_200 [--lockstep]]

Each case starts ``sim_agents`` and ``controller`` as separate processes,
on a generated scenario with N agents (a grid 1 m apart in a square
workspace that grows with N, two target areas) or on a named scenario, and
listens to the controller's ``/diagnostics`` and ``/coverage/status`` for
``window`` wall seconds after the graph is matched.  Free-running (default):
the simulator integrates in real time at the scenario's rate and the
controller steps at ``rate_hz`` on the poses it has.  ``--lockstep``: as
``covctl run`` does, the simulator advances once every command of the
last step has arrived, at most at real time; the rate held is the steps per
wall second.  The rate comes from the controller's own step numbers and
stamps; a case holds 10 Hz only with no step holding a stale agent and no
QP fallback in the window (a controller that keeps its timer but commands
from stale poses, or stops everyone, does not hold anything).  The latency
is stamped inside the controller node: wall time from the latest odometry
callback before a step to the publication of that step's last command.
One JSON line per case; asserts nothing.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coverage_controller.interface.dds import graph_env
from coverage_controller.interface.frames import stamp_to_seconds
from coverage_controller.interface.status import diagnostics_values, status_values
from coverage_controller.tools.graph import ProcessSpec, _Child


def scenario_file(n: int, directory: Path) -> Path:
    """A scenario with ``n`` agents on a 1 m grid and two 2.5 m target squares."""
    side = max(10.0, math.ceil(math.sqrt(n)) * 1.0 + 6.0)
    cols = math.ceil(math.sqrt(n))
    x0 = side / 2 - (cols - 1) / 2
    pos = [[x0 + (i % cols), x0 + (i // cols)] for i in range(n)]
    data = {
        "name": f"bench_{n}", "workspace": [[0, 0], [side, 0], [side, side], [0, side]],
        "targets": [[[0.75, side - 3.25], [3.25, side - 3.25], [3.25, side - 0.75], [0.75, side - 0.75]],
                    [[side - 3.25, 0.75], [side - 0.75, 0.75], [side - 0.75, 3.25], [side - 3.25, 3.25]]],
        "agents": {"sensor_radius": 1.0, "max_speed": 0.5, "positions": pos},
        "controller": {"d_min": 0.64}, "simulation": {"duration": 600},
    }
    path = directory / f"bench_{n}.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def measure(n: int, *, rate_hz: float, window_s: float, domain: int, work: Path, scenario: str | None = None,
            lockstep: bool = False, executor: str = "events") -> dict:
    """Run one case (``n`` agents on the generated layout, or the named ``scenario``) and summarise the
    controller's diagnostics.

    Free-running (default): the simulator integrates on the wall clock at the scenario's rate and the
    controller steps at ``rate_hz`` on whatever poses it has.  ``lockstep``: simulated time, the
    simulator advances a step once every command of the last one has arrived (as ``covctl run``
    does), at most at real time, both at ``rate_hz``; the rate held is then the steps per wall second.
    ``executor``: the nodes' ``executor`` parameter.
    """
    import rclpy
    from coverage_interfaces.msg import CoverageStatus
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    env = graph_env(domain)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        os.environ[key] = env[key]
    scen = scenario if scenario else str(scenario_file(n, work))
    if lockstep:
        sim = {"scenario": scen, "publish_clock": True, "lockstep": True, "real_time_factor": 1.0,
               "rate_hz": float(rate_hz)}
        ctl = {"scenario": scen, "rate_hz": float(rate_hz), "use_sim_time": True, "actuation_delay": 0.0}
    else:
        sim = {"scenario": scen, "publish_clock": False, "hold_until_matched": False}
        ctl = {"scenario": scen, "rate_hz": float(rate_hz)}
    sim["executor"] = ctl["executor"] = executor
    specs = [ProcessSpec("sim_agents", "sim_agents.sim_node", sim),
             ProcessSpec("controller", "coverage_controller.nodes.controller_node", ctl)]
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = Node("bench_observer", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    samples: list[tuple[float, int, float, float, float]] = []   # stamp (s), step, latency ms, step ms, wall (s)
    health: list[tuple[int, int]] = []                            # stale agents, QP fallbacks so far
    last: dict[str, float] = {}
    qp: list[tuple[float, int]] = []                              # QP solve time (ms), iterations
    old_poses: list[bool] = []                                    # per status: a pose older than the step

    def on_status(msg: CoverageStatus) -> None:
        st = status_values(msg)
        qp.append((st["qp_solve_time_s"] * 1e3, st["qp_iterations"]))
        last.update(sensing=float(st["sensing"].sum()), min_distance=min(last.get("min_distance", math.inf),
                                                                         st["min_pairwise_distance"]),
                    fallbacks=float(st["qp_fallbacks"]), bad_stamps=float(st["bad_stamps"]))
        # simulated time: a step that ran on a pose older than its own time (lockstep steps on the poses of t)
        t_step = st["stamp_ns"] * 1e-9
        old_poses.append(bool(np.any(st["pose_times"] < t_step - 1e-6)))

    status = node.create_subscription(CoverageStatus, "/coverage/status", on_status, 10)

    def on_diag(msg: DiagnosticArray) -> None:
        v = diagnostics_values(msg)
        if "odom_to_cmd_latency_ms" in v and v.get("missing_agents", "0") == "0":
            stamp = stamp_to_seconds(msg.header.stamp)
            samples.append((stamp, int(v["step"]), float(v["odom_to_cmd_latency_ms"]), float(v["step_time_ms"]),
                            time.monotonic()))
            health.append((int(v.get("stale_agents", "0")), int(v.get("qp_fallbacks", "0"))))

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    logs = work / f"logs_{scenario or n}"
    logs.mkdir(exist_ok=True)
    children = [_Child(s, env=env, log_dir=logs) for s in specs]
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and not (status.get_publisher_count() and samples):
            ex.spin_once(timeout_sec=0.05)
        t0 = time.monotonic()
        samples.clear()
        health.clear()
        qp.clear()
        old_poses.clear()
        while time.monotonic() < t0 + window_s:
            ex.spin_once(timeout_sec=0.05)
    finally:
        codes = {c.spec.name: c.stop(timeout_s=10) for c in reversed(children)}
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    lat = np.array([s[2] for s in samples])
    step = np.array([s[3] for s in samples])
    # the rate from the controller's own step stamps and step numbers: what the observer receives can arrive
    # in bursts (it deserialises every status too), so counting receipts per window over- or under-states it
    stamps = np.array([s[0] for s in samples])
    numbers = np.array([s[1] for s in samples])
    achieved = (float(numbers[-1] - numbers[0]) / float(stamps[-1] - stamps[0])
                if len(samples) > 1 and stamps[-1] > stamps[0] else 0.0)
    gaps = np.diff(stamps) / np.maximum(np.diff(numbers), 1) if len(samples) > 2 else np.zeros(0)
    walls = np.array([s[4] for s in samples])
    # simulated seconds per wall second (1 on the wall clock); in lockstep the steps per wall second are
    # the rate times this
    rtf = (float(stamps[-1] - stamps[0]) / float(walls[-1] - walls[0])
           if len(samples) > 1 and walls[-1] > walls[0] else 0.0)
    if lockstep:
        achieved *= rtf
    return {
        "agents": n, "scenario": scenario or "generated", "mode": "lockstep" if lockstep else "free-running",
        "rate_hz": rate_hz, "real_time_factor": round(rtf, 3), "window_s": window_s, "steps": len(samples),
        "achieved_hz": round(achieved, 2),
        "latency_ms_p50": round(float(np.percentile(lat, 50)), 2) if len(lat) else None,
        "latency_ms_p99": round(float(np.percentile(lat, 99)), 2) if len(lat) else None,
        "step_ms_p50": round(float(np.percentile(step, 50)), 2) if len(step) else None,
        "step_ms_p99": round(float(np.percentile(step, 99)), 2) if len(step) else None,
        "period_ms_p99": round(float(np.percentile(gaps, 99)) * 1e3, 2) if len(gaps) else None,
        "qp_ms_p50": round(float(np.median([q[0] for q in qp])), 2) if qp else None,
        "qp_iterations_p50": float(np.median([q[1] for q in qp])) if qp else None,
        "holds_rate": bool(achieved >= 0.95 * rate_hz),
        # in the window: steps that held a stale agent (zero command), QP fallbacks (every agent stopped)
        "stale_steps": int(sum(1 for st, _ in health if st > 0)),
        "window_qp_fallbacks": int(health[-1][1] - health[0][1]) if health else -1,
        "sensing_at_end": int(last.get("sensing", -1)), "min_distance_m": round(last.get("min_distance", math.nan), 3),
        "qp_fallbacks": int(last.get("fallbacks", -1)), "bad_stamps": int(last.get("bad_stamps", -1)),
        "steps_on_older_poses": int(sum(old_poses)) if lockstep else None,
        "executor": executor, "exit_codes": codes,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print JSON lines."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--window", type=float, default=15.0, help="measured wall seconds per case")
    parser.add_argument("--counts", default="50,100,200,300,400", help="agent counts tried at 10 Hz, ascending")
    parser.add_argument("--scenario", action="append", default=[],
                        help="also run this scenario (built-in name or YAML path) at 10 Hz; repeatable")
    parser.add_argument("--lockstep", action="store_true", help="the scenario runs in lockstep (see measure)")
    parser.add_argument("--executor", default="events", choices=("events", "single"),
                        help="the nodes' executor parameter (default: events)")
    args = parser.parse_args(argv)
    domain = 1 + os.getpid() % 150
    with tempfile.TemporaryDirectory(prefix="bench_graph_") as tmp:
        work = Path(tmp)
        for k, name in enumerate(args.scenario):
            from coverage_controller.scenarios import load_scenario
            n = len(load_scenario(name).agents.positions)
            result = measure(n, rate_hz=10.0, window_s=args.window, domain=domain + 50 + k, work=work, scenario=name,
                             lockstep=args.lockstep, executor=args.executor)
            print(json.dumps({"case": "scenario_10hz", **result}), flush=True)
        latency = measure(15, rate_hz=20.0, window_s=args.window, domain=domain, work=work, executor=args.executor)
        print(json.dumps({"case": "latency_15_agents_20hz", **latency}), flush=True)
        largest = None
        for k, n in enumerate(int(c) for c in args.counts.split(",")):
            result = measure(n, rate_hz=10.0, window_s=args.window, domain=domain + 1 + k, work=work,
                             executor=args.executor)
            print(json.dumps({"case": "rate_10hz", **result}), flush=True)
            if not (result["holds_rate"] and result["stale_steps"] == 0 and result["window_qp_fallbacks"] == 0):
                break
            largest = n
        print(json.dumps({"case": "summary", "largest_agents_at_10hz_with_no_stale_step_or_fallback": largest,
                          "latency_ms_p50_15_agents": latency["latency_ms_p50"],
                          "latency_ms_p99_15_agents": latency["latency_ms_p99"]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
