"""The obstacle barrier (core/obstacle_barrier.py): known answers and the property.

The property, as for the workspace barrier (test_workspace_barrier.py): on random maps (rooms with doors,
rows of shelves, scattered blocks, at random resolutions), random robots under random commands (up to 40
times the speed limit, every third step straight at the nearest obstacle) never enter an obstacle, neither
at the sampled positions nor along the straight steps between them, and never come nearer to one than
``obstacle_margin`` (beyond the solver's tolerance).  With the barrier off, the same scenes fail.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from coverage_controller.core.cbf import CBFFilter
from coverage_controller.core.config import CBFConfig, ccw
from coverage_controller.core.dynamics import Dynamics, Plant, speed_now
from coverage_controller.core.obstacle_barrier import ObstacleBarrier
from coverage_controller.core.world_map import WorldMap

T = 0.05


def _world(solid: np.ndarray, h: float) -> WorldMap:
    ny, nx = solid.shape
    return WorldMap.from_occupancy(np.where(solid, 100, 0).astype(np.int8), width=nx, height=ny,
                                   resolution=h, origin=(-1.0, 0.5))


def make(world: WorldMap, n: int, *, margin: float, d_min: float = 0.5, gamma: float = 5.0, vmax: float = 0.5,
         barrier: bool = True, **cbf: object) -> CBFFilter:
    return CBFFilter(n_agents=n, d_min=d_min, gamma=gamma, max_speed=vmax, period=T,
                     workspace=ccw(world.rectangle.tolist()), settings=CBFConfig(time_limit_fraction=0.0, **cbf),
                     obstacles=ObstacleBarrier(world, margin=margin) if barrier else None)


def _rooms(rng: np.random.Generator, ny: int, nx: int) -> np.ndarray:
    solid = np.zeros((ny, nx), dtype=bool)
    for x in rng.choice(np.arange(4, nx - 4), size=int(rng.integers(1, 4)), replace=False):
        solid[:, x] = True
        door = int(rng.integers(0, ny - 5))
        solid[door: door + 5, x] = False
    y = int(rng.integers(4, ny - 4))
    solid[y, :] = True
    for door in rng.choice(np.arange(0, nx - 5), size=3):
        solid[y, door: door + 5] = False
    return solid


def _shelves(rng: np.random.Generator, ny: int, nx: int) -> np.ndarray:
    solid = np.zeros((ny, nx), dtype=bool)
    width = int(rng.integers(1, 4))
    for y in range(3, ny - 3, width + int(rng.integers(3, 6))):
        solid[y: y + width, 3: nx - 3] = True
        gap = int(rng.integers(3, nx - 8))
        solid[y: y + width, gap: gap + 4] = False
    return solid


def _blocks(rng: np.random.Generator, ny: int, nx: int) -> np.ndarray:
    solid = rng.random((ny, nx)) < 0.08
    for _ in range(int(rng.integers(2, 8))):
        y, x = rng.integers(0, ny - 3), rng.integers(0, nx - 3)
        solid[y: y + int(rng.integers(1, 5)), x: x + int(rng.integers(1, 5))] = True
    return solid


def _scene_map(kind: str, rng: np.random.Generator) -> WorldMap:
    h = float(rng.choice([0.05, 0.1, 0.2]))
    ny, nx = int(rng.integers(16, 40)), int(rng.integers(16, 40))
    solid = {"rooms": _rooms, "shelves": _shelves, "blocks": _blocks}[kind](rng, ny, nx)
    if solid.all():
        solid[ny // 2, nx // 2] = False
    return _world(solid, h)


def _agents(rng: np.random.Generator, world: WorldMap, n: int, d_min: float, margin: float) -> np.ndarray:
    x0, y0, x1, y1 = world.bounds
    pts: list[np.ndarray] = []
    for _ in range(400):
        q = rng.uniform([x0, y0], [x1, y1])
        if _Clearance(world)(q[None])[0] < margin:
            continue
        if all(np.linalg.norm(q - r) >= d_min for r in pts):
            pts.append(q)
            if len(pts) == n:
                break
    return np.array(pts).reshape(-1, 2)


class _Clearance:
    """The exact distance from points to the solid squares and the map's outside, found independently of the
    barrier's boundary segments (a k-d tree of the solid cells' centres)."""

    def __init__(self, world: WorldMap) -> None:
        self.world = world
        iy, ix = np.nonzero(~world.free)
        self.lo = np.column_stack([world.origin[0] + ix * world.resolution, world.origin[1] + iy * world.resolution])
        self.tree = cKDTree(self.lo + 0.5 * world.resolution) if len(self.lo) else None

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        w, h = self.world, self.world.resolution
        x0, y0, x1, y1 = w.bounds
        out = np.minimum.reduce([pts[:, 0] - x0, x1 - pts[:, 0], pts[:, 1] - y0, y1 - pts[:, 1]])
        if self.tree is not None:
            for i, hits in enumerate(self.tree.query_ball_point(pts, out + h)):
                if hits:
                    lo = self.lo[hits]
                    dx = np.maximum(np.maximum(lo[:, 0] - pts[i, 0], pts[i, 0] - lo[:, 0] - h), 0.0)
                    dy = np.maximum(np.maximum(lo[:, 1] - pts[i, 1], pts[i, 1] - lo[:, 1] - h), 0.0)
                    out[i] = min(out[i], float(np.sqrt(dx * dx + dy * dy).min()))
        out[~w.is_free(pts)] = -1.0
        return out


def _aim_at_nearest_obstacle(b: ObstacleBarrier, p: np.ndarray, u_nom: np.ndarray, speed: float) -> None:
    """Point each robot's nominal command (in place) straight at its nearest obstacle point, at ``speed``."""
    agent, dist, near = b.distances(p, 10.0)
    for i in range(len(p)):
        mine = np.flatnonzero(agent == i)
        if len(mine):
            k = mine[np.argmin(dist[mine])]
            u_nom[i] = speed * (near[k] - p[i]) / max(dist[k], 1e-9)


def _run(world: WorldMap, p: np.ndarray, rng: np.random.Generator, *, margin: float, d_min: float, gamma_t: float,
         scale: float, sharing: str, barrier: bool, steps: int) -> float:
    """The least clearance (m) of any robot along any step; a robot in an obstacle counts as -1."""
    n = len(p)
    f = make(world, n, margin=margin, d_min=d_min, gamma=gamma_t / T, sharing=sharing, barrier=barrier)
    b = ObstacleBarrier(world, margin=margin)
    clearance = _Clearance(world)
    least = np.inf
    for step in range(steps):
        u_nom = rng.normal(0, scale, (n, 2))
        if step % 3 == 0:
            _aim_at_nearest_obstacle(b, p, u_nom, 40 * f.vmax)
        res = f.filter(p, u_nom)
        u = res.u if res.u is not None else np.zeros((n, 2))
        assert np.all(np.isfinite(u))
        assert np.all(np.linalg.norm(u, axis=1) <= f.vmax + 1e-9)
        nxt = p + T * u
        for s in np.linspace(0.0, 1.0, 6)[1:]:              # along the straight step, not only at its end
            least = min(least, float(clearance(p + s * (nxt - p)).min()))
        p = nxt
    return least


@st.composite
def scenes(draw: st.DrawFn) -> tuple[str, int, int, float, float, float, float, str]:
    kind = draw(st.sampled_from(["rooms", "shelves", "blocks"]))
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(1, 8))
    d_min = draw(st.floats(0.1, 0.4))
    margin = draw(st.floats(0.02, 0.3))
    gamma_t = draw(st.floats(0.05, 1.0))
    scale = draw(st.sampled_from([0.3, 2.0, 20.0]))
    sharing = draw(st.sampled_from(["split", "split", "joint"]))
    return kind, seed, n, d_min, margin, gamma_t, scale, sharing


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_no_robot_ever_enters_an_obstacle_or_comes_nearer_than_the_margin(
        scene: tuple[str, int, int, float, float, float, float, str]) -> None:
    kind, seed, n, d_min, margin, gamma_t, scale, sharing = scene
    rng = np.random.default_rng(seed)
    world = _scene_map(kind, rng)
    p = _agents(rng, world, n, d_min, margin)
    if len(p) == 0:
        return
    least = _run(world, p, rng, margin=margin, d_min=d_min, gamma_t=gamma_t, scale=scale, sharing=sharing,
                 barrier=True, steps=60)
    assert least >= margin - 1e-9, (kind, seed, least, margin)


def test_with_the_barrier_off_the_same_scenes_fail() -> None:
    failed = 0
    for seed in range(6):
        rng = np.random.default_rng(1000 + seed)
        world = _scene_map(["rooms", "shelves", "blocks"][seed % 3], rng)
        margin = 0.1
        p = _agents(rng, world, 4, 0.3, margin)
        least = _run(world, p, rng, margin=margin, d_min=0.3, gamma_t=0.25, scale=2.0, sharing="split",
                     barrier=False, steps=90)
        failed += least < margin - 1e-9
    assert failed == 6


def test_a_robot_driven_at_a_wall_stops_at_the_margin_and_slides_along_it() -> None:
    solid = np.zeros((20, 40), dtype=bool)
    solid[10, :] = True                                     # a wall along y = 0.5 + 1.0 .. 1.1
    world = _world(solid, 0.1)
    f = make(world, 1, margin=0.2)
    p = np.array([[1.0, 1.0]])
    for _ in range(200):
        p = p + T * f.filter(p, np.array([[0.0, 20.0]])).u
    assert world.clearance_at(p)[0] == pytest.approx(0.2, abs=2e-3)
    x_before = p[0, 0]
    for _ in range(40):
        p = p + T * f.filter(p, np.array([[5.0, 5.0]])).u
    assert p[0, 0] > x_before + 0.5                          # along the wall, at the margin
    assert world.clearance_at(p)[0] >= 0.2 - 1e-9


def test_a_robot_inside_an_obstacle_is_only_commanded_out() -> None:
    solid = np.zeros((20, 20), dtype=bool)
    solid[5:15, 5:15] = True
    world = _world(solid, 0.1)
    f = make(world, 1, margin=0.1)
    p = np.array([[-1.0 + 0.62, 0.5 + 1.0]])                 # 0.12 m inside the block's left side
    assert not world.is_free(p)[0]
    for _ in range(60):
        u = f.filter(p, np.array([[3.0, 0.0]])).u           # the nominal pushes further in
        p = p + T * u
    assert world.is_free(p)[0]


def test_rows_are_left_out_beyond_reach_and_for_held_robots() -> None:
    solid = np.zeros((30, 30), dtype=bool)
    solid[0, :] = True
    world = _world(solid, 0.1)
    b = ObstacleBarrier(world, margin=0.1)
    p = np.array([[0.5, 2.0], [0.5, 0.75]])
    a, bound = b.rows(p, fixed=np.zeros(2, dtype=bool), gamma=5.0, max_speed=0.5, v_in=0.48, tol=0.0)
    assert np.isinf(bound[0]).all()                          # 1.4 m from any wall: no row
    assert np.isfinite(bound[1]).sum() >= 1
    _, bound = b.rows(p, fixed=np.array([False, True]), gamma=5.0, max_speed=0.5, v_in=0.48, tol=0.0)
    assert np.isinf(bound).all()


# ------------------------------------------------------------------------------------------ with inertia


def _run_with_inertia(world: WorldMap, p: np.ndarray, rng: np.random.Generator, *, margin: float,
                      dynamics: Dynamics, braking: bool, steps: int, substeps: int = 5) -> float:
    """As :func:`_run`, but the robots are bases with inertia (:class:`Plant`, holonomic, integrated at
    ``T / substeps``) and the barrier is widened by each one's stopping margin (``braking``), as the
    control loop widens it (the speed bounded by the last step's bound plus what the base gains since:
    :func:`speed_now`); the least clearance along the motion."""
    n = len(p)
    f = make(world, n, margin=margin, d_min=0.3, gamma=0.5 / T)
    b = ObstacleBarrier(world, margin=margin)
    plant = Plant(dynamics, n, unicycle=False)
    clearance = _Clearance(world)
    sent = np.zeros((n, 2))
    least = np.inf
    dt = T / substeps
    bound = None
    for step in range(steps):
        u_nom = rng.normal(0, 2.0, (n, 2))
        if step % 3 == 0:
            _aim_at_nearest_obstacle(b, p, u_nom, 40 * f.vmax)
        measured, last = np.hypot(*plant.velocity[:, :2].T), np.hypot(*sent.T)
        bound = speed_now(measured, last, previous=bound, accel=dynamics.max_accel, elapsed=T)
        extra = (dynamics.stopping_margin(measured, last, period=T, max_speed=f.vmax, bound=bound)
                 if braking else None)
        res = f.filter(p, u_nom, extra_radius=extra, velocity=plant.velocity[:, :2] if braking else None)
        sent = res.u if res.u is not None else np.zeros((n, 2))
        for _ in range(substeps):
            vel = plant.step(np.column_stack([sent, np.zeros(n)]), dt)[:, :2]
            nxt = p + dt * vel
            for s in (0.5, 1.0):
                least = min(least, float(clearance(p + s * (nxt - p)).min()))
            p = nxt
    return least


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["rooms", "shelves", "blocks"]), seed=st.integers(0, 2**31 - 1),
       n=st.integers(1, 6), accel=st.floats(0.3, 3.0), latency=st.floats(0.0, 0.15))
def test_with_inertia_the_stopping_margin_keeps_every_robot_clear_of_the_walls(
        kind: str, seed: int, n: int, accel: float, latency: float) -> None:
    """Bases that brake at ``accel`` and start ``latency`` late, commanded at up to 40 times the limit and every
    third step straight at the nearest wall, keep ``margin`` from every obstacle all along their motion."""
    rng = np.random.default_rng(seed)
    world = _scene_map(kind, rng)
    margin = 0.1
    p = _agents(rng, world, n, 0.3, margin)
    if len(p) == 0:
        return
    dyn = Dynamics(max_accel=accel, max_decel=accel, latency=latency)
    least = _run_with_inertia(world, p, rng, margin=margin, dynamics=dyn, braking=True, steps=80)
    assert least >= margin - 1e-9, (kind, seed, least)


def test_with_inertia_and_no_stopping_margin_the_same_robots_reach_into_the_margin() -> None:
    failed = 0
    for seed in range(6):
        rng = np.random.default_rng(2000 + seed)
        world = _scene_map(["rooms", "shelves", "blocks"][seed % 3], rng)
        p = _agents(rng, world, 4, 0.3, 0.1)
        dyn = Dynamics(max_accel=0.5, max_decel=0.5, latency=0.05)
        failed += _run_with_inertia(world, p, rng, margin=0.1, dynamics=dyn, braking=False, steps=80) < 0.1 - 1e-9
    assert failed == 6


def test_a_base_whose_stopping_disk_reaches_past_the_margin_is_held_while_it_approaches_the_wall() -> None:
    solid = np.zeros((30, 30), dtype=bool)
    solid[:, 0] = True                                       # a wall along x = -1.0 .. -0.9
    world = _world(solid, 0.1)
    f = make(world, 1, margin=0.1)
    p = np.array([[-0.9 + 0.1 + 0.02, 2.0]])                 # 2 cm beyond the margin, its disk 5 cm
    along = np.array([[0.0, 0.5]])
    extra = np.array([0.05])
    towards = f.filter(p, along, extra_radius=extra, velocity=np.array([[-0.2, 0.1]]))
    assert towards.u is not None and np.array_equal(towards.u, np.zeros((1, 2)))   # a stop, not along the wall
    away = f.filter(p, along, extra_radius=extra, velocity=np.array([[0.05, 0.1]]))
    assert away.u is not None and away.u[0, 1] > 0.4                                 # free to go along it
    rows_only = f.filter(p, along, extra_radius=extra)                              # no velocity: the rows alone
    assert rows_only.u is not None and rows_only.u[0, 1] > 0.4
