"""``covctl campaign``: a randomized safety campaign over headless runs with injected faults.

Each run draws a workspace, 5 to 40 agents in a random layout, random target
polygons, random valid settings (gamma T, gain, rate, sigma, sometimes an
OSQP iteration cap small enough to make the QP fail) and random faults from
:class:`~coverage_controller.tools.headless.Fault` (killed, silent, NaN poses,
garbage detections, an agent starting outside the workspace), runs it
headless, and measures against the ground truth: the smallest distance
margin to ``d_min`` over every step, steps below ``d_min - 1 mm``,
non-finite commands, QP fallbacks (every agent stopped), agent-steps held still
(an agent whose own part of the QP had no solution, the others moving), and
live agents not sensing at the end.

``--fuzz N`` runs N plain seeded random inputs through the message conversions and the
controller step instead (:mod:`~coverage_controller.tools.fuzz`): :func:`run_fuzz_campaign`.
"""

from __future__ import annotations

import json
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np
import shapely

from ..core.config import scenario_from_mapping
from .fuzz import run_fuzz
from .headless import Fault, run_headless

__all__ = ["random_run", "run_campaign", "run_fuzz_campaign"]

VIOLATION_TOL = 1e-3


def _random_polygon(rng: np.random.Generator, centre: np.ndarray, size: float) -> list[list[float]]:
    kind = rng.integers(0, 3)
    if kind == 0:       # rectangle
        w, h = rng.uniform(0.5, 1.0, 2) * size
        pts = centre + np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    elif kind == 1:     # star-shaped polygon (may be non-convex)
        k = int(rng.integers(5, 11))
        ang = np.sort(rng.uniform(0, 2 * math.pi, k))
        rad = rng.uniform(0.35, 0.6, k) * size
        pts = centre + np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    else:               # L shape
        a = size * rng.uniform(0.6, 1.0)
        b = a * rng.uniform(0.3, 0.5)
        pts = centre - a / 2 + np.array([[0, 0], [a, 0], [a, b], [b, b], [b, a], [0, a]])
    poly = shapely.Polygon(pts)
    if not poly.is_valid:
        poly = shapely.convex_hull(poly)
        pts = np.asarray(poly.exterior.coords)[:-1]
    return np.round(pts, 4).tolist()


def random_run(seed: int) -> tuple[Any, tuple[Fault, ...], dict[str, Any]]:
    """Draw one random scenario and its faults (deterministic in ``seed``)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 41))
    d_min = float(rng.uniform(0.3, 0.8))
    spacing = d_min * rng.uniform(1.05, 1.6)
    side = max(8.0, math.sqrt(n) * rng.uniform(2.0, 4.0))
    w, h = side * rng.uniform(0.8, 1.2), side * rng.uniform(0.8, 1.2)
    # agents: a jittered grid of the chosen spacing around a random point
    cols = int(math.ceil(math.sqrt(n)))
    gx, gy = np.meshgrid(np.arange(cols), np.arange(cols))
    grid = np.column_stack([gx.ravel(), gy.ravel()])[:n] * spacing
    grid = grid + rng.uniform(-0.02, 0.02, grid.shape) * spacing
    extent = grid.max(axis=0) + 1e-9
    origin = rng.uniform([0.2, 0.2], [max(w - extent[0] - 0.2, 0.21), max(h - extent[1] - 0.2, 0.21)])
    pos = grid + origin
    targets = []
    for _ in range(int(rng.integers(1, 5))):
        size = float(rng.uniform(1.5, 0.25 * min(w, h)))
        c = rng.uniform([size, size], [w - size, h - size])
        targets.append(_random_polygon(rng, c, size))
    rate = float(rng.choice([10.0, 20.0]))
    cbf: dict[str, Any] = {}
    if rng.random() < 0.15:
        cbf["max_iter"] = int(rng.integers(5, 40))          # make the QP fail now and then
    data = {
        "name": f"campaign_{seed}",
        "workspace": [[0, 0], [w, 0], [w, h], [0, h]],
        "targets": targets,
        "agents": {"positions": pos.tolist(), "sensor_radius": float(rng.uniform(0.8, 1.5)), "max_speed": 0.5},
        "controller": {
            "d_min": d_min, "gain": float(rng.uniform(0.3, 3.0)), "rate_hz": rate,
            "gamma": float(rng.uniform(0.1, 1.0)) * rate, "density": {"sigma": [float(rng.uniform(0.5, 2.0))] * 2},
            "cbf": cbf,
        },
        "simulation": {"dt": 1.0 / rate, "duration": float(rng.uniform(10.0, 20.0)), "snapshot_times": [],
                       "seed": int(seed)},
    }
    sc = scenario_from_mapping(data)
    faults = []
    for _ in range(int(rng.integers(0, 4))):
        kind = str(rng.choice(Fault.KINDS))
        start = float(rng.uniform(0.0, sc.simulation.duration * 0.7))
        faults.append(Fault(kind, int(rng.integers(0, n)), start, start + float(rng.uniform(0.2, 3.0))))
    if rng.random() < 0.15:                                    # one agent starts outside the workspace
        i = int(rng.integers(0, n))
        p = list(sc.agents.positions)
        p[i] = (-float(rng.uniform(0.05, 0.5)), p[i][1])
        pairs_ok = all(math.dist(p[i], q) >= d_min for j, q in enumerate(p) if j != i)
        if pairs_ok:
            sc = replace(sc, agents=replace(sc.agents, positions=tuple(p)))
            faults.append(Fault("outside_start", i, 0.0, 0.0))
    info = {"agents": n, "targets": len(targets), "d_min_m": round(d_min, 4),
            "faults": [f"{f.kind}:{f.agent}@{f.start:.1f}" for f in faults]}
    return sc, tuple(f for f in faults if f.kind in Fault.KINDS), info


def _one(seed: int) -> dict[str, Any]:
    sc, faults, info = random_run(seed)
    run = run_headless(sc, faults=faults)
    margin = run.min_distance - run.d_min
    alive = np.ones(run.positions.shape[1], dtype=bool)
    alive[run.extra["killed"]] = False
    return {
        "seed": seed, **info, "steps": int(len(run.t)),
        "min_margin_m": float(np.min(margin)),
        "violations": int(np.count_nonzero(margin < -VIOLATION_TOL)),
        "non_finite": int(run.extra["non_finite_commands"]),
        "fallbacks": int(np.count_nonzero(~run.qp_ok)),
        "held_agent_steps": int(run.extra.get("held_agent_steps", 0)),
        "not_sensing": int(np.count_nonzero(alive & ~run.sensing[-1])),
    }


def run_campaign(*, runs: int, seed: int, json_lines: bool, jobs: int | None = None, out=sys.stdout) -> dict:
    """Run the campaign and print per-run lines and the totals; returns the totals."""
    seeds = [seed * 100_003 + i for i in range(runs)]
    jobs = max(1, min(jobs or os.cpu_count() or 1, runs))
    totals = {"runs": 0, "violations": 0, "non_finite": 0, "fallbacks": 0, "held_agent_steps": 0,
              "min_margin_m": math.inf, "not_sensing": 0}
    if jobs == 1:
        results = map(_one, seeds)
    else:
        pool = ProcessPoolExecutor(max_workers=jobs)
        results = pool.map(_one, seeds, chunksize=1)
    try:
        for i, r in enumerate(results):
            totals["runs"] += 1
            for key in ("violations", "non_finite", "fallbacks", "held_agent_steps", "not_sensing"):
                totals[key] += r[key]
            totals["min_margin_m"] = min(totals["min_margin_m"], r["min_margin_m"])
            if json_lines:
                print(json.dumps({"run": i, **r}), file=out, flush=True)
            else:
                print(f"run {i:4d} seed {r['seed']}: {r['agents']:2d} agents {r['targets']} targets  "
                      f"margin {r['min_margin_m']:+.4f} m  violations {r['violations']}  "
                      f"non-finite {r['non_finite']}  fallbacks {r['fallbacks']}  held {r['held_agent_steps']}  "
                      f"not sensing {r['not_sensing']}  "
                      f"faults {','.join(r['faults']) or '-'}", file=out, flush=True)
    finally:
        if jobs > 1:
            pool.shutdown(cancel_futures=True)
    totals["min_margin_m"] = round(totals["min_margin_m"], 6)
    print(json.dumps(totals) if json_lines else
          f"total: {totals['runs']} runs, {totals['violations']} violations of d_min - 1 mm, "
          f"{totals['non_finite']} non-finite outputs, {totals['fallbacks']} QP fallbacks, "
          f"{totals['held_agent_steps']} agent-steps held, "
          f"smallest margin {totals['min_margin_m']:+.4f} m, {totals['not_sensing']} agents not sensing",
          file=out, flush=True)
    return totals


def run_fuzz_campaign(*, inputs: int, seed: int, json_lines: bool, jobs: int | None = None, out=sys.stdout) -> dict:
    """``covctl campaign --fuzz N``: N random inputs through the conversions and the controller step.

    Prints a progress line per 10 % (or one JSON object per failure example with ``--json``) and the
    totals: inputs per kind, failures (exceptions, non-finite outputs, broken limits), wall time and
    throughput.  Returns the totals of :func:`~coverage_controller.fuzz.run_fuzz`.
    """
    marks = {"next": 0.1}

    def progress(done: int, total: int, wall: float) -> None:
        if not json_lines and done >= marks["next"] * total:
            marks["next"] += 0.1
            print(f"fuzz: {done}/{total} inputs, {wall:.1f} s, {done / max(wall, 1e-9):.0f} inputs/s",
                  file=out, flush=True)

    totals = run_fuzz(inputs=inputs, seed=seed, jobs=jobs, progress=progress)
    if json_lines:
        for ex in totals["examples"]:
            print(json.dumps({"failure": ex}), file=out, flush=True)
        print(json.dumps({k: v for k, v in totals.items() if k != "examples"}), file=out, flush=True)
    else:
        for ex in totals["examples"]:
            print(f"failure: seed {ex['seed']} index {ex['index']} ({ex['kind']}): {ex['problem']}", file=out,
                  flush=True)
        kinds = ", ".join(f"{k} {v}" for k, v in totals["per_kind"].items())
        print(f"total: {totals['inputs']} fuzz inputs ({kinds}), {totals['failures']} failures, "
              f"{totals['wall_time_s']:.1f} s on {totals['jobs']} processes, {totals['inputs_per_s']:.0f} inputs/s "
              "(replay one with coverage_controller.fuzz.fuzz_one(seed, index))", file=out, flush=True)
    return totals
