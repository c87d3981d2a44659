"""The detected region is built from sensor reports only."""

import numpy as np
import shapely

from coverage_controller.core.detected import DetectedMap, SensorReport
from coverage_controller.core.grid import Raster

WS = [[0, 0], [10, 0], [10, 10], [0, 10]]


def fresh():
    return DetectedMap(Raster.over(WS, 0.05), Raster.over(WS, 0.2))


def report(origin, polys, r=1.0):
    return SensorReport(agent=0, origin=origin, radius=r, detected=bool(polys), polygons=tuple(polys))


def test_reported_polygon_is_rasterised_and_footprint_explored():
    m = fresh()
    target = shapely.box(4.5, 4.5, 7, 7)
    part = shapely.Point(5, 5).buffer(1.0, quad_segs=16).intersection(target)
    m.update(report((5.0, 5.0), [np.asarray(part.exterior.coords)[:-1]]))
    area = m.detected.sum() * m.fine.cell_area
    assert abs(area - part.area) < 0.05 * part.area
    assert abs(m.unexplored_area() - (100 - np.pi)) < 1.0


def test_no_detection_clears_the_footprint_but_not_the_rim():
    m = fresh()
    sq = np.array([[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]])
    m.update(report((5.0, 5.0), [sq], r=3.0))
    before = m.detected.sum()
    m.update(report((5.0, 8.5), [], r=1.0))          # footprint touches the square's top rim only at its edge
    assert m.detected.sum() >= before * 0.99
    m.update(report((5.0, 5.0), [], r=0.5))          # the target moved away from the centre
    assert m.detected.sum() < before


def test_garbage_polygons_are_ignored():
    m = fresh()
    bad = [np.array([[1.0, 1.0]]), np.array([[np.nan, 1.0], [2.0, 2.0], [3.0, 1.0]]),
           np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])]      # too short, NaN, bow-tie
    m.update(report((0.5, 0.5), bad))
    assert np.all(np.isfinite(m.detected))
    m.update(SensorReport(agent=0, origin=(np.nan, 0.0), radius=1.0, detected=True, polygons=()))


def test_claims_outside_the_footprint_are_clipped():
    m = fresh()
    huge = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    m.update(report((5.0, 5.0), [huge]))
    assert m.detected.sum() * m.fine.cell_area < np.pi * 1.05


def test_clusters_merge_close_pieces():
    m = fresh()
    a = np.array([[2.0, 2.0], [3.0, 2.0], [3.0, 3.0], [2.0, 3.0]])
    b = a + [1.1, 0.0]
    c = a + [5.0, 5.0]
    # each sensor reports every target in its footprint: the one at (3.6, 2.5) sees b and the right part of a
    for polys, o in (([a], (2.5, 2.5)), ([a, b], (3.6, 2.5)), ([c], (7.5, 7.5))):
        m.update(report(o, polys))
    labels, k = m.clusters(merge_distance=0.25)
    assert k == 2
    assert m.detected.sum() == 3 * 400                # three 1 m squares of 0.05 m cells, none lost


def test_clusters_equal_repeated_3x3_dilation_on_random_maps():
    """The shifted-OR growth labels exactly as ``grow`` 3 x 3 dilations do (the reference)."""
    from scipy import ndimage

    rng = np.random.default_rng(4)
    for trial in range(6):
        m = fresh()
        m.detected = ndimage.binary_dilation(rng.random(m.fine.shape) < 0.002, iterations=int(rng.integers(1, 6)))
        m.detected[:, : int(rng.integers(0, 3))] = True          # pieces touching the raster's edge too
        merge = float([0.05, 0.25, 0.45, 0.6, 1.0, 0.15][trial])      # grow 1, 3, 5, 6, 10, 2
        labels, k = m.clusters(merge_distance=merge)
        grow = int(np.ceil(0.5 * merge / m.fine.resolution))
        ref_mask = ndimage.binary_dilation(m.detected, structure=np.ones((3, 3), bool), iterations=grow)
        ref, k_ref = ndimage.label(ref_mask, structure=np.ones((3, 3), bool))
        assert k == k_ref, trial
        np.testing.assert_array_equal(labels, np.where(m.detected, ref, 0))


def test_block_table_marks_exactly_the_blocks_holding_a_detected_cell():
    rng = np.random.default_rng(6)
    ws = [[0, 0], [10.27, 0], [10.27, 9.93], [0, 9.93]]             # neither side a whole number of blocks
    for trial in range(4):
        m = DetectedMap(Raster.over(ws, 0.05), Raster.over(ws, 0.2))
        assert m.fine.shape[0] % m.BLOCK and m.fine.shape[1] % m.BLOCK
        m.detected = rng.random(m.fine.shape) < [0.0005, 0.01, 0.2, 0.0][trial]
        m.detected[-1, -1] = trial != 3                    # the last, partial block too
        b = m.BLOCK
        ny, nx = m.fine.shape
        pad = np.zeros((-(-ny // b) * b, -(-nx // b) * b), dtype=bool)
        pad[:ny, :nx] = m.detected
        ref = pad.reshape(pad.shape[0] // b, b, pad.shape[1] // b, b).any(axis=(1, 3))
        table = m._block_table()
        np.testing.assert_array_equal(np.diff(np.diff(table, axis=0), axis=1), ref.astype(np.int64))


def test_skipping_reports_with_nothing_to_clear_changes_nothing(monkeypatch):
    """Reports that claim nothing skip the fine raster when their window holds no detected cell: same map."""
    rng = np.random.default_rng(11)
    target = shapely.Polygon([(3, 3), (6, 3.5), (5.5, 6.5), (3.2, 5.8)])
    maps = [fresh(), fresh()]
    monkeypatch.setattr(maps[1], "_any_detected_near", lambda origins, radii: np.ones(len(origins), dtype=bool))
    before, cleared = [None], False
    for _ in range(30):
        reps = []
        for agent in range(12):
            o = rng.uniform(0, 10, 2)
            part = shapely.intersection(target, shapely.Point(o).buffer(1.0, 32))
            polys = [np.asarray(g.exterior.coords)[:-1] for g in shapely.get_parts(part) if g.area > 0]
            if rng.random() < 0.25:
                polys = []            # a sensor that misses the target: its footprint clears detected cells
            reps.append(SensorReport(agent=agent, origin=tuple(o), radius=1.0, detected=bool(polys),
                                     polygons=tuple(polys)))
        for m in maps:
            m.update_many(reps)
        np.testing.assert_array_equal(maps[0].detected, maps[1].detected)
        np.testing.assert_array_equal(maps[0].explored, maps[1].explored)
        cleared |= bool(before[0] is not None and (before[0] & ~maps[0].detected).any())
        before[0] = maps[0].detected.copy()
    assert maps[0].detected.any() and cleared


def test_boundary_on_the_bounding_box_equals_the_erosion_of_the_whole_raster():
    from scipy import ndimage

    rng = np.random.default_rng(5)
    for trial in range(5):
        m = fresh()
        m.detected = ndimage.binary_dilation(rng.random(m.fine.shape) < 0.001, iterations=3)
        if trial % 2:
            m.detected[-2:, :] = True                      # touching the raster's edge
        m.version += 1
        inner = ndimage.binary_erosion(m.detected, structure=ndimage.generate_binary_structure(2, 1), border_value=0)
        np.testing.assert_array_equal(m.boundary(), m.detected & ~inner)
