"""The paper's figures drawn from runs nobody tuned for (degenerate start layouts, issue #14)."""

from __future__ import annotations

import numpy as np

from coverage_controller.results import RunData, Snapshot
from coverage_controller.tools.plotting import plot_all

SQUARE = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]


def grid_4x4(noise_seed: int | None = None) -> np.ndarray:
    """16 sites 0.7 m apart on a 4 x 4 grid centred in the square; with a seed, off by 1e-15 m rounding noise."""
    sites = np.stack(np.meshgrid(*[5.0 + (np.arange(4) - 1.5) * 0.7] * 2), axis=-1).reshape(-1, 2)
    return sites if noise_seed is None else sites + np.random.default_rng(noise_seed).uniform(-1e-15, 1e-15, (16, 2))


def test_the_figures_draw_the_4x4_grid_of_issue_14(tmp_path):
    exact, held = grid_4x4(), grid_4x4(4)           # seed 4: TopologyException in GEOS's Voronoi
    ys, xs = np.mgrid[0:100, 0:100] * 0.1 + 0.05
    density = (0.1 + np.exp(-((xs - 1.5) ** 2 + (ys - 1.5) ** 2))).astype(np.float32)
    snaps = [Snapshot(t=t, positions=p, density=density, origin=np.zeros(2), resolution=0.1)
             for t, p in ((0.0, exact), (1.0, held))]
    positions = np.stack([exact, held, held])
    run = RunData(scenario="grid_4x4", scenario_text="", workspace=np.array(SQUARE),
                  targets=[np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]])], d_min=0.5,
                  sensor_radius=0.3, dt=0.5, t=np.array([0.0, 0.5, 1.0]), positions=positions,
                  commands=np.zeros_like(positions), sensing=np.zeros((3, 16), dtype=bool),
                  min_distance=np.full(3, 0.7), cost=np.zeros(3), qp_ok=np.ones(3, dtype=bool),
                  step_ms=np.zeros(3), snapshots=snaps)
    paths, failed = plot_all(run, tmp_path)
    assert not failed
    assert [p.name for p in paths] == ["snapshots.png", "min_distance.png", "trajectories.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_on_a_map_the_snapshots_draw_the_geodesic_cells_which_meet_only_through_the_door():
    """Two rooms, a wall at x = 2 with a door at its top (y 1.5 .. 2): the cells of an agent in each room meet
    in the door alone (straight Voronoi boundaries would run down the whole wall)."""
    import matplotlib.pyplot as plt

    from coverage_controller.core.world_map import rasterise_obstacles
    from coverage_controller.results import WallImage
    from coverage_controller.tools.plotting import _geodesic_lines, _geodesic_partition

    ws = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]])
    world = rasterise_obstacles(workspace=ws, obstacles=[[(1.9, 0.0), (2.1, 0.0), (2.1, 1.4), (1.9, 1.4)]],
                                resolution=0.05)
    walls, raster = _geodesic_partition(WallImage.of(world), ws)
    fig, ax = plt.subplots()
    _geodesic_lines(ax, np.array([[1.0, 0.5], [3.0, 0.5]]), walls, raster)
    segs = np.array([np.asarray(s) for c in ax.collections for s in c.get_segments()])
    plt.close(fig)
    assert segs.ndim == 3 and len(segs) > 0
    assert segs[:, :, 1].min() >= 1.4 - 1e-9, segs[:, :, 1].min()          # only in the door's gap
