"""Random map scenarios for ``covctl campaign --scenarios N --maps M``: rooms, doors and scattered obstacles.

:func:`random_map_scenario` draws, from one seed alone, a rectangular building cut into a grid of rooms
(2 to 3 across, 1 to 3 down) by walls 0.2 m thick; the walls between neighbouring rooms carry doors, at
least along a random spanning tree of the rooms (so every room can be reached) and in a third of the
other walls (loops), each door at least ``2 d_min`` wide and wide enough for two robots to pass in it
(``d_min + 2 obstacle_margin + 0.1``); scattered obstacles (boxes and pillars, 0 to 3 a room) away from
the doors; the agents start together in one room, in a tight grid; the targets lie in other rooms, each
in its own.  A draw is kept only when the scenario's own checks (:func:`~.map_scenario.scenario_walls`)
pass: every agent starts in free space at least ``obstacle_margin`` from a wall, every target can be
reached; otherwise the seed draws again.

:func:`judge_map_run` adds what a map run must show to :func:`~.scenario_fuzz.judge_run`'s verdict:
the least clearance of the agents' sampled positions to the obstacles (measured on the scenario's map,
independently of the simulator's own monitor) and the samples nearer a wall than a robot's body (wall
collisions).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import yaml

from ..core.config import scenario_from_mapping
from ..core.errors import ScenarioError
from ..core.world_map import MapSettings
from .map_scenario import scenario_walls

__all__ = ["WALL", "door_width", "judge_map_run", "random_map_scenario"]

#: wall thickness (m)
WALL = 0.2
#: how many draws a seed gets
_ATTEMPTS = 100
#: a robot's body is ``obstacle_margin`` less this guard (as the simulator's WallMonitor counts collisions)
BODY_GUARD = 0.05


def door_width(d_min: float, obstacle_margin: float) -> float:
    """The narrowest door drawn (m): ``2 d_min`` (issue 25), and room for two robots to pass in it.

    Two robots side by side in a door keep ``d_min`` apart and ``obstacle_margin`` from each jamb:
    ``d_min + 2 obstacle_margin``, plus 0.1 m so that the free path's band (a cell more than the margin)
    still leaves them room.
    """
    return max(2.0 * d_min, d_min + 2.0 * obstacle_margin + 0.1)


def _box(x0: float, y0: float, x1: float, y1: float) -> list[list[float]]:
    """A rectangle's corners, counter-clockwise, as plain floats (mm)."""
    a, b, c, d = (round(float(v), 3) for v in (x0, y0, x1, y1))
    return [[a, b], [c, b], [c, d], [a, d]]


def _wall_with_doors(rng: np.random.Generator, *, vertical: bool, at: float, lo: float, hi: float, doors: int,
                     width: float) -> tuple[list[list[list[float]]], list[tuple[float, float]]]:
    """A wall from ``lo`` to ``hi`` along one axis at ``at`` (its centre line), with ``doors`` openings.

    Returns the wall pieces (polygons) and the doors' centres.
    """
    span = hi - lo
    cuts: list[float] = []
    for _ in range(doors):
        for _ in range(20):
            c = float(rng.uniform(lo + 0.4 + width / 2, hi - 0.4 - width / 2)) if span > width + 0.8 else (lo + hi) / 2
            if all(abs(c - o) > width + 0.6 for o in cuts):
                cuts.append(c)
                break
    cuts.sort()
    pieces, centres = [], []
    start = lo
    for c in cuts:
        if c - width / 2 > start + 1e-9:
            pieces.append((start, c - width / 2))
        start = c + width / 2
        centres.append((at, c) if vertical else (c, at))
    if hi > start + 1e-9:
        pieces.append((start, hi))
    h = WALL / 2
    polys = [_box(at - h, a, at + h, b) if vertical else _box(a, at - h, b, at + h) for a, b in pieces]
    return polys, centres


def _draw(rng: np.random.Generator, seed: int, duration: float | None) -> tuple[dict[str, Any], dict[str, Any]]:
    margin = MapSettings().obstacle_margin
    d_min = float(np.round(rng.uniform(0.35, 0.6), 3))
    radius = float(np.round(rng.uniform(0.8, 1.3), 3))
    speed = float(np.round(rng.uniform(0.4, 0.6), 3))
    cols, rows = int(rng.integers(2, 4)), int(rng.integers(1, 4))
    room_w, room_h = rng.uniform(3.0, 4.5, cols), rng.uniform(3.0, 4.5, rows)
    xs = np.concatenate([[0.0], np.cumsum(room_w)])
    ys = np.concatenate([[0.0], np.cumsum(room_h)])
    width, height = float(xs[-1]), float(ys[-1])
    door = door_width(d_min, margin)
    # the walls between neighbouring rooms: a spanning tree of them has doors (every room reachable), a third of
    # the others too (loops)
    edges = [((i, j), (i + 1, j)) for i in range(cols - 1) for j in range(rows)]
    edges += [((i, j), (i, j + 1)) for i in range(cols) for j in range(rows - 1)]
    order = rng.permutation(len(edges))
    parent = {(i, j): (i, j) for i in range(cols) for j in range(rows)}

    def root(a: tuple[int, int]) -> tuple[int, int]:
        while parent[a] != a:
            a = parent[a]
        return a

    with_door = np.zeros(len(edges), dtype=bool)
    for e in order:
        a, b = edges[e]
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[ra] = rb
            with_door[e] = True
        elif rng.random() < 1 / 3:
            with_door[e] = True
    obstacles: list[list[list[float]]] = []
    doors: list[tuple[float, float]] = []
    door_list: list[list[float]] = []          # x, y, width, 1 in a vertical wall (else 0)
    for (a, b), has in zip(edges, with_door):
        (i, j), (k, _) = a, b
        vertical = k != i                      # rooms side by side: a vertical wall between them
        if vertical:
            at, lo, hi = float(xs[i + 1]), float(ys[j]), float(ys[j + 1])
        else:
            at, lo, hi = float(ys[j + 1]), float(xs[i]), float(xs[i + 1])
        n_doors = (1 + int(rng.random() < 0.25)) if has else 0
        w = float(np.round(door * rng.uniform(1.0, 1.25), 3))
        polys, centres = _wall_with_doors(rng, vertical=vertical, at=at, lo=lo, hi=hi, doors=n_doors, width=w)
        obstacles += polys
        doors += centres
        door_list += [[round(x, 3), round(y, 3), w, float(vertical)] for x, y in centres]
    # scattered obstacles: boxes and pillars inside the rooms, away from the doors and the walls
    door_pts = shapely.points(np.asarray(doors)) if doors else None
    for i in range(cols):
        for j in range(rows):
            for _ in range(int(rng.integers(0, 4))):
                sx, sy = (rng.uniform(0.3, 1.2, 2) if rng.random() < 0.6 else np.full(2, rng.uniform(0.2, 0.4)))
                cx = rng.uniform(xs[i] + WALL / 2 + 0.6 + sx / 2, xs[i + 1] - WALL / 2 - 0.6 - sx / 2)
                cy = rng.uniform(ys[j] + WALL / 2 + 0.6 + sy / 2, ys[j + 1] - WALL / 2 - 0.6 - sy / 2)
                poly = _box(cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2)
                if door_pts is not None and np.min(shapely.distance(shapely.Polygon(poly), door_pts)) < 1.2:
                    continue
                obstacles.append(poly)
    solid = shapely.union_all([shapely.Polygon(o) for o in obstacles]) if obstacles else shapely.Polygon()
    # the agents: together in one room, a grid 1.1 to 1.5 d_min apart about a free point of it
    rooms = [(i, j) for i in range(cols) for j in range(rows)]
    start = rooms[int(rng.integers(len(rooms)))]
    n = int(rng.integers(3, 11))
    gap = d_min * rng.uniform(1.1, 1.5)
    side = int(math.ceil(math.sqrt(n)))
    gi, gj = np.meshgrid(np.arange(side), np.arange(side))
    grid = np.column_stack([gi.ravel(), gj.ravel()])[:n] * gap
    grid = grid - grid.mean(axis=0)
    (si, sj) = start
    inner = shapely.box(xs[si] + WALL / 2, ys[sj] + WALL / 2, xs[si + 1] - WALL / 2, ys[sj + 1] - WALL / 2)
    keep_off = inner.buffer(-(margin + 0.05)).difference(solid.buffer(margin + 0.05))
    pos = np.zeros((0, 2))
    for _ in range(20):
        centre = rng.uniform([xs[si], ys[sj]], [xs[si + 1], ys[sj + 1]])
        cand = np.round(grid + centre, 3)
        ok = shapely.contains(keep_off, shapely.points(cand))
        if ok.sum() > len(pos):
            pos = cand[ok]
        if len(pos) == n:
            break
    if len(pos) < 2:
        raise ScenarioError("agents.positions", "no room for the agents")
    # the targets: in other rooms, each in its own, clear of the obstacles
    others = [r for r in rooms if r != start]
    k = int(rng.integers(1, min(3, len(others)) + 1))
    targets = []
    target_rooms = []
    for r in rng.permutation(len(others))[:k]:
        i, j = others[int(r)]
        for _ in range(30):
            tw, th = rng.uniform(0.8, 1.8, 2)
            x0 = rng.uniform(xs[i] + WALL / 2 + 0.1, xs[i + 1] - WALL / 2 - 0.1 - tw)
            y0 = rng.uniform(ys[j] + WALL / 2 + 0.1, ys[j + 1] - WALL / 2 - 0.1 - th)
            t = _box(x0, y0, x0 + tw, y0 + th)
            if not shapely.Polygon(t).intersects(solid.buffer(0.05)):
                targets.append(t)
                target_rooms.append(rooms.index((i, j)))
                break
    if not targets:
        raise ScenarioError("targets", "no room for a target")
    if duration is None:
        # about two crossings of the building at full speed, and the exploration of its rooms
        dur = float(np.clip(np.round(2.5 * (width + height) / speed), 60.0, 180.0))
    else:
        dur = float(duration)
    data = {
        "name": f"map_fuzz_{seed}",
        "description": f"covctl campaign --maps: seed {seed}, {cols} x {rows} rooms, {len(doors)} doors",
        "workspace": _box(0.0, 0.0, width, height),
        "obstacles": obstacles,
        "targets": targets,
        "agents": {"positions": pos.tolist(), "sensor_radius": radius, "max_speed": speed},
        "controller": {"d_min": d_min},
        "map": {"obstacle_margin": margin},
        "simulation": {"duration": dur, "seed": int(seed) % (2**31),
                       "snapshot_times": [0.0, round(dur / 3, 2), round(2 * dur / 3, 2), dur]},
    }
    info = {"workspace": f"rooms{cols}x{rows}", "convex": True, "layout": "room", "agents": len(pos),
            "targets": ["room"] * len(targets), "d_min_m": d_min, "duration_s": dur, "doors": len(doors),
            "door_m": round(door, 3), "obstacles": len(obstacles), "door_list": door_list,
            "rooms": [_box(xs[i], ys[j], xs[i + 1], ys[j + 1]) for i, j in rooms],
            "start_room": rooms.index(start), "target_rooms": target_rooms}
    return data, info


def random_map_scenario(seed: int, *, duration: float | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """The map scenario of one seed: ``(mapping, description)``; the same for the same seed, always valid.

    Valid: :func:`~coverage_controller.core.config.scenario_from_mapping` accepts it and
    :func:`~.map_scenario.scenario_walls` finds every agent's start free and clear of the walls and every
    target reachable.

    Parameters
    ----------
    seed : int
    duration : float, optional
        Simulated seconds (default 2.5 times the building's width plus height over the drawn speed, within
        60 to 180 s).

    Returns
    -------
    mapping : dict
        What a scenario YAML holds (with ``obstacles``).
    description : dict
        As :func:`~.scenario_fuzz.random_scenario`'s (``workspace`` is ``rooms<cols>x<rows>``), and
        ``doors`` (how many), ``door_m`` (the narrowest door width that may be drawn), ``obstacles`` (how
        many polygons), ``door_list`` (``[x, y, width, vertical]`` per door: its centre, its width, 1.0 in a
        wall along y), ``rooms`` (each room's corners, wall centre lines), ``start_room`` and
        ``target_rooms`` (indices into ``rooms``).
    """
    rng = np.random.default_rng([seed, 25])
    last = ""
    for _ in range(_ATTEMPTS):
        try:
            data, info = _draw(rng, seed, duration)
            scenario_walls(scenario_from_mapping(data))
            return data, info
        except ScenarioError as exc:      # a draw that does not fit (no room, a target no one reaches): again
            last = str(exc)
    raise RuntimeError(f"seed {seed}: no valid map scenario in {_ATTEMPTS} draws (last: {last})")


def judge_map_run(out: Path, scenario_file: Path) -> dict[str, Any]:
    """What a map run's ``run.npz`` shows about the walls, on the scenario's own map.

    Parameters
    ----------
    out : pathlib.Path
        The directory ``simulate --out`` wrote.
    scenario_file : pathlib.Path
        The run's ``scenario.yaml``.

    Returns
    -------
    dict
        ``min_wall_clearance_m`` (least exact distance of an agent's sampled position to an obstacle),
        ``wall_clearance_violations`` (samples nearer than ``obstacle_margin``, less 1e-6 m),
        ``wall_collisions`` (samples nearer than a robot's body, ``obstacle_margin`` less 5 cm);
        None where run.npz is missing.
    """
    res: dict[str, Any] = {"min_wall_clearance_m": None, "wall_clearance_violations": None, "wall_collisions": None}
    run_file = out / "run.npz"
    if not run_file.is_file():
        return res
    sc = scenario_from_mapping(yaml.safe_load(scenario_file.read_text(encoding="utf-8")))
    walls = scenario_walls(sc)
    assert walls is not None
    with np.load(run_file) as z:
        positions = np.asarray(z["positions"], dtype=float).reshape(-1, 2)
    clear = walls.world.clearance_at(positions)
    margin = sc.map_settings.obstacle_margin
    res.update(min_wall_clearance_m=float(clear.min()) if len(clear) else None,
               wall_clearance_violations=int(np.count_nonzero(clear < margin - 1e-6)),
               wall_collisions=int(np.count_nonzero(clear < max(margin - BODY_GUARD, 0.0))))
    return res
