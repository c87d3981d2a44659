"""The paper's three simulations, headless, end to end: the table of the core issue.

| scenario          | all agents sense a target by 64 s | min pairwise distance | agents per target |
| paper_two_areas   | yes                                | >= 0.64 at every step  | 5, 5              |
| paper_three_areas | yes                                | >= 0.52                | 5, 5, 5           |
| paper_three_sizes | yes                                | >= 0.52                | 6, 5, 4           |

One parameter set serves all three; a fourth scenario with other shapes
(an L, a triangle, a disc-like polygon) checks it is not tuned to squares.
"""


import numpy as np
import pytest

from coverage_controller.results import compute_metrics
from coverage_controller.scenarios import load_scenario, parse_scenario
from coverage_controller.tools.headless import run_headless

PAPER = [
    ("paper_two_areas", 0.64, [5, 5]),
    ("paper_three_areas", 0.52, [5, 5, 5]),
    ("paper_three_sizes", 0.52, [6, 5, 4]),
]


@pytest.mark.slow
@pytest.mark.parametrize("name,d_min,split", PAPER)
def test_paper_scenario_reaches_the_papers_claims(name, d_min, split):
    sc = load_scenario(name)
    assert sc.simulation.duration == 64 and sc.controller.d_min == d_min
    run = run_headless(sc)
    m = compute_metrics(run)
    assert m["all_sensing"], m
    assert m["time_all_sensing_s"] is not None and m["time_all_sensing_s"] <= 64
    assert m["min_pairwise_distance_m"] >= d_min, m
    assert m["d_min_violations"] == 0
    assert m["agents_per_target"] == split, m
    assert m["qp_fallbacks"] == 0
    assert m["max_speed_commanded_mps"] <= sc.agents.max_speed + 1e-9


def test_paper_scenarios_share_one_parameter_set():
    configs = [load_scenario(name).controller for name, _, _ in PAPER]
    strip = [c.__class__.__name__ for c in configs]
    assert len(set(strip)) == 1
    for c in configs[1:]:
        for field in ("gain", "gamma", "rate_hz", "grid_resolution", "density", "exploration", "allocation", "cbf"):
            assert getattr(c, field) == getattr(configs[0], field), field


OTHER_SHAPES = """
name: mixed_shapes
workspace: [[0, 0], [12, 0], [12, 10], [0, 10]]
targets:
  - [[1, 1], [4, 1], [4, 2], [2, 2], [2, 4], [1, 4]]
  - [[8, 1], [11, 1], [9.5, 3.5]]
  - [[6.0, 8.6], [6.9, 8.2], [7.3, 7.4], [6.9, 6.6], [6.0, 6.2], [5.1, 6.6], [4.7, 7.4], [5.1, 8.2]]
agents:
  positions: [[5, 4], [6, 4], [7, 4], [5, 5], [6, 5], [7, 5], [5.5, 3], [6.5, 3], [5.5, 6], [6.5, 6]]
controller: {d_min: 0.5}
simulation: {duration: 90, snapshot_times: [0, 90]}
"""


@pytest.mark.slow
def test_other_shapes_and_positions_are_found_and_covered():
    sc = parse_scenario(OTHER_SHAPES)
    m = compute_metrics(run_headless(sc))
    assert m["all_sensing"], m
    assert m["min_pairwise_distance_m"] >= 0.5
    assert all(c >= 2 for c in m["agents_per_target"]), m
    assert sum(m["agents_per_target"]) == 10


def test_headless_run_is_deterministic():
    sc = load_scenario("paper_two_areas").with_overrides(duration=3.0)
    a, b = run_headless(sc), run_headless(sc)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.commands, b.commands)


def test_the_worlds_reports_are_the_parts_of_each_disk_inside_the_targets():
    """World.sense's vectorised GEOS calls give, agent by agent, what one intersection per disk gives."""
    import shapely

    from sim_agents.world import World

    sc = load_scenario("swarm_200")
    rng = np.random.default_rng(11)
    union = shapely.union_all([shapely.Polygon(t) for t in sc.targets])
    for _ in range(5):
        pos = rng.uniform(0.0, 40.0, (sc.agents.n, 2))
        reports = World(targets=sc.targets, positions=pos, sensor_radius=1.5, max_speed=0.5).sense()
        assert 10 < sum(r.detected for r in reports) < sc.agents.n
        for i, rep in enumerate(reports):
            disk = shapely.buffer(shapely.Point(pos[i]), 1.5, quad_segs=16)
            # in the precision a Detection carries them (Point32: float32)
            want = [np.asarray(p.exterior.coords)[:-1].astype(np.float32).astype(float)
                    for p in shapely.get_parts(shapely.intersection(disk, union))
                    if isinstance(p, shapely.Polygon) and p.area > 0]
            assert rep.agent == i and rep.origin == tuple(pos[i]) and rep.detected == bool(want)
            assert len(rep.polygons) == len(want)
            assert all(np.array_equal(a, b) for a, b in zip(rep.polygons, want))


# ---------------------------------------------------------------------------------------------- issue 14


def test_grid_4x4_simulate_writes_its_metrics_bag_and_figures(tmp_path, capsys):
    """The report of issue #14: 16 agents on a 4 x 4 grid 0.7 m apart ran, then died in the figures and wrote
    nothing.  A short run of the built-in scenario through the CLI writes everything."""
    import json

    from coverage_controller.bag import validate
    from coverage_controller.cli.main import main

    out = tmp_path / "grid"
    assert main(["simulate", "grid_4x4", "--duration", "3", "--out", str(out), "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario"] == "grid_4x4" and metrics["agents"] == 16 and metrics["d_min_violations"] == 0
    assert (out / "run.npz").is_file()
    assert validate(out / "bag").ok
    for name in ("snapshots.png", "min_distance.png", "trajectories.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert "wrote" in capsys.readouterr().err


@pytest.mark.slow
def test_grid_4x4_covers_the_four_corner_targets():
    sc = load_scenario("grid_4x4")
    assert sc.agents.n == 16 and sc.simulation.duration == 80
    m = compute_metrics(run_headless(sc))
    assert m["all_sensing"] and m["sensing_at_end"] == 16, m
    assert m["agents_per_target"] == [4, 4, 4, 4], m
    assert m["min_pairwise_distance_m"] >= 0.5 and m["d_min_violations"] == 0 and m["qp_fallbacks"] == 0
