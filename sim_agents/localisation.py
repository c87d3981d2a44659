"""A simulated robot's TF the nav2 way: odometry that drifts, and a localiser that corrects it.

Per robot, the true pose ``P`` (the world's, in the map frame) and the true odometry frame ``F``
(``map -> odom`` as it really is) give the odometry ``O = F^-1 P`` (``odom -> base_link``).  ``F``
drifts as wheel odometry does, with the distance travelled: a seeded random walk of ``drift``
m/sqrt(m) in x and y and ``yaw_drift`` rad/sqrt(m) in heading about the robot's place, so the
odometry is continuous, still while the robot stands, and wrong by more and more as it drives.
The localiser publishes its estimate ``L`` of ``F`` at ``rate_hz`` (AMCL's and slam_toolbox's
``map -> odom``), post-dated by ``transform_tolerance`` as they do (so that a lookup at the
odometry's time needs no extrapolation).
It tracks ``F`` to within ``noise`` m, and now and then (exponential gaps of mean
``jump_period`` s) loses itself by ``jump`` m in a random direction for ``jump_duration`` s, then
relocalises: both are jumps of ``map -> odom`` that move the robot in the map without any motion.

Pure numpy: :class:`~sim_agents.sim_node.SimAgentsNode` publishes what it computes
(``tf_cdr``); tests drive it directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Localisation", "LocalisationSettings"]


@dataclass(frozen=True)
class LocalisationSettings:
    """The drift and the localiser of :class:`Localisation` (see the module's docstring).

    Attributes
    ----------
    drift : float
        m/sqrt(m) of the odometry frame's random walk in x and y (per metre travelled).
    yaw_drift : float
        rad/sqrt(m) of its random walk in heading (about the robot's place).
    rate_hz : float
        The localiser's rate (``map -> odom`` messages a second).
    transform_tolerance : float
        Seconds ``map -> odom`` is post-dated (AMCL's ``transform_tolerance``, slam_toolbox's
        ``transform_timeout``); at least one localiser period.
    noise : float
        Metres of error of the localiser's estimate while it is localised.
    jump, jump_duration, jump_period : float
        Metres the localiser is off when lost, seconds it stays lost, mean seconds between losses
        (inf: never).
    """

    drift: float = 0.05
    yaw_drift: float = 0.01
    rate_hz: float = 10.0
    transform_tolerance: float = 0.2
    noise: float = 0.005
    jump: float = 0.25
    jump_duration: float = 1.0
    jump_period: float = 8.0

    def __post_init__(self) -> None:
        for name in ("drift", "yaw_drift", "noise", "jump", "jump_duration"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {v!r}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive finite number, got {self.rate_hz!r}")
        if not (math.isfinite(self.transform_tolerance) and self.transform_tolerance >= 1.0 / self.rate_hz):
            raise ValueError(f"transform_tolerance must be at least one localiser period ({1.0 / self.rate_hz:g} s), "
                             f"got {self.transform_tolerance!r}")
        if not (self.jump_period > 0):
            raise ValueError(f"jump_period must be positive (inf: never), got {self.jump_period!r}")


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar ``a * b`` of (N, 3) ``(x, y, yaw)`` rows."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.column_stack([a[:, 0] + c * b[:, 0] - s * b[:, 1], a[:, 1] + s * b[:, 0] + c * b[:, 1],
                            a[:, 2] + b[:, 2]])


def _inverse(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.column_stack([-(c * a[:, 0] + s * a[:, 1]), s * a[:, 0] - c * a[:, 1], -a[:, 2]])


class Localisation:
    """Drifting odometry frames and a localiser for ``n`` robots.

    Parameters
    ----------
    n : int
    settings : LocalisationSettings
    seed : int
    """

    def __init__(self, n: int, settings: LocalisationSettings, *, seed: int) -> None:
        self.n = int(n)
        self.settings = settings
        self._rng = np.random.default_rng([int(seed), 0x7F])
        self.frame = np.zeros((self.n, 3))               # F: the true map -> odom
        self._offset = np.zeros((self.n, 2))             # the localiser's error while lost
        self._lost_until = np.full(self.n, -np.inf)
        self._next_loss = self._gaps(np.zeros(self.n))
        self._t = 0.0
        self._last: np.ndarray | None = None             # the true poses at the last advance
        self._next_publish = 0.0
        self.jumps = 0                                   # losses and relocalisations so far

    def _gaps(self, t: np.ndarray) -> np.ndarray:
        """The times of the next losses after the times ``t`` (K,)."""
        p = self.settings.jump_period
        if not math.isfinite(p) or self.settings.jump <= 0:
            return np.full(len(t), np.inf)
        return t + self._rng.exponential(p, size=len(t))

    def advance(self, t: float, poses: np.ndarray) -> None:
        """Drift the odometry frames with the motion up to time ``t`` (s), the robots now at the true ``poses``
        (N, 3), and update who is lost."""
        dt = t - self._t
        poses = np.asarray(poses, dtype=float).reshape(self.n, 3)
        if self._last is None:
            self._last = poses.copy()
        if dt <= 0:
            return
        st = self.settings
        self._t = t
        travelled = np.hypot(*(poses[:, :2] - self._last[:, :2]).T)
        self._last = poses.copy()
        walk = self._rng.normal(size=(self.n, 3)) * np.sqrt(travelled)[:, None]
        dyaw = walk[:, 2] * st.yaw_drift
        # a heading error about the robot's place: F' = T(P) R(dyaw) T(-P) F, then a shift
        c, s = np.cos(dyaw), np.sin(dyaw)
        rx, ry = self.frame[:, 0] - poses[:, 0], self.frame[:, 1] - poses[:, 1]
        self.frame[:, 0] = poses[:, 0] + c * rx - s * ry + walk[:, 0] * st.drift
        self.frame[:, 1] = poses[:, 1] + s * rx + c * ry + walk[:, 1] * st.drift
        self.frame[:, 2] += dyaw
        found = (self._lost_until <= t) & np.any(self._offset != 0.0, axis=1)
        self._offset[found] = 0.0
        lose = self._next_loss <= t
        if lose.any():
            angle = self._rng.uniform(0.0, 2 * math.pi, size=int(lose.sum()))
            self._offset[lose] = st.jump * np.column_stack([np.cos(angle), np.sin(angle)])
            self._lost_until[lose] = t + st.jump_duration
            self._next_loss[lose] = self._gaps(np.full(int(lose.sum()), t + st.jump_duration))
        self.jumps += int(found.sum() + lose.sum())

    def odometry(self, poses: np.ndarray) -> np.ndarray:
        """(N, 3) ``odom -> base_link`` of the true poses ``poses`` (N, 3): ``F^-1 P``."""
        return _compose(_inverse(self.frame), np.asarray(poses, dtype=float).reshape(self.n, 3))

    def due(self, t: float) -> bool:
        """Whether the localiser publishes at time ``t`` (once a period, on the first tick at or after it)."""
        if t + 1e-9 < self._next_publish:
            return False
        period = 1.0 / self.settings.rate_hz
        self._next_publish = (math.floor(t / period + 1e-6) + 1) * period
        return True

    def estimate(self) -> np.ndarray:
        """(N, 3): the localiser's ``map -> odom`` now (stamp it ``t + transform_tolerance``)."""
        noise = self._rng.normal(size=(self.n, 2)) * self.settings.noise
        out = self.frame.copy()
        out[:, :2] += noise + self._offset
        return out
