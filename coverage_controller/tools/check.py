"""``covctl check``: re-run the control loop on a bag's recorded inputs and compare the commands.

For each recorded control step the same :class:`~coverage_controller.core.loop.ControlLoop` the node
ran is stepped with what the controller had received by then: the poses and the detection each status
names as consumed (``pose_times``, ``detection_stamps``) and its ``actuation_delay_s``, looked up in the
bag, with the controller's recorded parameters; its guarded body-frame commands are compared with the
recorded ``cmd_vel``.  Headless bags, and live bags whose every step named its inputs, reproduce
exactly (:data:`HEADLESS_TOLERANCE`); a step whose inputs are not all in the bag falls back to publish
order, where a report may land one step early or late (:data:`LIVE_TOLERANCE`).  Start-up steps before
the controller had heard every agent, and steps whose live QP a wall clock cut off, are reported apart
(see docs/bags.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.detected import SensorReport
from ..core.loop import ControlLoop
from ..recording import RecordedRun, read_recorded
from ..recording.reader import RecordedMaps

__all__ = ["CheckReport", "check_bag", "check_recorded"]


@dataclass
class CheckReport:
    """The result of :func:`check_bag`.

    Attributes
    ----------
    path : pathlib.Path
    mode : str
        ``headless`` or ``live``.
    agents : int
    steps_checked : int
    steps_skipped : int
        Steps the core could not run (an agent without a pose in the bag).
    commands_missing : int
        (step, agent) pairs with no recorded command to compare with.
    step_gaps : int
        Steps missing from the bag according to the status' step counter.
    max_difference : float
        Largest ``|recomputed - recorded|`` over every velocity component (m/s, rad/s).
    worst : tuple
        ``(step counter, t, agent)`` where it occurred.
    differences : (S,) float
        Largest difference of each checked step.
    tolerance : float
    parameters : str
        Where the controller parameters came from.
    positions_differ : int
        Checked steps whose positions were not the controller's (its
        ``min_pairwise_distance`` differs).
    map_differs : int
        Checked steps whose locational cost differs (the detected map or
        the density was not the controller's).
    startup_steps : int
        Steps at the start of a live run during which the controller had not
        yet heard every agent (its status lists them as missing), or whose
        inputs named in the status the bag does not hold (the recorder
        matched the publishers after the controller), and the first step
        after them: which of the published poses and detections it had is
        not in the bag, so these steps are compared but not held against the
        tolerance (nor counted in ``differences``).
    startup_difference : float
        Their largest difference.
    dropped : dict
        Recorded messages that did not convert, by reason.
    exact_inputs : int
        Checked steps whose status named the poses and detections the
        controller consumed, all of them found in the bag: their inputs are
        the controller's, not an estimate from publish order.
    time_limited : int
        Steps whose live QP hit its wall-clock time limit (the node stopped
        every agent): compared against that fallback, since no re-run can
        reproduce where a clock cut the solver off.
    unresolved : list of (int, str)
        ``(step counter, why)`` of the steps an input of which the bag cannot tell (several recorded
        detections with the named stamp and no digest): the check fails, naming the first.
    foreign : dict
        ``{topic: count}`` of the recorded status and diagnostics messages that were not the controller's
        own (another publisher), left out of the steps.
    """

    path: Path
    mode: str
    agents: int
    steps_checked: int = 0
    steps_skipped: int = 0
    commands_missing: int = 0
    step_gaps: int = 0
    max_difference: float = 0.0
    worst: tuple[int, float, str] | None = None
    differences: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tolerance: float = 1e-9
    parameters: str = ""
    positions_differ: int = 0
    map_differs: int = 0
    startup_steps: int = 0
    startup_difference: float = 0.0
    dropped: dict[str, int] = field(default_factory=dict)
    exact_inputs: int = 0
    time_limited: int = 0
    unresolved: list[tuple[int, str]] = field(default_factory=list)
    foreign: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when something was checked, every input the steps name could be told from the bag, and every
        difference (after start-up) is within the tolerance."""
        return (self.steps_checked > self.startup_steps and self.max_difference <= self.tolerance
                and not self.unresolved)

    def summary(self) -> str:
        """A few lines for a reader."""
        d = self.differences
        lines = [f"bag: {self.path} ({self.mode} run, {self.agents} agents, controller parameters from "
                 f"{self.parameters})",
                 f"steps checked: {self.steps_checked}"
                 + (f", skipped {self.steps_skipped} (agent without a pose)" if self.steps_skipped else "")
                 + (f", {self.step_gaps} missing from the bag" if self.step_gaps else "")
                 + (f", {self.commands_missing} commands not recorded" if self.commands_missing else "")]
        if len(d):
            exact = int(np.count_nonzero(d == 0.0))
            close = int(np.count_nonzero(d <= 1e-9))
            lines.append(f"difference per step: median {np.median(d):.3g}, p99 {np.percentile(d, 99):.3g}, "
                         f"max {self.max_difference:.3g} (m/s; {exact}/{len(d)} steps identical, "
                         f"{close} within 1e-9)")
            lines.append(f"inputs: {self.exact_inputs}/{self.steps_checked} steps named by the controller; "
                         f"positions differ from the controller's at {self.positions_differ} steps, "
                         f"the locational cost at {self.map_differs}")
        if self.time_limited:
            lines.append(f"{self.time_limited} steps hit the QP's time limit live (every agent stopped): compared "
                         "with that fallback")
        if self.startup_steps:
            lines.append(f"start-up: {self.startup_steps} steps before the controller had heard every agent "
                         "(or before the bag held every input they used), "
                         f"not held against the tolerance (largest difference {self.startup_difference:.3g})")
        if self.worst is not None:
            step, t, agent = self.worst
            lines.append(f"largest difference at step {step} (t = {t:.3f} s), {agent}")
        if self.dropped:
            lines.append("recorded messages the controller would have dropped: "
                         + ", ".join(f"{v} x {k}" for k, v in sorted(self.dropped.items())))
        if self.foreign:
            lines.append("left out as another publisher's, not the controller's: "
                         + ", ".join(f"{v} messages on {k}" for k, v in sorted(self.foreign.items())))
        if self.unresolved:
            step, why = self.unresolved[0]
            return "\n".join([*lines, f"FAILED: the inputs of {len(self.unresolved)} steps cannot be told from the "
                                       f"bag (first, step {step}: {why})"])
        verdict = "OK" if self.ok else ("FAILED: nothing to check" if not self.steps_checked else "FAILED")
        lines.append(f"{verdict}: largest difference {self.max_difference:.3g} "
                     f"{'<=' if self.ok else '>'} tolerance {self.tolerance:g}" if self.steps_checked else verdict)
        return "\n".join(lines)


def _same(a: float, b: float) -> bool:
    """Equal up to rounding (both non-finite counts as equal)."""
    if not (math.isfinite(a) and math.isfinite(b)):
        return math.isfinite(a) == math.isfinite(b)
    return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))


def check_recorded(rec: RecordedRun, *, tolerance: float = 1e-9,
                   progress: Callable[[int, int], None] | None = None) -> CheckReport:
    """Re-run the control loop over an already read bag (see :func:`check_bag`)."""
    setup = rec.setup
    cfg = setup.config
    loop = ControlLoop(cfg, robot=setup.robot, sim_time=setup.use_sim_time,
                       future_stamp_tolerance=setup.future_stamp_tolerance, checks=setup.checks,
                       dynamics=setup.dynamics)
    tracker = loop.tracker
    maps = RecordedMaps(rec)      # the walls: each recorded map from the step the controller had it
    report = CheckReport(path=rec.path, mode=rec.mode, agents=len(rec.agents), tolerance=tolerance,
                         parameters=setup.source, dropped=dict(rec.dropped), foreign=dict(rec.foreign))
    diffs: list[float] = []
    pending: list[tuple[SensorReport, int]] = []
    # The node's actuation delay: fixed, or the period plus its longest recent step; the value it publishes
    # in a step's /diagnostics already counts that step, so a step uses the one of the step before.
    delay = setup.actuation_delay if setup.actuation_delay >= 0 else cfg.period
    last_step: int | None = None
    starting = True
    total = sum(1 for s in rec.steps if not s.waiting)
    for s in rec.steps:
        pending.extend(zip(s.reports, s.report_stamps_ns or [0] * len(s.reports)))
        if s.waiting:
            continue
        if (walls := maps.take(s.step)) is not None:
            loop.controller.set_walls(walls)
        report.unresolved.extend((s.step, why) for why in s.unresolved)
        if last_step is not None and s.step > last_step + 1:
            report.step_gaps += s.step - last_step - 1
        last_step = s.step
        # an agent the status lists as missing that the check has not heard of either: the controller had
        # no pose of it yet (published before the step, it reached the controller after it: at the start,
        # before every subscription matched); its detections are taken as not there yet either
        unheard = set() if s.named_inputs else {
            i for i in (rec.agents.index(a) for a in s.status["missing_agents"] if a in rec.agents)
            if not np.isfinite(tracker.stamp[i])}
        if math.isfinite(s.status.get("actuation_delay_s", math.nan)):
            delay = s.status["actuation_delay_s"]     # named by the controller: the one its step used
        loop.note_clock(s.t)
        # the node's tracker: each agent's latest pose, taken at the time the controller took it
        for i in np.flatnonzero(np.all(np.isfinite(s.poses), axis=1)):
            if i in unheard:
                continue
            # headless: a pose stamped at the step's own instant has age 0 (its stamp in seconds and the step's
            # may differ in the last bit: sec + 1e-9 nanosec against nanoseconds * 1e-9); live: the node takes
            # the stamp in seconds exactly as the bag gives it, last bit included
            taken = (float(s.pose_times[i]) if rec.mode == "live" or abs(s.pose_times[i] - s.t) >= 1e-12
                     else s.t)
            if taken >= tracker.stamp[i]:
                frame = None
                if s.frames is not None and np.all(np.isfinite(s.frames[i])):
                    frame = (float(s.frames[i][0]), float(s.frames[i][1]), float(s.frames[i][2]))
                loop.pose_at(int(i), s.poses[i], taken, frame=frame)
        for r, stamp_ns in pending:
            if r.agent not in unheard:
                # an unstamped report: the node takes it at its clock, about the step's time
                loop.report(r.agent, r, stamp_ns if stamp_ns > 0 else int(round(s.t * 1e9)))
        pending = []
        # a step the node held (a /clock it did not trust) is held here too
        out = loop.step(s.t, actuation_delay=delay, hold=str(s.status.get("hold", "")))
        if out.diagnostics is None:
            report.steps_skipped += 1          # the loop could not step (an agent without a usable pose)
            continue
        diag = out.diagnostics
        if not _same(diag.min_distance, s.status["min_pairwise_distance"]):
            report.positions_differ += 1
        if not _same(diag.cost, s.status["cost"]):
            report.map_differs += 1
        vel = out.velocities
        if str(s.status["qp_status"]).startswith("fallback:time_limit"):
            # the live solve was cut off by the wall clock and every agent stopped: no re-run can reproduce
            # where a clock cut it, so the check takes the fallback the node took
            vel = np.zeros_like(vel)
            report.time_limited += 1
        have = np.all(np.isfinite(s.velocities), axis=1)
        report.commands_missing += int(np.count_nonzero(~have))
        if have.any():
            err = np.abs(vel[have] - s.velocities[have]).max(axis=1)
            worst = int(np.argmax(err))
            d = float(err[worst])
            # inputs the status names that the bag does not hold: the recorder matched the publishers after
            # the controller did, and what reached the controller first is not in the bag
            unrecorded = (not s.named_inputs and s.status.get("pose_times") is not None
                          and s.status.get("detection_stamps_ns") is not None)
            if starting and (s.status["missing_agents"] or report.startup_steps or unrecorded):
                # start-up: the controller has not heard every agent yet, or the bag lacks what it heard first,
                # up to and with its first step that has them all (which folds the late ones' first reports)
                report.startup_steps += 1
                report.startup_difference = max(report.startup_difference, d)
                starting = bool(s.status["missing_agents"]) or unrecorded
            else:
                starting = False
                if d > report.max_difference or report.worst is None:
                    report.max_difference = max(d, report.max_difference)
                    report.worst = (s.step, s.t, rec.agents[int(np.flatnonzero(have)[worst])])
                diffs.append(d)
        report.steps_checked += 1
        report.exact_inputs += int(s.named_inputs)
        if setup.actuation_delay < 0:
            delay = _number(s.diagnostics.get("actuation_delay_s"), default=delay)
        if progress is not None:
            progress(report.steps_checked, total)
    report.differences = np.asarray(diffs)
    if not math.isfinite(report.max_difference):
        report.max_difference = math.inf
    return report


def _number(text: str | None, *, default: float) -> float:
    """A recorded diagnostics value as a float; ``default`` when it is missing or not a number."""
    try:
        return float(text) if text is not None else default
    except ValueError:
        return default


#: default tolerances (m/s): a headless run reproduces exactly; a live run within the stated bound
HEADLESS_TOLERANCE = 1e-9
LIVE_TOLERANCE = 0.25


def check_bag(path: str | Path, *, tolerance: float | None = None,
              progress: Callable[[int, int], None] | None = None) -> CheckReport:
    """Re-run the controller core on a bag's inputs and compare with its recorded commands.

    Parameters
    ----------
    path : str or pathlib.Path
        A bag written by ``covctl simulate`` or recorded by the ``recorder`` node.
    tolerance : float, optional
        Largest accepted difference (m/s, rad/s); default :data:`HEADLESS_TOLERANCE`,
        or :data:`LIVE_TOLERANCE` for a live bag with a step whose inputs are not all named and recorded,
        or that starts after the controller's first step.
    progress : callable, optional
        ``progress(done, total)`` after each step.

    Returns
    -------
    CheckReport

    Raises
    ------
    BagNotFoundError, BagFormatError
        Missing, damaged, or not a covctl bag (one line).
    """
    rec = read_recorded(path)
    if tolerance is None:
        # exact only with every step's inputs and the controller's whole history (warm start, detected map)
        run = [s for s in rec.steps if not s.waiting]
        exact = bool(run) and run[0].step == 1 and all(s.named_inputs for s in run)
        tolerance = HEADLESS_TOLERANCE if exact or rec.mode != "live" else LIVE_TOLERANCE
    return check_recorded(rec, tolerance=tolerance, progress=progress)
