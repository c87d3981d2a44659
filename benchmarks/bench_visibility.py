"""Time the line-of-sight footprint (``core/visibility.py``) per agent per step, on a map scenario's own run.

The agents' positions at every control step of a headless run (``covctl simulate NAME --out DIR``) are fed to
the two forms of the footprint, as the controller and the simulator use them:

- ``mask``: :meth:`LineOfSight.window_mask` on the controller's fine and coarse rasters, one call per raster
  for all agents (as :class:`DetectedMap` folds a step's reports);
- ``polygon``: :meth:`LineOfSight.footprints` for all agents (as the simulator senses);
- ``polygon_mask``: the alternative to the mask, that polygon tested at the fine window's cell centres
  (``shapely.contains_xy``; the polygon's own cost not counted).

Run from the repository's root:

    python benchmarks/bench_visibility.py office_rooms /tmp/run_office_rooms

Times are the thread's CPU time (``time.thread_time``): on a shared, loaded machine a wall-clock p95 is
the scheduler's, not the code's.  Prints one JSON object: CPU microseconds per agent per step (median and
p95 over the steps) and the share of agent-steps whose disk held no wall (the walk skipped).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import shapely

from coverage_controller.core.detected import DetectedMap
from coverage_controller.core.grid import Raster
from coverage_controller.results import load_run
from coverage_controller.scenarios import load_scenario
from coverage_controller.tools.map_scenario import scenario_walls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("run", type=Path, help="the run directory (or run.npz) of a headless run of the scenario")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    walls = scenario_walls(sc)
    if walls is None:
        raise SystemExit(f"{args.scenario} has no walls")
    run = load_run(args.run)
    per = int(round(sc.controller.period / run.dt))
    positions = run.positions[::per]
    sight = walls.sight
    fine = walls.free_raster(Raster.over(sc.workspace, sc.controller.grid_resolution))
    coarse = walls.free_raster(Raster.over(sc.workspace, sc.controller.exploration.resolution))
    r = sc.agents.sensor_radius
    n = positions.shape[1]
    radii = np.full(n, r)
    windows = DetectedMap(fine, coarse)._windows        # the windows a step's reports are folded on
    sight.window_mask(fine, *windows(fine, positions[0], r), positions[0], radii)     # compiled before timing
    sight.footprints(positions[0], r)
    mask_us, poly_us, contains_us, open_share = [], [], [], []
    for pos in positions:
        wins = [(raster, windows(raster, pos, r)) for raster in (fine, coarse)]
        t0 = time.thread_time()
        for raster, (rows, cols) in wins:
            sight.window_mask(raster, rows, cols, pos, radii)
        t1 = time.thread_time()
        seen = sight.footprints(pos, r)
        t2 = time.thread_time()
        rows, cols = wins[0][1]
        ys = fine.origin[1] + (rows + 0.5) * fine.resolution
        xs = fine.origin[0] + (cols + 0.5) * fine.resolution
        t3 = time.thread_time()
        for k in range(n):
            gx, gy = np.meshgrid(xs[k], ys[k])
            shapely.contains_xy(seen[k], gx, gy)
        t4 = time.thread_time()
        mask_us.append((t1 - t0) / n * 1e6)
        poly_us.append((t2 - t1) / n * 1e6)
        contains_us.append((t4 - t3) / n * 1e6)
        open_share.append(float(sight.open_disk(pos, r).mean()))
    print(json.dumps({
        "scenario": sc.name, "agents": n, "steps": len(positions), "map_cells": int(np.prod(walls.world.shape)),
        "mask_us_per_agent_median": round(float(np.median(mask_us)), 1),
        "mask_us_per_agent_p95": round(float(np.percentile(mask_us, 95)), 1),
        "polygon_us_per_agent_median": round(float(np.median(poly_us)), 1),
        "polygon_us_per_agent_p95": round(float(np.percentile(poly_us, 95)), 1),
        "polygon_mask_us_per_agent_median": round(float(np.median(contains_us)), 1),
        "open_disk_share": round(float(np.mean(open_share)), 3),
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
