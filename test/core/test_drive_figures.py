"""The figures of a run's drive (coverage_controller/tools/drive_figures.py) on arrays whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from coverage_controller.tools.drive_figures import command_figures, held_figures, turn_flips_at_rest


def test_held_share_and_most_at_once() -> None:
    held = np.zeros((10, 4), dtype=bool)
    held[2:4, 1] = True
    held[3, 2:] = True
    assert held_figures(held) == (pytest.approx(4 / 40), 3)
    assert held_figures(np.zeros((0, 4), dtype=bool)) == (0.0, 0)


def test_reverse_shares_count_moving_commands_only() -> None:
    v = np.array([[[0.5, 0, 0.0], [0.0, 0, 0.0], [-0.2, 0, 0.0], [-0.5, 0, 1.0], [np.nan, np.nan, np.nan],
                   [0.0, 0, 0.5]]])
    moving, rev, full = command_figures(v, max_speed=0.5)
    assert moving == 4 and rev == pytest.approx(2 / 4) and full == pytest.approx(1 / 4)
    assert command_figures(np.zeros((3, 2, 3)), max_speed=0.5) == (0, 0.0, 0.0)


def test_turn_flips_count_sign_changes_at_rest_only() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0, 30, 0.05)
    n_t = len(t)
    pos = np.zeros((n_t, 2, 2))
    pos[:, 1, 0] = 0.2 * t                                   # agent 1 drives: never at rest
    pos[:, 0] += rng.uniform(-0.002, 0.002, (n_t, 2))        # agent 0 sits within 1 cm
    turn = np.tile(np.where(np.arange(n_t) % 2, 0.3, -0.3)[:, None], (1, 2))   # flips every step
    rest_min, flips = turn_flips_at_rest(t, pos, turn)
    first = int(np.searchsorted(t, 1.0 - 1e-9))              # a whole second of history first
    assert flips[1] == 0 and flips[0] == n_t - first - 1
    assert rest_min[0] == pytest.approx((n_t - first) * 0.05 / 60) and rest_min[1] == 0
    turn[:, 0] = 1e-4                                       # below TURN_EPS: no flips
    assert turn_flips_at_rest(t, pos, turn)[1][0] == 0
    pos[n_t // 2, 0] = np.nan                               # unknown: not at rest for a window
    assert turn_flips_at_rest(t, pos, -turn * 0 + np.where(np.arange(n_t) % 2, 0.3, -0.3)[:, None])[1][0] < flips[0]
