"""``covctl bench``: controller-step timings against a straightforward baseline in the same run.

Prints, and asserts nothing.  Each case builds a square workspace with the
requested number of raster cells, N agents on a jittered grid and targets
covering about 15 % of it, runs the simulated world and the controller for
a warm-up so the detected map is realistic, then times ``repeat`` steps.

The baseline, kept here on purpose, is what one writes first: Gaussians of
eq. (4) evaluated densely on every cell, nearest-agent search for every
cell with a k-d tree, every pair in the CBF-QP and a fresh OSQP problem per
step.  It runs on the same state, and the speed-up is printed per case, so
the figure means the same on any machine.
"""

from __future__ import annotations

import json
import math
import sys
import time
import tracemalloc

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.spatial import cKDTree

from sim_agents.world import World

from ..core import CoverageController
from ..core.cbf import status_name
from ..core.config import scenario_from_mapping
from ..core.density import density

__all__ = ["bench_case", "run_bench"]

FULL_CASES = [(15, 40_000), (50, 40_000), (200, 40_000), (1000, 40_000), (15, 1_000_000), (50, 1_000_000),
              (200, 1_000_000), (1000, 1_000_000)]
QUICK_CASES = [(15, 40_000), (200, 1_000_000)]


def _case_scenario(n: int, cells: int, seed: int = 0):
    h = 0.05
    side = math.sqrt(cells) * h
    rng = np.random.default_rng(seed)
    k = math.ceil(math.sqrt(n))
    spacing = side / k
    d_min = min(0.5, 0.45 * spacing)
    gx, gy = np.meshgrid((np.arange(k) + 0.5) * spacing, (np.arange(k) + 0.5) * spacing)
    pos = np.column_stack([gx.ravel(), gy.ravel()])[:n]
    pos = pos + rng.uniform(-0.2, 0.2, pos.shape) * (spacing - d_min)
    targets = []
    for _ in range(max(3, n // 30)):
        s = side * math.sqrt(0.15 / max(3, n // 30))
        c = rng.uniform(s, side - s, 2)
        targets.append([[c[0] - s / 2, c[1] - s / 2], [c[0] + s / 2, c[1] - s / 2], [c[0] + s / 2, c[1] + s / 2],
                        [c[0] - s / 2, c[1] + s / 2]])
    return scenario_from_mapping({
        "name": f"bench_{n}_{cells}",
        "workspace": [[0, 0], [side, 0], [side, side], [0, side]],
        "targets": targets,
        "agents": {"positions": pos.tolist(), "sensor_radius": max(1.0, 0.4 * spacing), "max_speed": 0.5},
        # no QP time limit: the benchmark times the whole solve (as headless runs do), never a cut-off one
        "controller": {"d_min": d_min, "grid_resolution": h, "cbf": {"time_limit_fraction": 0.0}},
    })


def _baseline_step(ctl: CoverageController, pos: np.ndarray) -> float:
    """One straightforward step on the controller's current state; returns seconds."""
    t0 = time.perf_counter()
    cfg = ctl.config
    fine = ctl.fine
    gx, gy = np.meshgrid(fine.xs, fine.ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    inside = fine.inside.ravel()
    phi = density(pts, phi0=cfg.density.phi0, means=pos, rho=ctl.rho, weights=cfg.density.weight,
                  sigmas=cfg.density.sigma, cutoff=0.0)
    phi = np.where(ctl.map.detected.ravel() & inside, phi, 0.0)
    _, owner = cKDTree(pos).query(pts)
    n = len(pos)
    mass = np.bincount(owner, weights=phi, minlength=n)
    cx = np.bincount(owner, weights=phi * pts[:, 0], minlength=n)
    cy = np.bincount(owner, weights=phi * pts[:, 1], minlength=n)
    c = np.where(mass[:, None] > 0, np.column_stack([cx, cy]) / np.maximum(mass, 1e-300)[:, None], pos)
    u_nom = -cfg.gain * (pos - c)
    i, j = np.triu_indices(n, k=1)
    dp = pos[i] - pos[j]
    h = (dp**2).sum(1) - cfg.d_min**2
    rows = np.repeat(np.arange(len(i)), 4)
    cols = np.stack([2 * i, 2 * i + 1, 2 * j, 2 * j + 1], axis=1).ravel()
    vals = np.stack([2 * dp[:, 0], 2 * dp[:, 1], -2 * dp[:, 0], -2 * dp[:, 1]], axis=1).ravel()
    a_pairs = sp.csc_matrix((vals, (rows, cols)), shape=(len(i), 2 * n))
    a = sp.vstack([a_pairs, sp.identity(2 * n)], format="csc")
    lo = np.concatenate([-cfg.gamma * h, np.full(2 * n, -cfg.max_speed / math.sqrt(2))])
    hi = np.concatenate([np.full(len(i), np.inf), np.full(2 * n, cfg.max_speed / math.sqrt(2))])
    solver = osqp.OSQP()
    solver.setup(sp.identity(2 * n, format="csc"), -u_nom.ravel(), a, lo, hi, verbose=False)
    res = solver.solve(raise_error=False)
    status_name(res.info.status_val)
    return time.perf_counter() - t0


def bench_case(n: int, cells: int, *, repeat: int = 20, warmup: int = 40, baseline_repeat: int = 3,
               with_baseline: bool = True) -> list[dict]:
    """Time one case; returns the JSON-able lines (the case, then one per stage)."""
    sc = _case_scenario(n, cells)
    ctl = CoverageController(sc.controller)
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions), sensor_radius=sc.agents.sensor_radius,
                  max_speed=sc.agents.max_speed)
    dt = sc.controller.period
    for k in range(warmup):
        u, _ = ctl.step(world.positions, world.sense(), k * dt)
        world.step(u, dt)
    times, stages, fallbacks = [], [], 0
    for k in range(repeat):
        reports = world.sense()
        t0 = time.perf_counter()
        u, diag = ctl.step(world.positions, reports, (warmup + k) * dt)
        times.append(time.perf_counter() - t0)
        stages.append(dict(ctl.timings))
        fallbacks += int(not diag.qp_ok)
        world.step(u, dt)
    tracemalloc.start()
    ctl.step(world.positions, world.sense(), (warmup + repeat) * dt)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    med = float(np.median(times)) * 1e3
    line = {"case": "controller_step", "agents": n, "cells": int(np.count_nonzero(ctl.fine.inside)),
            "step_ms_median": round(med, 3), "step_ms_p90": round(float(np.percentile(times, 90)) * 1e3, 3),
            "peak_mib": round(peak / 2**20, 1), "detected_cells": int(ctl.map.detected.sum()),
            "qp_pairs": int(diag.n_pairs), "qp_iterations": int(diag.qp_iterations), "qp_fallbacks": fallbacks}
    if with_baseline:
        base = [_baseline_step(ctl, world.positions) for _ in range(baseline_repeat)]
        line["baseline_ms_median"] = round(float(np.median(base)) * 1e3, 3)
        line["speedup"] = round(line["baseline_ms_median"] / med, 1)
    out = [line]
    for name in stages[0]:
        vals = [s.get(name, 0.0) for s in stages]
        out.append({"case": f"stage:{name}", "agents": n, "cells": line["cells"],
                    "step_ms_median": round(float(np.median(vals)) * 1e3, 3)})
    return out


def _fit(lines: list[dict]) -> dict | None:
    rows = [(ln["agents"], ln["cells"], ln["step_ms_median"]) for ln in lines if ln["case"] == "controller_step"]
    if len(rows) < 3:
        return None
    a = np.array([[1.0, math.log(n), math.log(m)] for n, m, _ in rows])
    y = np.array([math.log(t) for *_, t in rows])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return {"case": "fit", "model": "step_ms = c * N^a * M^b", "c": round(float(math.exp(coef[0])), 6),
            "a": round(float(coef[1]), 3), "b": round(float(coef[2]), 3)}


def run_bench(*, json_lines: bool, repeat: int, quick: bool, baseline: bool = True) -> int:
    cases = QUICK_CASES if quick else FULL_CASES
    lines: list[dict] = []
    for n, cells in cases:
        out = bench_case(n, cells, repeat=max(repeat, 1), with_baseline=baseline)
        lines.extend(out)
        head = out[0]
        if json_lines:
            for line in out:
                print(json.dumps(line), flush=True)
        else:
            stages = "  ".join(f"{ln['case'][6:]} {ln['step_ms_median']:.2f}" for ln in out[1:])
            extra = f"  baseline {head['baseline_ms_median']:.1f} ms (x{head['speedup']})" if "speedup" in head else ""
            print(f"N={n:5d} cells={head['cells']:8d}  step median {head['step_ms_median']:8.2f} ms  "
                  f"peak {head['peak_mib']:6.1f} MiB{extra}\n    stages (ms): {stages}", flush=True)
    fit = _fit(lines)
    if fit:
        print(json.dumps(fit) if json_lines else
              f"fit: step time ~ {fit['c']:.3g} * N^{fit['a']:.2f} * M^{fit['b']:.2f} ms", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(run_bench(json_lines="--json" in sys.argv, repeat=20, quick="--quick" in sys.argv))
