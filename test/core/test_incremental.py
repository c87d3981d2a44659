"""The incremental map state equals its recomputation from scratch, step by step, on seeded random runs.

Labels, cluster areas, boundary, detected cells and their bounds, the explored raster and the unexplored
area are compared at every step with an independent computation over the whole raster, and a controller
whose map state is rebuilt from scratch every step steers to the same goals with the same commands.
"""

import numpy as np
import pytest
import shapely
from scipy import ndimage

from coverage_controller.core import CoverageController
from coverage_controller.core.config import scenario_from_mapping
from coverage_controller.core.detected import DetectedMap, SensorReport
from coverage_controller.core.grid import Raster

_EIGHT = np.ones((3, 3), bool)
_CROSS = ndimage.generate_binary_structure(2, 1)


def _targets(rng: np.random.Generator, side: float, count: int) -> shapely.Geometry:
    parts = []
    for _ in range(count):
        c = rng.uniform(0.1 * side, 0.9 * side, 2)
        ang = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 8))))
        rad = rng.uniform(0.3, 0.12 * side, len(ang))
        ring = np.column_stack([c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang)])
        parts.append(shapely.make_valid(shapely.Polygon(ring)).buffer(0))
    return shapely.make_valid(shapely.union_all(parts))


def _report(agent: int, origin: np.ndarray, radius: float, targets: shapely.Geometry, blind: bool) -> SensorReport:
    part = shapely.intersection(targets, shapely.Point(origin).buffer(radius, 16))
    polys = [] if blind else [np.asarray(g.exterior.coords)[:-1] for g in shapely.get_parts(part)
                              if g.geom_type == "Polygon" and g.area > 0]
    return SensorReport(agent=agent, origin=(float(origin[0]), float(origin[1])), radius=radius,
                        detected=bool(polys), polygons=tuple(polys))


def _reference_labels(det: np.ndarray, merge: float, h: float) -> tuple[np.ndarray, int]:
    grow = int(np.ceil(0.5 * merge / h))
    ref, k = ndimage.label(ndimage.binary_dilation(det, structure=_EIGHT, iterations=grow) if grow else det,
                           structure=_EIGHT)
    return np.where(det, ref, 0), int(k)


def _check(m: DetectedMap, explored_ref: np.ndarray, merges: tuple[float, ...]) -> None:
    det = m.detected
    np.testing.assert_array_equal(m.detected_index(), np.flatnonzero(det.ravel()))
    rows, cols = np.flatnonzero(det.any(axis=1)), np.flatnonzero(det.any(axis=0))
    assert m.bounds() == (None if len(rows) == 0 else (rows[0], rows[-1] + 1, cols[0], cols[-1] + 1))
    bnd = det & ~ndimage.binary_erosion(det, structure=_CROSS, border_value=0)
    np.testing.assert_array_equal(m.boundary(), bnd)
    np.testing.assert_array_equal(m.boundary_index(), np.flatnonzero(bnd.ravel()))
    np.testing.assert_array_equal(m.explored, explored_ref)
    assert m.unexplored_area() == float(np.count_nonzero(m.coarse.inside & ~explored_ref)) * m.coarse.cell_area
    for merge in merges:
        labels, k = m.clusters(merge)
        ref, k_ref = _reference_labels(det, merge, m.fine.resolution)
        assert k == k_ref
        np.testing.assert_array_equal(labels, ref)
        np.testing.assert_array_equal(m.cluster_cells(merge), np.bincount(ref[det], minlength=k + 1)[1:])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_incremental_map_equals_the_full_recomputation_at_every_step(seed):
    rng = np.random.default_rng(seed)
    side = 12.0
    ws = [[0, 0], [side, 0], [side, side * 0.9], [side * 0.4, side], [0, side]]      # cells outside too
    fine, coarse = Raster.over(ws, 0.05), Raster.over(ws, 0.2)
    m = DetectedMap(fine, coarse)
    targets = _targets(rng, side, 6)
    n = 12
    pos = rng.uniform(0, side, (n, 2))
    vel = rng.normal(0, 0.3, (n, 2))
    explored_ref = np.zeros(coarse.shape, dtype=bool)
    cy, cx = np.meshgrid(coarse.ys, coarse.xs, indexing="ij")
    # the 0.05 merge follows every step; 0.45 is asked only every 7th (its state lags, then catches up)
    for step in range(80):
        vel = 0.8 * vel + rng.normal(0, 0.25, (n, 2))
        pos = np.clip(pos + vel, -0.5, side + 0.5)
        radius = float(rng.choice([0.6, 1.0, 1.4]))
        who = np.flatnonzero(rng.random(n) < 0.7)
        reps = [_report(int(i), pos[i], radius, targets, bool(rng.random() < 0.15)) for i in who]
        m.update_many(reps)
        for r in reps:
            explored_ref |= ((cx - r.origin[0]) ** 2 + (cy - r.origin[1]) ** 2 <= r.radius ** 2) & coarse.inside
        _check(m, explored_ref, (0.25,) if step % 7 else (0.25, 0.45, 0.05))
        if step == 40:
            targets = _targets(rng, side, 4)         # the targets move: cells are cleared, clusters split
    assert m.detected.any()


def test_assigning_or_bumping_the_map_starts_again_from_scratch():
    rng = np.random.default_rng(3)
    ws = [[0, 0], [6, 0], [6, 6], [0, 6]]
    m = DetectedMap(Raster.over(ws, 0.05), Raster.over(ws, 0.2))
    m.detected = ndimage.binary_dilation(rng.random(m.fine.shape) < 0.003, iterations=2)
    _check(m, np.zeros(m.coarse.shape, bool), (0.25,))
    m.detected[:5, :] = True                         # changed in place: the owner says so by bumping the version
    m.version += 1
    _check(m, np.zeros(m.coarse.shape, bool), (0.25,))


def _scenario(seed: int):
    rng = np.random.default_rng(seed)
    side = 10.0
    targets = []
    for _ in range(4):
        c, s = rng.uniform(1.5, side - 1.5, 2), rng.uniform(1.0, 2.5)
        targets.append([[c[0] - s / 2, c[1] - s / 2], [c[0] + s / 2, c[1] - s / 2], [c[0] + s / 2, c[1] + s / 2],
                        [c[0] - s / 2, c[1] + s / 2]])
    g = (np.arange(4) + 0.5) * 2.5
    pos = np.column_stack([np.repeat(g, 4), np.tile(g, 4)])[:12] + rng.uniform(-0.3, 0.3, (12, 2))
    return scenario_from_mapping({
        "name": f"incremental_{seed}", "workspace": [[0, 0], [side, 0], [side, side], [0, side]], "targets": targets,
        "agents": {"positions": pos.tolist(), "sensor_radius": 1.0, "max_speed": 0.5},
        "controller": {"d_min": 0.5, "cbf": {"time_limit_fraction": 0.0}},
    })


@pytest.mark.parametrize("seed", [0, 1])
def test_controller_with_the_incremental_map_steers_as_with_a_map_rebuilt_every_step(seed):
    """Same labels, areas and goals, and bit-for-bit the same commands, as a controller whose map state is
    rebuilt from scratch before every step."""
    from sim_agents.world import World

    sc = _scenario(seed)
    inc, full = CoverageController(sc.controller), CoverageController(sc.controller)
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions), sensor_radius=sc.agents.sensor_radius,
                  max_speed=sc.agents.max_speed)
    dt = sc.controller.period
    merge = sc.controller.allocation.merge_distance
    for k in range(240):
        reports = world.sense()
        full.map.version = full.map.version            # stale: every derived quantity from scratch
        u, d = inc.step(world.positions, reports, k * dt)
        full.map.version = full.map.version
        u_f, d_f = full.step(world.positions, reports, k * dt)
        np.testing.assert_array_equal(inc.map.detected, full.map.detected)
        np.testing.assert_array_equal(inc.map.explored, full.map.explored)
        la, ka = inc.map.clusters(merge)
        lb, kb = full.map.clusters(merge)
        assert ka == kb == d.n_clusters == d_f.n_clusters
        np.testing.assert_array_equal(la, lb)
        np.testing.assert_array_equal(inc.map.cluster_cells(merge), full.map.cluster_cells(merge))
        np.testing.assert_array_equal(d.goal, d_f.goal)
        np.testing.assert_array_equal(d.assignment, d_f.assignment)
        np.testing.assert_array_equal(d.quotas, d_f.quotas)
        assert d.unexplored_area == d_f.unexplored_area
        np.testing.assert_array_equal(u, u_f)
        world.step(u, dt)
