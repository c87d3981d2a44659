"""``covctl bench --map-case N,CELLS``: the controller step on a map, with its geodesic partition.

The map is a warehouse drawn for the case: a square of ``CELLS`` cells of 5 cm
(the controller's fine raster), rows of shelves 0.6 m deep with 1.4 m aisles
and a cross aisle, the agents spread along the aisles, two targets.  The run
drives the simulated agents (no line of sight) for ``steps`` control steps and
times every step, and the partition alone (one multi-source Dijkstra over the
passable cells), as the medians of those steps.
"""

from __future__ import annotations

import math
import time

import numpy as np

from sim_agents.world import World

from ..core.config import scenario_from_mapping
from ..core.controller import CoverageController
from ..core.walls import Walls
from ..core.world_map import rasterise_obstacles

__all__ = ["bench_map_case"]


def _warehouse(side: float) -> list[list[tuple[float, float]]]:
    shelves = []
    y = 1.6
    mid = side / 2
    while y + 0.6 < side - 1.0:
        shelves.append([(1.5, y), (mid - 0.6, y), (mid - 0.6, y + 0.6), (1.5, y + 0.6)])
        shelves.append([(mid + 0.6, y), (side - 1.5, y), (side - 1.5, y + 0.6), (mid + 0.6, y + 0.6)])
        y += 2.0
    return shelves


def bench_map_case(n: int, cells: int, *, steps: int = 200) -> dict[str, float | int]:
    """Median step and partition times (ms) of N agents on a warehouse of about CELLS fine cells."""
    side = round(math.sqrt(cells) * 0.05, 2)
    shelves = _warehouse(side)
    # the agents along the aisles (y = 1.6 + 0.6 + 0.7 + 2 k) and the left end, 0.6 m apart
    spots = [(x, 2.9 + 2.0 * k) for k in range(int((side - 3.0) / 2.0)) for x in np.arange(2.0, side - 2.0, 0.6)]
    spots += [(0.7, y) for y in np.arange(0.7, side - 0.7, 0.6)]
    rng = np.random.default_rng(n)
    pos = [list(map(float, spots[i])) for i in rng.choice(len(spots), size=min(n, len(spots)), replace=False)]
    data = {
        "name": f"bench_map_{n}_{cells}", "workspace": [[0, 0], [side, 0], [side, side], [0, side]],
        "targets": [[[side - 1.3, 0.3], [side - 0.3, 0.3], [side - 0.3, 1.3], [side - 1.3, 1.3]],
                    [[1.0, side - 1.0], [2.0, side - 1.0], [2.0, side - 0.3], [1.0, side - 0.3]]],
        "agents": {"positions": pos, "sensor_radius": 1.0, "max_speed": 0.5},
        "controller": {"d_min": 0.5}, "obstacles": [[list(p) for p in s] for s in shelves],
    }
    sc = scenario_from_mapping(data)
    walls = Walls(rasterise_obstacles(workspace=sc.workspace, obstacles=sc.obstacles, resolution=0.05),
                  sc.map_settings)
    t_build = time.perf_counter()
    ctl = CoverageController(sc.controller, walls=walls)
    t_build = time.perf_counter() - t_build
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions),
                  sensor_radius=sc.agents.sensor_radius, max_speed=sc.agents.max_speed)
    dt = sc.controller.period
    step_t, part_t, stages = [], [], []
    geo = ctl._geo_fine
    for k in range(steps):
        reports = world.sense()
        t0 = time.perf_counter()
        u, _ = ctl.step(world.positions, reports, k * dt)
        step_t.append(time.perf_counter() - t0)
        stages.append(dict(ctl.timings))
        t0 = time.perf_counter()
        geo.cells(world.positions)
        part_t.append(time.perf_counter() - t0)
        world.step(u, dt)
    return {"agents": len(pos), "cells": int(ctl.fine.shape[0] * ctl.fine.shape[1]),
            "passable": geo.n_passable, "build_ms": round(t_build * 1e3, 1),
            "step_ms_median": round(float(np.median(step_t)) * 1e3, 2),
            "step_ms_p95": round(float(np.percentile(step_t, 95)) * 1e3, 2),
            "partition_ms_median": round(float(np.median(part_t)) * 1e3, 2),
            "sensing_at_end": int(world.sensing().sum()),
            **{f"{k}_ms_median": round(float(np.median([st.get(k, 0.0) for st in stages])) * 1e3, 2)
               for k in stages[-1]}}
