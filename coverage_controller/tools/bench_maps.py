"""``covctl bench --map-case N,CELLS[,LAYOUT]``: the controller step on a map, with its geodesic partition.

The map is drawn for the case, a square of ``CELLS`` cells of 5 cm (the
controller's fine raster):

- ``warehouse``: rows of shelves 0.6 m deep with 1.4 m aisles and a cross
  aisle, the agents spread along the aisles, two targets;
- ``office``: rooms of 4 m off 1.6 m corridors, 1.2 m doors, the agents
  spread over the rooms, two targets in two rooms.

The run drives the simulated agents (their sensors see what lies in line of
sight, as in the map scenarios) for ``steps`` control steps.  Two controllers
take every step on the same positions and reports:
ours, and the baseline, the same controller with full runs of every geodesic
partition and path (``Walls(incremental=False)``); which goes first alternates.
Both are timed (wall time: median, p95; and the thread's CPU time, median, which holds less of
the other processes' load on a shared machine), with their ratio, and their commands compared
(``identical``: bit for bit at every step); the agents follow ours.  Also
reported: our stages' medians, and one full multi-source Dijkstra over the
passable cells (``partition_full_ms_median``).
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

__all__ = ["LAYOUTS", "bench_map_case"]

Polygon = list[tuple[float, float]]


def _warehouse(side: float) -> tuple[list[Polygon], list[tuple[float, float]], list[Polygon]]:
    shelves: list[Polygon] = []
    y = 1.6
    mid = side / 2
    while y + 0.6 < side - 1.0:
        shelves.append([(1.5, y), (mid - 0.6, y), (mid - 0.6, y + 0.6), (1.5, y + 0.6)])
        shelves.append([(mid + 0.6, y), (side - 1.5, y), (side - 1.5, y + 0.6), (mid + 0.6, y + 0.6)])
        y += 2.0
    # the agents along the aisles (y = 1.6 + 0.6 + 0.7 + 2 k) and the left end, 0.6 m apart
    spots = [(float(x), 2.9 + 2.0 * k) for k in range(int((side - 3.0) / 2.0))
             for x in np.arange(2.0, side - 2.0, 0.6)]
    spots += [(0.7, float(y)) for y in np.arange(0.7, side - 0.7, 0.6)]
    targets = [[(side - 1.3, 0.3), (side - 0.3, 0.3), (side - 0.3, 1.3), (side - 1.3, 1.3)],
               [(1.0, side - 1.0), (2.0, side - 1.0), (2.0, side - 0.3), (1.0, side - 0.3)]]
    return shelves, spots, targets


def _office(side: float) -> tuple[list[Polygon], list[tuple[float, float]], list[Polygon]]:
    """Bands of rooms (3 m deep, 4 m wide) on both sides of 1.6 m corridors; walls 0.2 m, doors 1.2 m."""
    walls: list[Polygon] = []
    wall, room, corridor, door, width = 0.2, 3.0, 1.6, 1.2, 4.0

    def with_doors(yw: float) -> None:
        """A wall along y = yw, a door in the middle of every room's side."""
        x = 0.0
        while x < side - 1e-9:
            d0, d1 = x + (width - door) / 2, x + (width + door) / 2
            walls.append([(x, yw), (min(d0, side), yw), (min(d0, side), yw + wall), (x, yw + wall)])
            if d1 < side:
                end = min(x + width, side)
                walls.append([(d1, yw), (end, yw), (end, yw + wall), (d1, yw + wall)])
            x += width

    y0 = 0.0
    row_bottoms = []
    while y0 + 2 * room + corridor + 2 * wall <= side + 1e-9:
        lo, hi = y0 + room, y0 + room + wall + corridor          # the corridor's walls
        with_doors(lo)
        with_doors(hi)
        row_bottoms += [y0, hi + wall]
        y0 = hi + wall + room
        if y0 + wall < side:                                     # the next band (or a hall), through doors too
            with_doors(y0)
            y0 += wall
    x = width
    while x < side - 0.5:                                        # the walls between the rooms
        for yb in row_bottoms:
            walls.append([(x - wall / 2, yb), (x + wall / 2, yb), (x + wall / 2, yb + room), (x - wall / 2, yb + room)])
        x += width
    spots = [(float(xx), float(yb + yy)) for yb in row_bottoms for yy in (0.7, 1.5, 2.3)
             for xx in np.arange(0.7, side - 0.5, 0.8)]
    top = row_bottoms[-1]
    targets = [[(side - 2.5, 0.6), (side - 1.0, 0.6), (side - 1.0, 2.0), (side - 2.5, 2.0)],
               [(1.0, top + 0.6), (2.6, top + 0.6), (2.6, top + 2.0), (1.0, top + 2.0)]]
    return walls, spots, targets


#: the maps a case can be drawn as
LAYOUTS = {"warehouse": _warehouse, "office": _office}


def _stats(t: list[float]) -> tuple[float, float]:
    return round(float(np.median(t)) * 1e3, 2), round(float(np.percentile(t, 95)) * 1e3, 2)


def bench_map_case(n: int, cells: int, *, steps: int = 200, layout: str = "warehouse") -> dict[str, object]:
    """Step times (ms) of N agents on a map of about CELLS fine cells, ours and the baseline's, in one run.

    Parameters
    ----------
    n, cells : int
    steps : int
    layout : {"warehouse", "office"}
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {sorted(LAYOUTS)}, got {layout!r}")
    side = round(math.sqrt(cells) * 0.05, 2)
    walls_poly, spots, targets = LAYOUTS[layout](side)
    workspace = [[0.0, 0.0], [side, 0.0], [side, side], [0.0, side]]
    world_map = rasterise_obstacles(workspace=workspace, obstacles=walls_poly, resolution=0.05)
    spots_a = np.array(spots)
    spots_a = spots_a[world_map.clearance_at(spots_a) >= 0.3]      # clear of the walls (margin 0.15 and more)
    rng = np.random.default_rng(n)
    pos = [list(map(float, spots_a[i])) for i in rng.choice(len(spots_a), size=min(n, len(spots_a)), replace=False)]
    data = {
        "name": f"bench_map_{layout}_{n}_{cells}", "workspace": workspace,
        "targets": [[list(p) for p in t] for t in targets],
        "agents": {"positions": pos, "sensor_radius": 1.0, "max_speed": 0.5},
        "controller": {"d_min": 0.5}, "obstacles": [[list(p) for p in s] for s in walls_poly],
    }
    sc = scenario_from_mapping(data)
    t_build = time.perf_counter()
    ctl = CoverageController(sc.controller, walls=Walls(world_map, sc.map_settings))
    t_build = time.perf_counter() - t_build
    base = CoverageController(sc.controller, walls=Walls(world_map, sc.map_settings, incremental=False))
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions),
                  sensor_radius=sc.agents.sensor_radius, max_speed=sc.agents.max_speed, walls=world_map)
    dt = sc.controller.period
    ours_t: list[float] = []
    base_t: list[float] = []
    ours_c: list[float] = []                 # CPU time of the thread: less of the other processes' load in it
    base_c: list[float] = []
    part_t: list[float] = []
    stages: list[dict[str, float]] = []
    identical = True
    geo = base._geo_fine
    for k in range(steps):
        reports = list(world.sense())
        p = world.positions.copy()
        out = {}
        for who in ((ctl, base) if k % 2 == 0 else (base, ctl)):
            t0, c0 = time.perf_counter(), time.thread_time()
            u, _ = who.step(p, reports, k * dt)
            (ours_t if who is ctl else base_t).append(time.perf_counter() - t0)
            (ours_c if who is ctl else base_c).append(time.thread_time() - c0)
            out[id(who)] = u
        stages.append(dict(ctl.timings))
        identical &= bool(np.array_equal(out[id(ctl)], out[id(base)]))
        t0 = time.perf_counter()
        geo.cells(p)
        part_t.append(time.perf_counter() - t0)
        world.step(out[id(ctl)], dt)
    ours = _stats(ours_t)
    baseline = _stats(base_t)
    return {"layout": layout, "agents": len(pos), "cells": int(ctl.fine.shape[0] * ctl.fine.shape[1]),
            "passable": ctl._geo_fine.n_passable, "steps": steps, "build_ms": round(t_build * 1e3, 1),
            "step_ms_median": ours[0], "step_ms_p95": ours[1],
            "baseline_step_ms_median": baseline[0], "baseline_step_ms_p95": baseline[1],
            "speedup_median": round(baseline[0] / max(ours[0], 1e-9), 2),
            "step_cpu_ms_median": _stats(ours_c)[0], "baseline_step_cpu_ms_median": _stats(base_c)[0],
            "identical": identical, "partition_full_ms_median": _stats(part_t)[0],
            "sensing_at_end": int(world.sensing().sum()),
            **{f"{key}_ms_median": round(float(np.median([st.get(key, 0.0) for st in stages])) * 1e3, 2)
               for key in stages[-1]}}
