"""Robots with inertia on paper_two_areas, headless, 90 s: the figures of docs/faults.md and docs/safety.md.

Run from the repository root::

    PYTHONPATH=. .venv/bin/python benchmarks/bench_dynamics_paper.py --model unicycle --accel 0.5 \\
        [--latency 0.1] [--declared] [--old-check /tmp/old_health.py] [--reverse 0.1] [--deadband 0.03] \\
        [--speed-factor 1.0] [--no-envelope]

``--old-check``: the follow check of a ``core/health.py`` from before issue 23 (``git show
<commit>:coverage_controller/core/health.py > /tmp/old_health.py``), for the "before" figures.  An
undeclared run uses the controller node's envelope (follow_assumed_accel 0.5 m/s^2, follow_assumed_latency
0.15 s) unless ``--no-envelope``.  Prints one JSON line.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

import coverage_controller.core.loop as loop_module
from coverage_controller.core.config import scenario_from_mapping
from coverage_controller.scenarios import scenario_text
from coverage_controller.tools.dynamics_campaign import UNDECLARED_CHECKS, UnicycleStats
from coverage_controller.tools.headless import StepRecord, run_headless


def _old_monitor(path: Path) -> type:
    spec = importlib.util.spec_from_file_location("coverage_controller.core._old_health", path)
    assert spec is not None and spec.loader is not None
    old = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = old
    spec.loader.exec_module(old)

    class OldMonitor(old.PeerMonitor):  # type: ignore[misc, name-defined]
        def __init__(self, n: int, *, max_speed: float, period: float, checks: Any = None, window: float = 0.0,
                     body_frame: bool = False) -> None:
            super().__init__(n, max_speed=max_speed, period=period, checks=checks)
            self.window = window
            # main measured no response: no braking margin, nothing to report
            self.lag_peak, self.lag, self.speed_ratio = np.zeros(n), np.zeros(n), np.ones(n)

        def commanded(self, t: float, u: np.ndarray, yaws: np.ndarray | None = None) -> None:
            super().commanded(t, u)

    return OldMonitor


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", choices=("holonomic", "unicycle"), default="holonomic")
    p.add_argument("--accel", type=float, required=True)
    p.add_argument("--latency", type=float, default=0.1)
    p.add_argument("--declared", action="store_true")
    p.add_argument("--old-check", type=Path)
    p.add_argument("--reverse", type=float, default=math.inf)
    p.add_argument("--deadband", type=float, default=0.0)
    p.add_argument("--speed-factor", type=float, default=1.0)
    p.add_argument("--no-envelope", action="store_true")
    a = p.parse_args()
    if a.old_check is not None:
        loop_module.PeerMonitor = _old_monitor(a.old_check)  # type: ignore[misc]
    data = yaml.safe_load(scenario_text("paper_two_areas")[0])
    data["simulation"]["duration"] = 90
    dyn: dict[str, Any] = {"max_accel": a.accel, "max_decel": a.accel, "latency": a.latency,
                           "declared": a.declared, "speed_factor": a.speed_factor}
    if a.model == "unicycle":
        dyn["max_angular_accel"] = dyn["max_angular_decel"] = 3.2
        data["robot"] = {"model": "unicycle", "lookahead": 0.1, "max_angular_speed": 2.0, "goal_deadband": a.deadband}
        if math.isfinite(a.reverse):
            data["robot"]["max_reverse_speed"] = a.reverse
        data["controller"]["d_min"] = 0.64 - 0.2          # the look-ahead points keep the paper's 0.64
    data["dynamics"] = dyn
    sc = scenario_from_mapping(data)
    stats = UnicycleStats(max_speed=sc.agents.max_speed, max_angular_speed=sc.robot.max_angular_speed)
    held = [0]

    def hook(rec: StepRecord) -> None:
        held[0] += len(rec.step.state.uncontrolled)
        stats(rec)

    checks = None if (a.declared or a.no_envelope) else UNDECLARED_CHECKS
    run = run_headless(sc, on_step=hook, checks=checks)
    steps = len(run.step_ms) * sc.agents.n
    every = np.flatnonzero(run.sensing.all(axis=1))
    out: dict[str, Any] = {
        "model": a.model, "accel": a.accel, "latency": a.latency, "declared": a.declared,
        "old_follow_check": a.old_check is not None, "speed_factor": a.speed_factor,
        "held_not_following_share": round(held[0] / steps, 4), "qp_held": run.extra["held_agent_steps"],
        "min_true_distance": round(float(run.min_distance.min()), 4), "d_min": sc.controller.d_min,
        "sensing_end": int(run.sensing[-1].sum()),
        "all_sensing_from_s": float(run.t[every[0]]) if len(every) else None}
    if a.model == "unicycle":
        out.update(reverse=a.reverse, deadband=a.deadband, **stats.summary(sc.controller.period))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
