"""Which agents the controller can trust: fresh, stale, missing or dropped.

One implementation for the ROS node and the headless runner (and the fault
campaign).  The policy, after twist_mux (inputs masked after a timeout) and
nav2's collision monitor (a stale source means stop):

* **fresh** (pose younger than ``stale_timeout``): controlled normally,
  with the safety distance of its pairs grown by ``max_speed * age``
  (the pose is that old; measured before this rule, a 0.2 s old pose broke
  ``d_min`` by up to 137 mm);
* **stale** (older): zero command, left out of the partition and the
  allocation, kept in the CBF-QP as a fixed obstacle at its last pose whose
  radius grows by ``max_speed * age`` (it may have moved that far);
* **dropped** (older than ``dropout_timeout``): as stale, but the radius
  stops growing at ``max_speed * dropout_timeout`` (a robot lost for good
  must not end up blocking the whole workspace); the others re-balance;
* **missing** (never heard from): left out of everything; listed in status.

A fresh pose brings an agent straight back; its first command comes out of
the same speed-limited QP as every other, so there is no command spike.

:class:`PeerMonitor` adds what another node on the graph can get wrong (a
second pose source, a foreign ``cmd_vel``, a report of another place), with
thresholds in :class:`PeerChecks`:

* **inconsistent** (a pose farther from the last accepted one than the agent
  could have moved): the pose is refused and the agent is held as a stale
  obstacle (zero command, fixed in the CBF-QP) until its stream has been
  consistent for ``consistent_after``;
* **uncontrolled** (its observed displacement is not what it was commanded):
  zero command, out of the partition, a fixed obstacle in the CBF-QP whose
  radius grows by ``max_speed * period`` (it may move at full speed while the
  others take the whole barrier), until it has followed its (zero) command
  for ``consistent_after``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

__all__ = ["AgentTracker", "PeerChecks", "PeerMonitor", "TrackState"]


@dataclass(frozen=True)
class TrackState:
    """Snapshot of every agent's standing at one time.

    Attributes
    ----------
    positions : (N, 2) float
        Last known positions (NaN where never heard from).
    active : (N,) bool
    extra_radius : (N,) float
    stale, dropped, missing : tuple of int
    inconsistent, uncontrolled : tuple of int
        Agents :class:`PeerMonitor` holds (known agents, not in ``stale``).
    """

    positions: np.ndarray
    active: np.ndarray
    extra_radius: np.ndarray
    stale: tuple[int, ...]
    dropped: tuple[int, ...]
    missing: tuple[int, ...]
    inconsistent: tuple[int, ...] = ()
    uncontrolled: tuple[int, ...] = ()


class AgentTracker:
    """Tracks when each agent's pose was last received.

    Parameters
    ----------
    n_agents : int
    stale_timeout, dropout_timeout : float
        Seconds; ``dropout_timeout >= stale_timeout``.
    max_speed : float
    """

    def __init__(self, n_agents: int, *, stale_timeout: float, dropout_timeout: float, max_speed: float) -> None:
        if not (stale_timeout > 0 and dropout_timeout >= stale_timeout):
            raise ValueError("need 0 < stale_timeout <= dropout_timeout")
        self.n = int(n_agents)
        self.stale_timeout = float(stale_timeout)
        self.dropout_timeout = float(dropout_timeout)
        self.max_speed = float(max_speed)
        self.positions = np.full((self.n, 2), np.nan)
        self.stamp = np.full(self.n, -np.inf)
        self.rejected_backwards = 0

    def seen(self, agent: int, t: float, position: np.ndarray) -> bool:
        """Record a pose of ``agent`` stamped ``t``; False (and counted) if older than the last one."""
        if t < self.stamp[agent]:
            self.rejected_backwards += 1
            return False
        self.stamp[agent] = t
        self.positions[agent] = position
        return True

    def rebase(self, now: float) -> None:
        """After the clock jumped back to ``now``: stamps in the future are moved to ``now``."""
        self.stamp = np.minimum(self.stamp, now)

    def state(self, now: float, *, actuation_delay: float = 0.0) -> TrackState:
        """Each agent's standing at time ``now``.

        Parameters
        ----------
        now : float
        actuation_delay : float
            Seconds from ``now`` until a command computed now takes effect at
            the robots (compute time, transport, the base's own control tick),
            during which they still move under the previous command: every
            known agent's radius grows by a further ``max_speed *
            actuation_delay``.  0 (the default) in headless runs, where a
            command acts at once.
        """
        delay = float(actuation_delay) if np.isfinite(actuation_delay) and actuation_delay > 0 else 0.0
        age = now - self.stamp
        known = np.all(np.isfinite(self.positions), axis=1)
        fresh = known & (age <= self.stale_timeout)
        dropped = known & (age > self.dropout_timeout)
        stale = known & ~fresh & ~dropped
        extra = np.zeros(self.n)
        finite_age = np.where(np.isfinite(age), np.maximum(age, 0.0), self.dropout_timeout)
        # any pose of age a may be off by up to max_speed * a (fresh ones too: a pose 0.3 s old with the
        # agent still obeying commands is 0.15 m uncertain at 0.5 m/s)
        extra[fresh | stale] = self.max_speed * finite_age[fresh | stale]
        extra[dropped] = self.max_speed * self.dropout_timeout
        extra[known] += self.max_speed * delay
        return TrackState(
            positions=self.positions.copy(), active=fresh, extra_radius=extra,
            stale=tuple(np.flatnonzero(stale).tolist()), dropped=tuple(np.flatnonzero(dropped).tolist()),
            missing=tuple(np.flatnonzero(~known).tolist()),
        )


@dataclass(frozen=True)
class PeerChecks:
    """The tolerances of :class:`PeerMonitor`'s checks (the paper assumes well-behaved peers and has none).

    Each is a parameter of the controller node; ``inf`` switches a check off.

    Attributes
    ----------
    pose_jump_tolerance : float
        Metres beyond ``max_speed * elapsed`` a pose may lie from the agent's
        last accepted one (odometry noise, a localisation correction).  0.3 m:
        ten times a typical AMCL correction step, far below the 5 m of a
        second localisation in another frame.
    consistent_after : float
        Seconds an inconsistent or uncontrolled agent must be free of its
        fault before it is controlled again (1 s: twenty control periods).
    follow_window : float
        Time constant (s) of the residual between the displacement an agent
        was commanded and the one its poses show: a constant speed error
        ``e`` drives the residual towards ``e * follow_window``.
    follow_tolerance : float
        Metres of residual beyond which the agent is not following its
        commands.  0.15 m: a teleop at 0.5 m/s is seen within 0.4 s; the
        timing of a command that reaches the robot one 20 Hz tick late
        changes the residual by at most ``|delta u| * 0.05 s`` (0.05 m).
    detection_tolerance : float
        Metres beyond ``max_speed * |pose time - report stamp|`` a report's
        origin may lie from the agent's tracked position.
    """

    pose_jump_tolerance: float = 0.3
    consistent_after: float = 1.0
    follow_window: float = 1.0
    follow_tolerance: float = 0.15
    detection_tolerance: float = 0.3

    def __post_init__(self) -> None:
        for name in ("pose_jump_tolerance", "follow_tolerance", "detection_tolerance", "consistent_after"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0 and not math.isnan(value)):
                raise ConfigError(name, f"must be a number >= 0 (inf: no check), got {value!r}")
        if not (isinstance(self.follow_window, (int, float)) and 0 < self.follow_window < math.inf):
            raise ConfigError("follow_window", f"must be a positive finite number of seconds, got "
                                               f"{self.follow_window!r}")


@dataclass(frozen=True)
class PoseCheck:
    """What :meth:`PeerMonitor.check_pose` made of a pose.

    Attributes
    ----------
    accepted : bool
    jump : float
        Distance (m) from the agent's last accepted pose (0 for its first).
    allowed : float
        The farthest it could have moved (m): ``max_speed * elapsed + pose_jump_tolerance``.
    elapsed : float
        Seconds since that pose.
    reanchored : bool
        Accepted although implausible: the old stream has been silent for
        ``consistent_after`` and the new one is consistent with itself (the
        robot was relocalised, or the simulation restarted).
    """

    accepted: bool
    jump: float = 0.0
    allowed: float = math.inf
    elapsed: float = 0.0
    reanchored: bool = False


class PeerMonitor:
    """Checks each agent's poses against its own motion and its commands; says whom to hold.

    Parameters
    ----------
    n_agents : int
    max_speed : float
    period : float
        Control period (s): the growth of an uncontrolled agent's radius is ``max_speed * period``.
    checks : PeerChecks

    Attributes
    ----------
    body, body_t : (N, 2), (N,) float
        Position and time of each agent's last accepted pose (NaN, -inf: none).
    residual : (N, 2) float
        Observed minus commanded displacement, decaying with ``follow_window``.
    uncontrolled : (N,) bool
    """

    #: seconds of command history kept (a pose interval longer than that re-starts the residual)
    HISTORY_S = 5.0

    def __init__(self, n_agents: int, *, max_speed: float, period: float, checks: PeerChecks | None = None) -> None:
        self.n = int(n_agents)
        self.max_speed = float(max_speed)
        self.period = float(period)
        self.checks = checks if checks is not None else PeerChecks()
        self.body = np.full((self.n, 2), np.nan)
        self.body_t = np.full(self.n, -np.inf)
        self._cand = np.full((self.n, 2), np.nan)
        self._cand_t = np.full(self.n, -np.inf)
        self._jump_t = np.full(self.n, -np.inf)       # time of the last implausible pose
        self._rebased = np.zeros(self.n, dtype=bool)  # the clock went back since the last accepted pose
        #: publishers of each agent's pose topic as the caller last saw them (a stream is taken over only with one)
        self.sources = np.ones(self.n, dtype=np.int64)
        # following: the core point at the last accepted pose, and at the last evaluation
        self._point = np.full((self.n, 2), np.nan)
        self._point_t = np.full(self.n, -np.inf)
        self._eval = np.full((self.n, 2), np.nan)
        self._eval_t = np.full(self.n, -np.inf)
        self.residual = np.zeros((self.n, 2))
        self.uncontrolled = np.zeros(self.n, dtype=bool)
        self._follow_t = np.full(self.n, -np.inf)     # last time an uncontrolled agent's residual was high
        # command history: times (K,), commands (K, N, 2), their integral up to each time (K, N, 2)
        self._t = np.zeros(0)
        self._u = np.zeros((0, self.n, 2))
        self._c = np.zeros((0, self.n, 2))

    # ------------------------------------------------------------------ poses

    def check_pose(self, agent: int, t: float, xy: np.ndarray) -> PoseCheck:
        """Whether a pose at body position ``xy`` (2,), time ``t``, is consistent with the agent's last one.

        An implausible pose is refused and marks the agent inconsistent; it
        starts (or continues) a candidate stream, which replaces the
        accepted one once that has been silent for ``consistent_after`` and
        the topic has one publisher (:attr:`sources`): with two, the silent
        one may only be starved by the other in a keep-last queue, and the
        agent stays held where it was last seen.
        """
        last_t = float(self.body_t[agent])
        if not np.isfinite(last_t) or self._rebased[agent]:
            return PoseCheck(True)
        elapsed = max(t - last_t, 0.0)
        c = self.checks
        x, y = float(xy[0]), float(xy[1])
        b = self.body[agent]
        jump = math.hypot(x - float(b[0]), y - float(b[1]))
        allowed = self.max_speed * elapsed + c.pose_jump_tolerance
        if jump <= allowed:
            return PoseCheck(True, jump, allowed, elapsed)
        self._jump_t[agent] = max(float(self._jump_t[agent]), t)
        ct = float(self._cand_t[agent])
        cb = self._cand[agent]
        follows = (np.isfinite(ct) and t >= ct
                   and math.hypot(x - float(cb[0]), y - float(cb[1])) <= self.max_speed * (t - ct)
                   + c.pose_jump_tolerance)
        self._cand[agent] = (x, y)
        self._cand_t[agent] = t
        if follows and elapsed >= c.consistent_after and self.sources[agent] <= 1:
            self._cand_t[agent] = -np.inf
            return PoseCheck(True, jump, allowed, elapsed, reanchored=True)
        return PoseCheck(False, jump, allowed, elapsed)

    def accepted(self, agent: int, t: float, xy: np.ndarray, point: np.ndarray) -> None:
        """Record an accepted pose: body position ``xy`` (2,) and the controlled point ``point`` (2,)."""
        self.body[agent] = xy[:2]
        self.body_t[agent] = t
        self._rebased[agent] = False
        self._point[agent] = point
        self._point_t[agent] = t

    def rebase(self) -> None:
        """The clock went back: the next pose of every agent starts its stream afresh (old times are meaningless)."""
        self._rebased[:] = True
        self._cand_t[:] = -np.inf
        self._jump_t[:] = -np.inf
        self._eval_t[:] = -np.inf
        self._follow_t[:] = -np.inf
        self.uncontrolled[:] = False
        self.residual[:] = 0.0
        self._t, self._u, self._c = self._t[:0], self._u[:0], self._c[:0]

    # ------------------------------------------------------------------ commands

    def commanded(self, t: float, u: np.ndarray) -> None:
        """The world-frame commands ``u`` (N, 2) sent at time ``t`` (held until the next call)."""
        u = np.where(np.isfinite(u), u, 0.0)
        if len(self._t) and t < self._t[-1]:
            self._t, self._u, self._c = self._t[:0], self._u[:0], self._c[:0]
        if len(self._t):
            c = self._c[-1] + self._u[-1] * (t - self._t[-1])
        else:
            c = np.zeros((self.n, 2))
        keep = self._t >= t - self.HISTORY_S
        keep[-1:] = True                               # the newest entry always stays
        self._t = np.append(self._t[keep], t)
        self._u = np.concatenate([self._u[keep], u[None]])
        self._c = np.concatenate([self._c[keep], c[None]])

    def _integral(self, t: np.ndarray, agents: np.ndarray) -> np.ndarray:
        """Commanded displacement of ``agents`` from the first command up to times ``t`` (A,): (A, 2)."""
        k = np.searchsorted(self._t, t, side="right") - 1
        before = k < 0
        k = np.maximum(k, 0)
        out = self._c[k, agents] + self._u[k, agents] * (t - self._t[k])[:, None]
        out[before] = 0.0                              # before the first command: commanded nothing
        return out

    def follow(self, now: float) -> None:
        """Update the residual of every agent with a pose since the last call, and the uncontrolled flags."""
        c = self.checks
        new = self._point_t > self._eval_t
        first = new & ~np.isfinite(self._eval_t)
        if len(self._t):
            first |= new & (self._eval_t < self._t[0])          # older than the history: start afresh
        upd = np.flatnonzero(new & ~first)
        if len(upd):
            a, b = self._eval_t[upd], self._point_t[upd]
            commanded = self._integral(b, upd) - self._integral(a, upd)
            observed = self._point[upd] - self._eval[upd]
            decay = np.exp(-(b - a) / c.follow_window)[:, None]
            self.residual[upd] = decay * self.residual[upd] + (observed - commanded)
        start = np.flatnonzero(first)
        self.residual[start] = 0.0
        self._eval[new] = self._point[new]
        self._eval_t[new] = self._point_t[new]
        size = np.hypot(self.residual[:, 0], self.residual[:, 1])
        high = size > c.follow_tolerance
        self.uncontrolled |= high
        self._follow_t[self.uncontrolled & (size > 0.5 * c.follow_tolerance)] = now
        self.uncontrolled &= (now - self._follow_t) < c.consistent_after

    # ------------------------------------------------------------------ whom to hold

    def inconsistent(self, now: float) -> np.ndarray:
        """(N,) bool: agents with an implausible pose less than ``consistent_after`` ago."""
        return (now - self._jump_t) < self.checks.consistent_after

    def report_check(self, agent: int, origin: tuple[float, float], stamp: float) -> tuple[bool, float, float]:
        """Whether a report with footprint centre ``origin`` stamped ``stamp`` (s) fits the agent's tracked pose.

        The agent must have a pose (:attr:`body_t` finite).

        Returns
        -------
        ok : bool
        distance, allowed : float
            Metres from the tracked position, and the most it could be
            (``max_speed * |pose time - stamp| + detection_tolerance``).
        """
        t = float(self.body_t[agent])
        b = self.body[agent]
        distance = math.hypot(float(origin[0]) - float(b[0]), float(origin[1]) - float(b[1]))
        allowed = self.max_speed * abs(t - stamp) + self.checks.detection_tolerance
        return distance <= allowed, distance, allowed
