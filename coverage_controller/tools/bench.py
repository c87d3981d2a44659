"""``covctl bench``: controller-step timings against a straightforward baseline in the same run.

Prints, and asserts nothing.  Each case builds a square workspace with the
requested number of raster cells, N agents on a jittered grid and targets
covering about 15 % of it, and runs the simulated world and the controller
for a whole run (or ``steps``), timing every step and reporting medians per
phase: *discovery* (someone explores, or the detected map changed),
*covering* (everyone covers, someone still moves) and *settled*.
The *steady* cases keep one detected area while the workspace grows, to
show what a step costs once nothing is discovered.  With an anchor venv
(one with ``coverage-control``), CoverageControl's C++ ``CentralizedCVT``
is timed on the same map size and robot count in the same run, in a
subprocess of that venv (``benchmarks/anchor_cvt.py``).

The baseline, kept here on purpose, is what one writes first: Gaussians of
eq. (4) evaluated densely on every cell, nearest-agent search for every
cell with a k-d tree, every pair in the CBF-QP and a fresh OSQP problem per
step.  It runs on the same state, and the speed-up is printed per case, so
the figure means the same on any machine.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.spatial import cKDTree

from sim_agents.world import World

from ..core import CoverageController
from ..core.cbf import status_name
from ..core.config import scenario_from_mapping
from ..core.density import density

__all__ = ["anchor_case", "bench_case", "bench_run", "phase_of", "run_bench"]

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


def _steady_scenario(n: int, cells: int):
    """N agents inside one fixed 6 m x 6 m target in a square workspace of ``cells`` cells (>= 40k).

    Every agent senses the target from the first step, so none explores and the detected area is the
    same whatever the workspace: a step should cost the same at 40k and at 4M cells.
    """
    h = 0.05
    side = math.sqrt(cells) * h
    if side < 8.0:
        raise ValueError(f"a steady case needs >= {int((8.0 / h) ** 2)} cells, got {cells}")
    t0 = 1.0
    k = math.ceil(math.sqrt(n))
    spacing = 6.0 / k
    g = t0 + (np.arange(k) + 0.5) * spacing
    gx, gy = np.meshgrid(g, g)
    pos = np.column_stack([gx.ravel(), gy.ravel()])[:n]
    d_min = min(0.5, 0.45 * spacing)
    return scenario_from_mapping({
        "name": f"steady_{n}_{cells}",
        "workspace": [[0, 0], [side, 0], [side, side], [0, side]],
        "targets": [[[t0, t0], [t0 + 6.0, t0], [t0 + 6.0, t0 + 6.0], [t0, t0 + 6.0]]],
        "agents": {"positions": pos.tolist(), "sensor_radius": 1.0, "max_speed": 0.5},
        "controller": {"d_min": d_min, "grid_resolution": h, "cbf": {"time_limit_fraction": 0.0}},
    })


#: phases of a run, in the order printed
PHASES = ("discovery", "covering", "settled")


def phase_of(diag, map_changed: bool, commands: np.ndarray, max_speed: float) -> str:
    """The phase of one step: someone explores or the detected map changed (discovery), everyone covers
    and someone still moves faster than 5 % of ``max_speed`` (covering), or neither (settled)."""
    if diag.explorers > 0 or map_changed:
        return "discovery"
    if commands.size and float(np.max(np.hypot(commands[:, 0], commands[:, 1]))) > 0.05 * max_speed:
        return "covering"
    return "settled"


def bench_run(n: int, cells: int, *, steps: int | None = None, kind: str = "case") -> list[dict]:
    """Time every step of one run from its start, per phase (see :func:`phase_of`).

    Parameters
    ----------
    n, cells : int
        Agents and workspace raster cells.
    steps : int, optional
        Control steps (default: the scenario's duration, 64 s at 20 Hz).
    kind : str
        ``case`` (:func:`_case_scenario`) or ``steady`` (:func:`_steady_scenario`).

    Returns
    -------
    list of dict
        The run line, then one line per phase met (with its per-stage medians).
    """
    sc = _case_scenario(n, cells) if kind == "case" else _steady_scenario(n, cells)
    ctl = CoverageController(sc.controller)
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions), sensor_radius=sc.agents.sensor_radius,
                  max_speed=sc.agents.max_speed)
    dt = sc.controller.period
    total = int(round(sc.simulation.duration / dt)) if steps is None else int(steps)
    times, stages, phases, fallbacks = [], [], [], 0
    for k in range(total):
        reports = world.sense()
        version = ctl.map.version
        t0 = time.perf_counter()
        u, diag = ctl.step(world.positions, reports, k * dt)
        times.append(time.perf_counter() - t0)
        stages.append(dict(ctl.timings))
        phases.append(phase_of(diag, ctl.map.version != version, u, sc.agents.max_speed))
        fallbacks += int(not diag.qp_ok)
        world.step(u, dt)
    cells_in = int(np.count_nonzero(ctl.fine.inside))
    t = np.array(times) * 1e3
    head = {"case": f"{kind}_run", "agents": n, "cells": cells_in, "steps": total,
            "step_ms_median": round(float(np.median(t)), 3), "step_ms_p90": round(float(np.percentile(t, 90)), 3),
            "detected_cells": int(ctl.map.detected.sum()), "qp_fallbacks": fallbacks}
    out = [head]
    ph = np.array(phases)
    for name in PHASES:
        sel = np.flatnonzero(ph == name)
        if len(sel) == 0:
            continue
        line = {"case": f"phase:{name}", "agents": n, "cells": cells_in, "steps": int(len(sel)),
                "first_step": int(sel[0]), "step_ms_median": round(float(np.median(t[sel])), 3)}
        for stage in stages[sel[0]]:
            line[f"{stage}_ms"] = round(float(np.median([stages[j].get(stage, 0.0) for j in sel])) * 1e3, 3)
        out.append(line)
    return out


#: where the anchor's script lives (run by the anchor venv's interpreter)
ANCHOR_SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "anchor_cvt.py"


def anchor_case(venv: str | os.PathLike, n: int, cells: int, *, steps: int = 100) -> dict:
    """CoverageControl's ``CentralizedCVT`` step on a square map of ``round(sqrt(cells))`` cells a side.

    Runs :data:`ANCHOR_SCRIPT` with ``venv``'s interpreter (a subprocess: our venv never imports
    coverage-control).  Returns its JSON line, or ``{"error": ...}`` when it could not run.
    """
    python = Path(venv) / "bin" / "python"
    if not python.exists():
        return {"error": f"no interpreter at {python}"}
    side = int(round(math.sqrt(cells)))
    cmd = [str(python), str(ANCHOR_SCRIPT), "--robots", str(n), "--map-size", str(side), "--steps", str(steps)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        err = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": f"exit {proc.returncode}: {err}"}
    return json.loads(lines[-1])


def _fit(lines: list[dict]) -> dict | None:
    rows = [(ln["agents"], ln["cells"], ln["step_ms_median"]) for ln in lines if ln["case"] == "controller_step"]
    if len(rows) < 3:
        return None
    a = np.array([[1.0, math.log(n), math.log(m)] for n, m, _ in rows])
    y = np.array([math.log(t) for *_, t in rows])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return {"case": "fit", "model": "step_ms = c * N^a * M^b", "c": round(float(math.exp(coef[0])), 6),
            "a": round(float(coef[1]), 3), "b": round(float(coef[2]), 3)}


#: the cases of ``--quick`` and of the full bench, as (kind, agents, cells)
QUICK_RUNS = [("case", 15, 40_000), ("case", 15, 262_144), ("steady", 15, 40_000), ("steady", 15, 4_000_000)]
FULL_RUNS = QUICK_RUNS[:2] + [("case", 200, 1_000_000), ("case", 1000, 1_000_000), ("steady", 15, 40_000),
                               ("steady", 15, 400_000), ("steady", 15, 4_000_000)]


def _print_run(out: list[dict], anchor: dict | None) -> None:
    head = out[0]
    extra = ""
    if anchor is not None:
        extra = (f"  | CentralizedCVT {anchor['step_ms_median']:.2f} ms ({anchor['map_size']}^2, "
                 f"{anchor['steps']} steps)" if "error" not in anchor else f"  | CentralizedCVT: {anchor['error']}")
    print(f"{head['case']:10s} N={head['agents']:5d} cells={head['cells']:8d} steps={head['steps']:5d}  "
          f"median {head['step_ms_median']:8.2f} ms  p90 {head['step_ms_p90']:8.2f} ms{extra}", flush=True)
    for line in out[1:]:
        stages = "  ".join(f"{k[:-3]} {v:.2f}" for k, v in line.items() if k.endswith("_ms"))
        print(f"    {line['case'][6:]:9s} {line['steps']:5d} steps from {line['first_step']:5d}  "
              f"median {line['step_ms_median']:8.2f} ms   {stages}", flush=True)


def run_bench(*, json_lines: bool, repeat: int, quick: bool, baseline: bool = True,
              cases: list[tuple[int, int]] | None = None, steady: list[tuple[int, int]] | None = None,
              steps: int | None = None, anchor_venv: str | None = None, anchor_steps: int = 100,
              window: bool = False) -> int:
    """``coverage bench``.

    Without ``window``: every step of whole runs (``steps`` each, default the scenario's duration) per
    phase, for ``cases`` and ``steady`` (default: :data:`QUICK_RUNS` or :data:`FULL_RUNS`), each ``case``
    beside CoverageControl's ``CentralizedCVT`` when ``anchor_venv`` is given.  With ``window``: the older
    figure, ``repeat`` steps after a 40-step warm-up with the straightforward baseline beside them.
    """
    if window:
        return _run_window(json_lines=json_lines, repeat=repeat, quick=quick, baseline=baseline, cases=cases)
    if cases is None and steady is None:
        runs = QUICK_RUNS if quick else FULL_RUNS
    else:
        runs = [("case", n, m) for n, m in cases or []] + [("steady", n, m) for n, m in steady or []]
    if anchor_venv is None and not json_lines:
        print("anchor: no --anchor-venv given, CoverageControl's CentralizedCVT is not timed", flush=True)
    for kind, n, cells in runs:
        out = bench_run(n, cells, steps=steps, kind=kind)
        anchor = anchor_case(anchor_venv, n, cells, steps=anchor_steps) if anchor_venv and kind == "case" else None
        if json_lines:
            for line in out:
                print(json.dumps(line), flush=True)
            if anchor is not None:
                print(json.dumps({"case": "anchor", "agents": n, "cells": cells, **anchor}), flush=True)
        else:
            _print_run(out, anchor)
    return 0


def _run_window(*, json_lines: bool, repeat: int, quick: bool, baseline: bool = True,
                cases: list[tuple[int, int]] | None = None) -> int:
    cases = cases or (QUICK_CASES if quick else FULL_CASES)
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
