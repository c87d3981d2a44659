"""The controller's counters and log lines (coverage_controller/nodes/events.py), without a ROS graph."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import shapely

from coverage_controller.core.health import TrackState
from coverage_controller.core.loop import RefusedReport
from coverage_controller.nodes import events as events_module
from coverage_controller.nodes.events import StepEvents, cause
from coverage_controller.scenarios import load_scenario

AGENTS = ["agent_0", "agent_1", "agent_2"]


class Log:
    """A logger that keeps its lines as (level, text)."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def _add(self, level: str, text: str, **_: Any) -> None:
        self.lines.append((level, text))

    def info(self, text: str, **kw: Any) -> None:
        self._add("info", text, **kw)

    def warn(self, text: str, **kw: Any) -> None:
        self._add("warn", text, **kw)

    def error(self, text: str, **kw: Any) -> None:
        self._add("error", text, **kw)


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """The monotonic clock the throttles read, set by the test."""
    now = [100.0]
    monkeypatch.setattr(events_module.time, "monotonic", lambda: now[0])
    return now


def _events() -> tuple[StepEvents, Log, list[tuple[int, str]]]:
    log, hints = Log(), []

    def hint(i: int, kind: str) -> str:
        hints.append((i, kind))
        return "; 2 publishers on /agent_1/detection: /a, /b" if i == 1 else ""

    return StepEvents(log=log, agents=AGENTS, hint=hint), log, hints


def _state(stale: tuple[int, ...] = (), dropped: tuple[int, ...] = (),
           positions: np.ndarray | None = None) -> TrackState:
    pos = np.array([[1.0, 1.0], [3.0, 1.0], [5.0, 1.0]]) if positions is None else positions
    active = np.ones(3, dtype=bool)
    active[list(stale + dropped)] = False
    return TrackState(positions=pos, active=active, extra_radius=np.zeros(3), stale=stale, dropped=dropped,
                      missing=())


def _diag(**kw: Any) -> Any:
    return SimpleNamespace(**{"qp_ok": True, "held": None, "qp_status": "solved", "min_distance": 2.0, **kw})


def test_one_throttle_per_cause_counts_what_it_held_back(clock: list[float]) -> None:
    ev, log, _ = _events()
    assert cause("pose of agent_3: 1.5e-3 m off by -2") == "pose of agent_#: # m off by #"
    for k in range(4):
        ev.drop(f"pose of agent_{k % 2}: position is not finite", detail=f" (try {k})")
    ev.drop("detection of agent_0: 3 regions (at most 2)")
    assert ev.counts["dropped_messages"] == 5 and ev.drops["pose of agent_0: position is not finite"] == 2
    assert [t for _, t in log.lines] == [
        "dropped pose of agent_0: position is not finite (try 0) (1 dropped so far)",
        "dropped detection of agent_0: 3 regions (at most 2) (5 dropped so far)"]
    clock[0] += 5.0
    ev.drop("pose of agent_1: position is not finite", bad_stamp=True)
    assert log.lines[-1][1] == ("dropped pose of agent_1: position is not finite (6 dropped so far) "
                                "(3 more since the last such line)")
    assert ev.counts["bad_stamps"] == 1


def test_stale_dropped_and_fresh_are_said_once_per_change(clock: list[float]) -> None:
    ev, log, _ = _events()
    cfg = load_scenario("paper_two_areas").controller
    ws = shapely.Polygon(cfg.workspace)
    ev.step(_state(), _diag(), config=cfg, workspace=ws)
    assert log.lines == []
    ev.step(_state(stale=(1,)), _diag(), config=cfg, workspace=ws)
    ev.step(_state(stale=(1,)), _diag(), config=cfg, workspace=ws)
    assert log.lines == [("warn", f"stale (no pose for {cfg.stale_timeout:g} s): agent_1 - zero command, held as a "
                                  "growing obstacle")]
    clock[0] += 2.0
    ev.step(_state(dropped=(1,)), _diag(), config=cfg, workspace=ws)
    assert log.lines[-1] == ("warn", f"dropped (no pose for {cfg.dropout_timeout:g} s): agent_1 - its obstacle "
                                     "stops growing")
    ev.step(_state(), _diag(), config=cfg, workspace=ws)
    assert log.lines[-1] == ("warn", "fresh again: agent_1")
    # flapping within a second: each change is tracked, the name said at most once a second per kind of change
    ev.step(_state(stale=(1,)), _diag(), config=cfg, workspace=ws)       # stale last said 2 s ago: said
    ev.step(_state(), _diag(), config=cfg, workspace=ws)                 # fresh said just now: not again
    ev.step(_state(stale=(1,)), _diag(), config=cfg, workspace=ws)       # nor stale
    assert len(log.lines) == 4 and log.lines[-1][1].startswith("stale (no pose")
    clock[0] += 1.0
    ev.step(_state(), _diag(), config=cfg, workspace=ws)
    assert log.lines[-1] == ("warn", "fresh again: agent_1") and len(log.lines) == 5


def test_a_step_counts_fallbacks_near_misses_and_agents_outside(clock: list[float]) -> None:
    ev, log, _ = _events()
    cfg = load_scenario("paper_two_areas").controller
    ws = shapely.Polygon(cfg.workspace)
    shapely.prepare(ws)
    close = np.array([[1.0, 1.0], [1.0 + cfg.d_min / 2, 1.0], [-1.0, 1.0]])
    ev.step(_state(positions=close), _diag(qp_ok=False, qp_status="primal_infeasible",
                                           min_distance=cfg.d_min / 2), config=cfg, workspace=ws)
    ev.step(_state(), _diag(held=np.array([False, True, False]), qp_status="held:primal_infeasible"),
            config=cfg, workspace=ws)
    assert {k: ev.counts[k] for k in ("qp_fallbacks", "too_close_steps", "outside_steps", "qp_held_steps")} == \
        {"qp_fallbacks": 1, "too_close_steps": 1, "outside_steps": 1, "qp_held_steps": 1}
    texts = [t for _, t in log.lines]
    assert texts[0] == "CBF-QP not solved (primal_infeasible): every agent stopped (1 fallbacks so far)"
    assert texts[1].startswith(f"agent_0 and agent_1 are {cfg.d_min / 2:.3f} m apart, closer than d_min")
    assert texts[2] == "outside the workspace: agent_2 - commanded back inside"
    assert texts[3].startswith("CBF-QP: no command meets the rows of agent_1 (held:primal_infeasible)")


def test_a_refused_report_is_named_once_an_episode_with_its_publishers(clock: list[float]) -> None:
    ev, log, hints = _events()
    ref = RefusedReport(1, (0.0, 0.0), 4.2, 0.6)
    for _ in range(3):
        ev.refused_report(ref)
        clock[0] += 1.0
    assert ev.counts["implausible_reports"] == 3 and ev.counts["dropped_messages"] == 3
    assert log.lines == [("warn", "dropped a detection of agent_1: its origin (0.00, 0.00) (left at 0, 0: a driver "
                                  "that never sets it?) is 4.20 m from agent_1's tracked pose (at most 0.60 m); "
                                  "2 publishers on /agent_1/detection: /a, /b")]
    assert hints == [(1, "detection")]
    clock[0] += 10.0
    ev.refused_report(ref)
    assert len(log.lines) == 2


def test_late_and_future_stamps_are_counted_and_said_per_agent(clock: list[float]) -> None:
    ev, log, _ = _events()
    ev.stamp(0, "future", 10.4, 10.0, stale_timeout=0.5)
    ev.stamp(0, "future", 10.5, 10.1, stale_timeout=0.5)
    ev.stamp(2, "late", 9.0, 10.0, stale_timeout=0.5)
    ev.stamp(1, "unstamped", None, 10.0, stale_timeout=0.5)
    ev.stamp(1, "", 10.0, 10.0, stale_timeout=0.5)
    assert ev.counts["bad_stamps"] == 3 and ev.counts["late_poses"] == 1
    assert [t for _, t in log.lines] == [
        "pose of agent_0 is stamped 0.400 s in the future: clocks not synchronised? using the receipt time "
        "(1 bad stamps so far)",
        "pose of agent_2 arrives 1.000 s old (stale_timeout 0.5 s): the agent is stale; clock skew or "
        "use_sim_time mismatch?",
        "pose of agent_1 has a zero (unset) stamp: using the receipt time (3 bad stamps so far)"]


def test_a_report_stamped_ahead_of_the_clock_is_counted_and_named_once_a_throttle(clock: list[float]) -> None:
    ev, log, _ = _events()
    ref = RefusedReport(2, (6.0, 5.0), float("nan"), float("nan"), reason="future", ahead=100.0)
    for _ in range(3):
        ev.refused_report(ref)
    assert ev.counts["future_reports"] == 3 and ev.counts["bad_stamps"] == 3 and ev.counts["dropped_messages"] == 3
    assert ev.counts["implausible_reports"] == 0
    (line,) = log.lines
    assert line[1].startswith("dropped detection of agent_2: stamped ahead of the clock (100.000 s ahead")


def test_an_accepted_parameter_change_is_logged_with_its_old_and_new_values() -> None:
    ev, log, _ = _events()
    ev.parameters_changed([("d_min", 0.64, 0.7), ("gain", 1.0, 1.0), ("density.sigma", (0.5, 0.5), [0.4, 0.5])])
    (line,) = log.lines
    assert line == ("info", "parameters changed: d_min 0.64 -> 0.7, density.sigma [0.5, 0.5] -> [0.4, 0.5] (by a "
                            "caller rclpy does not name: any node on the domain may set parameters)")
    ev.parameters_changed([("gain", 1.0, 1.0)])
    assert len(log.lines) == 1
