"""Faults and bad input at the nodes (issue "Safety and fault tolerance").

In-process tests: a private rclpy Context and a domain id of their own, the controller and a
fake peer on separate executors, bounded waits on conditions (no sleeps).  Process tests start
the nodes with ``python -m`` in a graph of their own (:func:`~coverage_controller.interface.dds.graph_env`).
Times are measured and printed (``-s``), asserted only where the requirement is one (the agents'
stop after SIGKILL, in the simulator's own time).
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import ros_support
from coverage_interfaces.msg import CoverageStatus, Detection
from geometry_msgs.msg import Point32, Polygon, PoseArray
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from ros_support import AGENTS, START, FakeRobots, next_domain, spin_until

from coverage_controller.interface.dds import graph_env
from coverage_controller.interface.frames import clock_message, stamp_to_seconds, time_message
from coverage_controller.interface.pose import odometry_message, pose_array_to_poses
from coverage_controller.nodes.controller_node import ControllerNode

ROOT = Path(__file__).resolve().parents[1]
MAX_SPEED = 0.5                                   # paper_two_areas


class Peer(FakeRobots):
    """Fake agents that stand at :attr:`positions`, their odometry stamped with the controller's clock unless
    told; detections, /clock; every command (Twist or TwistStamped) and status kept."""

    def __init__(self, context: Context, controller: ControllerNode, *, stamped: bool = False,
                 clock: bool = False) -> None:
        super().__init__(context, stamped=stamped, clock=clock)
        self.ctl = controller

    def publish(self, *, only: list[str] | None = None, stamp: float | None = None, yaw: float = 0.0) -> None:
        t = self.ctl.get_clock().now().nanoseconds * 1e-9 if stamp is None else stamp
        super().publish(only=only, stamp=t, yaw=yaw)

    def tick(self, **kw) -> None:
        """:meth:`publish` at about 40 Hz at most."""
        if self.due():
            self.publish(**kw)


def make_controller(context: Context, **overrides) -> tuple[ControllerNode, SingleThreadedExecutor]:
    # the fake agents stand where they are told, whatever they are commanded: a robot that does not follow its
    # commands, which the controller holds (follow_tolerance); the tests of that check switch it back on
    return ros_support.make_controller(context, **{"follow_tolerance": math.inf, **overrides})


@pytest.fixture
def rig(ctx):
    made: list = []

    def build(*, stamped: bool = False, clock: bool = False, **overrides):
        node, ex = make_controller(ctx, cmd_vel_stamped=stamped, **overrides)
        peer = Peer(ctx, node, stamped=stamped, clock=clock)
        made.append((node, ex, peer))
        assert spin_until([ex, peer.executor], peer.matched)
        return node, ex, peer

    yield build
    for node, ex, peer in made:
        ex.shutdown()
        node.destroy_node()
        peer.destroy()


def _run(node, ex, peer, cond, **kw) -> bool:
    return spin_until([ex, peer.executor], cond, **kw)


def _all_finite(peer: Peer) -> bool:
    return all(np.all(np.isfinite(c)) for cmds in peer.cmds.values() for c in cmds)


# --------------------------------------------------------------------------- 1, 2: stale and missing agents


def test_stale_agent_stops_is_an_obstacle_says_so_and_rejoins_without_a_spike(rig, capfd) -> None:
    node, ex, peer = rig(stale_timeout=0.3)
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].missing_agents
                and all(peer.cmds[a] for a in AGENTS), between=peer.tick)
    # agent_2 goes silent: stale after 0.3 s; zero command; out of the partition; an obstacle that grows
    assert _run(node, ex, peer, lambda: bool(peer.status) and peer.status[-1].stale_agents == ["agent_2"],
                between=lambda: peer.tick(only=AGENTS[:2]))
    n0 = len(peer.cmds["agent_2"])
    assert _run(node, ex, peer, lambda: len(peer.cmds["agent_2"]) > n0 + 3,
                between=lambda: peer.tick(only=AGENTS[:2]))
    assert all(np.all(c == 0.0) for c in peer.cmds["agent_2"][n0:])
    st = peer.status[-1]
    assert st.assignment[2] == -1 and st.mass[2] == 0.0            # left out of the partition
    now = node._now()
    state = node.tracker.state(now)
    age = now - node.tracker.stamp[2]
    assert state.extra_radius[2] >= MAX_SPEED * age - 1e-9 and age > 0.3
    assert any(np.linalg.norm(peer.cmds[a][-1]) > 0 for a in AGENTS[:2])   # the others are controlled
    # fresh data again: back at once, with a command inside the speed limit (no spike)
    n1 = len(peer.cmds["agent_2"])
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].stale_agents
                and len(peer.cmds["agent_2"]) > n1 + 3, between=peer.tick)
    after = np.array(peer.cmds["agent_2"][n1:])
    assert np.all(np.linalg.norm(after[:, :2], axis=1) <= MAX_SPEED + 1e-9)
    assert np.linalg.norm(after[-1, :2]) > 0
    err = capfd.readouterr().err
    assert "stale (no pose for 0.3 s): agent_2" in err and "fresh again: agent_2" in err


def test_an_agent_squeezed_by_a_stale_obstacle_is_held_alone_counted_and_logged(rig, capfd) -> None:
    node, ex, peer = rig(stale_timeout=0.3)
    peer.positions = np.array([[5.0, 5.0], [5.75, 5.0], [6.5, 5.0]])    # 0.75 m apart, d_min 0.64
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].missing_agents,
                between=peer.tick)
    # agent_0 goes silent: its obstacle disk grows past agent_1, which agent_2 keeps from moving away
    assert _run(node, ex, peer, lambda: bool(peer.status) and peer.status[-1].qp_status.startswith("held:")
                and node.counts["qp_held_steps"] >= 3, between=lambda: peer.tick(only=AGENTS[1:]))
    st = peer.status[-1]
    assert st.stale_agents == ["agent_0"] and node.counts["qp_fallbacks"] == 0
    assert np.all(peer.cmds["agent_1"][-1] == 0.0)
    assert any(np.linalg.norm(c) > 0 for c in peer.cmds["agent_2"][-3:])   # agent_2 is still controlled
    assert "no command meets the rows of agent_1" in capfd.readouterr().err


def test_first_step_waits_until_the_publishers_see_the_readers_asked_for(rig, capfd) -> None:
    node, ex, peer = rig(wait_for_status_readers=2, wait_for_cmd_readers=1)
    # poses arrive, but /coverage/status has one reader (this peer) of the two asked for: no step, no command
    t0 = time.monotonic()
    assert not _run(node, ex, peer, lambda: bool(peer.status) or any(peer.cmds[a] for a in AGENTS),
                    between=peer.tick, limit_s=2.5)
    assert node.steps == 0 and time.monotonic() - t0 >= 2.0
    assert "waiting for 2 subscribers of /coverage/status" in capfd.readouterr().err
    # a second reader (a recorder): the controller steps from then on, from step 1
    late: list = []
    peer.node.create_subscription(CoverageStatus, "/coverage/status", late.append, 10)
    assert _run(node, ex, peer, lambda: len(late) >= 3, between=peer.tick)
    assert late[0].step == 1 and node.steps >= 3
    assert node._readers_needed is None         # only before the first step: a reader lost later stops nothing


def test_agent_that_never_publishes_is_missing_and_the_others_run_at_rate(rig) -> None:
    node, ex, peer = rig()
    assert _run(node, ex, peer, lambda: len(peer.status) >= 10, between=lambda: peer.tick(only=AGENTS[:2]))
    assert peer.status[-1].missing_agents == ["agent_2"]
    assert all(np.all(c == 0) for c in peer.cmds["agent_2"])
    assert any(np.linalg.norm(peer.cmds[a][-1]) > 0 for a in AGENTS[:2])


# --------------------------------------------------------------------------- 4: garbage in, never garbage out


def _detection(agent: str, *, regions: list[list[tuple[float, float]]], detected: bool = True,
               radius: float = 1.0, origin: tuple[float, float] = (3.0, 4.5)) -> Detection:
    msg = Detection(agent=agent, detected=detected, sensor_radius=radius)
    msg.header.frame_id = "world"
    msg.origin.x, msg.origin.y = origin
    msg.regions = [Polygon(points=[Point32(x=float(x), y=float(y), z=0.0) for x, y in ring]) for ring in regions]
    return msg


def test_nan_inf_zero_quaternion_and_garbage_polygons_are_dropped_and_counted(rig) -> None:
    node, ex, peer = rig()
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].missing_agents,
                between=peer.tick)
    stamp = time_message(node._now())
    bad_poses = []
    for x, y, q in ((math.nan, 4.5, None), (math.inf, 4.5, None), (3.0, -math.inf, None), (3.0, 4.5, 0.0),
                    (1e300, 4.5, None), (3.0, 4.5, math.nan)):
        m = odometry_message(position=(3.0, 4.5), yaw=0.0, velocity=(0, 0, 0), stamp=stamp, frame_id="world",
                                child_frame_id="agent_0/base_link")
        m.pose.pose.position.x, m.pose.pose.position.y = x, y
        if q is not None:
            m.pose.pose.orientation.x = m.pose.pose.orientation.y = m.pose.pose.orientation.z = 0.0
            m.pose.pose.orientation.w = q
        bad_poses.append(m)
    # bytes that are no Odometry: the controller's subscriptions are raw, decoded in RawDecoder
    bad_poses.append(serialize_message(bad_poses[0])[:40])
    here = (5.0, 4.5)                      # agent_1's place (a report of another place is refused for that)
    bad_dets = [
        _detection("agent_1", regions=[[(math.nan, 1.0), (2.0, math.inf), (0.0, 0.0)]], origin=here),  # non-finite
        _detection("agent_1", regions=[[(5.0, 4.5), (5.5, 4.5)]], origin=here),                # two points
        _detection("agent_1", regions=[], origin=here),                                        # detected, no region
        _detection("agent_1", regions=[[(5, 4), (6, 4), (6, 5)]], radius=1e9, origin=here),    # absurd footprint
        _detection("agent_1", regions=[[(5, 4), (6, 4), (6, 5)]], origin=(math.nan, 0.0)),
        b"\x00\x01\x00\x00",                                                                # an empty payload
    ]
    before = node.counts["dropped_messages"]
    # one at a time: the controller keeps only the newest sample of each agent stream (keep-last 1), so a burst
    # would be superseded in the middleware before the node sees it
    for pub, m in [(peer.odom["agent_0"], m) for m in bad_poses] + [(peer.det["agent_1"], m) for m in bad_dets]:
        seen = node.counts["dropped_messages"]
        pub.publish(m)
        assert _run(node, ex, peer, lambda seen=seen: node.counts["dropped_messages"] > seen, limit_s=5.0)
    # a report with one good and one garbage polygon is kept; the garbage polygon is counted (waited for: the
    # status below can already count every dropped message before this report is read)
    polygons = node.counts["dropped_polygons"]
    peer.det["agent_1"].publish(_detection("agent_1", regions=[[(5, 4), (5.5, 4), (5.5, 4.5)], [(1, 1), (1, 1)]],
                                           origin=(5.0, 4.5)))
    assert _run(node, ex, peer, lambda: node.counts["dropped_polygons"] > polygons, limit_s=5.0)
    want = before + len(bad_poses) + len(bad_dets)
    ok = _run(node, ex, peer, lambda: bool(peer.status) and peer.status[-1].dropped_messages >= want,
              between=peer.tick, limit_s=5.0)
    assert ok, (want, dict(node.drops), dict(node.counts))
    assert node.counts["dropped_polygons"] >= 3                     # non-finite ring, 2-point ring, (1, 1) ring
    assert any("position is not finite" in k for k in node.drops)
    assert any("zero quaternion" in k for k in node.drops)
    assert any("beyond" in k for k in node.drops)
    assert any("sensor radius" in k for k in node.drops)
    assert any("agent_0: undecodable nav_msgs/msg/Odometry" in k for k in node.drops)
    assert any("agent_1: undecodable coverage_interfaces/msg/Detection" in k for k in node.drops)
    assert np.all(np.isfinite(node.tracker.positions[0]))
    np.testing.assert_allclose(node.tracker.positions[0], START[0])   # the last good pose is kept
    assert _all_finite(peer) and node.counts["non_finite_outputs"] == 0


def test_odometry_and_detections_with_the_sensor_data_qos_are_heard(rig) -> None:
    """A robot's odometry is often best effort (rclpy's qos_profile_sensor_data), which a reliable subscription
    never matches: the controller's per-agent subscriptions are best effort and hear it."""
    from rclpy.qos import qos_profile_sensor_data

    node, ex, peer = rig()
    odom = peer.node.create_publisher(Odometry, "/agent_0/odom", qos_profile_sensor_data)
    det = peer.node.create_publisher(Detection, "/agent_0/detection", qos_profile_sensor_data)
    assert _run(node, ex, peer, lambda: odom.get_subscription_count() > 0 and det.get_subscription_count() > 0)
    target = (3.25, 4.75)

    def publish() -> None:
        stamp = time_message(node._now())
        odom.publish(odometry_message(position=target, yaw=0.0, velocity=(0.0, 0.0, 0.0), stamp=stamp,
                                         frame_id="world", child_frame_id="agent_0/base_link"))
        det.publish(_detection("agent_0", regions=[[(3, 4), (4, 4), (4, 5)]], origin=target))

    assert not node.core.rho[0] and 0 not in node.loop.pending
    assert _run(node, ex, peer, lambda: np.allclose(node.tracker.positions[0], target)
                and (0 in node.loop.pending or bool(node.core.rho[0])), between=publish, limit_s=5.0)


# --------------------------------------------------------------------------- 5, 6: geometry faults


def test_agent_outside_the_workspace_is_only_commanded_back_inside(rig, capfd) -> None:
    node, ex, peer = rig()
    peer.positions = np.array([[-0.6, 4.5], [5.0, 10.4], [7.0, 5.5]])   # left of x = 0, above y = 10
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].missing_agents,
                between=peer.tick)
    n0 = {a: len(peer.cmds[a]) for a in AGENTS}
    assert _run(node, ex, peer, lambda: all(len(peer.cmds[a]) > n0[a] + 3 for a in AGENTS), between=peer.tick)
    left = np.array(peer.cmds["agent_0"][n0["agent_0"]:])
    top = np.array(peer.cmds["agent_1"][n0["agent_1"]:])
    assert np.all(left[:, 0] >= 0.0) and np.any(left[:, 0] > 0.0)        # back over x = 0, never further out
    assert np.all(top[:, 1] <= 0.0) and np.any(top[:, 1] < 0.0)
    assert node.counts["outside_steps"] > 0 and node.counts["qp_fallbacks"] == 0
    err = capfd.readouterr().err                                          # throttled: at least one line
    assert "outside the workspace: agent_0" in err and "commanded back inside" in err


def test_agents_closer_than_d_min_are_separated_with_an_error(rig, capfd) -> None:
    node, ex, peer = rig()
    peer.positions = np.array([[5.0, 5.0], [5.3, 5.0], [8.0, 8.0]])      # 0.3 m apart, d_min 0.64
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].missing_agents,
                between=peer.tick)
    n0 = {a: len(peer.cmds[a]) for a in AGENTS}
    assert _run(node, ex, peer, lambda: all(len(peer.cmds[a]) > n0[a] + 3 for a in AGENTS), between=peer.tick)
    u = np.array([peer.cmds[a][-1][:2] for a in AGENTS])
    p = peer.positions
    assert np.dot(u[0] - u[1], p[0] - p[1]) > 0.0, u                      # the pair separates
    assert np.all(np.linalg.norm(u, axis=1) <= MAX_SPEED + 1e-9) and _all_finite(peer)
    assert node.counts["too_close_steps"] > 0
    assert "agent_0 and agent_1 are 0.300 m apart, closer than d_min 0.64 m" in capfd.readouterr().err
    # coincident agents: no exception, finite commands within the limits (separating, or the zero fallback)
    peer.positions = np.array([[5.0, 5.0], [5.0, 5.0], [5.0, 5.0 + 1e-12]])
    n0 = {a: len(peer.cmds[a]) for a in AGENTS}
    assert _run(node, ex, peer, lambda: all(len(peer.cmds[a]) > n0[a] + 5 for a in AGENTS), between=peer.tick)
    u = np.array([peer.cmds[a][-1][:2] for a in AGENTS])
    assert np.all(np.linalg.norm(u, axis=1) <= MAX_SPEED + 1e-9) and _all_finite(peer)
    assert node.counts["step_errors"] == 0


# --------------------------------------------------------------------------- 7: stamps and clocks


def test_zero_future_backwards_and_old_stamps_are_handled_and_counted(rig, capfd) -> None:
    node, ex, peer = rig(stale_timeout=0.5)
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].missing_agents,
                between=peer.tick)
    now = node._now()
    b0 = node.counts["bad_stamps"]
    # zero stamp: unstamped, taken at the receipt time (diff_drive_controller's rule), counted
    peer.publish(only=["agent_0"], stamp=0.0)
    assert _run(node, ex, peer, lambda: node.counts["bad_stamps"] >= b0 + 1)
    assert node.tracker.stamp[0] >= now
    # 5 s in the future: clocks not synchronised; taken at the receipt time, counted, still controlled
    peer.publish(only=["agent_1"], stamp=node._now() + 5.0)
    assert _run(node, ex, peer, lambda: node.counts["bad_stamps"] >= b0 + 2)
    assert node.tracker.stamp[1] <= node._now()
    # backwards: older than agent_2's last pose: refused and counted
    last = node.tracker.stamp[2]
    peer.publish(only=["agent_2"], stamp=last - 0.2)
    assert _run(node, ex, peer, lambda: node.counts["bad_stamps"] >= b0 + 3)
    assert node.tracker.stamp[2] == last and any("stamped before its previous pose" in k for k in node.drops)
    # 2 s older than its previous pose: refused as older (not "the agent is stale"), counted as a bad stamp
    n_old = node.drops["pose of agent_2: stamped before its previous pose"]
    peer.publish(only=["agent_2"], stamp=node._now() - 2.0)
    assert _run(node, ex, peer, lambda: node.drops["pose of agent_2: stamped before its previous pose"] > n_old)
    assert node.counts["late_poses"] == 0
    # silent for 1.5 s, then a pose 1 s old on arrival (newer than its last): kept, but the agent is stale (clock
    # skew is warned about), zero command
    t_silent = time.monotonic()
    assert _run(node, ex, peer, lambda: time.monotonic() - t_silent > 1.5, between=lambda: peer.tick(only=AGENTS[:2]))
    last_tick = [-math.inf]

    def old_agent_2() -> None:
        if time.monotonic() - last_tick[0] >= 0.025:
            last_tick[0] = time.monotonic()
            peer.publish(only=AGENTS[:2])
            peer.publish(only=["agent_2"], stamp=node._now() - 1.0)

    assert _run(node, ex, peer, lambda: node.counts["late_poses"] > 0 and bool(peer.status)
                and peer.status[-1].stale_agents == ["agent_2"], between=old_agent_2)
    assert peer.status[-1].bad_stamps >= b0 + 4
    n0 = len(peer.cmds["agent_2"])
    assert _run(node, ex, peer, lambda: len(peer.cmds["agent_2"]) > n0 + 2, between=old_agent_2)
    assert np.all(peer.cmds["agent_2"][-1] == 0.0) and _all_finite(peer)
    assert "arrives 1.0" in capfd.readouterr().err


def test_clock_jumping_back_makes_every_agent_stale_until_fresh_poses_then_control_resumes(rig, capfd) -> None:
    node, ex, peer = rig(use_sim_time=True, clock=True)
    t = {"now": 10.0, "wall": -math.inf}

    def tick(poses: bool = True) -> None:
        if time.monotonic() - t["wall"] < 0.025:
            return
        t["wall"] = time.monotonic()
        t["now"] += 0.05
        peer.clock_pub.publish(clock_message(t["now"]))
        if poses:
            peer.publish(stamp=t["now"])

    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].missing_agents
                and not peer.status[-1].stale_agents and any(np.linalg.norm(c[-1]) > 0 for c in peer.cmds.values()
                                                              if c), between=tick)
    steps = node.steps
    t0 = time.monotonic()                          # let every pose in flight arrive
    _run(node, ex, peer, lambda: time.monotonic() - t0 > 0.3, between=lambda: tick(poses=False))
    # the simulation restarts: /clock back to 1 s; poses of the old timeline are of unknown age
    t["now"] = 1.0
    peer.clock_pub.publish(clock_message(1.0))
    assert _run(node, ex, peer, lambda: node.counts["clock_jumps"] >= 1, between=lambda: tick(poses=False))
    state = node.tracker.state(node._now())
    assert not state.active.any() and len(state.stale) == 3
    # fresh poses of the new timeline and a clock that has run on for consistent_after: every agent commanded again
    held = "clock: the clock jumped back"
    assert _run(node, ex, peer, lambda: bool(peer.status) and peer.status[-1].hold.startswith(held), between=tick)
    assert all(np.all(peer.cmds[a][-1] == 0.0) for a in AGENTS)
    assert _run(node, ex, peer, lambda: node.steps > steps + 5 and bool(peer.status) and not peer.status[-1].hold
                and not peer.status[-1].stale_agents and peer.status[-1].header.stamp.sec < 5, between=tick)
    assert any(np.linalg.norm(peer.cmds[a][-1]) > 0 for a in AGENTS) and _all_finite(peer)
    assert "the clock jumped back from" in capfd.readouterr().err


# --------------------------------------------------------------------------- 8: a detection flood


def test_detection_flood_keeps_only_the_latest_report_and_the_step_period(rig) -> None:
    node, ex, peer = rig()
    period = node.core.config.period
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].missing_agents,
                between=peer.tick)
    flood = _detection("agent_0", regions=[[(3.2, 4.3), (3.8, 4.3), (3.8, 4.9), (3.2, 4.9)]], origin=(3.0, 4.5))
    flood.header.frame_id = "world"
    sent = {"n": 0, "odom": 0, "next_odom": time.perf_counter(), "next_det": time.perf_counter()}
    seen_reports = []

    def between() -> None:
        now = time.perf_counter()
        while sent["next_det"] <= now:                   # 1 kHz from agent_0
            peer.det["agent_0"].publish(flood)
            sent["n"] += 1
            sent["next_det"] += 1e-3
        if now >= sent["next_odom"]:                     # odometry at 20 Hz
            peer.publish()
            sent["odom"] += 1
            sent["next_odom"] += period
        seen_reports.append(len(node.loop.pending))

    s0 = len(node.step_wall)
    t0 = time.perf_counter()
    spin_until([ex, peer.executor], lambda: time.perf_counter() - t0 > 3.0, limit_s=10.0, between=between)
    wall = time.perf_counter() - t0
    steps = np.array(list(node.step_wall)[s0:])
    gaps = np.diff(steps)
    print(f"\nflood: {sent['n']} detections in {wall:.2f} s ({sent['n'] / wall:.0f} Hz); {len(steps)} steps, "
          f"period p50 {np.median(gaps) * 1e3:.1f} ms, p99 {np.percentile(gaps, 99) * 1e3:.1f} ms, "
          f"max {gaps.max() * 1e3:.1f} ms (nominal {period * 1e3:.0f} ms)")
    assert sent["n"] > 1000
    assert max(seen_reports) <= len(AGENTS)               # callbacks keep the latest report per agent only
    # the controller kept stepping under the flood: at least one step for every other pose set it was sent
    assert len(steps) >= 0.5 * sent["odom"]
    assert node.core.map.detected.any() and _all_finite(peer)


# --------------------------------------------------------------------------- 9, 10: the QP and the limits


def test_qp_not_solved_falls_back_to_zero_counted_and_logged(rig, capfd) -> None:
    node, ex, peer = rig()
    period = node.core.config.period
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].missing_agents,
                between=peer.tick)
    # the solver's time limit is the documented fraction of the control period
    frac = node.core.config.cbf.time_limit_fraction
    assert frac > 0 and node.core.cbf.time_limit == pytest.approx(frac * period)
    # one OSQP problem over every agent (agents no pair links are otherwise solved in closed form), capped at
    # one iteration
    results = node.set_parameters([Parameter("cbf.decompose", value=False), Parameter("cbf.max_iter", value=1)])
    assert all(r.successful for r in results)
    assert _run(node, ex, peer, lambda: bool(peer.status) and peer.status[-1].qp_status.startswith("fallback")
                and peer.status[-1].qp_fallbacks >= 3, between=peer.tick)
    assert all(np.all(peer.cmds[a][-1] == 0.0) for a in AGENTS)
    assert "CBF-QP not solved" in capfd.readouterr().err
    (res,) = node.set_parameters([Parameter("rate_hz", value=10.0)])     # the limit follows the period
    assert res.successful and node.core.cbf.settings.time_limit_fraction == frac
    (res,) = node.set_parameters([Parameter("cbf.max_iter", value=4000)])
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].qp_status.startswith("fallback"),
                between=peer.tick)
    assert node.core.cbf.time_limit == pytest.approx(frac * 0.1)


@pytest.mark.parametrize("model, stamped", [("holonomic", False), ("holonomic", True), ("unicycle", True)])
def test_commands_100_times_the_speed_limit_are_published_within_the_limits(rig, model, stamped) -> None:
    wmax = 1.5
    node, ex, peer = rig(stamped=stamped, robot_model=model, gain=5000.0, max_angular_speed=wmax)
    peer.positions = np.array([[1.0, 1.0], [9.0, 1.0], [5.0, 9.0]])
    yaws = itertools.cycle([0.0, 1.5, -2.5, 3.0])
    assert _run(node, ex, peer, lambda: bool(peer.status) and not peer.status[-1].missing_agents
                and all(len(peer.cmds[a]) > 20 for a in AGENTS), between=lambda: peer.tick(yaw=next(yaws)))
    cmds = np.array([c for a in AGENTS for c in peer.cmds[a]])
    assert np.all(np.isfinite(cmds))
    if model == "holonomic":
        speed = np.hypot(cmds[:, 0], cmds[:, 1])
        assert np.all(speed <= MAX_SPEED * (1 + 1e-9)) and speed.max() > 0.9 * MAX_SPEED
    else:
        assert np.all(np.abs(cmds[:, 0]) <= MAX_SPEED * (1 + 1e-9)) and np.all(cmds[:, 1] == 0.0)
        assert np.all(np.abs(cmds[:, 2]) <= wmax * (1 + 1e-9)) and np.abs(cmds[:, 2]).max() > 0
    assert node.counts["clamped_outputs"] == 0          # the QP kept the limits; the output guard had nothing to do


# --------------------------------------------------------------------------- 11: bad parameters


@pytest.mark.parametrize("name, value, words", [
    ("gamma", 0.0, "gamma: must be a positive"),
    ("gamma", -2.0, "gamma: must be a positive"),
    ("gamma", math.nan, "gamma: must be finite"),
    ("gamma", 25.0, "gamma * control period must be <= 1"),
    ("d_min", math.inf, "d_min: must be finite"),
    ("max_angular_speed", math.nan, "max_angular_speed: must be a positive"),
    ("actuation_delay", math.inf, "actuation_delay"),
    ("future_stamp_tolerance", -1.0, "future_stamp_tolerance"),
])
def test_bad_dynamic_update_is_refused_with_a_reason_and_the_old_value_kept(ctx, name, value, words) -> None:
    node, ex = make_controller(ctx)
    try:
        old = node.get_parameter(name).value
        cfg = node.core.config
        (result,) = node.set_parameters([Parameter(name, value=value)])
        assert not result.successful and words in result.reason and "\n" not in result.reason
        assert node.get_parameter(name).value == old and node.core.config is cfg
    finally:
        ex.shutdown()
        node.destroy_node()


def _env(domain: int) -> dict[str, str]:
    env = graph_env(domain)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    return env


@pytest.mark.parametrize("module, args, words", [
    ("coverage_controller.nodes.controller_node", ["-p", "d_min:=-1.0"], "d_min: must be a positive"),
    ("coverage_controller.nodes.controller_node", ["-p", "d_min:=0.0"], "d_min: must be a positive"),
    ("coverage_controller.nodes.controller_node", ["-p", "gamma:=0.0"], "gamma: must be a positive"),
    ("coverage_controller.nodes.controller_node", ["-p", "gamma:=.nan"], "gamma: must be finite"),
    ("coverage_controller.nodes.controller_node", ["-p", "gamma:=40.0"], "gamma * control period must be <= 1"),
    ("coverage_controller.nodes.controller_node", ["-p", "rate_hz:=0.0"], "rate_hz: must be a positive"),
    ("coverage_controller.nodes.controller_node", ["-p", "scenario:=nope"], "nope"),
    ("coverage_controller.nodes.controller_node", ["-p", "d_min:=abc"], "d_min"),
    ("coverage_controller.nodes.controller_node", ["-p", "robot_model:=tank"], "robot_model"),
    ("coverage_controller.nodes.controller_node", ["-p"], "error"),
    ("sim_agents.sim_node", ["-p", "scenario:=nope"], "nope"),
    ("sim_agents.sim_node", ["-p", "cmd_timeout:=0.0"], "cmd_timeout: must be a positive"),
    ("coverage_controller.nodes.controller_node", ["-p", "executor:=tokio"], "executor: must be one of events, single"),
    ("sim_agents.sim_node", ["-p", "executor:=tokio"], "executor: must be one of events, single"),
])
def test_bad_start_up_argument_is_one_line_and_exit_2(module, args, words) -> None:
    proc = subprocess.run([sys.executable, "-m", module, "--ros-args", *args], env=_env(next_domain()),
                          capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err)
    assert "Traceback" not in err and words in err, err
    last = err.splitlines()[-1]
    assert last.split(": ")[0] in ("controller", "sim_agents") and "error" in last


# --------------------------------------------------------------------------- 14: sim time without /clock


def test_under_simulated_time_the_qp_has_no_wall_clock_limit(rig) -> None:
    """The simulated clock does not move while a step computes: a wall-clock limit would only tie the commands
    to the machine's load; the parameter keeps its value and applies again on the wall clock."""
    node, ex, peer = rig(use_sim_time=True)
    assert node.get_parameter("cbf.time_limit_fraction").value > 0
    assert node.core.config.cbf.time_limit_fraction == 0.0
    (res,) = node.set_parameters([Parameter("cbf.max_iter", value=3000)])    # a hot swap keeps the rule
    assert res.successful and node.core.config.cbf.time_limit_fraction == 0.0
    wall, _, _ = rig()
    assert wall.core.config.cbf.time_limit_fraction == wall.get_parameter("cbf.time_limit_fraction").value > 0


def test_use_sim_time_without_clock_commands_nothing_and_warns(rig, capfd) -> None:
    node, ex, peer = rig(use_sim_time=True)
    t0 = time.monotonic()
    spin_until([ex, peer.executor], lambda: time.monotonic() - t0 > 2.5, between=lambda: peer.tick(stamp=1.0))
    assert not any(peer.cmds[a] for a in AGENTS) and not peer.status and node.steps == 0
    assert "use_sim_time is true but no /clock has arrived: not commanding" in capfd.readouterr().err


# --------------------------------------------------------------------------- 12: SIGKILL over DDS


@pytest.mark.slow
def test_agents_stop_within_cmd_timeout_after_the_controller_is_killed() -> None:
    domain = next_domain()
    env = _env(domain)
    cmd_timeout = 0.5
    sim = subprocess.Popen([sys.executable, "-m", "sim_agents.sim_node", "--ros-args", "-p",
                            "scenario:=paper_two_areas", "-p", f"cmd_timeout:={cmd_timeout}", "-p",
                            "wait_for_observers:=1"], env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, start_new_session=True)
    ctl = subprocess.Popen([sys.executable, "-m", "coverage_controller.nodes.controller_node", "--ros-args", "-p",
                            "scenario:=paper_two_areas", "-p", "use_sim_time:=true"], env=env,
                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True)
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("observer", context=context)
    from coverage_controller.interface.names import TRUTH_QOS

    samples: list[tuple[float, float, np.ndarray]] = []     # wall, sim time, positions
    node.create_subscription(PoseArray, "/sim/ground_truth", lambda m: samples.append(
        (time.monotonic(), stamp_to_seconds(m.header.stamp), pose_array_to_poses(m)[0][:, :2])), TRUTH_QOS)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    try:
        def moving_since(k: int) -> bool:
            return len(samples) > k + 1 and np.abs(samples[-1][2] - samples[-2][2]).max() > 1e-6

        assert spin_until([ex], lambda: moving_since(0) and samples[-1][1] > 1.0, limit_s=90.0)
        assert sim.poll() is None and ctl.poll() is None
        ctl.send_signal(signal.SIGKILL)
        wall_kill = time.monotonic()
        k_kill = len(samples)
        sim_kill = samples[-1][1]
        ctl.wait(timeout=10)
        assert spin_until([ex], lambda: len(samples) > k_kill + 40, limit_s=30.0)   # 2 s of simulated time
        moved = [k for k in range(k_kill, len(samples)) if np.abs(samples[k][2] - samples[k - 1][2]).max() > 1e-9]
        last = moved[-1] if moved else k_kill - 1
        stop_sim = samples[last][1] - sim_kill
        stop_wall = samples[last][0] - wall_kill
        print(f"\nSIGKILL: agents stopped {stop_sim:.3f} s (simulated) / {stop_wall:.3f} s (wall) after the kill")
        # stopped for good, within cmd_timeout plus one integration step of the simulator's own time
        assert all(np.abs(samples[k][2] - samples[k - 1][2]).max() <= 1e-9 for k in range(last + 1, len(samples)))
        assert stop_sim <= cmd_timeout + 0.05 + 1e-6
    finally:
        for p in (ctl, sim):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_actuation_delay_grows_every_known_radius_and_defaults_to_zero() -> None:
    from coverage_controller.core.health import AgentTracker

    tr = AgentTracker(3, stale_timeout=0.5, dropout_timeout=2.0, max_speed=0.5)
    tr.seen(0, 10.0, np.array([1.0, 1.0]))       # fresh, 0.1 s old at t = 10.1
    tr.seen(1, 9.0, np.array([3.0, 1.0]))        # stale, 1.1 s old
    exact = tr.state(10.1)                       # headless: no delay
    np.testing.assert_allclose(exact.extra_radius, [0.05, 0.55, 0.0])
    late = tr.state(10.1, actuation_delay=0.06)
    np.testing.assert_allclose(late.extra_radius, [0.08, 0.58, 0.0])   # the never-heard-from agent stays out
    assert late.missing == (2,) and list(late.active) == [True, False, False]
    np.testing.assert_allclose(tr.state(10.1, actuation_delay=math.nan).extra_radius, exact.extra_radius)
