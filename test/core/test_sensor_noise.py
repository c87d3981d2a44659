"""The simulated sensor's seeded errors: false positives, false negatives, noise on vertices and origins."""

import numpy as np
import shapely

from coverage_controller.core.config import SensorNoiseConfig
from sim_agents.world import World

TARGETS = [[(1.0, 1.0), (4.0, 1.0), (4.0, 4.0), (1.0, 4.0)], [(6.0, 6.0), (9.0, 6.0), (9.0, 9.0), (6.0, 9.0)]]
POSITIONS = np.array([[2.5, 2.5], [3.8, 3.8], [7.5, 7.5], [5.0, 5.0], [8.0, 2.0], [2.0, 8.0]])


def world(**noise) -> World:
    return World(targets=TARGETS, positions=POSITIONS, sensor_radius=1.0, max_speed=0.5,
                 sensor_noise=SensorNoiseConfig(**noise) if noise else None)


def as_tuples(reports):
    return [(r.agent, r.origin, r.detected, tuple(p.tobytes() for p in r.polygons)) for r in reports]


def test_without_noise_the_reports_are_the_exact_ones_and_with_it_the_same_seed_draws_the_same_errors() -> None:
    assert as_tuples(world().sense()) == as_tuples(world(false_positive_rate=0.0).sense())
    noisy = dict(false_positive_rate=0.3, false_negative_rate=0.3, vertex_sigma=0.02, origin_sigma=0.02, seed=5)
    a, b = world(**noisy), world(**noisy)
    for _ in range(20):
        assert as_tuples(a.sense()) == as_tuples(b.sense())
    c = world(**{**noisy, "seed": 6})
    assert any(as_tuples(c.sense()) != as_tuples(a.sense()) for _ in range(5))


def test_a_false_negative_says_nothing_and_a_false_positive_claims_a_blob_where_no_target_is() -> None:
    exact = world().sense()
    assert [r.detected for r in exact] == [True, True, True, False, False, False]
    assert not any(r.detected or r.polygons for r in world(false_negative_rate=1.0).sense())
    union = shapely.union_all([shapely.Polygon(t) for t in TARGETS])
    w = world(false_positive_rate=1.0, blob_radius=0.2, seed=3)
    for _ in range(10):
        for rep, ex in zip(w.sense(), exact):
            assert rep.detected
            blobs = [shapely.Polygon(p) for p in rep.polygons[len(ex.polygons):]]
            assert blobs or ex.detected                    # a blob drawn wholly on a target is dropped
            for blob in blobs:
                assert shapely.area(shapely.intersection(blob, union)) < 1e-4 * shapely.area(blob) + 1e-9
                assert shapely.distance(shapely.Point(rep.origin), blob) < 1.0


def test_vertex_and_origin_noise_have_the_configured_spread() -> None:
    exact = world().sense()
    w = world(vertex_sigma=0.03, origin_sigma=0.05, seed=1)
    dv, do = [], []
    for _ in range(200):
        for rep, ex in zip(w.sense(), exact):
            do.append(np.subtract(rep.origin, ex.origin))
            for p, q in zip(rep.polygons, ex.polygons):
                dv.append(p - q)
    dv, do = np.concatenate(dv), np.array(do)
    assert abs(dv.std() - 0.03) < 0.003 and abs(dv.mean()) < 0.003
    assert abs(do.std() - 0.05) < 0.005 and abs(do.mean()) < 0.005
