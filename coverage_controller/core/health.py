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

from .checks import finite_positive, non_negative, require

__all__ = ["ASSUMED_ENVELOPE", "AgentTracker", "PeerChecks", "PeerMonitor", "TrackState", "UNCONTROLLED_REACTION_S",
           "follow_envelope", "response_report"]

#: an agent whose response along its commands is below this fraction of them is reported (status, diagnostics)
SLOW_RATIO = 0.9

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


#: the base the follow check assumes when no dynamics are declared (m/s^2, s), on any clock (a physics simulator
#: under use_sim_time has inertia too): slower than the slowest real bases issue #23 names (loaded bases at
#: 0.5 m/s^2, commands up to 150 ms late), so that a base at that edge is not judged at its own limit. Measured
#: live on MuJoCo differential drives at 0.5 m/s^2 (paper_two_areas, 64 s): 2.7 % of agent-steps held as not
#: following with 0.5 m/s^2 assumed, 1.4 % with 0.3 (0.3 m/s^2 is also the dynamics campaign's slowest base).
#: On the kinematic simulator's paper run in lockstep the envelope changes nothing (15.85 s, [5, 5], 0.687 m).
ASSUMED_ENVELOPE = (0.3, 0.15)


def follow_envelope(accel: float, latency: float) -> tuple[float, float]:
    """The follow check's assumed ``(accel, latency)`` of the controller's ``follow_assumed_accel`` and
    ``follow_assumed_latency``: a negative value is automatic (:data:`ASSUMED_ENVELOPE`).  One rule for the
    node and for ``covctl check``."""
    return (ASSUMED_ENVELOPE[0] if accel < 0 else float(accel),
            ASSUMED_ENVELOPE[1] if latency < 0 else float(latency))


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
    min_speed_ratio : float
        A robot moving along its command at any speed between this fraction
        of it and the command follows it (a slow or loaded base keeps its
        half of every barrier row at any speed between 0 and its command);
        slower than that fraction of every command in force, it is judged
        against its command in full (a stuck wheel, a teleop holding it).
        0.2: below the slowest base of the dynamics campaign (0.5) by more
        than its accelerating lag.
    assumed_accel, assumed_latency : float
        The response the check allows when no dynamics are declared (m/s^2,
        s): after a command change the velocity may lie between the old and
        the new command for ``assumed_latency + 2 max_speed / assumed_accel``
        seconds.  ``inf`` and 0 (the defaults): the single integrator (a
        headless run); the controller node sets :data:`ASSUMED_ENVELOPE`
        unless its parameters say otherwise (:func:`follow_envelope`).
        Declared dynamics replace them.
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
    min_speed_ratio: float = 0.2
    assumed_accel: float = math.inf
    assumed_latency: float = 0.0
    relocalisation_window: float = 5.0

    def __post_init__(self) -> None:
        for name in ("pose_jump_tolerance", "follow_tolerance", "detection_tolerance", "consistent_after",
                     "evade_horizon", "assumed_latency", "relocalisation_window"):
            non_negative(getattr(self, name), name)
        finite_positive(self.follow_window, "follow_window")
        require(isinstance(self.min_speed_ratio, (int, float)) and 0.0 <= self.min_speed_ratio <= 1.0,
                "min_speed_ratio", f"must be in [0, 1], got {self.min_speed_ratio!r}")
        require(isinstance(self.assumed_accel, (int, float)) and self.assumed_accel > 0, "assumed_accel",
                f"must be a positive number (inf: the single integrator), got {self.assumed_accel!r}")


def _rotate(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rows of ``v`` (A, 2) rotated by ``angle`` (A,) rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]])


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
    window : float
        How late (s) a base may start to follow a command (its latency and
        four time constants; 0: the single integrator).  With
        :attr:`slow_accel` it bounds the admissible responses.
    body_frame : bool
        Judge velocities in the body frame ``(v, l w)`` (a unicycle's look-ahead
        point, whose two axes respond independently).
    report_window : float
        Seconds: the most of ``|pose time - report stamp|`` a report's origin check allows motion for
        (:meth:`report_check`; the loop sets it to ``dropout_timeout``: a pose older than that is lost, and a
        report that far from its pose time cannot be placed by it).

    Attributes
    ----------
    residual : (N, 2) float
        The displacement outside what the commands and the dynamics allow
        (:meth:`_admissible`), decaying with ``follow_window``.
    speed_ratio : (N,) float
        The response along the command in force over it (1: as commanded),
        averaged over ``follow_window``.
    lag : (N,) float
        Seconds of commanded motion the response trails the commands (its
        along-track deficit over the commanded speed; 0 at rest).
    lag_peak : (N,) float
        The largest recent :attr:`lag`, forgotten over :data:`LAG_MEMORY_S`: an
        online estimate of how late the robot responds (latency and
        acceleration), used for its braking margin when nothing is declared.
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

    #: a command slower than this (m/s) is "at rest": no speed ratio, no lag, no stuck verdict
    MOVING_SPEED = 0.05
    #: time constant (s) over which the peak lag is forgotten (many command changes: a robot's response is
    #: measured at each start and stop)
    LAG_MEMORY_S = 10.0

    def __init__(self, n_agents: int, *, max_speed: float, period: float, checks: PeerChecks | None = None,
                 window: float = 0.0, body_frame: bool = False, report_window: float = 2.0) -> None:
        n = self.n = int(n_agents)
        self.max_speed = float(max_speed)
        self.period = float(period)
        self.report_window = float(report_window)
        self.checks = checks if checks is not None else PeerChecks()
        non_negative(window, "window")
        self.window = float(window) if math.isfinite(window) else self.HISTORY_S
        self.body_frame = bool(body_frame)
        #: (2,) the slowest admissible base's acceleration per judge axis (m/s^2; inf: it follows at once)
        self.slow_accel = np.full(2, np.inf)
        self._slow = np.zeros((n, 2))
        # a unicycle's (v, l w) respond independently: its admissible set is a box (4 directions); a holonomic
        # base's velocity moves on the segment between commands: its hull, to within cos(pi/16) (16 directions)
        m = 4 if self.body_frame else 16
        ang = 2.0 * np.pi * np.arange(m) / m
        self._dirs = np.column_stack([np.cos(ang), np.sin(ang)])
        inf, nan = -math.inf, math.nan
        # the last accepted pose (body position), the candidate stream, the last implausible pose's time
        self._bt, self._bx, self._by = [inf] * n, [nan] * n, [nan] * n
        self._ct, self._cx, self._cy = [inf] * n, [nan] * n, [nan] * n
        self._jt = [inf] * n
        self._rebased = [False] * n                  # the clock went back since the last accepted pose
        self.sources = np.ones(n, dtype=np.int64)
        # following: the controlled point at the last accepted pose (lists), and at the last evaluation (arrays)
        self._pt, self._px, self._py = [inf] * n, [nan] * n, [nan] * n
        self._pyaw = [0.0] * n
        self._eval = np.full((n, 2), np.nan)
        self._eval_yaw = np.zeros(n)
        self.speed_ratio = np.ones(n)
        self.lag = np.zeros(n)
        self.lag_peak = np.zeros(n)
        self._behind = np.zeros(n)
        self._eval_t = np.full(n, -np.inf)
        self.residual = np.zeros((n, 2))
        self.velocity = np.zeros((n, 2))
        self.uncontrolled = np.zeros(n, dtype=bool)
        self._follow_t = np.full(n, -np.inf)         # last time an uncontrolled agent's residual was high
        self._first_command_t = math.inf             # the first command that moved anyone (see follow_window)
        self._moved = np.zeros(n, dtype=bool)        # the agent's poses have shown it moving
        # command history: times (K,), commands (K, N, 2) (world frame, or body (v, l w): body_frame)
        self._t = np.zeros(0)
        self._u = np.zeros((0, n, 2))
        self._s = np.zeros((0, n, 2))                # the slowest admissible base's velocity at each command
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
        """Record an accepted pose: body position ``xy`` (2,) or pose ``(x, y, yaw)``, and the controlled point."""
        self._bt[agent], self._bx[agent], self._by[agent] = t, float(xy[0]), float(xy[1])
        self._rebased[agent] = False
        self._pt[agent], self._px[agent], self._py[agent] = t, float(point[0]), float(point[1])
        if len(xy) > 2:
            self._pyaw[agent] = float(xy[2])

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
        self.speed_ratio[:] = 1.0
        self.lag[:] = 0.0
        self.lag_peak[:] = 0.0
        self._behind[:] = 0.0
        self._t, self._u, self._s = self._t[:0], self._u[:0], self._s[:0]
        self._slow[:] = 0.0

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

    def commanded(self, t: float, u: np.ndarray, yaws: np.ndarray | None = None) -> None:
        """The world-frame commands ``u`` (N, 2) of the controlled points sent at time ``t`` (held until the next).

        ``yaws`` (N,): the headings they were computed for; a body-frame
        monitor (:attr:`body_frame`) keeps each command as ``(v, l w)``, the
        frame in which a unicycle's two axes respond independently.  The
        slowest admissible base (:attr:`slow_accel`, after :attr:`window`) is
        advanced to ``t`` on the commands so far.
        """
        u = np.where(np.isfinite(u), u, 0.0)
        if self._first_command_t == math.inf and np.any(u != 0.0):
            self._first_command_t = t
        if len(self._t) and t < self._t[-1]:
            self._t, self._u, self._s = self._t[:0], self._u[:0], self._s[:0]
        if self.body_frame and yaws is not None:
            u = _rotate(u, -np.asarray(yaws, dtype=float).reshape(self.n))
        if len(self._t):
            k = int(np.searchsorted(self._t, t - self.window, side="right")) - 1
            target = u if self.window <= 0 else (self._u[k] if k >= 0 else np.zeros((self.n, 2)))
            step = self.slow_accel * (t - self._t[-1])
            if self.body_frame:
                self._slow = self._slow + np.clip(target - self._slow, -step, step)
            else:
                d = target - self._slow
                size = np.hypot(d[:, 0], d[:, 1])
                scale = np.where(size > step[0], step[0] / np.maximum(size, 1e-300), 1.0)
                self._slow = self._slow + scale[:, None] * d
        elif self.window <= 0:
            self._slow = u.copy()
        keep = self._t >= t - self.HISTORY_S - self.window
        keep[-1:] = True                               # the newest entry always stays
        self._t = np.append(self._t[keep], t)
        self._u = np.concatenate([self._u[keep], u[None]])
        self._s = np.concatenate([self._s[keep], self._slow[None]])

    def _admissible(self, v: np.ndarray, a: np.ndarray, b: np.ndarray, agents: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """How far the mean velocities ``v`` (A, 2) over ``[a, b]`` lie outside what the commands allow.

        The admissible set is the convex hull of every command in force in
        ``[a - window, b]``, of the slowest admissible base's velocity over
        ``[a, b]`` (rate-limited at :attr:`slow_accel` towards the commands a
        ``window`` late), and of ``min_speed_ratio`` times each (a base
        between its old and its new command, or slower along it); a velocity
        below ``min_speed_ratio`` of the command in force at ``b`` is judged
        against that command in full (a stuck or opposed robot).

        Returns
        -------
        excess : (A, 2) float
            Judge-frame velocity outside the set (0 inside).
        current : (A, 2) float
            The command in force at ``b``.
        """
        ratio = self.checks.min_speed_ratio
        if not len(self._t):
            return v.copy(), np.zeros_like(v)
        k = np.searchsorted(self._t, b, side="right") - 1
        current = np.where((k >= 0)[:, None], self._u[np.maximum(k, 0), agents], 0.0)
        ends = np.append(self._t[1:], math.inf)
        live = (self._t[:, None] <= b[None, :]) & (ends[:, None] > (a - self.window)[None, :])   # (K, A)
        dirs = self._dirs                                                                         # (M, 2)
        proj = np.einsum("kad,md->kam", self._u[:, agents], dirs)                                 # (K, A, M)
        proj = np.maximum(proj, ratio * proj)
        support = np.where(live[:, :, None], proj, -np.inf).max(axis=0)                           # (A, M)
        during = (self._t[:, None] <= b[None, :]) & (ends[:, None] > a[None, :])
        slow = np.einsum("kad,md->kam", self._s[:, agents], dirs)
        slow = np.maximum(slow, ratio * slow)
        support = np.maximum(support, np.where(during[:, :, None], slow, -np.inf).max(axis=0))
        none = ~live.any(axis=0)
        support[none] = 0.0                                                                       # nothing: at rest
        out = np.einsum("ad,md->am", v, dirs) - support
        worst = np.argmax(out, axis=1)
        size = np.maximum(out[np.arange(len(v)), worst], 0.0)
        excess = dirs[worst] * size[:, None]
        speed = np.hypot(current[:, 0], current[:, 1])
        along = np.sum(v * current, axis=1) / np.maximum(speed, 1e-12)
        short = (size > 0) & (speed > self.MOVING_SPEED) & (along < ratio * speed)
        excess[short] = v[short] - current[short]
        return excess, current

    def follow(self, now: float) -> None:
        """Update the residual of every agent with a pose since the last call, and the uncontrolled flags."""
        c = self.checks
        point_t = np.asarray(self._pt, dtype=float)
        point = np.column_stack([self._px, self._py])
        yaw = np.asarray(self._pyaw, dtype=float)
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
            observed = point[upd] - self._eval[upd]
            dt = np.maximum(b - a, 1e-9)[:, None]
            mean = observed / dt
            heading = np.angle(np.exp(1j * self._eval_yaw[upd]) + np.exp(1j * yaw[upd])) if self.body_frame else None
            judged = _rotate(mean, -heading) if heading is not None else mean
            excess, current = self._admissible(judged, a, b, upd)
            if heading is not None:
                excess = _rotate(excess, heading)
            decay = np.exp(-(b - a) / c.follow_window)[:, None]
            self.residual[upd] = decay * self.residual[upd] + excess * dt
            # the response along the command in force: speed ratio and how far (s of commanded motion) it trails
            speed = np.hypot(current[:, 0], current[:, 1])
            moving = speed > self.MOVING_SPEED
            along = np.sum(judged * current, axis=1) / np.maximum(speed, 1e-12)
            d1 = decay[:, 0]
            rate = np.where(moving, along / np.maximum(speed, 1e-12), self.speed_ratio[upd])
            self.speed_ratio[upd] = d1 * self.speed_ratio[upd] + (1.0 - d1) * rate
            self._behind[upd] = d1 * self._behind[upd] + np.where(moving, (speed - along) * dt[:, 0], 0.0)
            self.lag[upd] = np.where(moving, np.maximum(self._behind[upd], 0.0) / np.maximum(speed, 1e-12), 0.0)
            self.lag_peak[upd] = np.maximum(self.lag_peak[upd] * np.exp(-(b - a) / self.LAG_MEMORY_S), self.lag[upd])
            fast = np.exp(-(b - a) / self.VELOCITY_WINDOW_S)[:, None]
            self.velocity[upd] = np.where(b[:, None] > a[:, None],
                                          fast * self.velocity[upd] + (1.0 - fast) * observed / dt,
                                          self.velocity[upd])
        start = np.flatnonzero(first)
        self.residual[start] = 0.0
        self.velocity[start] = 0.0
        self._behind[start] = 0.0
        self._eval[new] = point[new]
        self._eval_yaw[new] = yaw[new]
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

        The time the agent may have moved for is bounded by :attr:`report_window`: a report stamped far from
        its pose time (100 s in the future, or long before) would otherwise open the check to any place
        (50 m at 0.5 m/s and 100 s).  Such a report is checked as one ``report_window`` away from the pose.

        Returns
        -------
        ok : bool
        distance, allowed : float
            Metres from the tracked position, and the most it could be
            (``max_speed * min(|pose time - stamp|, report_window) + detection_tolerance``).
        """
        t = self._bt[agent]
        distance = math.hypot(float(origin[0]) - self._bx[agent], float(origin[1]) - self._by[agent])
        elapsed = abs(t - stamp)
        if not elapsed <= self.report_window:          # NaN too
            elapsed = self.report_window
        allowed = self.max_speed * elapsed + self.checks.detection_tolerance
        return distance <= allowed, distance, allowed


def response_report(agents: list[str], speed_ratio: np.ndarray, lag: np.ndarray, *,
                    below: float = SLOW_RATIO) -> dict[str, float | int]:
    """The ``/diagnostics`` key-values of the agents slower than commanded (they stay commanded).

    Parameters
    ----------
    agents : list of str
        Names, one per agent.
    speed_ratio, lag : (N,) float
        :attr:`PeerMonitor.speed_ratio` and :attr:`PeerMonitor.lag`.
    below : float
        Agents whose speed ratio is below this are listed.

    Returns
    -------
    dict
        ``slow_agents`` (count), and per slow agent ``<name>.speed_ratio`` and ``<name>.lag_s``.
    """
    slow = np.flatnonzero(np.asarray(speed_ratio) < below)
    out: dict[str, float | int] = {"slow_agents": int(len(slow))}
    for i in slow:
        out[f"{agents[i]}.speed_ratio"] = round(float(speed_ratio[i]), 3)
        out[f"{agents[i]}.lag_s"] = round(float(lag[i]), 3)
    return out
