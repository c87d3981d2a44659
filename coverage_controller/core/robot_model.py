"""The robot models: how the core's world-frame point velocity becomes a robot's command, and back.

The core controls one point per agent with the single integrator of eq. (7),
``p' = u``.  A **holonomic** robot is that point: its command is
``(linear.x, linear.y) = u`` with yaw held at 0 (body frame = world frame).
A **unicycle** (a differential-drive base) cannot move sideways; the core
controls its look-ahead point ``p + l (cos th, sin th)`` instead, which the
near-identity diffeomorphism drives exactly with ``v = (cos th, sin th) . u``
and ``w = (-sin th, cos th) . u / l``.  Its turn-rate limit becomes two linear
rows of the CBF-QP, and every pair's ``d_min`` grows by ``2 l`` so that the
bodies keep ``d_min`` while the controlled points keep ``d_min + 2 l``.

:class:`RobotModel` is the one place of that mapping: the controller node, the
simulator, the headless runner and the bag tools all use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

__all__ = ["AUTOMATIC", "HOLONOMIC", "ROBOT_MODELS", "UNICYCLE", "GuardResult", "RobotModel", "saturate",
           "UNICYCLE_GOAL_DEADBAND", "UNICYCLE_REVERSE_SPEED", "single_integrator_step", "turn_rate_rows",
           "unicycle_displacement"]

HOLONOMIC = "holonomic"
UNICYCLE = "unicycle"
ROBOT_MODELS = (HOLONOMIC, UNICYCLE)

#: a robot setting's "automatic" value (:class:`RobotModel`: chosen by the kind)
AUTOMATIC = -1.0
#: a unicycle's automatic reverse-speed limit (m/s): measured on MuJoCo differential drives at 0.5 m/s^2, the
#: share of full-speed reverse-and-turn commands went from 0.6 % to 0 and the agent-steps held as not following
#: their commands from 2.8 % to 1.4 % (docs/safety.md, "Commands a differential drive can follow")
UNICYCLE_REVERSE_SPEED = 0.1
#: a unicycle's automatic goal deadband (m): 3 cm, 30 % of the default look-ahead; with it the turn command's sign
#: flips at rest went from 11.6 to 1.2 a minute on the same runs
UNICYCLE_GOAL_DEADBAND = 0.03
#: a command faster than its limit by more than this relative amount is clamped (and counted: a bug)
_LIMIT_SLACK = 1e-9


def saturate(u: np.ndarray, max_speed: float) -> np.ndarray:
    """Scale each row of ``u`` (N, 2) down to norm ``max_speed`` if it is faster (actuator limit)."""
    v = np.array(u, dtype=float).reshape(-1, 2)
    speed = np.linalg.norm(v, axis=1)
    over = speed > max_speed
    v[over] *= (max_speed / speed[over])[:, None]
    return v


def single_integrator_step(positions: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Exact discretisation of ``p' = u`` over ``dt`` with ``u`` held constant.

    Parameters
    ----------
    positions : (N, 2) float
    u : (N, 2) float
    dt : float

    Returns
    -------
    (N, 2) float, a new array.
    """
    return np.asarray(positions, dtype=float) + dt * np.asarray(u, dtype=float)


def turn_rate_rows(headings: np.ndarray, *, lookahead: float, max_angular_speed: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """A unicycle's turn-rate limit as two linear rows on its look-ahead point's velocity.

    Through the near-identity diffeomorphism with look-ahead ``l``, the
    look-ahead point moves with ``u`` exactly and the body turns at
    ``w = (-sin(th) u_x + cos(th) u_y) / l``, so ``|w| <= w_max`` is
    ``|(-sin th, cos th) . u| <= l w_max``: linear in ``u``, hence a pair of
    QP rows (clipping ``w`` after the QP would move the point off ``u`` and
    break its barrier).

    Parameters
    ----------
    headings : (N,) float
    lookahead, max_angular_speed : float

    Returns
    -------
    dirs : (N, 2, 2) float
    bounds : (N, 2) float
    """
    th = np.asarray(headings, dtype=float).reshape(-1)
    lateral = np.column_stack([-np.sin(th), np.cos(th)])
    dirs = np.stack([lateral, -lateral], axis=1)
    bounds = np.full((len(th), 2), float(lookahead) * float(max_angular_speed))
    return dirs, bounds


def unicycle_displacement(yaw: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Exact displacement of unicycles over ``dt`` under constant ``(v, w)`` (zero-order hold).

    Parameters
    ----------
    yaw, v, w : (N,) float
        Headings (rad), forward speeds (m/s), turn rates (rad/s).
    dt : float

    Returns
    -------
    dxy : (N, 2) float
        World-frame displacement, on the arc a real unicycle drives.
    dyaw : (N,) float
        Heading change ``w dt``.
    """
    th = np.asarray(yaw, dtype=float).reshape(-1)
    v = np.asarray(v, dtype=float).reshape(-1)
    w = np.asarray(w, dtype=float).reshape(-1)
    dth = w * dt
    small = np.abs(dth) < 1e-9
    # straight-line limit where the turn is negligible; the arc otherwise
    safe_w = np.where(small, 1.0, w)
    dx = np.where(small, v * dt * np.cos(th + 0.5 * dth), v / safe_w * (np.sin(th + dth) - np.sin(th)))
    dy = np.where(small, v * dt * np.sin(th + 0.5 * dth), -v / safe_w * (np.cos(th + dth) - np.cos(th)))
    return np.column_stack([dx, dy]), dth


@dataclass(frozen=True)
class GuardResult:
    """The output guard's verdict on one step's velocities.

    Attributes
    ----------
    velocities : (N, 3) float
        What may go on the wire: finite, within the speed limits.
    non_finite : (N,) bool
        Rows that were not finite (sent as zero).
    clamped : (N,) bool
        Rows beyond a speed limit (clamped; the CBF-QP keeps the limits, so this is a bug).
    """

    velocities: np.ndarray
    non_finite: np.ndarray
    clamped: np.ndarray


@dataclass(frozen=True)
class RobotModel:
    """One robot model: the core's point, the body mapping, the ``d_min`` inflation, QP rows, limits.

    Parameters
    ----------
    kind : {"holonomic", "unicycle"}
    lookahead : float
        Look-ahead distance ``l`` (m) of the unicycle mapping (> 0; unused for holonomic robots).
    max_angular_speed : float
        Unicycle turn-rate limit (rad/s, > 0).
    max_reverse_speed : float
        Unicycle reverse-speed limit (m/s, >= 0; ``inf``: none; negative, the
        default: automatic, :data:`UNICYCLE_REVERSE_SPEED` for a unicycle and
        none for a holonomic robot): one more
        linear QP row ``-(cos th, sin th) . u <= max_reverse_speed`` (zero
        stays feasible, so the barrier's argument is untouched).  A goal
        behind the robot is then reached by turning first, as a
        torque-limited base can, instead of reversing at full speed while
        turning (which such a base does as a reverse that barely turns).
    goal_deadband : float
        Metres (>= 0; 0: none): once a controlled point is this close to its
        goal its nominal command is zero until it is twice as far (hysteresis),
        so that a unicycle at rest does not dither its heading (a look-ahead
        point 1 cm off its goal otherwise turns the body back and forth every
        step).  The barrier still acts on it.  Negative, the default:
        automatic, :data:`UNICYCLE_GOAL_DEADBAND` for a unicycle and 0 for a
        holonomic robot (which has no heading to dither: the paper's runs).

    Raises
    ------
    ConfigError
        An unknown kind or a non-positive length or rate (one line).
    """

    kind: str = HOLONOMIC
    lookahead: float = 0.1
    max_angular_speed: float = 2.0
    max_reverse_speed: float = AUTOMATIC
    goal_deadband: float = AUTOMATIC

    def __post_init__(self) -> None:
        if self.kind not in ROBOT_MODELS:
            raise ConfigError("robot_model", f"must be one of {', '.join(ROBOT_MODELS)}, got {self.kind!r}")
        uni = self.kind == UNICYCLE
        for key, automatic in (("max_reverse_speed", UNICYCLE_REVERSE_SPEED if uni else math.inf),
                               ("goal_deadband", UNICYCLE_GOAL_DEADBAND if uni else 0.0)):
            value = getattr(self, key)
            if isinstance(value, (int, float)) and not isinstance(value, bool) and value < 0:
                object.__setattr__(self, key, automatic)
        for key in ("lookahead", "max_angular_speed"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(key, f"must be a positive finite number, got {value!r}")
        for key in ("max_reverse_speed", "goal_deadband"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0):
                raise ConfigError(key, f"must be a number >= 0, got {value!r}")
        if not math.isfinite(self.goal_deadband):
            raise ConfigError("goal_deadband", f"must be finite, got {self.goal_deadband!r}")

    def overridable(self) -> dict[str, float]:
        """``max_reverse_speed`` and ``goal_deadband`` as defaults for settings that may change the kind: a
        value that is this kind's automatic one is given as :data:`AUTOMATIC` (so it follows the new kind)."""
        auto = RobotModel(kind=self.kind, lookahead=self.lookahead, max_angular_speed=self.max_angular_speed)
        return {key: AUTOMATIC if getattr(self, key) == getattr(auto, key) else float(getattr(self, key))
                for key in ("max_reverse_speed", "goal_deadband")}

    @property
    def reverse_row(self) -> bool:
        """Whether the unicycle's reverse speed is bounded by a QP row."""
        return self.unicycle and math.isfinite(self.max_reverse_speed)

    @property
    def unicycle(self) -> bool:
        return self.kind == UNICYCLE

    @property
    def d_min_inflation(self) -> float:
        """Metres added to ``d_min`` for the controlled points (``2 l`` for a unicycle, else 0)."""
        return 2.0 * self.lookahead if self.unicycle else 0.0

    @property
    def extra_rows(self) -> int:
        """Linear QP rows per agent of :meth:`qp_rows` (the unicycle's turn-rate limit: 2; its reverse limit: 1)."""
        return (2 + int(self.reverse_row)) if self.unicycle else 0

    def core_points(self, poses: np.ndarray) -> np.ndarray:
        """The points the core controls, ``(N, 2)``, of poses ``(N, 3)`` ``(x, y, yaw)``.

        Holonomic: ``(x, y)``.  Unicycle: the look-ahead points ``p + l (cos th, sin th)``.
        """
        pz = np.asarray(poses, dtype=float).reshape(-1, 3)
        if self.unicycle:
            return pz[:, :2] + self.lookahead * np.column_stack([np.cos(pz[:, 2]), np.sin(pz[:, 2])])
        return pz[:, :2].copy()

    def qp_rows(self, yaws: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The per-agent rows ``a . u_i <= b`` of this step (:func:`turn_rate_rows`), or None (holonomic)."""
        if not self.unicycle:
            return None
        dirs, bounds = turn_rate_rows(yaws, lookahead=self.lookahead, max_angular_speed=self.max_angular_speed)
        if not self.reverse_row:
            return dirs, bounds
        th = np.asarray(yaws, dtype=float).reshape(-1)
        back = -np.column_stack([np.cos(th), np.sin(th)])[:, None, :]
        return (np.concatenate([dirs, back], axis=1),
                np.concatenate([bounds, np.full((len(th), 1), float(self.max_reverse_speed))], axis=1))

    def point_velocity(self, velocities: np.ndarray, yaws: np.ndarray) -> np.ndarray:
        """World-frame velocity of each controlled point, ``(N, 2)``, of body-frame ``(vx, vy, wz)``.

        The inverse of :meth:`to_body` (where no limit clipped): holonomic ``(vx, vy)``; unicycle
        ``v (cos th, sin th) + l w (-sin th, cos th)``.
        """
        v = np.nan_to_num(np.asarray(velocities, dtype=float).reshape(-1, 3))
        if not self.unicycle:
            return v[:, :2].copy()
        th = np.asarray(yaws, dtype=float).reshape(-1)
        c, s = np.cos(th), np.sin(th)
        lw = self.lookahead * v[:, 2]
        return np.column_stack([c * v[:, 0] - s * lw, s * v[:, 0] + c * lw])

    def to_body(self, commands: np.ndarray, yaws: np.ndarray) -> np.ndarray:
        """Body-frame ``(vx, vy, wz)`` per agent, ``(N, 3)``, of the core's world-frame commands ``(N, 2)``.

        Holonomic: ``(ux, uy, 0)`` (yaw is kept at 0, so body = world).
        Unicycle: ``v = cos(th) ux + sin(th) uy``, ``w = (-sin(th) ux + cos(th) uy) / l``,
        with ``|w|`` clipped to ``max_angular_speed``.
        """
        u = np.asarray(commands, dtype=float).reshape(-1, 2)
        out = np.zeros((len(u), 3))
        if not self.unicycle:
            out[:, :2] = u
            return out
        th = np.asarray(yaws, dtype=float).reshape(-1)
        c, s = np.cos(th), np.sin(th)
        out[:, 0] = c * u[:, 0] + s * u[:, 1]
        out[:, 2] = np.clip((-s * u[:, 0] + c * u[:, 1]) / self.lookahead, -self.max_angular_speed,
                            self.max_angular_speed)
        return out

    def to_world(self, velocities: np.ndarray, yaws: np.ndarray) -> np.ndarray:
        """World-frame velocity of each robot's body, ``(N, 2)``, of body-frame ``(vx, vy, wz)`` (NaN read as 0)."""
        v = np.nan_to_num(np.asarray(velocities, dtype=float).reshape(-1, 3))
        if self.unicycle:
            th = np.asarray(yaws, dtype=float).reshape(-1)
            return np.column_stack([v[:, 0] * np.cos(th), v[:, 0] * np.sin(th)])
        return v[:, :2].copy()

    def guard(self, velocities: np.ndarray, *, max_speed: float) -> GuardResult:
        """The last check before the wire (the Robotarium's actuator check): finite and within the limits.

        Parameters
        ----------
        velocities : (N, 3) float
            Body-frame ``(vx, vy, wz)``.
        max_speed : float
            Linear speed limit (m/s).
        """
        vel = np.array(velocities, dtype=float).reshape(-1, 3)
        bad = ~np.all(np.isfinite(vel), axis=1)
        vel[bad] = 0.0
        if self.unicycle:
            over = ((np.abs(vel[:, 0]) > max_speed * (1.0 + _LIMIT_SLACK))
                    | (np.abs(vel[:, 2]) > self.max_angular_speed * (1.0 + _LIMIT_SLACK)))
            vel[:, 0] = np.clip(vel[:, 0], -max_speed, max_speed)
            vel[:, 2] = np.clip(vel[:, 2], -self.max_angular_speed, self.max_angular_speed)
        else:
            speed = np.hypot(vel[:, 0], vel[:, 1])
            over = speed > max_speed * (1.0 + _LIMIT_SLACK)
            if over.any():
                vel[over, :2] *= (max_speed / speed[over])[:, None]
        return GuardResult(velocities=vel, non_finite=bad, clamped=over)

    def integrate(self, positions: np.ndarray, yaws: np.ndarray, velocities: np.ndarray, dt: float, *,
                  max_speed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Move robots by body-frame commands held for ``dt`` (the simulator's plant).

        Parameters
        ----------
        positions : (N, 2) float
        yaws : (N,) float
        velocities : (N, 3) float
            Body-frame ``(vx, vy, wz)``.
        dt : float
        max_speed : float

        Returns
        -------
        positions : (N, 2) float
        yaws : (N,) float
            Wrapped to ``(-pi, pi]`` (unicycle); unchanged (holonomic).
        applied : (N, 3) float
            The body-frame velocity actually applied (after the limits), as odometry reports it.
        """
        pos = np.asarray(positions, dtype=float).reshape(-1, 2)
        th = np.asarray(yaws, dtype=float).reshape(-1)
        cmd = np.asarray(velocities, dtype=float).reshape(-1, 3)
        n = len(pos)
        if self.unicycle:
            v = np.clip(cmd[:, 0], -max_speed, max_speed)
            w = np.clip(cmd[:, 2], -self.max_angular_speed, self.max_angular_speed)
            dxy, dyaw = unicycle_displacement(th, v, w, dt)
            new = single_integrator_step(pos, saturate(dxy / dt, max_speed), dt)
            return new, np.angle(np.exp(1j * (th + dyaw))), np.column_stack([v, np.zeros(n), w])
        new = single_integrator_step(pos, saturate(cmd[:, :2], max_speed), dt)
        return new, th.copy(), np.column_stack([(new - pos) / dt, np.zeros(n)])
