"""The controller node against faulty peers, in process (issue #16): a /clock at a negative time, a second
publisher on a pose topic and on a cmd_vel, a robot driven by someone else, detections of another place or of
1,000 regions, a checkpointed map after a restart.

A private rclpy Context and domain per test; the controller and the fake peers on separate executors; bounded
waits on conditions, never sleeps, no wall-clock time asserted.  The faults against the whole live graph (the
simulator, the recorder, processes) are in test_peer_faults.py.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable

import numpy as np
import pytest
import ros_support
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_support import AGENTS, FakeRobots, spin_until
from rosgraph_msgs.msg import Clock

from coverage_controller.core.detected import SensorReport
from coverage_controller.interface.detection import detection_cdr
from coverage_controller.interface.frames import base_link, clock_message, stamp_to_seconds, time_message
from coverage_controller.interface.names import COMMAND_QOS
from coverage_controller.interface.pose import odometry_cdr
from coverage_controller.nodes.controller_node import ControllerNode
from coverage_controller.tools.graph import Observer
from coverage_controller.tools.peer_faults import PeerFaultNode


class Robots(FakeRobots):
    """Robots that follow their commands (positions integrated on the peer's clock), odometry out, and /clock
    when ``clock``; a ``driver`` per agent can override what it does."""

    def __init__(self, context: Context, *, clock: bool = False, name: str = "robots") -> None:
        super().__init__(context, name=name, clock=clock)
        self.drivers: dict[int, Callable[[np.ndarray], np.ndarray]] = {}
        self.t = 1.0

    def tick(self, dt: float = 0.05, *, publish_clock: bool = True) -> bool:
        """Every 25 ms (wall): integrate the commands over ``dt``, publish the clock and the odometry (True)."""
        if not self.due():
            return False
        vel = self.cmd.copy()
        for i, drive in self.drivers.items():
            vel[i] = drive(self.positions[i])
        self.positions = self.positions + dt * vel
        self.t += dt
        if self.clock_pub is not None and publish_clock:
            self.clock_pub.publish(clock_message(self.t))
        for a, p in zip(AGENTS, self.positions):
            self.odom[a].publish(odometry_cdr(position=p, yaw=0.0, velocity=(0.0, 0.0, 0.0),
                                              stamp=time_message(self.t), frame_id="world",
                                              child_frame_id=base_link(a)))
        return True

    def matched(self) -> bool:
        return (all(p.get_subscription_count() > 0 for p in self.odom.values())
                and all(s.get_publisher_count() > 0 for s in self.cmd_subs))


def make_controller(context: Context, **overrides) -> tuple[ControllerNode, SingleThreadedExecutor]:
    return ros_support.make_controller(context, **{"use_sim_time": True, **overrides})


@pytest.fixture
def rig(ctx):
    made: list = []

    def build(**overrides):
        node, ex = make_controller(ctx, **overrides)
        robots = Robots(ctx, clock=True)
        made.append((node, ex, robots))
        assert spin_until([ex, robots.executor], robots.matched)
        return node, ex, robots

    yield build
    for node, ex, robots in made:
        ex.shutdown()
        node.destroy_node()
        robots.destroy()


def _running(node, robots) -> Callable[[], bool]:
    return lambda: bool(robots.status) and not robots.status[-1].missing_agents and node.steps > 5


# --------------------------------------------------------------------------- the clock


def test_a_negative_clock_is_refused_holds_every_agent_warns_once_and_control_resumes(rig, capfd) -> None:
    node, ex, robots = rig()
    execs = [ex, robots.executor]
    assert spin_until(execs, _running(node, robots), between=robots.tick)
    assert any(np.linalg.norm(c[-1]) > 0 for c in robots.cmds.values())
    t_fault = robots.t
    bad = Clock()
    bad.clock.sec = math.floor(t_fault - 30.0)             # 30 s back: a negative time

    def rogue() -> None:
        # rclpy's time source takes /clock keep-last 1: a stray message may be overwritten before it is taken,
        # so it is sent until one is (the simulator's clock goes on meanwhile)
        if not node.counts["clock_refused"]:
            robots.clock_pub.publish(bad)
        robots.tick()

    # the node keeps running (rclpy's time source would raise out of the spin), counts, holds every agent
    assert spin_until(execs, lambda: node.counts["clock_refused"] >= 1 and bool(robots.status)
                      and robots.status[-1].hold.startswith("clock: refused /clock at a negative time"),
                      between=rogue)
    hold_until = node._hold_until                          # the node's clock at the refusal + consistent_after
    assert node.get_clock().now().nanoseconds > 0
    n0 = {a: len(robots.cmds[a]) for a in AGENTS}
    assert spin_until(execs, lambda: all(len(robots.cmds[a]) > n0[a] + 3 for a in AGENTS), between=robots.tick)
    assert all(np.all(c == 0.0) for a in AGENTS for c in robots.cmds[a][n0[a] + 1:])
    # the clock runs on for consistent_after (1 s): commanded again, from the first step at hold_until on
    assert spin_until(execs, lambda: bool(robots.status) and not robots.status[-1].hold
                      and any(np.linalg.norm(robots.cmds[a][-1]) > 0 for a in AGENTS), between=robots.tick)
    refused_at = hold_until - 1.0                          # every step after that clock, and before hold_until, held
    after = [m for m in robots.status if stamp_to_seconds(m.header.stamp) > refused_at + 1e-9]
    assert after and all(bool(m.hold) == (stamp_to_seconds(m.header.stamp) < hold_until - 1e-9) for m in after)
    err = capfd.readouterr().err
    assert err.count("refused /clock at a negative time") == 1, err          # warned once for the episode
    assert "every agent held still (zero command) until the clock has run on for 1 s" in err
    assert "commanding again" in err and "Traceback" not in err


# --------------------------------------------------------------------------- publishers on the graph


def test_a_second_pose_source_is_named_from_the_graph_and_its_implausible_poses_refused(rig, ctx, capfd) -> None:
    node, ex, robots = rig(graph_check_period=0.2)
    rogue = Node("second_localisation", context=ctx)
    pub = rogue.create_publisher(Odometry, "/agent_1/odom", COMMAND_QOS)
    rex = SingleThreadedExecutor(context=ctx)
    rex.add_node(rogue)
    execs = [ex, robots.executor, rex]
    try:
        assert spin_until(execs, _running(node, robots), between=robots.tick)

        last_fake = [-math.inf]

        def both() -> None:
            # each stream in a turn of its own: the controller's pose subscription is keep-last 1, and a sample
            # published right after another of the topic replaces it before it is taken
            if robots.tick() or time.monotonic() - last_fake[0] < 0.02:
                return
            last_fake[0] = time.monotonic()
            p = robots.positions[1]
            pub.publish(odometry_cdr(position=(p[0] + 5.0, p[1]), yaw=0.0, velocity=(0.0, 0.0, 0.0),
                                     stamp=time_message(robots.t + 0.09), frame_id="world",
                                     child_frame_id=base_link("agent_1")))

        assert spin_until(execs, lambda: node.counts["implausible_poses"] >= 10 and bool(robots.status)
                          and robots.status[-1].inconsistent_agents == ["agent_1"], between=both)
        # the genuine stream is still taken (never "stamped before its previous pose"), agent_1 held still
        assert node.counts["refused_poses"] == 0 and not any("before its previous" in k for k in node.drops)
        np.testing.assert_allclose(node.tracker.positions[1], robots.positions[1], atol=0.2)
        n0 = len(robots.cmds["agent_1"])
        assert spin_until(execs, lambda: len(robots.cmds["agent_1"]) > n0 + 3, between=both)
        assert all(np.all(c == 0.0) for c in robots.cmds["agent_1"][n0 + 1:])
        # the second source stops: consistent again after 1 s, commanded again
        assert spin_until(execs, lambda: bool(robots.status) and not robots.status[-1].inconsistent_agents,
                          between=robots.tick)
        err = capfd.readouterr().err
        assert "2 publishers on /agent_1/odom: /robots, /second_localisation" in err
        assert ("dropped pose of agent_1: farther from its last pose than it can have moved (5.0" in err
                and "2 publishers on /agent_1/odom" in err and "agent_1 held still as an obstacle" in err), err
    finally:
        rex.shutdown()
        rogue.destroy_node()


def test_a_robot_driven_by_a_teleop_is_uncontrolled_named_and_avoided(rig, ctx, capfd) -> None:
    node, ex, robots = rig(graph_check_period=0.2)
    teleop = Node("teleop", context=ctx)
    pub = teleop.create_publisher(Twist, "/agent_0/cmd_vel", COMMAND_QOS)
    tex = SingleThreadedExecutor(context=ctx)
    tex.add_node(teleop)
    execs = [ex, robots.executor, tex]
    try:
        assert spin_until(execs, _running(node, robots), between=robots.tick)
        # the teleop's command wins at the robot: agent_0 at 0.5 m/s towards agent_1
        towards = (robots.positions[1] - robots.positions[0]) / np.linalg.norm(robots.positions[1]
                                                                              - robots.positions[0])
        robots.drivers[0] = lambda p: 0.5 * towards
        msg = Twist()
        msg.linear.x, msg.linear.y = 0.5 * towards

        def drive() -> None:
            pub.publish(msg)
            robots.tick()

        t0 = robots.t
        closest = [math.inf]

        def watch() -> bool:
            closest[0] = min(closest[0], float(np.linalg.norm(robots.positions[0] - robots.positions[1])))
            return bool(robots.status) and robots.status[-1].uncontrolled_agents == ["agent_0"]

        assert spin_until(execs, watch, between=drive)
        print(f"\nteleop: agent_0 uncontrolled after {robots.t - t0:.2f} s (simulated)")
        assert robots.t - t0 <= 1.0
        # zero command to it; agent_1 keeps away from a disk that may move at full speed
        n0 = len(robots.cmds["agent_0"])

        def far() -> bool:
            closest[0] = min(closest[0], float(np.linalg.norm(robots.positions[0] - robots.positions[1])))
            return len(robots.cmds["agent_0"]) > n0 + 40
        assert spin_until(execs, far, between=drive)
        # what the controller sent it (the robot's subscription hears the teleop's commands too)
        ours = [c for c in robots.cmds["agent_0"][n0 + 1:] if not np.allclose(c[:2], 0.5 * towards)]
        assert ours and all(np.all(c == 0.0) for c in ours)
        print(f"teleop: closest {closest[0]:.3f} m (d_min 0.64 m)")
        assert closest[0] >= 0.64 - 0.05
        err = capfd.readouterr().err
        assert "another publisher on /agent_0/cmd_vel besides this controller: /teleop" in err
        assert "agent_0 is not following its commands" in err and "zero command, an obstacle" in err
    finally:
        tex.shutdown()
        teleop.destroy_node()


# --------------------------------------------------------------------------- detections


def _report_bytes(agent: int, origin: tuple[float, float], *, regions: int = 1, t: float = 1.0) -> bytes:
    x, y = origin
    rings = tuple(np.array([[x - 0.2, y - 0.2], [x + 0.2, y - 0.2], [x + 0.2, y + 0.2]]) + 0.001 * j
                  for j in range(regions))
    rep = SensorReport(agent=agent, origin=origin, radius=1.0, detected=True, polygons=rings)
    return detection_cdr(rep, agent=AGENTS[agent], stamp=time_message(t), frame_id="world")


def test_detections_of_another_place_or_of_1000_regions_are_dropped_counted_and_named(rig, capfd) -> None:
    node, ex, robots = rig(follow_tolerance=math.inf)
    robots.cmd[:] = 0.0
    execs = [ex, robots.executor]
    assert spin_until(execs, _running(node, robots), between=robots.tick)
    # a target claimed at (5, 8.5), 4 m from agent_1; a driver that leaves the origin at (0, 0)
    for data, agent in ((_report_bytes(1, (5.0, 8.5), t=robots.t), 1), (_report_bytes(2, (0.0, 0.0), t=robots.t), 2)):
        seen = node.counts["implausible_reports"]
        robots.det[AGENTS[agent]].publish(data)
        assert spin_until(execs, lambda seen=seen: node.counts["implausible_reports"] > seen, between=robots.tick)
    assert not node.core.rho[1] and not node.core.rho[2] and not node.core.map.detected.any()
    # a claim of the agent's own place stamped 100 s ahead: refused for its stamp (it opened the origin check to
    # 50 m before), counted and named
    seen = node.counts["future_reports"]
    robots.det["agent_1"].publish(_report_bytes(1, tuple(robots.positions[1]), t=robots.t + 100.0))
    assert spin_until(execs, lambda: node.counts["future_reports"] > seen, between=robots.tick)
    assert not node.core.rho[1] and not node.core.map.detected.any()
    # 1,000 regions: refused from the bytes, counted
    before = node.counts["dropped_messages"]
    robots.det["agent_0"].publish(_report_bytes(0, tuple(robots.positions[0]), regions=1000, t=robots.t))
    assert spin_until(execs, lambda: node.counts["dropped_messages"] > before, between=robots.tick)
    assert any("1000 regions (at most 64)" in k for k in node.drops)
    assert spin_until(execs, lambda: bool(robots.status) and robots.status[-1].dropped_messages >= 3,
                      between=robots.tick)
    # one at the agent's place is folded
    robots.det["agent_1"].publish(_report_bytes(1, tuple(robots.positions[1]), t=robots.t))
    assert spin_until(execs, lambda: bool(node.core.rho[1]), between=robots.tick)
    err = capfd.readouterr().err
    assert re.search(r"dropped a detection of agent_1: its origin \(5.00, 8.50\) is [34]\.\d\d m from agent_1's "
                     r"tracked pose \(at most 0.[34]\d m\)", err), err
    assert "dropped a detection of agent_2: its origin (0.00, 0.00) (left at 0, 0: a driver that never sets it?)" in err
    assert re.search(r"dropped detection of agent_1: stamped ahead of the clock \((99|100)\.\d{3} s ahead", err), err


def test_fake_statuses_and_diagnostics_are_left_out_of_the_run_record_and_their_publisher_named(rig, ctx) -> None:
    """covctl run's observer takes only the controller's own status and diagnostics (tools/graph.py OwnSteps)."""
    node, ex, robots = rig()
    observer = Observer(context=ctx, agents=AGENTS, robot_model="holonomic")
    oex = SingleThreadedExecutor(context=ctx)
    oex.add_node(observer.node)
    execs = [ex, robots.executor, oex]
    assert spin_until(execs, lambda: _running(node, robots)() and observer.status_count > 5, between=robots.tick)
    # from now on, at 20 Hz, with the step counter of the controller's latest status plus one
    fake = PeerFaultNode(context=ctx, parameter_overrides=[
        Parameter("kind", value="fake_status"), Parameter("agents", value=AGENTS),
        Parameter("start", value=robots.t), Parameter("duration", value=1e6), Parameter("rate_hz", value=20.0)])
    oex.add_node(fake)
    try:
        # the fakes published are not all delivered yet when the 30th is sent (a loaded machine): wait for 20 of
        # each to have been refused
        own = observer.own["coverage/status"]
        assert spin_until(execs, lambda: fake.published >= 30 and observer.status_count >= 30 and own.refused >= 20
                          and observer.own["/diagnostics"].refused >= 20, between=robots.tick)
        assert own.refused >= 20 and own.accepted == observer.status_count <= node.steps and not own.unverified
        assert observer.status.qp_status != "fallback:fake"
        assert observer.step_ms and max(observer.step_ms) < 9999.0 and observer.own["/diagnostics"].refused >= 20
        report = observer.foreign_report()
        assert report["/coverage/status"]["publishers"] == ["/peer_fault"]
        assert report["/diagnostics"]["publishers"] == ["/peer_fault"]
    finally:
        oex.shutdown()
        observer.destroy()
        fake.destroy_node()


# --------------------------------------------------------------------------- a restart resumes the map


def test_a_restarted_controller_resumes_the_checkpointed_map(rig, ctx, tmp_path, capfd) -> None:
    state = tmp_path / "controller_state.npz"
    node, ex, robots = rig(state_file=str(state), checkpoint_period=0.2, follow_tolerance=math.inf)
    execs = [ex, robots.executor]
    assert spin_until(execs, _running(node, robots), between=robots.tick)
    robots.det["agent_1"].publish(_report_bytes(1, tuple(robots.positions[1]), t=robots.t))
    assert spin_until(execs, lambda: node.core.map.detected.any() and state.exists(), between=robots.tick)
    # the checkpoint after the report (checkpoint_period 0.2 s)
    version = node.core.map.version
    assert spin_until(execs, lambda: node._saved_version != -1 and node.core.map.version == version,
                      between=robots.tick)
    t0 = time.monotonic()
    spin_until(execs, lambda: time.monotonic() - t0 > 0.5, between=robots.tick)
    detected, explored = node.core.map.detected.copy(), node.core.map.explored.copy()
    # a new controller (the old one killed: no last checkpoint on shutdown) reads the file
    again, ex2 = make_controller(ctx, state_file=str(state), follow_tolerance=math.inf)
    try:
        np.testing.assert_array_equal(again.core.map.detected, detected)
        np.testing.assert_array_equal(again.core.map.explored, explored)
        # the allocation's seats too (agent_1's report made a cluster: someone holds it)
        with np.load(state) as z:
            seats = z["seats"]
        assert (seats >= 0).any()
        np.testing.assert_array_equal(again.core.seats, seats)
        assert re.search(r"resumed the maps of .*; \d+ agents' seats", capfd.readouterr().err)
    finally:
        ex2.shutdown()
        again.destroy_node()


# --------------------------------------------------------------------------- logs


def test_each_cause_of_a_drop_has_its_own_throttle(rig, capfd) -> None:
    """One shared 5 s throttle hid 129 empty-frame drops behind other warnings: every cause is said now."""
    node, ex, robots = rig(follow_tolerance=math.inf)
    execs = [ex, robots.executor]
    assert spin_until(execs, _running(node, robots), between=robots.tick)
    bad = [odometry_cdr(position=(math.nan, 1.0), yaw=0.0, velocity=(0.0, 0.0, 0.0), stamp=time_message(robots.t),
                        frame_id="world", child_frame_id="agent_0/base_link"),
           odometry_cdr(position=(1.0, 1.0), yaw=0.0, velocity=(0.0, 0.0, 0.0), stamp=time_message(robots.t),
                        frame_id="", child_frame_id="agent_2/base_link")]
    for k in range(20):                                   # alternately, well within one throttle period
        seen = node.counts["dropped_messages"]
        robots.odom[AGENTS[0] if k % 2 == 0 else AGENTS[2]].publish(bad[k % 2])
        assert spin_until(execs, lambda seen=seen: node.counts["dropped_messages"] > seen)
    err = capfd.readouterr().err
    assert err.count("dropped pose of agent_0: position is not finite") == 1
    assert err.count("dropped pose of agent_2: frame_id '' is not the world frame 'world'") == 1
    assert node.drops["pose of agent_2: frame_id '' is not the world frame 'world'"] == 10


def test_falling_behind_names_the_busiest_input_in_the_log_and_the_status(rig, capfd) -> None:
    """The probe's arithmetic, driven by hand: a probe that runs 0.5 s late after 8,420 detections of agent_1
    (the executor was busy with them) is warned about with the topic and the count, and the status says so."""
    node, ex, robots = rig(follow_tolerance=math.inf)
    execs = [ex, robots.executor]
    assert spin_until(execs, _running(node, robots), between=robots.tick)
    node._arrivals[:] = 0
    node._arrivals[1, 1] = 8420                            # detections of agent_1 since the last probe
    node._arrivals[0, 0] = 12
    node._probe_wall = time.monotonic() - 0.55             # the last probe ran 0.55 s ago (period 0.05 s)
    node._check_lag()
    assert node._lag == pytest.approx(0.5, abs=0.05) and node.counts["behind_checks"] == 1
    assert node._overload.startswith("busiest input /agent_1/detection: 8420 messages in 0.5")
    assert "(next /agent_0/odom: 12)" in node._overload
    n = len(robots.status)
    assert spin_until(execs, lambda: len(robots.status) > n + 1, between=robots.tick)
    # the cause stays in the status for 2 s after it was last seen; executor_lag_s is the latest probe's
    assert robots.status[-1].overload == node._overload and robots.status[-1].executor_lag_s >= 0.0
    err = capfd.readouterr().err
    assert "falling behind: the controller handled its inputs 0.5" in err and "/agent_1/detection: 8420" in err
