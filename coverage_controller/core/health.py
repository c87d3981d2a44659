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
  radius grows by ``max_speed * UNCONTROLLED_REACTION_S`` (it may move at full
  speed, and what it does is seen that late) while the others take the whole
  barrier, until it has followed its (zero) command for ``consistent_after``;
  the agents in its path step out of it (:meth:`~.loop.ControlLoop.step`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .checks import finite_positive, non_negative

__all__ = ["AgentTracker", "PeerChecks", "PeerMonitor", "TrackState", "UNCONTROLLED_REACTION_S"]

#: seconds an uncontrolled agent's obstacle radius allows it to move at full speed: about how late the residual
#: shows what it does (0.25-0.47 s from a teleop's start to the warning, in the live campaign), so that the others
#: keep that much away from an agent seen to disobey instead of closing in to d_min (measured with one control
#: period, 0.05 s: a victim walked at 0.4 m/s towards a robot a teleop drove at it)
UNCONTROLLED_REACTION_S = 0.5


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
        ``e`` drives the residual towards ``e * follow_window``.  Also the
        grace after the first command that moves anyone: an agent that has
        not moved yet is not judged until then, since its first commands may
        not have reached it (a command writer across hosts matches its
        readers up to a discovery round later, and what it publishes before
        is lost; measured: 0.17 m behind at 0.6 s).  An agent that has moved
        is judged from then on.
    follow_tolerance : float
        Metres of residual beyond which the agent is not following its
        commands.  0.15 m: a teleop at 0.5 m/s is seen within 0.4 s; the
        timing of a command that reaches the robot one 20 Hz tick late
        changes the residual by at most ``|delta u| * 0.05 s`` (0.05 m).
    detection_tolerance : float
        Metres beyond ``max_speed * |pose time - report stamp|`` a report's
        origin may lie from the agent's tracked position.
    evade_horizon : float
        Seconds ahead of a moving uncontrolled agent within which the
        others step out of its path (0: they only keep the barrier).  A
        robot driven straight at another as fast as that one can go cannot
        be outrun along the line between them (the barrier's direction):
        measured before this rule, a teleop at 0.5 m/s brought its victim to
        0.478 m and 0.556 m (d_min 0.64).  3 s: the victim needs about
        ``1.5 d_min / max_speed`` (1.9 s at 0.64 m and 0.5 m/s) to clear the path.
    relocalisation_window : float
        Seconds over which an agent's relocalisations (moves of the localiser's ``map -> odom``,
        poses from TF) widen its safety radius: by the net move of that frame over them, since the
        localiser was wrong by about that much and may be again (5 s: several times the second a
        lost localiser of the simulator takes to relocalise).
    """

    pose_jump_tolerance: float = 0.3
    consistent_after: float = 1.0
    follow_window: float = 1.0
    follow_tolerance: float = 0.15
    detection_tolerance: float = 0.3
    evade_horizon: float = 3.0
    relocalisation_window: float = 5.0

    def __post_init__(self) -> None:
        for name in ("pose_jump_tolerance", "follow_tolerance", "detection_tolerance", "consistent_after",
                     "evade_horizon", "relocalisation_window"):
            non_negative(getattr(self, name), name)
        finite_positive(self.follow_window, "follow_window")


class PoseCheck(NamedTuple):
    """What :meth:`PeerMonitor.check_pose` made of a pose (a named tuple: one is made per pose received).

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


#: the check of an agent's first pose (or its first after the clock went back): nothing to compare it with
_FIRST = PoseCheck(True)


class PeerMonitor:
    """Checks each agent's poses against its own motion and its commands; says whom to hold.

    The per-pose state is kept in Python lists (a pose is checked in about a
    microsecond: 200 agents at 20 Hz are 4,000 a second); what a step needs
    for all agents at once is turned into arrays there.

    Parameters
    ----------
    n_agents : int
    max_speed : float
    period : float
        Control period (s): the growth of an uncontrolled agent's radius is ``max_speed * period``.
    checks : PeerChecks

    Attributes
    ----------
    residual : (N, 2) float
        Observed minus commanded displacement, decaying with ``follow_window``.
    velocity : (N, 2) float
        Observed velocity of the controlled point, averaged over about :data:`VELOCITY_WINDOW_S`.
    uncontrolled : (N,) bool
    sources : (N,) int
        Publishers of each agent's pose topic as the caller last saw them (a stream is taken over only
        with one).
    """

    #: seconds of command history kept (a pose interval longer than that re-starts the residual)
    HISTORY_S = 5.0
    #: time constant (s) of the velocity estimate: short, an evasion needs the driver's new heading at once (with
    #: the residual's 1 s the heading of a robot turned round by a teleop still pointed backwards 0.3 s later)
    VELOCITY_WINDOW_S = 0.25

    def __init__(self, n_agents: int, *, max_speed: float, period: float, checks: PeerChecks | None = None) -> None:
        n = self.n = int(n_agents)
        self.max_speed = float(max_speed)
        self.period = float(period)
        self.checks = checks if checks is not None else PeerChecks()
        inf, nan = -math.inf, math.nan
        # the last accepted pose (body position), the candidate stream, the last implausible pose's time
        self._bt, self._bx, self._by = [inf] * n, [nan] * n, [nan] * n
        self._ct, self._cx, self._cy = [inf] * n, [nan] * n, [nan] * n
        self._jt = [inf] * n
        self._rebased = [False] * n                  # the clock went back since the last accepted pose
        self.sources = np.ones(n, dtype=np.int64)
        # following: the controlled point at the last accepted pose (lists), and at the last evaluation (arrays)
        self._pt, self._px, self._py = [inf] * n, [nan] * n, [nan] * n
        self._eval = np.full((n, 2), np.nan)
        self._eval_t = np.full(n, -np.inf)
        self.residual = np.zeros((n, 2))
        self.velocity = np.zeros((n, 2))
        self.uncontrolled = np.zeros(n, dtype=bool)
        self._follow_t = np.full(n, -np.inf)         # last time an uncontrolled agent's residual was high
        self._first_command_t = math.inf             # the first command that moved anyone (see follow_window)
        self._moved = np.zeros(n, dtype=bool)        # the agent's poses have shown it moving
        # command history: times (K,), commands (K, N, 2), their integral up to each time (K, N, 2)
        self._t = np.zeros(0)
        self._u = np.zeros((0, n, 2))
        self._c = np.zeros((0, n, 2))
        self._frame: list[tuple[float, float, float] | None] = [None] * n   # the localiser's frame (reframe)

    @property
    def body(self) -> np.ndarray:
        """(N, 2) float: each agent's last accepted body position (NaN: none)."""
        return np.column_stack([self._bx, self._by])

    @property
    def body_t(self) -> np.ndarray:
        """(N,) float: the time of each agent's last accepted pose (-inf: none)."""
        return np.asarray(self._bt, dtype=float)

    def known(self, agent: int) -> bool:
        """Whether ``agent`` has an accepted pose."""
        return self._bt[agent] > -math.inf

    # ------------------------------------------------------------------ poses

    def check_pose(self, agent: int, t: float, xy: Any) -> PoseCheck:
        """Whether a pose at body position ``xy`` (2,), time ``t``, is consistent with the agent's last one.

        An implausible pose is refused and marks the agent inconsistent; it
        starts (or continues) a candidate stream, which replaces the
        accepted one once that has been silent for ``consistent_after`` and
        the topic has one publisher (:attr:`sources`): with two, the silent
        one may only be starved by the other in a keep-last queue, and the
        agent stays held where it was last seen.
        """
        last_t = self._bt[agent]
        if last_t == -math.inf or self._rebased[agent]:
            return _FIRST
        elapsed = max(t - last_t, 0.0)
        c = self.checks
        x, y = float(xy[0]), float(xy[1])
        jump = math.hypot(x - self._bx[agent], y - self._by[agent])
        allowed = self.max_speed * elapsed + c.pose_jump_tolerance
        if jump <= allowed:
            return PoseCheck(True, jump, allowed, elapsed)
        self._jt[agent] = max(self._jt[agent], t)
        ct = self._ct[agent]
        follows = (ct > -math.inf and t >= ct and math.hypot(x - self._cx[agent], y - self._cy[agent])
                   <= self.max_speed * (t - ct) + c.pose_jump_tolerance)
        self._ct[agent], self._cx[agent], self._cy[agent] = t, x, y
        if follows and elapsed >= c.consistent_after and self.sources[agent] <= 1:
            self._ct[agent] = -math.inf
            return PoseCheck(True, jump, allowed, elapsed, True)
        return PoseCheck(False, jump, allowed, elapsed)

    def accepted(self, agent: int, t: float, xy: Any, point: Any) -> None:
        """Record an accepted pose: body position ``xy`` (2,) and the controlled point ``point`` (2,)."""
        self._bt[agent], self._bx[agent], self._by[agent] = t, float(xy[0]), float(xy[1])
        self._rebased[agent] = False
        self._pt[agent], self._px[agent], self._py[agent] = t, float(point[0]), float(point[1])

    def rebase(self) -> None:
        """The clock went back: the next pose of every agent starts its stream afresh (old times are meaningless)."""
        n = self.n
        self._rebased = [True] * n
        self._frame = [None] * n
        self._ct = [-math.inf] * n
        self._jt = [-math.inf] * n
        self._eval_t[:] = -np.inf
        self._follow_t[:] = -np.inf
        self._first_command_t = math.inf
        self._moved[:] = False
        self.uncontrolled[:] = False
        self.residual[:] = 0.0
        self.velocity[:] = 0.0
        self._t, self._u, self._c = self._t[:0], self._u[:0], self._c[:0]

    def reframe(self, agent: int, frame: tuple[float, float, float]) -> float:
        """The agent's poses are now given through the localiser's frame ``frame`` (``(x, y, yaw)`` of its odometry
        frame in the global one, :func:`~.transforms.locate`): what the monitor holds of the agent in the
        previous frame (its last pose, the stream it checks, the point of its residual) is moved with the frame,
        so that a relocalisation is no motion of the agent's.  Returns how far (m) it moved the last pose.
        """
        old, self._frame[agent] = self._frame[agent], frame
        if old is None or old == frame or self._bt[agent] == -math.inf:
            return 0.0
        # p' = F_new * F_old^-1 * p, planar
        c0, s0 = math.cos(old[2]), math.sin(old[2])
        c1, s1 = math.cos(frame[2]), math.sin(frame[2])

        def move(x: float, y: float) -> tuple[float, float]:
            dx, dy = x - old[0], y - old[1]
            ox, oy = c0 * dx + s0 * dy, -s0 * dx + c0 * dy        # in the odometry frame
            return frame[0] + c1 * ox - s1 * oy, frame[1] + s1 * ox + c1 * oy

        bx, by = self._bx[agent], self._by[agent]
        self._bx[agent], self._by[agent] = move(bx, by)
        self._px[agent], self._py[agent] = move(self._px[agent], self._py[agent])
        if self._ct[agent] > -math.inf:
            self._cx[agent], self._cy[agent] = move(self._cx[agent], self._cy[agent])
        if np.isfinite(self._eval_t[agent]):
            self._eval[agent] = move(float(self._eval[agent, 0]), float(self._eval[agent, 1]))
        return math.hypot(self._bx[agent] - bx, self._by[agent] - by)

    # ------------------------------------------------------------------ commands

    def commanded(self, t: float, u: np.ndarray) -> None:
        """The world-frame commands ``u`` (N, 2) sent at time ``t`` (held until the next call)."""
        u = np.where(np.isfinite(u), u, 0.0)
        if self._first_command_t == math.inf and np.any(u != 0.0):
            self._first_command_t = t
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
        point_t = np.asarray(self._pt, dtype=float)
        point = np.column_stack([self._px, self._py])
        new = point_t > self._eval_t
        first = new & ~np.isfinite(self._eval_t)
        seen = new & np.isfinite(self._eval_t)
        self._moved[seen] |= np.any(point[seen] != self._eval[seen], axis=1)
        if now < self._first_command_t + c.follow_window:     # the first commands may not have arrived yet
            first |= new & ~self._moved
        if len(self._t):
            first |= new & (self._eval_t < self._t[0])          # older than the history: start afresh
        upd = np.flatnonzero(new & ~first)
        if len(upd):
            a, b = self._eval_t[upd], point_t[upd]
            commanded = self._integral(b, upd) - self._integral(a, upd)
            observed = point[upd] - self._eval[upd]
            decay = np.exp(-(b - a) / c.follow_window)[:, None]
            self.residual[upd] = decay * self.residual[upd] + (observed - commanded)
            dt = np.maximum(b - a, 1e-9)[:, None]
            fast = np.exp(-(b - a) / self.VELOCITY_WINDOW_S)[:, None]
            self.velocity[upd] = np.where(b[:, None] > a[:, None],
                                          fast * self.velocity[upd] + (1.0 - fast) * observed / dt,
                                          self.velocity[upd])
        start = np.flatnonzero(first)
        self.residual[start] = 0.0
        self.velocity[start] = 0.0
        self._eval[new] = point[new]
        self._eval_t[new] = point_t[new]
        size = np.hypot(self.residual[:, 0], self.residual[:, 1])
        high = size > c.follow_tolerance
        self.uncontrolled |= high
        self._follow_t[self.uncontrolled & (size > 0.5 * c.follow_tolerance)] = now
        self.uncontrolled &= (now - self._follow_t) < c.consistent_after

    # ------------------------------------------------------------------ whom to hold

    def inconsistent(self, now: float) -> np.ndarray:
        """(N,) bool: agents with an implausible pose less than ``consistent_after`` ago."""
        return (now - np.asarray(self._jt, dtype=float)) < self.checks.consistent_after

    def report_check(self, agent: int, origin: tuple[float, float], stamp: float) -> tuple[bool, float, float]:
        """Whether a report with footprint centre ``origin`` stamped ``stamp`` (s) fits the agent's tracked pose.

        The agent must have a pose (:meth:`known`).

        Returns
        -------
        ok : bool
        distance, allowed : float
            Metres from the tracked position, and the most it could be
            (``max_speed * |pose time - stamp| + detection_tolerance``).
        """
        t = self._bt[agent]
        distance = math.hypot(float(origin[0]) - self._bx[agent], float(origin[1]) - self._by[agent])
        allowed = self.max_speed * abs(t - stamp) + self.checks.detection_tolerance
        return distance <= allowed, distance, allowed
