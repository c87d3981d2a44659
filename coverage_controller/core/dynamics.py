"""A robot's dynamics as declared: how fast its velocity can follow a command.

The paper's agents are single integrators (eq. 7): the velocity *is* the
command.  A real base has mass and a drive loop: its velocity approaches the
command at a bounded acceleration, after a transport and driver latency, and
often with a first-order lag.  :class:`Dynamics` declares that, with the
names of nav2's ``velocity_smoother`` (``max_accel``, ``max_decel``; nav2 keeps
them as ``[vx, vy, wz]`` arrays with ``max_decel`` negative, here the linear
and angular magnitudes are separate positive numbers).

It is the ONE model of it, used by

* the peer checks (:class:`~.health.PeerMonitor`): how long after a command
  change the response may still lie between the old and the new command
  (:meth:`Dynamics.response_window`);
* the barrier: the distance a robot needs to stop from a speed
  (:meth:`Dynamics.braking_distance`), added to its safety radius;
* the output: the next command the robot can follow given the previous one
  (:meth:`Dynamics.rate_limit`, nav2's ``applyConstraints``);
* the simulator's plant (:class:`Plant`), headless and live.

The default (every limit ``inf``, no latency, no lag) is the single
integrator: nothing changes, so the paper runs stay bit for bit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .checks import finite_positive, require

__all__ = ["DYNAMICS_KEYS", "Dynamics", "Plant", "reachable_speed", "speed_now"]

#: the keys of a scenario's ``dynamics`` mapping (and the simulator's options) besides ``declared``
DYNAMICS_KEYS = ("max_accel", "max_decel", "max_angular_accel", "max_angular_decel", "latency", "time_constant",
                 "speed_factor")


def _limit(value: float, key: str) -> None:
    require(isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0, key,
            f"must be a positive number (inf: no limit), got {value!r}")


@dataclass(frozen=True)
class Dynamics:
    """A robot's velocity response to its commands.

    Attributes
    ----------
    max_accel, max_decel : float
        Linear acceleration and deceleration limits (m/s^2, > 0; ``inf``:
        none).  Accelerating is a command of larger magnitude and the same
        sign (the same half-plane for a holonomic robot), as in nav2's
        velocity_smoother; anything else is decelerating.
    max_angular_accel, max_angular_decel : float
        The same for the turn rate (rad/s^2; unicycles only).
    latency : float
        Seconds from a command's publication until the base starts to follow
        it (transport, the driver's loop): >= 0.
    time_constant : float
        Optional first-order lag (s) of the velocity towards the (delayed,
        rate-limited) command; 0: none.
    speed_factor : float
        Of the plant only (the simulator): the base reaches ``speed_factor``
        times its command (a worn or loaded drive), in (0, 1].  Never
        declared to the controller: a robot slower than commanded is judged
        by what it does.
    """

    max_accel: float = math.inf
    max_decel: float = math.inf
    max_angular_accel: float = math.inf
    max_angular_decel: float = math.inf
    latency: float = 0.0
    time_constant: float = 0.0
    speed_factor: float = 1.0

    def __post_init__(self) -> None:
        for key in ("max_accel", "max_decel", "max_angular_accel", "max_angular_decel"):
            _limit(getattr(self, key), key)
        finite_positive(self.latency, "latency", allow_zero=True)
        finite_positive(self.time_constant, "time_constant", allow_zero=True)
        finite_positive(self.speed_factor, "speed_factor")
        require(self.speed_factor <= 1.0, "speed_factor", f"must be in (0, 1], got {self.speed_factor!r}")

    @property
    def limited(self) -> bool:
        """Whether the response differs from the single integrator in timing (a limit, a latency or a lag)."""
        return (math.isfinite(self.max_accel) or math.isfinite(self.max_decel)
                or math.isfinite(self.max_angular_accel) or math.isfinite(self.max_angular_decel)
                or self.latency > 0 or self.time_constant > 0)

    @property
    def single_integrator(self) -> bool:
        """The paper's agent: velocity = command, at once (nothing to integrate)."""
        return not self.limited and self.speed_factor == 1.0

    # ------------------------------------------------------------------ the barrier

    def braking_distance(self, speed: np.ndarray | float) -> np.ndarray:
        """Metres a robot at ``speed`` (m/s) covers before it stands, once a zero command is published.

        ``speed * (latency + time_constant) + speed^2 / (2 max_decel)``: the
        latency at full speed, the lag of a first-order response (its
        integral of the velocity deficit), the braking at the limit.
        """
        s = np.abs(np.asarray(speed, dtype=float))
        brake = s * s / (2.0 * self.max_decel) if math.isfinite(self.max_decel) else np.zeros_like(s)
        return s * (self.latency + self.time_constant) + brake

    def stopping_margin(self, measured_speed: np.ndarray, sent_speed: np.ndarray, *, period: float,
                        max_speed: float, bound: np.ndarray | None = None) -> np.ndarray:
        """(N,) float: metres each robot may still cover once this step's command is a stop (the barrier's margin).

        :meth:`braking_distance` from the speed it may have when the command starts to act: the larger of
        its measured speed and the speed last sent (at most ``bound``: :func:`speed_now`), plus what it can
        gain over one ``period`` and the latency, at most ``max_speed``.
        """
        speed = reachable_speed(measured_speed, sent_speed, accel=self.max_accel, latency=self.latency,
                                period=period, max_speed=max_speed, bound=bound)
        return np.asarray(self.braking_distance(speed), dtype=float)

    # ------------------------------------------------------------------ the peer checks

    def response_window(self, *, max_speed: float, max_angular_speed: float = 0.0) -> float:
        """Seconds after a command change during which the response may still be between the old and the new.

        The latency, the time to swing from ``-max_speed`` to ``max_speed``
        at the slower of the two limits (the same for the turn rate), and
        four time constants (98 % of a first-order step).
        """
        a = min(self.max_accel, self.max_decel)
        swing = 2.0 * max_speed / a if math.isfinite(a) else 0.0
        aw = min(self.max_angular_accel, self.max_angular_decel)
        if max_angular_speed > 0 and math.isfinite(aw):
            swing = max(swing, 2.0 * max_angular_speed / aw)
        return self.latency + swing + 4.0 * self.time_constant

    # ------------------------------------------------------------------ the output

    def rate_limit(self, previous: np.ndarray, target: np.ndarray, dt: float, *, unicycle: bool) -> np.ndarray:
        """The command nearest ``target`` reachable from ``previous`` within ``dt`` (body frame ``(vx, vy, wz)``).

        A unicycle's ``vx`` and ``wz`` are limited per axis (nav2's
        ``applyConstraints``); a holonomic robot's ``(vx, vy)`` as one
        vector, so that its direction is kept (nav2's ``scale_velocities``).

        Parameters
        ----------
        previous, target : (N, 3) float
        dt : float

        Returns
        -------
        (N, 3) float
            Between ``previous`` and ``target`` component-wise (unicycle) or on
            the segment between them (holonomic).
        """
        prev = np.asarray(previous, dtype=float).reshape(-1, 3)
        tgt = np.asarray(target, dtype=float).reshape(-1, 3)
        out = tgt.copy()
        if unicycle:
            for axis, acc, dec in ((0, self.max_accel, self.max_decel),
                                   (2, self.max_angular_accel, self.max_angular_decel)):
                out[:, axis] = _axis_limit(prev[:, axis], tgt[:, axis], acc, dec, dt)
            return out
        if not (math.isfinite(self.max_accel) or math.isfinite(self.max_decel)):
            return out
        dv = tgt[:, :2] - prev[:, :2]
        size = np.hypot(dv[:, 0], dv[:, 1])
        speeding = (np.hypot(tgt[:, 0], tgt[:, 1]) >= np.hypot(prev[:, 0], prev[:, 1])) & (
            np.sum(tgt[:, :2] * prev[:, :2], axis=1) >= 0.0)
        step = np.where(speeding, self.max_accel, self.max_decel) * dt
        scale = np.where(size > step, step / np.maximum(size, 1e-300), 1.0)
        out[:, :2] = prev[:, :2] + scale[:, None] * dv
        return out


def _axis_limit(prev: np.ndarray, tgt: np.ndarray, acc: float, dec: float, dt: float) -> np.ndarray:
    """nav2 velocity_smoother's per-axis constraint: accelerate within ``acc``, otherwise within ``dec``."""
    speeding = (np.abs(tgt) >= np.abs(prev)) & (prev * tgt >= 0.0)
    step = np.where(speeding, acc, dec) * dt
    return prev + np.clip(tgt - prev, -step, step)


def speed_now(measured_speed: np.ndarray, sent_speed: np.ndarray, *, previous: np.ndarray | None, accel: float,
              elapsed: float) -> np.ndarray:
    """(N,) float: the speed a robot may have now.

    The larger of its measured speed (which may lag) and the speed last sent (which it may not have reached),
    and, with ``previous`` (this bound ``elapsed`` seconds ago), at most that plus what it can gain at
    ``accel`` since: a base that brakes and speeds up at ``accel`` cannot be faster.  Without that limit a
    command of full speed counted as full speed at the next step, though the base had gained ``accel T``
    (0.025 m/s at 0.5 m/s² and 20 Hz): the stopping disk swung between a few millimetres and half a metre
    from one step to the next, and held a robot near a wall every other step.
    """
    now = np.maximum(np.asarray(measured_speed, dtype=float), np.asarray(sent_speed, dtype=float))
    if previous is None or not math.isfinite(accel):
        return now
    limit = np.asarray(previous, dtype=float) + accel * max(float(elapsed), 0.0)
    return np.where(np.isfinite(limit), np.minimum(now, limit), now)      # (a bound that is not finite: none)


def reachable_speed(measured_speed: np.ndarray, sent_speed: np.ndarray, *, accel: float, latency: float,
                    period: float, max_speed: float, bound: np.ndarray | None = None) -> np.ndarray:
    """(N,) float: the speed a robot may have when this step's command starts to act.

    The larger of its measured speed and the speed last sent (at most ``bound``, the :func:`speed_now` of
    this step, when given), plus what it can gain at ``accel`` over one ``period`` and the ``latency``, at
    most ``max_speed`` (``accel`` inf: ``max_speed``).
    """
    gain = accel * (period + latency) if math.isfinite(accel) else math.inf
    now = np.maximum(np.asarray(measured_speed, dtype=float), np.asarray(sent_speed, dtype=float))
    if bound is not None:
        now = np.minimum(now, np.asarray(bound, dtype=float))
    return np.minimum(now + gain, max_speed)


class Plant:
    """The simulator's integration of :class:`Dynamics`: body-frame commands in, applied velocities out.

    Parameters
    ----------
    dynamics : Dynamics
    n_agents : int
    unicycle : bool
        Rate limits per axis (``vx`` and ``wz``) rather than on the ``(vx, vy)`` vector.

    Attributes
    ----------
    velocity : (N, 3) float
        The body-frame velocity the bases have now.
    """

    def __init__(self, dynamics: Dynamics, n_agents: int, *, unicycle: bool) -> None:
        self.dynamics = dynamics
        self.unicycle = bool(unicycle)
        self.velocity = np.zeros((int(n_agents), 3))
        self._queue: deque[tuple[float, np.ndarray]] = deque()
        self._in_force = np.zeros((int(n_agents), 3))
        self.t = 0.0

    def step(self, commands: np.ndarray, dt: float) -> np.ndarray:
        """Take the commands published now, advance ``dt``; returns the velocity to integrate over it, ``(N, 3)``.

        A command acts ``latency`` seconds after it was published (the latest
        one that old is in force); the velocity moves towards ``speed_factor``
        times it through the first-order lag and within the rate limits.
        """
        d = self.dynamics
        cmd = np.nan_to_num(np.asarray(commands, dtype=float).reshape(self.velocity.shape))
        self._queue.append((self.t, cmd.copy()))
        while self._queue and self._queue[0][0] <= self.t - d.latency + 1e-12:
            self._in_force = self._queue.popleft()[1]
        target = d.speed_factor * self._in_force
        if d.time_constant > 0:
            target = self.velocity + (target - self.velocity) * (1.0 - math.exp(-dt / d.time_constant))
        self.velocity = d.rate_limit(self.velocity, target, dt, unicycle=self.unicycle)
        self.t += dt
        return self.velocity.copy()
