"""Random scenarios nobody tuned for (``covctl campaign --scenarios N``): drawing them, and judging a run.

:func:`random_scenario` draws, from one seed alone, a workspace (rectangles, convex hulls, triangles,
and non-convex ones: L, U, T, cross, star-shaped, combs, notched, corridors), targets (squares, L
shapes, triangles, thin slivers, discs; some touching the workspace boundary, from inside or
sticking out, some touching or overlapping each other) and a start layout (grids, also exactly
axis-aligned, lines, circles, tight hexagonal clusters, random), with a random ``d_min``, sensor
radius and speed, as the plain mapping a scenario YAML holds.  The user's commands run it
(:mod:`coverage_controller.cli.scenario_campaign`); :func:`judge_run` reads what ``covctl
simulate`` wrote: the figures, ``d_min`` violations, samples outside the workspace, agents not
sensing at the end.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely import affinity

from ..core.config import ccw, scenario_from_mapping
from ..core.errors import ScenarioError
from ..core.workspace import Workspace, is_convex

__all__ = ["FIGURES", "LAYOUTS", "TARGET_KINDS", "WORKSPACE_KINDS", "judge_run", "random_scenario", "scenario_seed"]

WORKSPACE_KINDS = ("rectangle", "convex", "triangle", "hexagon", "L", "U", "T", "cross", "star", "comb", "notched",
                   "corridor")
TARGET_KINDS = ("square", "L", "triangle", "sliver", "disc")
LAYOUTS = ("grid", "line", "circle", "cluster", "random")
#: the figures ``covctl simulate`` writes
FIGURES = ("snapshots.png", "min_distance.png", "trajectories.png")
#: how many draws a seed gets before it is given up (never reached in 10^4 seeds)
_ATTEMPTS = 200
#: bounds of a drawn duration (s): about the time to cross the workspace once at the drawn speed
MIN_DURATION_S, MAX_DURATION_S = 10.0, 40.0


def scenario_seed(campaign_seed: int, index: int) -> int:
    """The seed of run ``index`` of a campaign (each run replays from its own seed alone)."""
    return int(campaign_seed) * 1_000_003 + int(index)


# ---------------------------------------------------------------------------------------------- workspaces


def _box(w: float, h: float) -> list[tuple[float, float]]:
    return [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]


def _workspace(rng: np.random.Generator, kind: str) -> np.ndarray:
    s = float(rng.uniform(6.0, 14.0))
    w, h = s * rng.uniform(0.7, 1.3), s * rng.uniform(0.7, 1.3)
    if kind == "rectangle":
        pts: Any = _box(w, h)
    elif kind == "convex":
        hull = shapely.MultiPoint(rng.uniform(0, 1, (int(rng.integers(5, 14)), 2)) * (w, h)).convex_hull
        pts = np.asarray(hull.exterior.coords)[:-1] if isinstance(hull, shapely.Polygon) else _box(w, h)
    elif kind == "triangle":
        pts = [(0.0, 0.0), (w, 0.0), (rng.uniform(0.2, 0.8) * w, h)]
    elif kind == "hexagon":
        ang = np.arange(6) * math.pi / 3 + rng.uniform(0, math.pi / 3)
        pts = np.column_stack([s / 2 * np.cos(ang), s / 2 * np.sin(ang)]) + s / 2
    elif kind == "L":
        a, b = rng.uniform(0.35, 0.7) * w, rng.uniform(0.35, 0.7) * h
        pts = [(0, 0), (w, 0), (w, b), (a, b), (a, h), (0, h)]
    elif kind == "U":
        a = rng.uniform(0.25, 0.4) * w
        gap = rng.uniform(0.1, 0.4) * w
        b = rng.uniform(0.2, 0.5) * h
        pts = [(0, 0), (w, 0), (w, h), (a + gap, h), (a + gap, b), (a, b), (a, h), (0, h)]
    elif kind == "T":
        a, b = rng.uniform(0.25, 0.45) * w, rng.uniform(0.3, 0.7) * h
        pts = [(a, 0), (w - a, 0), (w - a, b), (w, b), (w, h), (0, h), (0, b), (a, b)]
    elif kind == "cross":
        a, b = rng.uniform(0.25, 0.4) * w, rng.uniform(0.25, 0.4) * h
        pts = [(a, 0), (w - a, 0), (w - a, b), (w, b), (w, h - b), (w - a, h - b), (w - a, h), (a, h), (a, h - b),
               (0, h - b), (0, b), (a, b)]
    elif kind == "star":
        k = int(rng.integers(5, 13))
        ang = 2 * math.pi * (np.arange(k) + rng.uniform(0, 0.8, k)) / k
        rad = rng.uniform(0.3, 1.0, k) * s / 2
        pts = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)]) + s / 2
    elif kind == "comb":
        teeth = int(rng.integers(2, 5))
        tw = w / (2 * teeth - 1)
        base = rng.uniform(0.25, 0.5) * h
        pts = [(0.0, 0.0), (w, 0.0)]
        for i in range(teeth):
            right = w - 2 * i * tw
            pts += [(right, h), (right - tw, h)]
            if i < teeth - 1:
                pts += [(right - tw, base), (right - 2 * tw, base)]
    elif kind == "notched":
        # a rectangle with a narrow V-notch cut into it from one side: a sharp reflex vertex deep inside
        depth, half = rng.uniform(0.3, 0.7) * h, rng.uniform(0.02, 0.15) * w
        x = rng.uniform(0.3, 0.7) * w
        pts = [(0, 0), (w, 0), (w, h), (x + half, h), (x, h - depth), (x - half, h), (0, h)]
    else:                   # corridor: a zig-zag band 1.5 to 4 m wide
        wid = rng.uniform(1.5, 4.0)
        line = shapely.LineString(np.cumsum(rng.uniform([2.0, -3.0], [5.0, 3.0], (int(rng.integers(3, 5)), 2)),
                                            axis=0))
        poly = line.buffer(wid / 2, cap_style="flat", join_style="mitre", mitre_limit=2.0)
        pts = np.asarray(shapely.simplify(poly, 1e-3).exterior.coords)[:-1]
    return np.round(np.asarray(pts, dtype=float), 4)


# ---------------------------------------------------------------------------------------------- targets


def _points_inside(rng: np.random.Generator, ws: Workspace, k: int, *, clearance: float = 0.0) -> np.ndarray:
    """Up to ``k`` uniform points inside the workspace, at least ``clearance`` from its boundary."""
    lo, hi = ws.vertices.min(axis=0), ws.vertices.max(axis=0)
    cand = rng.uniform(lo, hi, (max(64, 8 * k), 2))
    ok = ws.contains(cand)
    if clearance > 0:
        ok &= ws.segment_distances(cand)[0].min(axis=1) >= clearance
    return cand[ok][:k]


def _target_shape(rng: np.random.Generator, kind: str) -> shapely.Polygon:
    """A target of ``kind`` centred at the origin, randomly rotated."""
    size = float(rng.uniform(0.8, 3.0))
    if kind == "square":
        geom = shapely.box(-size / 2, -size / 2, size / 2, size / 2)
    elif kind == "L":
        b = size * rng.uniform(0.3, 0.5)
        geom = shapely.Polygon(np.array([(0, 0), (size, 0), (size, b), (b, b), (b, size), (0, size)]) - size / 2)
    elif kind == "triangle":
        geom = shapely.Polygon(rng.uniform(-size / 2, size / 2, (3, 2)))
        if geom.area < 0.1 * size * size:
            geom = shapely.Polygon([(-size / 2, -size / 3), (size / 2, -size / 3), (0, size / 2)])
    elif kind == "sliver":
        wid = float(rng.uniform(0.06, 0.3))
        geom = shapely.box(-size, -wid / 2, size, wid / 2)
    else:
        geom = shapely.Point(0, 0).buffer(size / 2, quad_segs=int(rng.integers(2, 9)))
    t = float(rng.uniform(0, math.pi))
    c, s = math.cos(t), math.sin(t)
    return affinity.affine_transform(geom, [c, -s, s, c, 0.0, 0.0])


def _largest(geom: shapely.Geometry) -> shapely.Polygon | None:
    parts = [g for g in shapely.get_parts(geom) if isinstance(g, shapely.Polygon) and g.area > 0]
    return max(parts, key=lambda g: g.area) if parts else None


def _targets(rng: np.random.Generator, ws: Workspace) -> tuple[list[np.ndarray], list[str]]:
    out: list[np.ndarray] = []
    kinds: list[str] = []
    for _ in range(int(rng.integers(1, 6))):
        kind = str(rng.choice(TARGET_KINDS))
        shape = _target_shape(rng, kind)
        how = str(rng.choice(["inside", "inside", "boundary", "sticking_out", "touching"]))
        if how == "touching" and out:
            # against the previous target: moved along a random direction until the two just touch (or overlap)
            prev = shapely.Polygon(out[-1])
            d = rng.normal(size=2)
            d /= np.linalg.norm(d)
            c = np.asarray(prev.centroid.coords[0])
            lo, hi = 0.0, 10.0
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if shapely.intersects(affinity.translate(shape, *(c + mid * d)), prev):
                    lo = mid
                else:
                    hi = mid
            geom = affinity.translate(shape, *(c + lo * d))
        elif how in ("boundary", "sticking_out"):
            # a point inside the target put on a random point of the boundary: partly outside, or clipped to
            # touch the boundary from inside
            at = shapely.line_interpolate_point(ws.polygon.exterior, float(rng.uniform(0, 1)), normalized=True)
            inner = shapely.point_on_surface(shape)
            geom = affinity.translate(shape, at.x - inner.x, at.y - inner.y)
            if how == "boundary":
                geom = _largest(shapely.intersection(geom, ws.polygon))
        else:
            p = _points_inside(rng, ws, 1)
            if len(p) == 0:
                continue
            geom = affinity.translate(shape, *p[0])
            how = "inside"
        if geom is None or geom.is_empty or not geom.intersects(ws.polygon):
            continue
        pts = np.round(np.asarray(shapely.get_exterior_ring(geom).coords)[:-1], 4)
        if len(pts) >= 3 and shapely.Polygon(pts).is_valid and shapely.Polygon(pts).area > 1e-4:
            out.append(pts)
            kinds.append(f"{kind}:{how}" if how != "inside" else kind)
    return out, kinds


# ---------------------------------------------------------------------------------------------- layouts


def _layout(rng: np.random.Generator, kind: str, n: int, d_min: float) -> np.ndarray:
    """``n`` points at least ``d_min`` apart (before placement), about the origin."""
    if kind == "grid":
        a = d_min * rng.uniform(1.01, 2.5)
        cols = int(math.ceil(math.sqrt(n)))
        i, j = np.meshgrid(np.arange(cols), np.arange(cols))
        pts = np.column_stack([i.ravel(), j.ravel()])[:n] * a
    elif kind == "line":
        pts = np.column_stack([np.arange(n) * d_min * rng.uniform(1.01, 2.0), np.zeros(n)])
    elif kind == "circle":
        chord = d_min * rng.uniform(1.01, 2.0)
        r = chord / (2 * math.sin(math.pi / max(n, 2)))
        ang = 2 * math.pi * np.arange(n) / n
        pts = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
    elif kind == "cluster":            # hexagonal packing, barely apart
        a = d_min * rng.uniform(1.01, 1.1)
        cols = int(math.ceil(math.sqrt(n)))
        i, j = np.meshgrid(np.arange(cols), np.arange(cols))
        pts = np.column_stack([(i + 0.5 * (j % 2)).ravel() * a, j.ravel() * a * math.sqrt(3) / 2])[:n]
    else:                              # random in a square of room for all of them
        side = d_min * math.sqrt(n) * rng.uniform(1.5, 4.0)
        pts = np.zeros((0, 2))
        for _ in range(50):
            cand = rng.uniform(0, side, (4 * n, 2))
            for q in cand:
                if len(pts) == n:
                    break
                if len(pts) == 0 or np.min(np.linalg.norm(pts - q, axis=1)) >= 1.01 * d_min:
                    pts = np.vstack([pts, q])
            if len(pts) == n:
                break
    pts = pts - pts.mean(axis=0)
    if kind != "grid" or rng.random() < 0.5:        # half the grids exactly axis-aligned: cocircular sites
        t = float(rng.uniform(0, math.pi))
        rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        pts = pts @ rot.T
    return pts


def _place(rng: np.random.Generator, ws: Workspace, pts: np.ndarray, d_min: float) -> np.ndarray:
    """The layout moved to a random point inside the workspace; the agents that would start outside (or within
    2 cm of the boundary) are left out, from the best of a few placements."""
    best = np.zeros((0, 2))
    for centre in _points_inside(rng, ws, 8):
        p = np.round(pts + centre, 4)
        keep = ws.contains(p) & (ws.segment_distances(p)[0].min(axis=1) >= 0.02)
        if keep.sum() > len(best):
            best = p[keep]
        if len(best) == len(pts):
            break
    return best


# ---------------------------------------------------------------------------------------------- scenarios


def _draw(rng: np.random.Generator, seed: int, duration: float | None) -> tuple[dict[str, Any], dict[str, Any]]:
    wkind = str(rng.choice(WORKSPACE_KINDS))
    verts = _workspace(rng, wkind)
    poly = shapely.Polygon(verts)
    if not (poly.is_valid and poly.area > 4.0):
        raise ScenarioError("workspace", "drawn polygon unusable")
    ws = Workspace(ccw(verts))
    targets, tkinds = _targets(rng, ws)
    d_min = float(np.round(rng.uniform(0.3, 0.8), 3))
    layout = str(rng.choice(LAYOUTS))
    n = int(rng.integers(2, 31))
    pos = _place(rng, ws, _layout(rng, layout, n, d_min), d_min)
    if len(pos) < 2:
        raise ScenarioError("agents.positions", "no room for the layout")
    rate = 20.0 if rng.random() < 0.8 else 10.0
    radius = float(np.round(rng.uniform(0.6, 1.5), 3))
    speed = float(np.round(rng.uniform(0.3, 0.8), 3))
    if duration is None:
        # about the time to cross the workspace once at full speed: room to find what there is to find
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        span = float(np.linalg.norm(hi - lo))
        dur = float(np.clip(np.round(span / speed * rng.uniform(0.8, 1.2)), MIN_DURATION_S, MAX_DURATION_S))
    else:
        dur = float(duration)
    data = {
        "name": f"fuzz_{seed}",
        "description": f"covctl campaign --scenarios: seed {seed}, {wkind} workspace, {layout} layout",
        "workspace": verts.tolist(),
        "targets": [t.tolist() for t in targets],
        "agents": {"positions": pos.tolist(), "sensor_radius": radius, "max_speed": speed},
        "controller": {"d_min": d_min, "rate_hz": rate},
        "simulation": {"dt": 1.0 / rate, "duration": dur, "seed": int(seed) % (2**31),
                       "snapshot_times": [0.0, round(dur / 3, 2), round(2 * dur / 3, 2), dur]},
    }
    info = {"workspace": wkind, "convex": is_convex(poly), "layout": layout, "agents": len(pos),
            "targets": tkinds, "d_min_m": d_min, "duration_s": dur}
    return data, info


def random_scenario(seed: int, *, duration: float | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """The scenario of one seed: ``(mapping, description)``; the same for the same seed, always valid.

    Parameters
    ----------
    seed : int
    duration : float, optional
        Simulated seconds (default: the time to cross the workspace's bounding box diagonal at the drawn
        speed, times 0.8 to 1.2, within :data:`MIN_DURATION_S` to :data:`MAX_DURATION_S`).

    Returns
    -------
    mapping : dict
        What a scenario YAML holds (accepted by :func:`~coverage_controller.core.config.scenario_from_mapping`).
    description : dict
        ``workspace`` (kind), ``convex``, ``layout``, ``agents``, ``targets`` (kinds, with how they are
        placed), ``d_min_m``, ``duration_s``.
    """
    rng = np.random.default_rng(seed)
    last = ""
    for _ in range(_ATTEMPTS):
        try:
            data, info = _draw(rng, seed, duration)
            scenario_from_mapping(data)
            return data, info
        except ScenarioError as exc:      # a draw that does not fit (no room, a degenerate target): draw again
            last = str(exc)
    raise RuntimeError(f"seed {seed}: no valid scenario in {_ATTEMPTS} draws (last: {last})")


# ---------------------------------------------------------------------------------------------- judging a run


def judge_run(out: Path, workspace: np.ndarray) -> dict[str, Any]:
    """What a ``covctl simulate`` output directory shows.

    Parameters
    ----------
    out : pathlib.Path
        The directory ``simulate --out`` wrote.
    workspace : (V, 2) float

    Returns
    -------
    dict
        ``figures`` (those of :data:`FIGURES` written, as PNG), ``metrics`` (bool: metrics.json and
        run.npz there), ``d_min_violations`` (steps below ``d_min``), ``min_margin_m`` (smallest
        distance less ``d_min``), ``outside_workspace`` (agent samples not strictly inside),
        ``min_boundary_m`` (smallest distance of a sample to the boundary), ``agents``,
        ``sensing_at_end``.  Missing files leave their entries None.
    """
    figures = [name for name in FIGURES
               if (out / name).is_file() and (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"]
    res: dict[str, Any] = {"figures": len(figures), "metrics": False, "d_min_violations": None,
                           "min_margin_m": None, "outside_workspace": None, "min_boundary_m": None,
                           "agents": None, "sensing_at_end": None}
    metrics_file, run_file = out / "metrics.json", out / "run.npz"
    if not (metrics_file.is_file() and run_file.is_file()):
        return res
    metrics = json.loads(metrics_file.read_text())
    with np.load(run_file) as z:
        positions = np.asarray(z["positions"], dtype=float).reshape(-1, 2)
    ws = Workspace(ccw(workspace))
    md = metrics.get("min_pairwise_distance_m")
    res.update(metrics=True, d_min_violations=int(metrics["d_min_violations"]),
               min_margin_m=None if md is None else float(md) - float(metrics["d_min_m"]),
               outside_workspace=int(np.count_nonzero(~ws.contains(positions))),
               min_boundary_m=float(ws.segment_distances(positions)[0].min()) if len(positions) else None,
               agents=int(metrics["agents"]), sensing_at_end=int(metrics["sensing_at_end"]))
    return res
