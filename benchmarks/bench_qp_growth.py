"""How the CBF-QP's cost grows with the safety-radius growth, on a scenario's own steps.

Run from the repository root::

    .venv/bin/python benchmarks/bench_qp_growth.py [--scenario swarm_200] [--steps 300]
        [--growth 0,0.1,0.175] [--set warm_start=true ...]

Runs the headless loop (the core controller and the simulated world, no
ROS) with every agent's safety radius grown by a fixed ``growth`` (m), as
the live controller grows it by ``max_speed x (pose age + actuation delay)``,
and no QP time limit.  Prints one JSON line per growth: ADMM iterations and
solve times (median, p90, max) and the steps whose QP failed.  ``--set``
overrides a ``controller.cbf`` setting (``key=value``, value as YAML).
Asserts nothing.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coverage_controller.core.controller import CoverageController
from coverage_controller.scenarios import load_scenario
from sim_agents.world import World


def measure(scenario: str, *, growth: float, steps: int, cbf: dict) -> dict:
    """The QP statistics of ``steps`` headless steps of ``scenario`` with every radius grown by ``growth``."""
    sc = load_scenario(scenario)
    cfg = sc.controller
    cfg = replace(cfg, cbf=replace(cfg.cbf, time_limit_fraction=0.0, **cbf))
    ctl = CoverageController(cfg)
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions), sensor_radius=sc.agents.sensor_radius,
                  max_speed=sc.agents.max_speed, seed=sc.simulation.seed)
    extra = np.full(len(sc.agents.positions), float(growth))
    iters, ms, failed = [], [], 0
    for _ in range(steps):
        u, diag = ctl.step(world.positions.copy(), world.sense(), world.t, extra_radius=extra)
        iters.append(diag.qp_iterations)
        ms.append(diag.qp_solve_time_s * 1e3)
        failed += not diag.qp_ok
        world.step(u, sc.simulation.dt)
    it, t = np.array(iters), np.array(ms)
    return {"scenario": scenario, "growth_m": growth, "steps": steps, "cbf": cbf,
            "iterations_p50": float(np.median(it)), "iterations_p90": float(np.percentile(it, 90)),
            "iterations_max": int(it.max()), "qp_ms_p50": round(float(np.median(t)), 2),
            "qp_ms_p90": round(float(np.percentile(t, 90)), 2), "failed_steps": failed}


def main(argv: list[str] | None = None) -> int:
    """Run and print JSON lines."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="swarm_200")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--growth", default="0,0.1,0.175", help="comma-separated radius growths (m)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a controller.cbf setting, e.g. warm_start=true; repeatable")
    args = parser.parse_args(argv)
    cbf = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--set takes KEY=VALUE, got {item!r}")
        cbf[key] = yaml.safe_load(value)
    from coverage_controller.core.errors import CoverageError

    try:
        growths = [float(x) for x in args.growth.split(",")]
        for g in growths:
            print(json.dumps(measure(args.scenario, growth=g, steps=args.steps, cbf=cbf)), flush=True)
    except (CoverageError, TypeError, ValueError) as exc:     # unknown scenario, cbf key or number
        print(f"bench_qp_growth: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
