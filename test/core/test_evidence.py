"""The detected map keeps evidence per cell, not a latch: a false claim fades once the agents see the place empty,
a real target stays, and a noise-free run gives the map the latch gave."""

import numpy as np
import pytest
import shapely

from coverage_controller.core.checkpoint import load_maps, save_maps
from coverage_controller.core.config import EvidenceConfig, SensorNoiseConfig, scenario_from_mapping
from coverage_controller.core.detected import DetectedMap, SensorReport
from coverage_controller.core.errors import ConfigError, ScenarioError, StateError
from coverage_controller.core.geometry import footprints
from coverage_controller.core.grid import Raster
from sim_agents.world import World

WS = [[0, 0], [10, 0], [10, 10], [0, 10]]


def fresh(**rule) -> DetectedMap:
    return DetectedMap(Raster.over(WS, 0.05), Raster.over(WS, 0.2), min_shift=0.005,
                       evidence=EvidenceConfig(**rule) if rule else None)


def disk_ring(origin, r=1.0) -> np.ndarray:
    disk = footprints(np.asarray(origin, dtype=float).reshape(1, 2), r)[0]
    return shapely.get_coordinates(shapely.get_exterior_ring(disk))[:-1].astype(np.float32).astype(float)


def claim(origin, agent=3, r=1.0) -> SensorReport:
    """A whole-footprint false claim (what a second publisher on the agent's detection topic sent)."""
    return SensorReport(agent=agent, origin=tuple(origin), radius=r, detected=True, polygons=(disk_ring(origin, r),))


def empty(origin, agent=3, r=1.0) -> SensorReport:
    return SensorReport(agent=agent, origin=tuple(origin), radius=r, detected=False)


def test_a_whole_footprint_claim_is_cleared_rim_and_all_by_the_agents_own_empty_reports() -> None:
    """The ring the latch left (issue 26): the claim's rim lies in the rim of the agent's own footprint at the
    same place, where the latch never cleared; here each of its empty reports takes evidence away until none
    is left, though it stands still (its reports are not skipped while a cell it saw empty stays detected)."""
    m = fresh()
    o = (5.0, 5.0)
    m.update(claim(o))
    m.update(claim(o))                                # a repeated claim of a source standing still is skipped
    assert m.evidence.max() == 1
    m.min_shift = 0.0                                 # (as if it crept: every claim folded)
    for _ in range(40):
        m.update(claim(o))
    m.min_shift = 0.005
    assert m.evidence.max() == EvidenceConfig().cap
    assert m.detected.sum() * m.fine.cell_area == pytest.approx(np.pi, rel=0.03)
    for k in range(EvidenceConfig().cap):
        assert m.detected.any(), k                    # cap misses are needed: it was claimed cap times or more
        m.update(empty(o))
    assert not m.detected.any()
    assert m.clusters(0.25)[1] == 0


def test_a_one_off_claim_goes_with_one_look_and_a_real_target_stays_through_a_missed_detection() -> None:
    m = fresh()
    target = np.array([[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]])
    seen = shapely.intersection(shapely.Polygon(target), footprints(np.array([[5.0, 5.0]]), 1.0)[0])
    ring = shapely.get_coordinates(shapely.get_exterior_ring(seen))[:-1]
    for k in range(6):                                # an agent moving over the target sees it every step
        m.update(SensorReport(agent=0, origin=(5.0 + 0.01 * k, 5.0), radius=1.0, detected=True,
                              polygons=(ring - [0.0, 0.0],)))
    real = m.detected.copy()
    m.update(empty((5.07, 5.0), agent=0))            # one false negative
    np.testing.assert_array_equal(m.detected, real)
    m.update(claim((8.0, 8.0), agent=1))             # a one-off false claim elsewhere
    assert m.detected.sum() > real.sum()
    m.update(empty((8.0, 8.0), agent=1))             # the next look there sees nothing
    np.testing.assert_array_equal(m.detected, real)


def test_the_rim_next_to_what_a_report_claims_is_kept() -> None:
    """A polygonised disk edge cuts a sliver off a target that crosses the footprint's edge: the report that
    sees the target there does not clear what another saw of it in the sliver."""
    m = fresh()
    square = np.array([[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]])
    m.update(SensorReport(agent=0, origin=(5.0, 5.0), radius=3.0, detected=True, polygons=(square,)))
    before = m.detected.copy()
    for o in ((5.0, 6.7), (6.73, 5.0), (3.41, 3.41)):           # footprints whose edge crosses the square
        part = shapely.intersection(shapely.Polygon(square), footprints(np.array([o]), 1.0)[0])
        rings = tuple(shapely.get_coordinates(shapely.get_exterior_ring(p))[:-1] for p in shapely.get_parts(part))
        m.update(SensorReport(agent=1, origin=o, radius=1.0, detected=True, polygons=rings))
    np.testing.assert_array_equal(m.detected, before)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_reports_never_clear_a_detected_cell_as_the_latch_did_not(seed) -> None:
    """With exact reports (the simulator's) every cell ever claimed stays detected and none lies off a
    target: the latch's map, which the evidence rule must give in a noise-free run."""
    rng = np.random.default_rng(seed)
    targets = []
    for _ in range(3):
        c = rng.uniform(2, 8, 2)
        w, h = rng.uniform(0.5, 2.0, 2)
        targets.append([(c[0] - w, c[1] - h), (c[0] + w, c[1] - h), (c[0] + w, c[1] + h), (c[0] - w, c[1] + h)])
    world = World(targets=targets, positions=rng.uniform(1, 9, (6, 2)), sensor_radius=1.0, max_speed=0.5)
    m = fresh()
    union = shapely.union_all([shapely.Polygon(t) for t in targets])
    centres = m.fine.centres(np.arange(m.fine.shape[0] * m.fine.shape[1]))
    real = shapely.contains_xy(union, centres[:, 0], centres[:, 1]).reshape(m.fine.shape)
    heading = rng.normal(size=(6, 2))
    ever = np.zeros(m.fine.shape, dtype=bool)
    for _ in range(150):
        m.update_many(world.sense())
        assert not (ever & ~m.detected).any()
        ever |= m.detected
        assert not (m.detected & ~real).any()
        heading += rng.normal(scale=0.3, size=heading.shape)
        world.step(np.clip(heading, -0.5, 0.5), 0.1)
        world.positions = np.clip(world.positions, 0.2, 9.8)
    assert ever.any()


def test_the_evidence_comes_back_from_a_checkpoint_and_an_old_checkpoint_still_loads(tmp_path) -> None:
    m = fresh()
    for _ in range(5):
        m.update(claim((3.0, 3.0)))
    m.update(claim((7.0, 7.0), agent=1))
    path = tmp_path / "state.npz"
    save_maps(path, m, t=1.0)
    back = fresh()
    load_maps(path, back)
    np.testing.assert_array_equal(back.evidence, m.evidence)
    np.testing.assert_array_equal(back.detected, m.detected)
    # format 1 (no evidence): each detected cell as hit once
    old = tmp_path / "old.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if not k.startswith("evidence")}
    arrays["format"] = np.array(1)
    np.savez(old, **arrays)
    back1 = fresh()
    load_maps(old, back1)
    np.testing.assert_array_equal(back1.detected, m.detected)
    assert set(np.unique(back1.evidence)) == {0, 1}
    arrays["format"] = np.array(7)
    np.savez(old, **arrays)
    with pytest.raises(StateError, match=r"checkpoint format 7, expected one of 1, 2$"):
        load_maps(old, fresh())


def test_the_rule_and_the_noise_are_validated_in_one_line() -> None:
    with pytest.raises(ConfigError, match="evidence.cap: must be >= evidence.threshold 3"):
        base = scenario_from_mapping({"workspace": WS, "targets": [], "agents": {"positions": [[1, 1]]}}).controller
        from dataclasses import replace

        replace(base, evidence=EvidenceConfig(cap=2, threshold=3))
    data = {"workspace": WS, "targets": [], "agents": {"positions": [[1, 1]]},
            "controller": {"evidence": {"miss": 0}}}
    with pytest.raises(ScenarioError, match=r"^controller.evidence.miss: must be an integer from 1 to 1000, got 0$"):
        scenario_from_mapping(data)
    data = {"workspace": WS, "targets": [], "agents": {"positions": [[1, 1]]},
            "simulation": {"sensor_noise": {"false_negative_rate": 1.5}}}
    with pytest.raises(ScenarioError, match=r"^simulation.sensor_noise.false_negative_rate: must be a probability"):
        scenario_from_mapping(data)
    data["simulation"] = {"sensor_noise": {"vertex_noise": 0.1}}
    with pytest.raises(ScenarioError, match=r"^simulation.sensor_noise.vertex_noise: unknown key"):
        scenario_from_mapping(data)
    data["simulation"] = {"sensor_noise": {"false_positive_rate": 0.1, "origin_sigma": 0.02, "seed": 4}}
    noise = scenario_from_mapping(data).simulation.sensor_noise
    assert noise == SensorNoiseConfig(false_positive_rate=0.1, origin_sigma=0.02, seed=4) and noise.active
    assert not SensorNoiseConfig().active


def _annulus_run(reexamine_after: float, seconds: float) -> tuple[np.ndarray, int, float]:
    """One agent at the centre of a detected ring of radius 1.5 m (its footprint 1 m: it sees none of it), in an
    empty, explored world; returns its last position, the clusters left and the time the last went (inf: not)."""
    from dataclasses import replace

    from coverage_controller.core.config import ControllerConfig
    from coverage_controller.core.controller import CoverageController

    cfg = ControllerConfig(workspace=((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), n_agents=1, d_min=0.5)
    cfg = replace(cfg, evidence=replace(cfg.evidence, reexamine_after=reexamine_after))
    ctl = CoverageController(cfg)
    centres = ctl.fine.centres(np.arange(ctl.fine.shape[0] * ctl.fine.shape[1]))
    d = np.hypot(centres[:, 0] - 5.0, centres[:, 1] - 5.0).reshape(ctl.fine.shape)
    ctl.map.detected = (d >= 1.45) & (d <= 1.6)
    ctl.map.explored = np.ones(ctl.coarse.shape, dtype=bool)
    pos = np.array([[5.0, 5.0]])
    gone = np.inf
    for k in range(int(seconds * cfg.rate_hz)):
        t = k * cfg.period
        u, diag = ctl.step(pos, [empty(tuple(pos[0]), agent=0)], t)
        if diag.n_clusters == 0 and gone == np.inf:
            gone = t
        pos = pos + u * cfg.period
    return pos[0], int(diag.n_clusters), gone


def test_an_agent_that_senses_nothing_at_its_goal_looks_again_and_the_cluster_goes_when_it_sees_it_empty() -> None:
    """The ring's centroid is its centre, where the agent's footprint never reaches it: the agent stays there
    for good unless it re-examines; re-examining, its own reports clear the ring, and the cluster is gone."""
    stuck, left, _ = _annulus_run(0.0, 20.0)
    assert left == 1 and np.hypot(*(stuck - 5.0)) < 0.05
    _, left, gone = _annulus_run(2.0, 40.0)
    assert left == 0 and gone < 30.0, gone


def _seated_controller():
    """A controller with one detected square (3..5 m) and one agent 1.5 m from it, seated on it after a step."""
    from coverage_controller.core.config import ControllerConfig
    from coverage_controller.core.controller import CoverageController

    cfg = ControllerConfig(workspace=((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), n_agents=1, d_min=0.5)
    ctl = CoverageController(cfg)
    centres = ctl.fine.centres(np.arange(ctl.fine.shape[0] * ctl.fine.shape[1]))
    square = ((centres[:, 0] > 3.0) & (centres[:, 0] < 5.0) & (centres[:, 1] > 3.0) & (centres[:, 1] < 5.0))
    ctl.map.detected = square.reshape(ctl.fine.shape)
    ctl.map.explored = np.ones(ctl.coarse.shape, dtype=bool)
    pos = np.array([[6.5, 4.0]])
    _, diag = ctl.step(pos, [empty(tuple(pos[0]), agent=0, r=0.5)], 0.0)
    assert diag.assignment[0] == 0
    return ctl


def _previous(ctl, at: tuple[float, float] = (6.5, 4.0)) -> int:
    labels, k = ctl.map.clusters(ctl.config.allocation.merge_distance)
    flat = labels.ravel()
    d_flat, d_pts, d_lab, _ = ctl._detected_cells(k, flat, ctl.fine.cell_area)
    return int(ctl._previous_seats(ctl._prev_cell.copy(), flat, d_pts, d_lab, np.array([at]))[0])


def test_a_seat_outlives_its_remembered_edge_cell_but_not_its_cluster() -> None:
    """The seat is remembered by the agent's nearest cell of its cluster, an edge cell that a noisy report can
    clear for a step: the seat then maps to the cluster of a detected cell next to it (issue 26's noise
    campaign: an agent on its way flipped between clusters and exploring every step and never arrived); when
    the cluster is gone, so is the seat."""
    ctl = _seated_controller()
    cell = int(ctl._prev_cell[0])
    assert cell >= 0 and ctl.map.detected.ravel()[cell]
    ev = ctl.map.evidence.copy()
    ev.ravel()[cell] = 0
    ctl.map.set_evidence(ev)
    assert not ctl.map.detected.ravel()[cell]
    assert _previous(ctl) == 0
    centres = ctl.fine.centres(np.arange(ev.size))
    elsewhere = (centres[:, 0] > 8.0) & (centres[:, 0] < 9.0) & (centres[:, 1] > 8.0) & (centres[:, 1] < 9.0)
    ctl.map.set_evidence(np.where(elsewhere, 8, 0).reshape(ev.shape))       # the square gone, another cluster
    assert ctl.map.clusters(0.25)[1] == 1
    assert _previous(ctl) == -1


def test_with_a_threshold_of_two_a_one_off_blob_is_never_a_target_and_a_still_agent_confirms_a_real_one() -> None:
    """``threshold`` 2 (a detector with false positives): a claim made once does not detect; a target the agent
    keeps claiming is detected at its second report, even when it stands still (its reports are not skipped as
    unchanged while a cell it claims is below the threshold), and an empty report after a one-off claim leaves
    nothing (the cell below the threshold is cleared as well)."""
    m = fresh(threshold=2)
    blob = SensorReport(agent=0, origin=(5.0, 5.0), radius=1.0, detected=True,
                        polygons=(disk_ring((5.3, 5.0), 0.2),))
    m.update_many([blob])
    assert not m.detected.any() and m.evidence.max() == 1
    m.update_many([empty((5.0, 5.0), agent=0)])
    assert m.evidence.max() == 0
    m.update_many([blob])
    m.update_many([blob])                                   # the same place, not moved: folded all the same
    assert m.detected.any()


def test_a_seat_does_not_outlive_a_remembered_cell_the_agent_sees_empty_itself() -> None:
    """Within the agent's own reach its remembered cell's absence is its own finding, not another's noise: the
    seat goes (issue 26's whole-footprint false claim: carried over, the seat of the agent that had cleared the
    claim under it moved onto the real target beside it, and the claim's remnant recruited an agent from the
    far side of the workspace, leaving 33 phantom cells 10 s after the claims stopped)."""
    ctl = _seated_controller()
    cell = int(ctl._prev_cell[0])
    ev = ctl.map.evidence.copy()
    ev.ravel()[cell] = 0
    ctl.map.set_evidence(ev)
    x, y = ctl.fine.centres(np.array([cell]))[0]
    r = ctl.config.sensor_radius
    assert _previous(ctl, (x + r + 0.05, y)) == 0                # on its way, out of reach: the seat stays
    assert _previous(ctl, (x + r - 0.05, y)) == -1               # it sees the place itself: the seat goes


def test_a_detector_that_declares_false_positives_needs_claims_enough_that_all_false_is_unlikely() -> None:
    """``evidence.false_positive_rate`` (the detector's declared rate): a place is believed after the least n
    claims with fp^n <= ``false_alarm`` (0.05); 0, the default, is the paper's one-claim latch."""
    assert EvidenceConfig().claims_needed == 1 and EvidenceConfig().detect_at == 1
    assert EvidenceConfig(false_positive_rate=0.05).claims_needed == 1
    assert EvidenceConfig(false_positive_rate=0.08).claims_needed == 2
    assert EvidenceConfig(false_positive_rate=0.3).claims_needed == 3
    assert EvidenceConfig(false_positive_rate=0.3, hit=2).detect_at == 5          # three claims of 2 each
    assert EvidenceConfig(false_positive_rate=0.08, threshold=4).detect_at == 4   # an explicit threshold above
    blob = SensorReport(agent=0, origin=(5.0, 5.0), radius=1.0, detected=True,
                        polygons=(disk_ring((5.3, 5.0), 0.2),))
    latch, noisy = fresh(), fresh(false_positive_rate=0.08)
    latch.update_many([blob])
    noisy.update_many([blob])
    assert latch.detected.any() and not noisy.detected.any()
    noisy.update_many([blob])
    assert noisy.detected.sum() == latch.detected.sum()


@pytest.mark.parametrize("bad", [1.0, -0.1, float("nan"), "0.1"])
def test_a_declared_false_positive_rate_outside_0_to_1_is_refused_in_one_line(bad) -> None:
    data = {"name": "x", "workspace": WS, "targets": [[[1, 1], [2, 1], [2, 2], [1, 2]]],
            "agents": {"positions": [[5.0, 5.0]], "sensor_radius": 1.0, "max_speed": 0.5},
            "controller": {"evidence": {"false_positive_rate": bad}}}
    with pytest.raises((ConfigError, ScenarioError), match="false_positive_rate") as err:
        scenario_from_mapping(data)
    assert "\n" not in str(err.value)


def test_with_a_declared_position_noise_a_sliver_claimed_on_shifting_cells_is_confirmed() -> None:
    """A target only grazed by a footprint's edge, its edge claimed a cell or two off at each report (vertex
    noise): at two claims needed no cell is claimed twice, and it is never detected (issue 26's noise campaign,
    seed 1 of campaign 0: 29/30 agents on a target); with the detector's declared ``position_sigma`` a claim
    within 2 sigma of cells already claimed counts as a claim of that place.  A blob far from any claim still
    needs its second claim."""
    rng = np.random.default_rng(26)

    def sliver(dx: float) -> SensorReport:
        x0, x1 = 5.505 + dx, 5.545 + dx                      # one column of cells, shifted whole
        ring = np.array([[x0, 4.8], [x1, 4.8], [x1, 5.2], [x0, 5.2]])
        return SensorReport(agent=0, origin=(5.0, 5.0), radius=1.0, detected=True, polygons=(ring,))

    shifts = [0.0, 0.1, 0.0, 0.1, 0.05]                     # never the same cells twice in a row
    for sigma, confirmed in ((0.0, False), (0.04, True)):
        m = fresh(false_positive_rate=0.1, position_sigma=sigma)
        m.min_shift = 0.0
        for dx in shifts:
            m.update_many([sliver(dx)])
        assert m.detected.any() == confirmed, (sigma, int(m.evidence.max()))
        far = SensorReport(agent=1, origin=(2.0, 2.0), radius=1.0, detected=True,
                           polygons=(disk_ring((2.0 + rng.uniform(-0.3, 0.3), 2.0), 0.2),))
        m.update_many([far])
        assert not m.detected[:, : m.fine.shape[1] // 3].any()


def test_a_seat_is_remembered_by_its_clusters_most_seen_cells_not_a_blob_on_its_near_side() -> None:
    """A one-off blob merged on the agent's side of its cluster is the agent's nearest cell of it; remembered by
    that cell alone, the seat went when the blob did (noise campaign seed 7000027: an agent's seat to the disc
    lost every 1 to 3 s as blobs came and went; it ended 0.03 m beyond sensing reach).  It is remembered by the
    nearest of the cluster's most-evidenced cells too, so the blob's going leaves it."""
    from coverage_controller.core.config import ControllerConfig
    from coverage_controller.core.controller import CoverageController

    cfg = ControllerConfig(workspace=((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), n_agents=1, d_min=0.5)
    ctl = CoverageController(cfg)
    centres = ctl.fine.centres(np.arange(ctl.fine.shape[0] * ctl.fine.shape[1]))
    x, y = centres.T
    square = (x > 3.0) & (x < 5.0) & (y > 3.0) & (y < 5.0)
    blob = (x > 5.0) & (x < 5.5) & (y > 3.9) & (y < 4.1)             # one claim, merged: 0.5 m toward the agent
    ctl.map.set_evidence(np.where(square, 8, np.where(blob, 1, 0)).reshape(ctl.fine.shape))
    ctl.map.explored = np.ones(ctl.coarse.shape, dtype=bool)
    at = (7.0, 4.0)
    _, diag = ctl.step(np.array([at]), [empty(at, agent=0, r=0.5)], 0.0)
    assert diag.assignment[0] == 0 and diag.n_clusters == 1
    ctl.map.set_evidence(np.where(square, 8, 0).reshape(ctl.fine.shape))   # the blob cleared by another's look
    labels, k = ctl.map.clusters(ctl.config.allocation.merge_distance)
    flat = labels.ravel()
    d_flat, d_pts, d_lab, _ = ctl._detected_cells(k, flat, ctl.fine.cell_area)
    prev = ctl._previous_seats(ctl._prev_cell.copy(), flat, d_pts, d_lab, np.array([at]), core_cell=ctl._prev_core)
    assert int(prev[0]) == 0
