"""The simulator's drifting odometry and localiser (sim_agents/localisation.py): seeded, and what it promises."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_agents.localisation import Localisation, LocalisationSettings


def _drive(loc: Localisation, steps: int, *, speed: float = 0.5, dt: float = 0.05):
    poses = np.zeros((loc.n, 3))
    poses[:, 1] = np.arange(loc.n)
    out = []
    for k in range(1, steps + 1):
        poses[:, 0] += speed * dt
        loc.advance(k * dt, poses)
        odom = loc.odometry(poses)
        est = loc.estimate()
        out.append((poses.copy(), odom, est))
    return out


def test_seeded_and_repeatable() -> None:
    a = _drive(Localisation(3, LocalisationSettings(), seed=5), 100)
    b = _drive(Localisation(3, LocalisationSettings(), seed=5), 100)
    c = _drive(Localisation(3, LocalisationSettings(), seed=6), 100)
    np.testing.assert_array_equal(a[-1][1], b[-1][1])
    assert not np.array_equal(a[-1][1], c[-1][1])


def test_odometry_drifts_with_distance_and_the_localiser_puts_it_back() -> None:
    loc = Localisation(4, LocalisationSettings(jump_period=math.inf), seed=1)
    still = Localisation(4, LocalisationSettings(jump_period=math.inf), seed=1)
    run = _drive(loc, 400)
    stand = _drive(still, 400, speed=0.0)
    truth, odom, est = run[-1]
    assert np.abs(odom[:, :2] - truth[:, :2]).max() > 0.05           # 10 m of driving: visibly off
    np.testing.assert_allclose(stand[-1][1], stand[-1][0], atol=1e-12)   # standing still: no drift
    # the localiser's map -> odom times the odometry is the truth, up to its noise
    c, s = np.cos(est[:, 2]), np.sin(est[:, 2])
    x = est[:, 0] + c * odom[:, 0] - s * odom[:, 1]
    y = est[:, 1] + s * odom[:, 0] + c * odom[:, 1]
    assert np.hypot(x - truth[:, 0], y - truth[:, 1]).max() < 5 * LocalisationSettings().noise


def test_a_lost_localiser_is_off_by_the_jump_then_relocalises() -> None:
    st = LocalisationSettings(jump=0.4, jump_period=2.0, jump_duration=1.0, noise=0.0, drift=0.0, yaw_drift=0.0)
    loc = Localisation(1, st, seed=2)
    errors = [float(np.hypot(*(e[0, :2]))) for _, _, e in _drive(loc, 400)]
    assert max(errors) == pytest.approx(0.4) and min(errors) == 0.0
    assert loc.jumps >= 2


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="transform_tolerance"):
        LocalisationSettings(transform_tolerance=0.01)
    with pytest.raises(ValueError, match="drift"):
        LocalisationSettings(drift=-1.0)


def test_the_localiser_publishes_at_its_rate() -> None:
    loc = Localisation(1, LocalisationSettings(rate_hz=10.0), seed=0)
    due = [k for k in range(40) if loc.due(k * 0.05)]
    assert due == list(range(0, 40, 2))
