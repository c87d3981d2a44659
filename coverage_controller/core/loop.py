"""The control loop: poses and reports in, guarded robot commands out, one step at a time.

:class:`ControlLoop` owns everything between the wire and the core's
:class:`~.controller.CoverageController`: the stamp policy (which time a pose
is taken at), the :class:`~.health.AgentTracker` (fresh, stale, dropped,
missing agents), the latest report of each agent, the robot model (the point
the core controls, the QP rows, the body-frame mapping), the output guard and
the :class:`~.health.PeerMonitor` (poses checked against the agent's own
motion and its commands, reports against its pose: the rules of
``docs/faults.md``).  The controller node drives it from a timer, the headless runner from a
for-loop and ``covctl check`` from a bag, so a live run, a headless run and a
re-run of a recording compute their commands with the same code.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .config import ControllerConfig
from .controller import CoverageController, StepDiagnostics
from .detected import SensorReport
from .dynamics import Dynamics, reachable_speed, speed_now
from .errors import ConfigError, StateError
from .health import UNCONTROLLED_REACTION_S, AgentTracker, PeerChecks, PeerMonitor, PoseCheck, TrackState
from .robot_model import RobotModel
from .walls import Walls

__all__ = ["ControlLoop", "LoopStep", "PoseVerdict", "RefusedReport", "StampPolicy"]

#: a clock reading this far (s) below the previous one is a jump back
CLOCK_JUMP_S = 1e-6


@dataclass(frozen=True)
class StampPolicy:
    """Which time a pose is taken at, from its header stamp and the controller's clock.

    A zero stamp means "unstamped": on the wall clock the receipt time is used
    (as diff_drive_controller does); under simulated time it is simulated time
    0 (a simulator's initial state).  A stamp ahead of the clock by at most
    ``future_tolerance`` is taken as it is (clocks agree to within that);
    further ahead, the receipt time is used.  Before the first ``/clock``
    (simulated time reads 0) a stamped pose is taken at its stamp if it is
    within the tolerance of 0, else at 0.

    Attributes
    ----------
    sim_time : bool
    future_tolerance : float
        Seconds.
    stale_timeout : float
        A pose older than this on arrival is taken at its stamp and noted ``late``.
    """

    sim_time: bool = True
    future_tolerance: float = 0.1
    stale_timeout: float = math.inf

    def take(self, stamp: float | None, now: float) -> tuple[float, str]:
        """``(time, note)``: the time a pose stamped ``stamp`` (None: zero) and received at ``now`` is taken at.

        ``note`` is ``""``, ``"unstamped"`` (receipt time used), ``"future"`` (stamped more than
        ``future_tolerance`` ahead: receipt time used) or ``"late"`` (older than ``stale_timeout``).
        """
        if self.sim_time and now == 0.0:
            return (stamp if stamp is not None and stamp <= self.future_tolerance else 0.0), ""
        if stamp is None:
            return (0.0, "") if self.sim_time else (now, "unstamped")
        if stamp > now + self.future_tolerance:
            return now, "future"
        if now - stamp > self.stale_timeout:
            return stamp, "late"
        return stamp, ""


@dataclass(frozen=True)
class PoseVerdict:
    """What :meth:`ControlLoop.pose` made of a pose.

    Attributes
    ----------
    accepted : bool
    time : float
        The time it was taken at.
    previous : float
        The agent's previous pose time (-inf: none).
    note : str
        :meth:`StampPolicy.take`'s note.
    refused : str
        Why it was refused: ``""`` (accepted), ``"older"`` (stamped before
        the agent's previous pose) or ``"implausible"`` (farther from it than
        the agent could have moved: :attr:`check`).
    check : PoseCheck or None
        The consistency check (None when refused as older).
    relocalised : float
        Metres the localiser's frame moved the agent's last pose since it (0 without a ``frame``):
        a relocalisation, no motion of the agent's.
    """

    accepted: bool
    time: float
    previous: float
    note: str
    refused: str = ""
    check: PoseCheck | None = None
    relocalised: float = 0.0


@dataclass(frozen=True)
class RefusedReport:
    """A report dropped: its origin lies farther from the agent's tracked pose than it can be, or its stamp is
    ahead of the clock by more than ``future_stamp_tolerance``.

    Attributes
    ----------
    agent : int
    origin : (float, float)
    distance, allowed : float
        Metres from the tracked position, and the most it could be (``reason`` ``"origin"``).
    reason : {"origin", "future"}
    ahead : float
        Seconds its stamp was ahead of the clock (``reason`` ``"future"``; else 0).
    """

    agent: int
    origin: tuple[float, float]
    distance: float
    allowed: float
    reason: str = "origin"
    ahead: float = 0.0


@dataclass(frozen=True)
class LoopStep:
    """One step of the loop: what it consumed and what goes on the wire.

    Attributes
    ----------
    t : float
        The step's time (s, the controller's clock).
    velocities : (N, 3) float
        Body-frame ``(vx, vy, wz)`` per agent, guarded: what to publish.
    commands : (N, 2) float
        The core's world-frame commands (zero for inactive agents).
    diagnostics : StepDiagnostics or None
        None when the step failed (``error``): every agent is then sent zero.
    state : TrackState
        The agents' standing the step ran on.
    reports : tuple of SensorReport
        The reports folded in, in the order the agents first reported.
    pose_times : (N,) float
        The time of each agent's pose the step used (-inf: none).
    detection_stamps_ns : (N,) int
        Header stamp of each agent's report folded in (0: none).
    actuation_delay : float
    non_finite, clamped : (N,) bool
        Rows the output guard zeroed or clamped.
    error : str
        ``""``, or why the step failed (one line).
    refused_reports : tuple of RefusedReport
        The reports dropped because their origin lies farther from the
        agent's tracked pose than it could be.
    hold : str
        ``""``, or why every agent was held still this step (the caller's ``hold``).
    """

    t: float
    velocities: np.ndarray
    commands: np.ndarray
    diagnostics: StepDiagnostics | None
    state: TrackState
    reports: tuple[SensorReport, ...]
    pose_times: np.ndarray
    detection_stamps_ns: np.ndarray
    actuation_delay: float
    non_finite: np.ndarray
    clamped: np.ndarray
    error: str = ""
    refused_reports: tuple[RefusedReport, ...] = ()
    hold: str = ""


class ControlLoop:
    """Tracker, stamp policy, controller, robot model and output guard: the one control loop.

    Parameters
    ----------
    config : ControllerConfig
        The core's settings; ``d_min`` is that of the controlled points (the
        robot model's inflation already added, :attr:`RobotModel.d_min_inflation`).
    robot : RobotModel, optional
        Default holonomic.
    sim_time : bool
        The clock is simulated time (stamp policy).
    future_stamp_tolerance : float
        Seconds (stamp policy).
    checks : PeerChecks, optional
        The tolerances of the peer checks (default :class:`PeerChecks`).
    dynamics : Dynamics, optional
        The robots' declared dynamics (default: none declared, the single
        integrator).  Declared, they set the follow check's response window,
        grow every agent's safety radius by its braking distance from its
        speed (:meth:`braking_margin`), and rate-limit the commands sent.
    braking_margin : bool
        Whether the braking distance is added (True; False only to show what
        it holds, in tests).
    walls : Walls, optional
        A map's obstacles, for the controller (:mod:`.walls`); None: no map.

    Attributes
    ----------
    controller : CoverageController
    tracker : AgentTracker
    monitor : PeerMonitor
    yaws : (N,) float
        Heading of each agent's latest accepted pose.
    counts : collections.Counter
        ``refused_poses`` (stamped before the previous one), ``implausible_poses``, ``reanchored_poses``,
        ``implausible_reports``, ``future_reports`` (stamped ahead of the clock), ``unstamped``,
        ``future_stamps``, ``late_poses``, ``clock_jumps``, ``step_errors``, ``non_finite_outputs``,
        ``clamped_outputs``.
    """

    def __init__(self, config: ControllerConfig, *, robot: RobotModel | None = None, sim_time: bool = True,
                 future_stamp_tolerance: float = 0.1, checks: PeerChecks | None = None,
                 dynamics: Dynamics | None = None, braking_margin: bool = True,
                 walls: Walls | None = None) -> None:
        self.robot = robot if robot is not None else RobotModel()
        self.dynamics = dynamics if dynamics is not None else Dynamics()
        self.use_braking_margin = bool(braking_margin)
        self.controller = CoverageController(config, extra_rows=self.robot.extra_rows, walls=walls)
        self.n = config.n_agents
        self.tracker = AgentTracker(self.n, stale_timeout=config.stale_timeout,
                                    dropout_timeout=config.dropout_timeout, max_speed=config.max_speed)
        self.stamps = StampPolicy(sim_time=sim_time, future_tolerance=float(future_stamp_tolerance),
                                  stale_timeout=config.stale_timeout)
        self.monitor = PeerMonitor(self.n, max_speed=config.max_speed, period=config.period, checks=checks,
                                   body_frame=self.robot.unicycle, report_window=config.dropout_timeout)
        self._set_window()
        self.yaws = np.zeros(self.n)
        self._sent = np.zeros((self.n, 3))           # the body-frame commands last sent (the rate limit's start)
        self._speed_now: tuple[float, np.ndarray] | None = None   # (t, speed_now) of the last braking margin
        self._at_goal = np.zeros(self.n, dtype=bool)  # inside the goal deadband (hysteresis state)
        self._goals = np.full((self.n, 2), np.nan)
        self.counts: Counter[str] = Counter()
        self._reports: dict[int, tuple[SensorReport, int]] = {}
        self._last_now = -math.inf
        # poses through a localiser's frame (ControlLoop.pose's frame): each agent's latest and at the last step,
        # and its largest recent relocalisation (m) with its time; None until the first such pose
        self._frames: np.ndarray | None = None
        self._frame_times: list[float] = []
        self._frame_history: list[np.ndarray] = []
        self._margin: np.ndarray | None = None

    @property
    def config(self) -> ControllerConfig:
        return self.controller.config

    def _set_window(self) -> None:
        """The follow check's admissible responses: of the declared dynamics, else of the checks' assumed response.

        The latency (and four time constants) a base may start late by, and the slowest acceleration it
        may follow with, per judge axis (a unicycle's turn rate as its look-ahead point's lateral speed).
        """
        c, d, look = self.monitor.checks, self.dynamics, self.robot.lookahead
        if d.limited:
            self.monitor.window = d.latency + 4.0 * d.time_constant
            lateral = (look * min(d.max_angular_accel, d.max_angular_decel) if self.robot.unicycle
                       else min(d.max_accel, d.max_decel))
            self.monitor.slow_accel = np.array([min(d.max_accel, d.max_decel), lateral])
        else:
            self.monitor.window = c.assumed_latency
            self.monitor.slow_accel = np.full(2, c.assumed_accel)

    def braking_margin(self, now: float | None = None) -> np.ndarray:
        """(N,) float: metres each agent may still cover once told to stop.

        Declared dynamics: :meth:`~.dynamics.Dynamics.braking_distance` from
        the speed it may have when this step's command starts to act (the
        larger of its measured speed and the speed last sent, at most the
        last step's bound plus what it can gain since (``now``, s:
        :func:`~.dynamics.speed_now`), plus what it can gain over one period
        and the latency, at most ``max_speed``).
        Nothing declared, but a response envelope assumed (the checks'
        ``assumed_accel`` / ``assumed_latency``, as on a live node): that speed
        times the robot's measured peak lag (:attr:`~.health.PeerMonitor.lag_peak`),
        at most the envelope's braking time.  Neither: 0 (the single integrator).
        """
        d, c, cfg = self.dynamics, self.monitor.checks, self.config
        if not self.use_braking_margin:
            return np.zeros(self.n)
        declared = d.limited
        if not declared and not (math.isfinite(c.assumed_accel) or c.assumed_latency > 0):
            return np.zeros(self.n)
        measured = np.hypot(self.monitor.velocity[:, 0], self.monitor.velocity[:, 1])
        sent = np.hypot(*self.robot.point_velocity(self._sent, self.yaws).T)
        accel = d.max_accel if declared else c.assumed_accel
        bound = None
        if now is not None:
            last = self._speed_now
            bound = speed_now(measured, sent, previous=None if last is None else last[1], accel=accel,
                              elapsed=0.0 if last is None else now - last[0])
            self._speed_now = (float(now), bound)
        if declared:
            return d.stopping_margin(measured, sent, period=cfg.period, max_speed=cfg.max_speed, bound=bound)
        latency = c.assumed_latency
        speed = reachable_speed(measured, sent, accel=accel, latency=latency, period=cfg.period,
                                max_speed=cfg.max_speed, bound=bound)
        envelope = latency + speed / (2.0 * accel)
        return speed * np.minimum(self.monitor.lag_peak, envelope)

    def _hold_velocity(self, margin: np.ndarray) -> np.ndarray | None:
        """The measured velocities for the CBF-QP's hold of a base whose stopping disk reaches past a wall's
        margin (:meth:`~.cbf.CBFFilter.filter`): with declared dynamics, whose braking margin is a braking
        distance; None otherwise (the response envelope's estimate is not one, and holding on it made a MuJoCo
        ``lab_map`` run 14 s slower and its least wall clearance 0.114 m against 0.141)."""
        if not (margin.any() and self.dynamics.limited):       # (no braking margin: all zero)
            return None
        return np.asarray(self.monitor.velocity, dtype=float).copy()

    @property
    def last_clock(self) -> float:
        """The latest clock reading (s; -inf before the first)."""
        return self._last_now

    def reconfigure(self, config: ControllerConfig | None = None, *, robot: RobotModel | None = None,
                    future_stamp_tolerance: float | None = None, checks: PeerChecks | None = None) -> None:
        """Take new settings at run time, keeping the maps and the agents' state.

        Raises
        ------
        ConfigError
            A setting fixed at construction differs (the rasters, the number of
            agents, the robot model's kind).
        """
        if robot is not None:
            if robot.kind != self.robot.kind:
                raise ConfigError("robot_model", "cannot change while the controller runs")
            self.robot = robot
        if config is not None:
            self.controller.reconfigure(config)
            self.tracker.stale_timeout, self.tracker.dropout_timeout = config.stale_timeout, config.dropout_timeout
            self.stamps = replace(self.stamps, stale_timeout=config.stale_timeout)
            self.monitor.period = config.period
            self.monitor.report_window = config.dropout_timeout
        if checks is not None:
            self.monitor.checks = checks
        if checks is not None or config is not None:
            self._set_window()
        if future_stamp_tolerance is not None:
            self.stamps = replace(self.stamps, future_tolerance=float(future_stamp_tolerance))

    # ------------------------------------------------------------------ inputs

    def note_clock(self, now: float) -> bool:
        """Read the clock; True when it jumped back (a restarted simulation, a reset bag).

        After a jump every agent is stale until its next pose: poses of the
        old timeline are of unknown age, so their times are moved just past
        ``stale_timeout`` (not past the dropout).
        """
        jumped = now < self._last_now - CLOCK_JUMP_S
        if jumped:
            self.counts["clock_jumps"] += 1
            self.tracker.rebase(now - self.tracker.stale_timeout - CLOCK_JUMP_S)
            self.monitor.rebase()
            self._frames, self._margin = None, None
            self._frame_times, self._frame_history = [], []
        self._last_now = now
        return jumped

    def pose(self, agent: int, pose: Sequence[float] | np.ndarray, stamp: float | None, now: float, *,
             frame: tuple[float, float, float] | None = None) -> PoseVerdict:
        """Take a pose ``(x, y, yaw)`` of ``agent`` stamped ``stamp`` (None: unstamped), received at ``now``.

        ``frame``: the pose came through a localiser's frame, ``(x, y, yaw)`` of the agent's odometry frame in
        the world frame at the pose's time (poses from TF, :func:`~.transforms.locate`).  A change of it is a
        relocalisation: the peer checks take it as no motion of the agent's, and the agent's safety radius
        grows by the net move of that frame over the last ``relocalisation_window`` seconds (never ``d_min``).
        """
        t, note = self.stamps.take(stamp, now)
        if note == "unstamped":
            self.counts["unstamped"] += 1
        elif note == "future":
            self.counts["future_stamps"] += 1
        elif note == "late":
            self.counts["late_poses"] += 1
        previous = float(self.tracker.stamp[agent])
        refused, check, moved = self._take(agent, pose, t, frame)
        return PoseVerdict(accepted=not refused, time=t, previous=previous, note=note, refused=refused, check=check,
                           relocalised=moved)

    def pose_at(self, agent: int, pose: Sequence[float] | np.ndarray, t: float, *,
                frame: tuple[float, float, float] | None = None) -> bool:
        """Take a pose ``(x, y, yaw)`` at time ``t`` (already decided); False if refused (older than the agent's
        last, or farther from it than the agent could have moved).  ``frame``: as :meth:`pose`."""
        return not self._take(agent, pose, t, frame)[0]

    def _take(self, agent: int, pose: Sequence[float] | np.ndarray, t: float,
              frame: tuple[float, float, float] | None = None) -> tuple[str, PoseCheck | None, float]:
        xyyaw = np.asarray(pose, dtype=float).reshape(3)
        if t < self.tracker.stamp[agent]:
            self.tracker.rejected_backwards += 1
            self.counts["refused_poses"] += 1
            return "older", None, 0.0
        moved = 0.0
        if frame is not None:
            moved = self.monitor.reframe(agent, frame)
        check = self.monitor.check_pose(agent, t, xyyaw[:2])
        if not check.accepted:
            self.counts["implausible_poses"] += 1
            return "implausible", check, moved
        self.counts["reanchored_poses"] += int(check.reanchored)
        point = self.robot.core_points(xyyaw)[0]
        self.tracker.seen(agent, t, point)
        self.monitor.accepted(agent, t, xyyaw, point)
        self.yaws[agent] = xyyaw[2]
        if frame is not None:
            if self._frames is None:
                self._frames = np.full((self.n, 3), np.nan)
            self._frames[agent] = frame
        return "", check, moved

    def _relocalisations(self, now: float) -> None:
        """The localisers' frames of this step join those of the last ``relocalisation_window`` seconds; each agent's
        margin is how far any of them would put its pose from where the current one puts it: the net move of
        its localiser's corrections over the window (a jump there and back counts once, its noise does not add
        up).  Steps, not poses: a re-run of a recording, which has the poses the steps used, computes the same.
        """
        assert self._frames is not None
        window = self.monitor.checks.relocalisation_window
        self._frame_times.append(now)
        self._frame_history.append(self._frames.copy())
        while self._frame_times and now - self._frame_times[0] >= window:
            self._frame_times.pop(0)
            self._frame_history.pop(0)
        old = np.stack(self._frame_history)                        # (K, N, 3)
        new = self._frames
        body = self.monitor.body
        # the body in each agent's odometry frame, then where each older frame put it
        c, s_ = np.cos(new[:, 2]), np.sin(new[:, 2])
        dx, dy = body[:, 0] - new[:, 0], body[:, 1] - new[:, 1]
        ox, oy = c * dx + s_ * dy, -s_ * dx + c * dy
        c0, s0 = np.cos(old[..., 2]), np.sin(old[..., 2])
        px, py = old[..., 0] + c0 * ox - s0 * oy, old[..., 1] + s0 * ox + c0 * oy
        moved = np.hypot(px - body[:, 0], py - body[:, 1])        # (K, N), NaN where unknown
        with np.errstate(invalid="ignore"):
            self._margin = np.where(np.isfinite(moved), moved, 0.0).max(axis=0)
        if len(old) > 1:
            self.counts["relocalisations"] += int(np.count_nonzero(np.any(old[-2] != new, axis=1)))

    def relocalisation_margin(self, now: float) -> np.ndarray:
        """(N,) float: metres each agent's safety radius grows by at the latest step: the net move of its localiser's
        frame over the last ``relocalisation_window`` seconds (zero without poses through a localiser's frame)."""
        return self._margin.copy() if self._margin is not None else np.zeros(self.n)

    def report(self, agent: int, report: SensorReport, stamp_ns: int) -> None:
        """Keep ``report`` (header stamp ``stamp_ns``) for the next step; it replaces an unfolded one of the agent.

        Only the latest report of each agent is folded in: a flood costs a
        dictionary update per message, never a longer step (inside a
        footprint the latest observation wins anyway).
        """
        if not 0 <= agent < self.n:
            raise StateError(f"report for agent {agent}, but there are {self.n} agents")
        self._reports[agent] = (report, int(stamp_ns))

    @property
    def pending(self) -> tuple[int, ...]:
        """The agents whose report waits for the next step."""
        return tuple(self._reports)

    # ------------------------------------------------------------------ the step

    def _held_state(self, state: TrackState, now: float, hold: str) -> TrackState:
        """The tracker's state with the monitor's inconsistent and uncontrolled agents held (and all, on ``hold``)."""
        known = np.all(np.isfinite(state.positions), axis=1)
        inconsistent = self.monitor.inconsistent(now) & known
        uncontrolled = self.monitor.uncontrolled & known
        if not (inconsistent.any() or uncontrolled.any() or hold):
            return state
        active = state.active & ~inconsistent & ~uncontrolled
        if hold:
            active[:] = False
        extra = state.extra_radius.copy()
        # an agent that does not follow its commands may move at full speed, and what it does is seen late
        extra[uncontrolled] += self.config.max_speed * max(self.config.period, UNCONTROLLED_REACTION_S)
        return replace(state, active=active, extra_radius=extra,
                       inconsistent=tuple(np.flatnonzero(inconsistent).tolist()),
                       uncontrolled=tuple(np.flatnonzero(uncontrolled).tolist()))

    #: an uncontrolled agent slower than this (m/s) is not evaded (its path is not known well enough)
    EVADE_MIN_SPEED = 0.1
    #: half-width of the path from which agents evade, in d_min (one d_min clears it; the half more covers a turn of
    #: the driver)
    EVADE_WIDTH = 1.5

    def _evasion(self, state: TrackState) -> np.ndarray | None:
        """The nominal commands of the agents in the path of a moving uncontrolled agent (NaN for the others).

        The barrier alone pushes a victim along the line of sight to its pursuer, and a pursuer as fast
        as the victim's speed limit cannot be outrun there.  The victim's nominal command becomes the
        classical escape instead: at its full speed ``w``, with the velocity relative to the pursuer's
        (``v_j``, estimated from its poses) perpendicular to the line of sight, so that the distance
        holds to first order; it keeps at least ``w / |v_j|`` of the distance it starts at against a
        pursuer on a straight line (0.92 at 0.46 and 0.5 m/s).  Its side is away from where the pursuer
        heads across the line of sight (on the line: towards the workspace's centre).  The CBF-QP
        filters these commands as any.
        """
        h = self.monitor.checks.evade_horizon
        if not state.uncontrolled or h <= 0:
            return None
        cfg = self.config
        pos = state.positions
        w = cfg.max_speed
        out = np.full((self.n, 2), np.nan)
        centre = np.mean(np.asarray(cfg.workspace, dtype=float), axis=0)
        free = state.active & np.all(np.isfinite(pos), axis=1)
        for j in state.uncontrolled:
            v = self.monitor.velocity[j]
            speed = float(np.hypot(v[0], v[1]))
            if not speed > self.EVADE_MIN_SPEED:
                continue
            e = v / speed
            r = pos - pos[j]
            ahead, lateral = r @ e, r @ np.array([-e[1], e[0]])
            reach = speed * min(h, 1e6) + cfg.d_min
            hit = np.flatnonzero(free & (ahead > -cfg.d_min) & (ahead < reach)
                                 & (np.abs(lateral) < self.EVADE_WIDTH * cfg.d_min))
            for i in hit:
                dist = float(np.hypot(*r[i]))
                los = r[i] / dist if dist > 1e-9 else e
                tangent = np.array([-los[1], los[0]])
                across = float(v @ tangent)               # the pursuer's motion across the line of sight
                if abs(across) > 0.05 * speed:
                    tangent = -np.sign(across) * tangent
                elif (centre - pos[i]) @ tangent < 0:
                    tangent = -tangent
                radial = min(float(v @ los), 0.95 * w)    # a little across the line always, never only along it
                out[i] = radial * los + np.sqrt(max(w * w - radial * radial, 0.0)) * tangent
        return out if np.isfinite(out).any() else None

    def _nominal(self, state: TrackState) -> np.ndarray | None:
        """The nominal commands the loop sets (NaN: the controller's own): evasion, and zero inside the goal deadband.

        The deadband uses the previous step's goals (they move slowly; the
        barrier filters the zero as any command).
        """
        nominal = self._evasion(state)
        band = self.robot.goal_deadband
        if band <= 0:
            return nominal
        gap = np.hypot(*(state.positions - self._goals).T)
        ok = np.isfinite(gap)
        self._at_goal = ok & np.where(self._at_goal, gap <= 2.0 * band, gap <= band)
        if not self._at_goal.any():
            return nominal
        out = np.full((self.n, 2), np.nan) if nominal is None else nominal
        out[self._at_goal & ~np.all(np.isfinite(out), axis=1)] = 0.0
        return out

    def check_report(self, agent: int, origin: Sequence[float], stamp_ns: int, now: float) -> RefusedReport | None:
        """Why a report of ``agent`` with footprint centre ``origin`` stamped ``stamp_ns`` is refused at ``now``
        (None: it is not).

        A stamp ahead of the clock (or of the agent's latest pose time, if later) by more than
        ``future_stamp_tolerance`` or ``stale_timeout``, whichever is longer, is refused, as a pose's stamp
        would not be believed (``reason`` ``"future"``): taken at its stamp, it would be checked against a
        pose time it does not belong to.  Otherwise its origin must lie within
        :meth:`~.health.PeerMonitor.report_check` of the agent's tracked pose (which must be known).
        """
        xy = (float(origin[0]), float(origin[1]))
        stamp = int(stamp_ns) * 1e-9
        # ahead of the clock or of the agent's own latest pose, whichever is later: a simulator stamps a pose
        # and its report alike, and its pose may come before the /clock tick of its time (measured under load
        # in lockstep: honest reports 0.100 s ahead of the controller's clock); a pose's time is never more than
        # future_stamp_tolerance ahead of the clock (StampPolicy), so neither is what this allows
        # (the clock's: poses stamped ahead of it are re-stamped, StampPolicy); ahead by up to stale_timeout it
        # is of a robot whose clock runs ahead (measured: robots 0.3 s ahead lost every detection at
        # future_stamp_tolerance, 4 of 10 sensing), further it belongs to no pose the controller could hold fresh
        ref = max(now, float(self.tracker.stamp[agent]))
        limit = max(self.stamps.future_tolerance, self.tracker.stale_timeout)
        if not (self.stamps.sim_time and now == 0.0) and stamp > ref + limit:
            return RefusedReport(agent, xy, math.nan, math.nan, reason="future", ahead=stamp - now)
        ok, distance, allowed = self.monitor.report_check(agent, xy, stamp)
        return None if ok else RefusedReport(agent, xy, distance, allowed)

    def _checked_reports(self, now: float) -> tuple[tuple[SensorReport, ...], np.ndarray, tuple[RefusedReport, ...]]:
        """The reports to fold now: those of agents with a pose, whose stamp and origin fit it; the others' wait."""
        folded = np.zeros(self.n, dtype=np.int64)
        reports = []
        refused = []
        waiting: dict[int, tuple[SensorReport, int]] = {}
        for i, (r, stamp_ns) in self._reports.items():
            if not self.monitor.known(i):
                waiting[i] = (r, stamp_ns)           # no pose yet to check it against: kept for a later step
                continue
            why = self.check_report(i, r.origin, stamp_ns, now)
            if why is not None:
                self.counts["future_reports" if why.reason == "future" else "implausible_reports"] += 1
                refused.append(why)
                continue
            folded[i] = stamp_ns
            reports.append(r)
        self._reports = waiting
        return tuple(reports), folded, tuple(refused)

    def step(self, now: float, *, actuation_delay: float = 0.0, hold: str = "") -> LoopStep:
        """One control step at time ``now``.

        Parameters
        ----------
        now : float
            The controller's clock (s).
        actuation_delay : float
            Seconds until a command computed now acts at the robots (every
            known agent's safety radius grows by ``max_speed`` times this);
            0 when a command acts at once (headless, lockstep).
        hold : str
            Non-empty: every agent is held still this step (a fixed obstacle,
            zero command), e.g. while the clock is not trusted; the reports
            are folded all the same.

        Returns
        -------
        LoopStep
            A failed step (a bug, or malformed state) stops every agent and
            says why in ``error``; it never raises.
        """
        self.note_clock(now)
        self.monitor.follow(now)
        state = self._held_state(self.tracker.state(now, actuation_delay=actuation_delay), now, hold)
        margin = self.braking_margin(now)
        if margin.any():
            state = replace(state, extra_radius=state.extra_radius + margin)
        if self._frames is not None:                 # poses through a localiser's frame: its jumps widen the radius
            self._relocalisations(now)
            state = replace(state, extra_radius=state.extra_radius + self.relocalisation_margin(now))
        pose_times = self.tracker.stamp.copy()
        reports, folded, refused = self._checked_reports(now)
        zero = np.zeros((self.n, 3))
        try:
            u, diag = self.controller.step(state.positions, reports, now, active=state.active,
                                           extra_radius=state.extra_radius,
                                           agent_rows=self.robot.qp_rows(self.yaws), nominal=self._nominal(state),
                                           velocity=self._hold_velocity(margin))
        except StateError as exc:
            # raised while checking the positions, before the reports were folded: keep what they saw
            self.controller.observe(reports)
            return self._failed(now, state, reports, pose_times, folded, actuation_delay, zero, exc, refused, hold)
        except Exception as exc:  # noqa: BLE001 - the last line before the robots: a failed step stops them, says why
            return self._failed(now, state, reports, pose_times, folded, actuation_delay, zero, exc, refused, hold)
        u[~state.active] = 0.0
        self._goals = np.array(diag.goal, dtype=float, copy=True)
        guarded = self.robot.guard(self.robot.to_body(u, self.yaws), max_speed=self.config.max_speed)
        self.counts["non_finite_outputs"] += int(guarded.non_finite.sum())
        self.counts["clamped_outputs"] += int(guarded.clamped.sum())
        velocities = guarded.velocities
        if self.dynamics.limited:
            # what the base can follow from the last command (nav2's velocity_smoother, open loop); the braking margin
            # of the barrier covers the difference to the QP's command (docs/safety.md)
            velocities = self.dynamics.rate_limit(self._sent, velocities, self.config.period,
                                                  unicycle=self.robot.unicycle)
        self._sent = velocities.copy()
        sent = np.where(guarded.non_finite[:, None], 0.0, self.robot.point_velocity(velocities, self.yaws)
                        if self.dynamics.limited else u)
        self.monitor.commanded(now, sent, self.yaws)
        return LoopStep(t=float(now), velocities=velocities, commands=u, diagnostics=diag, state=state,
                        reports=reports, pose_times=pose_times, detection_stamps_ns=folded,
                        actuation_delay=float(actuation_delay), non_finite=guarded.non_finite,
                        clamped=guarded.clamped, refused_reports=refused, hold=hold)

    def _failed(self, now: float, state: TrackState, reports: tuple[SensorReport, ...], pose_times: np.ndarray,
                folded: np.ndarray, delay: float, zero: np.ndarray, exc: BaseException,
                refused: tuple[RefusedReport, ...], hold: str) -> LoopStep:
        self.counts["step_errors"] += 1
        none = np.zeros(self.n, dtype=bool)
        self._sent = zero.copy()
        self.monitor.commanded(now, np.zeros((self.n, 2)), self.yaws)
        return LoopStep(t=float(now), velocities=zero, commands=np.zeros((self.n, 2)), diagnostics=None,
                        state=state, reports=reports, pose_times=pose_times, detection_stamps_ns=folded,
                        actuation_delay=float(delay), non_finite=none, clamped=none.copy(),
                        error=f"{type(exc).__name__}: {' '.join(str(exc).split())}", refused_reports=refused,
                        hold=hold)
