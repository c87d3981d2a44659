"""The peer checks of the control loop: pose jumps, commands not followed, reports of another place, holds."""

import math

import numpy as np
import pytest
from peer_scene import BASE, DT

from coverage_controller.core.config import scenario_from_mapping
from coverage_controller.core.detected import SensorReport
from coverage_controller.core.errors import ConfigError
from coverage_controller.core.health import UNCONTROLLED_REACTION_S, PeerChecks
from coverage_controller.core.loop import ControlLoop


def _loop(**checks) -> ControlLoop:
    return ControlLoop(scenario_from_mapping(BASE).controller, checks=PeerChecks(**checks))


def _drive(loop: ControlLoop, pos: np.ndarray, t: float, *, override: dict[int, np.ndarray] | None = None,
           skip: tuple[int, ...] = ()):
    """One step at ``t`` on ``pos``; returns the step and the positions one period later (commands obeyed,
    except by the agents in ``override``, which move at the velocity given)."""
    for i in range(len(pos)):
        if i not in skip:
            loop.pose_at(i, (*pos[i], 0.0), t)
    out = loop.step(t)
    vel = out.commands.copy()
    for i, v in (override or {}).items():
        vel[i] = v
    return out, pos + DT * vel


def test_a_second_pose_source_far_off_is_refused_and_holds_the_agent_until_consistent() -> None:
    loop = _loop()
    pos = np.array([[4.0, 5.0], [5.0, 5.0], [6.0, 5.0]])
    t = 0.0
    for _ in range(10):
        out, pos = _drive(loop, pos, t)
        t += DT
    assert out.state.active.all() and not out.state.inconsistent
    # a second localisation 5 m off, stamped a little ahead, between the genuine poses
    for _ in range(20):
        assert not loop.pose_at(1, (pos[1, 0] + 5.0, pos[1, 1], 0.0), t + 0.09)
        out, pos = _drive(loop, pos, t)
        t += DT
        assert out.state.inconsistent == (1,) and not out.state.active[1]
        assert np.all(out.velocities[1] == 0.0) and out.state.active[[0, 2]].all()
    assert loop.counts["implausible_poses"] == 20 and loop.counts["refused_poses"] == 0
    # the genuine stream kept the tracked position (never the fake one)
    np.testing.assert_allclose(loop.tracker.positions[1], pos[1], atol=1e-12)
    # the second source stops: held for consistent_after more, then controlled again
    held = 0
    while loop.monitor.inconsistent(t).any():
        out, pos = _drive(loop, pos, t)
        t += DT
        held += 1
    assert held * DT == pytest.approx(1.0 + 0.09 - DT, abs=DT + 1e-9)   # from the last fake stamp
    out, pos = _drive(loop, pos, t)
    assert out.state.active.all() and not out.state.inconsistent


def test_a_stream_that_moved_for_good_is_taken_over_once_the_old_one_is_silent() -> None:
    loop = _loop(consistent_after=0.5)
    loop.pose_at(0, (1.0, 1.0, 0.0), 0.0)
    assert not loop.pose_at(0, (6.0, 1.0, 0.0), 0.1)          # implausible: candidate stream
    assert not loop.pose_at(0, (6.0, 1.0, 0.0), 0.3)          # consistent with it, old one silent 0.3 s
    assert loop.pose_at(0, (6.0, 1.0, 0.0), 0.6)              # old one silent 0.6 s: taken over
    assert loop.counts["reanchored_poses"] == 1
    np.testing.assert_allclose(loop.tracker.positions[0], [6.0, 1.0])
    # held for consistent_after from the switch, which is a fault of the stream too
    assert loop.monitor.inconsistent(1.09)[0] and not loop.monitor.inconsistent(1.11)[0]


def test_a_clock_jump_back_starts_every_stream_afresh() -> None:
    loop = _loop()
    loop.pose_at(0, (1.0, 1.0, 0.0), 10.0)
    loop.step(10.0)
    loop.note_clock(1.0)                                      # a restarted simulation
    assert loop.pose_at(0, (8.0, 8.0, 0.0), 1.0)              # its initial state, far from the old one


def test_an_agent_driven_by_someone_else_is_uncontrolled_held_and_given_a_moving_obstacle_radius() -> None:
    loop = _loop()
    cfg = loop.config
    pos = np.array([[4.0, 5.0], [5.0, 5.0], [6.0, 5.0]])
    t = 0.0
    for _ in range(10):
        out, pos = _drive(loop, pos, t)
        t += DT
    assert not out.state.uncontrolled
    teleop = np.array([0.5, 0.0])                             # towards agent_1, whatever it is commanded
    seen = None
    for k in range(40):
        out, pos = _drive(loop, pos, t, override={0: teleop})
        t += DT
        if out.state.uncontrolled and seen is None:
            seen = k
    assert seen is not None and seen * DT <= 0.45, seen
    assert out.state.uncontrolled == (0,) and not out.state.active[0] and np.all(out.velocities[0] == 0.0)
    assert out.state.extra_radius[0] == pytest.approx(cfg.max_speed * max(cfg.period, UNCONTROLLED_REACTION_S))
    # it stops (the teleop is switched off): it follows its zero command again, and rejoins
    back = None
    for k in range(200):
        out, pos = _drive(loop, pos, t)
        t += DT
        if not out.state.uncontrolled:
            back = k
            break
    assert back is not None and 1.0 <= back * DT <= 4.0, back
    out, pos = _drive(loop, pos, t)
    assert out.state.active.all()


def test_a_stuck_agent_is_uncontrolled() -> None:
    loop = _loop()
    pos = np.array([[4.0, 5.0], [5.0, 5.0], [8.0, 8.0]])      # agent_2 far from its goal: it is commanded
    t = 0.0
    for _ in range(30):
        out, pos = _drive(loop, pos, t, override={2: np.zeros(2)})
        t += DT
    assert 2 in out.state.uncontrolled and 0 not in out.state.uncontrolled


def test_robots_whose_first_commands_are_lost_are_not_taken_as_uncontrolled() -> None:
    """Across hosts a command writer matches its readers a discovery round late: the robots stand still for the
    first 0.4 s of commands, then follow.  Not a fault; a robot that stays put past the grace still is one."""
    loop = _loop()
    pos = np.array([[4.0, 5.0], [5.0, 5.0], [8.0, 8.0]])
    t = 0.0
    for k in range(40):
        out, pos = _drive(loop, pos, t, override={i: np.zeros(2) for i in range(3)} if k < 8 else None)
        t += DT
        assert not out.state.uncontrolled, (k, out.state.uncontrolled)


def _report(agent: int, origin: tuple[float, float], detected: bool = True) -> SensorReport:
    x, y = origin
    ring = np.array([[x - 0.2, y - 0.2], [x + 0.2, y - 0.2], [x + 0.2, y + 0.2]])
    return SensorReport(agent=agent, origin=origin, radius=1.0, detected=detected,
                        polygons=(ring,) if detected else ())


def test_a_report_of_another_place_or_an_unset_origin_is_refused_and_one_of_the_agents_place_folded() -> None:
    loop = _loop()
    pos = np.array([[4.0, 5.0], [5.0, 5.0], [6.0, 5.0]])
    for i in range(3):
        loop.pose_at(i, (*pos[i], 0.0), 1.0)
    loop.report(1, _report(1, (5.0, 8.5)), int(1.0e9))        # 3.5 m from agent_1
    loop.report(2, _report(2, (0.0, 0.0)), int(1.0e9))        # origin left at (0, 0)
    loop.report(0, _report(0, (4.1, 5.0)), int(1.0e9))        # where agent_0 is (within the tolerance)
    out = loop.step(1.0)
    refused = {r.agent: (r.distance, r.allowed) for r in out.refused_reports}
    assert set(refused) == {1, 2}
    assert refused[1][0] == pytest.approx(3.5) and refused[1][1] == pytest.approx(0.3)
    assert refused[2][0] == pytest.approx(math.hypot(6.0, 5.0))
    assert [r.agent for r in out.reports] == [0] and out.detection_stamps_ns.tolist() == [int(1e9), 0, 0]
    assert loop.counts["implausible_reports"] == 2 and not loop.controller.rho[1]
    # an older report may lie as far off as the agent could have moved since
    loop.report(1, _report(1, (5.0, 6.0)), int(-1.0e9))       # 1 m off, 2 s before the pose: 0.5 * 2 + 0.3
    assert not loop.step(1.05).refused_reports


def test_a_report_of_an_agent_without_a_pose_waits_for_its_pose() -> None:
    loop = _loop()
    loop.pose_at(0, (4.0, 5.0, 0.0), 0.0)
    loop.report(2, _report(2, (6.0, 5.0)), 0)
    out = loop.step(0.0)
    assert not out.reports and loop.pending == (2,)
    loop.pose_at(2, (6.0, 5.0, 0.0), 0.05)
    out = loop.step(0.05)
    assert [r.agent for r in out.reports] == [2] and loop.controller.rho[2]


def test_a_hold_stops_every_agent_and_still_folds_reports() -> None:
    loop = _loop()
    pos = np.array([[4.0, 5.0], [5.0, 5.0], [8.0, 8.0]])
    for i in range(3):
        loop.pose_at(i, (*pos[i], 0.0), 0.0)
    loop.report(0, _report(0, (4.0, 5.0)), 0)
    out = loop.step(0.0, hold="clock: negative time")
    assert out.hold == "clock: negative time" and np.all(out.velocities == 0.0) and not out.state.active.any()
    assert loop.controller.rho[0]
    # a hold is what the agents were commanded: they stood still, so nobody is taken as not following
    for k in range(1, 30):
        for i in range(3):
            loop.pose_at(i, (*pos[i], 0.0), k * DT)
        out = loop.step(k * DT, hold="x")
    assert not out.state.uncontrolled
    assert np.any(loop.step(30 * DT).velocities != 0.0)


@pytest.mark.parametrize("name, value", [("pose_jump_tolerance", -1.0), ("follow_tolerance", math.nan),
                                         ("follow_window", 0.0), ("follow_window", math.inf),
                                         ("consistent_after", -0.5)])
def test_bad_check_settings_are_refused_by_name(name, value) -> None:
    with pytest.raises(ConfigError, match=name):
        PeerChecks(**{name: value})


def test_inf_switches_a_check_off() -> None:
    loop = _loop(pose_jump_tolerance=math.inf, detection_tolerance=math.inf)
    loop.pose_at(0, (1.0, 1.0, 0.0), 0.0)
    assert loop.pose_at(0, (9.0, 9.0, 0.0), 0.05)
    loop.report(0, _report(0, (1.0, 1.0)), 0)
    assert not loop.step(0.05).refused_reports


def _chases(horizon: float, trials: int = 10) -> np.ndarray:
    """Closest approach of a pursuer driven at 0.5 m/s at its victim's start, 1 m away (the victim has room)."""
    rng = np.random.default_rng(0)
    closest = []
    for _ in range(trials):
        loop = _loop(evade_horizon=horizon)
        c = rng.uniform(3, 7, 2)
        a = rng.uniform(0, 2 * np.pi)
        d = 0.5 * np.array([np.cos(a), np.sin(a)])
        pos = np.array([c - d, c + d, rng.uniform(0.5, 9.5, 2)])
        if min(np.linalg.norm(pos[2] - pos[0]), np.linalg.norm(pos[2] - pos[1])) < 1.0:
            pos[2] = [9.5, 0.5]
        t, vel, near = 0.0, None, np.inf
        for k in range(240):
            if k == 20:
                vel = 0.5 * (pos[1] - pos[0]) / np.linalg.norm(pos[1] - pos[0])
            out, pos = _drive(loop, pos, t, override={0: vel} if vel is not None else None)
            t += DT
            if vel is not None:
                near = min(near, float(np.linalg.norm(pos[0] - pos[1])))
        closest.append(near)
    return np.array(closest)


def test_agents_in_the_path_of_a_driven_robot_step_out_of_it() -> None:
    """The barrier alone pushes the victim along the line to its pursuer, which an equally fast one cannot outrun;
    stepping sideways out of its path keeps it clear (d_min 0.5 here)."""
    barrier_only, evading = _chases(0.0), _chases(3.0)
    print(f"\n10 chases: closest {barrier_only.min():.3f} m with the barrier alone, {evading.min():.3f} m evading")
    assert evading.min() >= 0.5 - 0.05
    assert barrier_only.min() < evading.min()


def test_a_report_stamped_ahead_of_the_clock_is_refused_and_a_far_stamp_opens_no_check() -> None:
    loop = _loop()
    for i, x in enumerate((4.0, 5.0, 6.0)):
        loop.pose_at(i, (x, 5.0, 0.0), 1.0)
    # 100 s ahead, at the agent's own place: refused for its stamp (taken at it, it would be checked against a
    # pose time it does not belong to); within future_stamp_tolerance (0.1 s) ahead it is folded
    loop.report(1, _report(1, (5.0, 5.0)), int(101.0e9))
    loop.report(0, _report(0, (4.0, 5.0)), int(1.05e9))
    out = loop.step(1.0)
    (ref,) = out.refused_reports
    assert ref.agent == 1 and ref.reason == "future" and ref.ahead == pytest.approx(100.0)
    assert [r.agent for r in out.reports] == [0] and loop.counts["future_reports"] == 1
    assert not loop.controller.rho[1]
    # far in the past, 5 m off: |pose time - stamp| is 100 s, but motion is allowed for dropout_timeout at most
    loop.report(2, _report(2, (6.0, 10.0)), int(-99.0e9))
    (ref,) = loop.step(1.05).refused_reports
    cfg = loop.config
    assert ref.reason == "origin" and ref.allowed == pytest.approx(cfg.max_speed * cfg.dropout_timeout + 0.3)
    assert loop.check_report(2, (6.0, 10.0), int(-99.0e9), 1.1) == ref
    # a robot whose clock runs 0.3 s ahead: its report is folded (ahead by less than stale_timeout, 0.5 s); and a
    # pose taken 0.08 s ahead of the clock (within future_stamp_tolerance) moves the reference with it
    assert loop.check_report(0, (4.0, 5.0), int(1.4e9), 1.1) is None
    assert loop.check_report(0, (4.0, 5.0), int(1.65e9), 1.1).reason == "future"
    loop.pose_at(0, (4.0, 5.0, 0.0), 1.18)
    assert loop.check_report(0, (4.0, 5.0), int(1.65e9), 1.1) is None
    assert loop.check_report(0, (4.0, 5.0), int(1.75e9), 1.1).reason == "future"
