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
