"""What the controller node tells its operator: refused inputs and each step's events, counted and logged.

:class:`StepEvents` turns what the :class:`~coverage_controller.core.loop.ControlLoop` returns (a step's
diagnostics, the agents it holds, the reports it refused) and the node's own refusals into counters
(published on ``/diagnostics``) and log lines: once per change for the agents held or stale, one
throttle per cause for the rest. It needs no ROS: a logger with ``info``, ``warn`` and ``error`` (rclpy's,
or any with a ``throttle_duration_sec`` keyword) is all it writes to.
"""

from __future__ import annotations

import math
import re
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import shapely

from ..core.config import ControllerConfig
from ..core.controller import StepDiagnostics
from ..core.geometry import closest_pair
from ..core.health import PeerChecks, TrackState
from ..core.loop import LoopStep, RefusedReport

__all__ = ["StepEvents", "Throttle", "cause"]

#: a refused detection's origin is named once per agent and episode, again after this many seconds without one
REFUSED_REPORT_REPEAT_S = 10.0
#: an agent going stale, dropped or fresh again is named at most once per this many seconds per kind of change
STALE_REPEAT_S = 1.0


class Throttle:
    """One throttle per cause: a line per ``period_s`` per key, with the count of those held back since.

    rclpy's ``throttle_duration_sec`` throttles a call site: one shared
    5 s throttle hid 129 empty-frame drops behind other warnings.
    """

    def __init__(self, log: Any) -> None:
        self._log = log
        self._last: dict[str, float] = {}
        self._held: Counter[str] = Counter()

    def __call__(self, key: str, text: str, *, period_s: float = 5.0, level: str = "warn") -> bool:
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) < period_s:
            self._held[key] += 1
            return False
        self._last[key] = now
        held = self._held.pop(key, 0)
        getattr(self._log, level)(text + (f" ({held} more since the last such line)" if held else ""))
        return True


def cause(text: str) -> str:
    """A throttle key: the text with its numbers taken out (one key per kind of message, not per value)."""
    return re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "#", text)


def _plain(value: Any) -> Any:
    """A parameter value as plain Python (rclpy gives arrays as ``array.array``)."""
    if hasattr(value, "tolist"):
        return value.tolist()
    return list(value) if isinstance(value, (list, tuple)) else value


def _any(mask: np.ndarray | None) -> bool:
    return mask is not None and bool(np.any(mask))


class StepEvents:
    """The controller's counters and log lines.

    Parameters
    ----------
    log : logger
        ``info``, ``warn`` and ``error`` methods (an rclpy logger).
    agents : sequence of str
        Agent names, in the controller's order.
    hint : callable
        ``hint(i, kind)``: ``"; 2 publishers on <topic>: ..."`` when agent ``i``'s ``kind`` topic
        (``odom``, ``detection``, ``cmd_vel``) has more than one publisher, else ``""``.

    Attributes
    ----------
    counts : Counter
        Named counters (``dropped_messages``, ``qp_fallbacks``, ...), cumulative.
    drops : Counter
        Refused messages per kind of reason.
    say : Throttle
        The one-throttle-per-cause logger the node shares for its own warnings.
    """

    def __init__(self, *, log: Any, agents: Sequence[str], hint: Callable[[int, str], str]) -> None:
        self._log = log
        self._agents = list(agents)
        self._hint = hint
        self.say = Throttle(log)
        self.counts: Counter[str] = Counter()
        self.drops: Counter[str] = Counter()
        self._stale_prev: tuple[int, ...] = ()
        self._dropped_prev: tuple[int, ...] = ()
        self._stale_logged: dict[tuple[int, str], float] = {}   # (agent, change): monotonic time last logged
        self._held_prev: dict[str, tuple[int, ...]] = {"inconsistent": (), "uncontrolled": ()}   # at the step
        self._refused_report_t: dict[int, float] = {}      # agent -> monotonic time its refused report was warned

    # ------------------------------------------------------------------ inputs

    def drop(self, what: str, *, bad_stamp: bool = False, detail: str = "") -> None:
        """Count a refused message under ``what`` (its kind of reason) and warn, one throttle per kind."""
        self.drops[what] += 1
        self.counts["dropped_messages"] += 1
        if bad_stamp:
            self.counts["bad_stamps"] += 1
        self.say(cause(what), f"dropped {what}{detail} ({self.counts['dropped_messages']} dropped so far)")

    def stamp(self, i: int, note: str, stamp: float | None, now: float, *, stale_timeout: float) -> None:
        """Count and warn about a pose whose stamp the loop's stamp policy did not take as it is."""
        agent = self._agents[i]
        if note in ("unstamped", "future"):
            self.counts["bad_stamps"] += 1
        if note == "unstamped":
            self.say(f"unstamped:{i}", f"pose of {agent} has a zero (unset) stamp: using the receipt time "
                                       f"({self.counts['bad_stamps']} bad stamps so far)")
        elif note == "future" and stamp is not None:
            self.say(f"future:{i}",
                     f"pose of {agent} is stamped {stamp - now:.3f} s in the future: clocks not "
                     f"synchronised? using the receipt time ({self.counts['bad_stamps']} bad stamps so far)")
        elif note == "late" and stamp is not None:
            self.counts["late_poses"] += 1
            self.say(f"late:{i}",
                     f"pose of {agent} arrives {now - stamp:.3f} s old (stale_timeout "
                     f"{stale_timeout:g} s): the agent is stale; clock skew or use_sim_time mismatch?")

    def refused_report(self, ref: RefusedReport) -> None:
        """Count a report dropped for its origin; warn once per agent and episode (again after 10 s without one)."""
        i, agent = ref.agent, self._agents[ref.agent]
        if ref.reason == "future":
            self.counts["future_reports"] += 1
            self.counts["bad_stamps"] += 1
            self.drop(f"detection of {agent}: stamped ahead of the clock", bad_stamp=False,
                      detail=f" ({ref.ahead:.3f} s ahead: clocks not synchronised, or a claim of a time to come; "
                             f"refused as such a pose's stamp is not believed{self._hint(i, 'detection')})")
            return
        self.counts["implausible_reports"] += 1
        self.drops[f"detection of {agent}: origin farther from its pose than it can have moved"] += 1
        self.counts["dropped_messages"] += 1
        wall = time.monotonic()
        if wall - self._refused_report_t.get(i, -math.inf) >= REFUSED_REPORT_REPEAT_S:
            unset = " (left at 0, 0: a driver that never sets it?)" if ref.origin == (0.0, 0.0) else ""
            self._log.warn(
                f"dropped a detection of {agent}: its origin ({ref.origin[0]:.2f}, {ref.origin[1]:.2f}){unset} is "
                f"{ref.distance:.2f} m from {agent}'s tracked pose (at most {ref.allowed:.2f} m)"
                f"{self._hint(i, 'detection')}")
        self._refused_report_t[i] = wall

    def parameters_changed(self, changes: Sequence[tuple[str, Any, Any]]) -> None:
        """Log an accepted set of parameter changes ``(name, old, new)``: each with its old and new value.

        The caller is not named: rclpy's parameter callbacks are handed the parameters only (its parameter
        services do not pass the request's header, whose writer GUID is all the middleware would give), so
        any node on the domain may have made it; ``/parameter_events`` carries the same change.
        """
        changed = [(name, old, new) for name, old, new in changes if _plain(old) != _plain(new)]
        if not changed:
            return
        text = ", ".join(f"{name} {_plain(old)!r} -> {_plain(new)!r}" for name, old, new in changed)
        self._log.info(f"parameters changed: {text} (by a caller rclpy does not name: any node on the domain may "
                       "set parameters)")

    # ------------------------------------------------------------------ a step

    def outputs(self, non_finite: np.ndarray, clamped: np.ndarray) -> None:
        """Count and log what the output guard changed (a bug either way: the CBF-QP keeps the limits)."""
        if non_finite.any():
            self.counts["non_finite_outputs"] += int(non_finite.sum())
            self._log.error(f"non-finite command for {[self._agents[i] for i in np.flatnonzero(non_finite)]}: "
                            "sent zero instead", throttle_duration_sec=1.0)
        if clamped.any():
            self.counts["clamped_outputs"] += int(clamped.sum())
            self._log.error(f"command beyond the speed limits for {int(clamped.sum())} agents: clamped "
                            "(a bug: the CBF-QP keeps the limits)", throttle_duration_sec=1.0)

    def peers(self, out: LoopStep, *, checks: PeerChecks, residual: np.ndarray, max_speed: float) -> None:
        """Count and log (once per change, one throttle per cause) what the loop's peer checks held or refused.

        ``residual`` : (N, 2) float, the follow check's residual of each agent (m).
        """
        for ref in out.refused_reports:
            self.refused_report(ref)
        state = out.state
        self.counts["inconsistent_steps"] += int(bool(state.inconsistent))
        self.counts["uncontrolled_steps"] += int(bool(state.uncontrolled))
        self.counts["held_steps"] += int(bool(out.hold))
        for kind, now in (("inconsistent", state.inconsistent), ("uncontrolled", state.uncontrolled)):
            before = self._held_prev[kind]
            if now == before:
                continue
            went = sorted(set(now) - set(before))
            back = sorted(set(before) - set(now))
            self._held_prev[kind] = now
            if went and kind == "uncontrolled":
                for i in went:
                    r = float(np.hypot(*residual[i]))
                    self._log.warn(f"{self._agents[i]} is not following its commands ({r:.2f} m off what it was "
                                   f"commanded over about {checks.follow_window:g} s{self._hint(i, 'cmd_vel')}): "
                                   f"zero command, an obstacle that may move at {max_speed:g} m/s, until it "
                                   f"follows for {checks.consistent_after:g} s")
            elif went:
                names = ", ".join(self._agents[i] for i in went)
                self._log.warn(f"held still as obstacles, their poses inconsistent: {names}")
            if back:
                what = "following its commands again" if kind == "uncontrolled" else "poses consistent again"
                self._log.info(f"{what}: {', '.join(self._agents[i] for i in back)}")

    def step(self, state: TrackState, diag: StepDiagnostics, *, config: ControllerConfig,
             workspace: shapely.Polygon) -> None:
        """Log (throttled) and count what users must hear about: fallbacks, stale agents, near misses, escapes.

        ``workspace`` is prepared (:func:`shapely.prepare`): it is tested against every active agent each step.
        """
        log, agents = self._log, self._agents
        if not diag.qp_ok:
            self.counts["qp_fallbacks"] += 1
            log.error(f"CBF-QP not solved ({diag.qp_status}): every agent stopped "
                      f"({self.counts['qp_fallbacks']} fallbacks so far)", throttle_duration_sec=1.0)
        elif _any(diag.held):
            self.counts["qp_held_steps"] += 1
            names = ", ".join(agents[i] for i in np.flatnonzero(diag.held))
            log.warn(f"CBF-QP: no command meets the rows of {names} ({diag.qp_status}): held still, the others "
                     f"move ({self.counts['qp_held_steps']} such steps so far)", throttle_duration_sec=1.0)
        if state.stale != self._stale_prev or state.dropped != self._dropped_prev:
            self._stale_changes(state, config)
        pos = state.positions
        known = np.all(np.isfinite(pos), axis=1)
        pair = closest_pair(pos) if diag.min_distance < config.d_min - 1e-6 else None
        if pair is not None:
            self.counts["too_close_steps"] += 1
            a, b, d = pair
            log.error(f"{agents[a]} and {agents[b]} are {d:.3f} m apart, closer than "
                      f"d_min {config.d_min:g} m: the CBF-QP is separating them", throttle_duration_sec=1.0)
        act = state.active & known
        if act.any():
            inside = shapely.contains_xy(workspace, pos[act, 0], pos[act, 1])
            if not inside.all():
                self.counts["outside_steps"] += 1
                out = [agents[i] for i in np.flatnonzero(act)[~inside]]
                log.warn(f"outside the workspace: {', '.join(out)} - commanded back inside",
                         throttle_duration_sec=2.0)

    def _stale_changes(self, state: TrackState, config: ControllerConfig) -> None:
        """One line per step on a change; an agent flapping is named at most once a second per kind of change."""
        agents = self._agents
        wall = time.monotonic()
        was_out = set(self._stale_prev) | set(self._dropped_prev)
        now_out = set(state.stale) | set(state.dropped)
        changes = {"stale": set(state.stale) - was_out, "dropped": set(state.dropped) - set(self._dropped_prev),
                   "fresh": was_out - now_out}      # a dropped agent heard again is fresh again too

        def named(kind: str) -> list[int]:
            return sorted(i for i in changes[kind]
                          if wall - self._stale_logged.get((i, kind), -math.inf) >= STALE_REPEAT_S)

        went, lost, back = named("stale"), named("dropped"), named("fresh")
        parts = []
        if went:
            parts.append(f"stale (no pose for {config.stale_timeout:g} s): {', '.join(agents[i] for i in went)}"
                         " - zero command, held as a growing obstacle")
        if lost:
            parts.append(f"dropped (no pose for {config.dropout_timeout:g} s): "
                         f"{', '.join(agents[i] for i in lost)} - its obstacle stops growing")
        if back:
            parts.append(f"fresh again: {', '.join(agents[i] for i in back)}")
        if parts:
            self._log.warn("; ".join(parts))
        self._stale_logged.update({(i, kind): wall for kind, ids in (("stale", went), ("dropped", lost),
                                                                      ("fresh", back)) for i in ids})
        self._stale_prev, self._dropped_prev = state.stale, state.dropped
