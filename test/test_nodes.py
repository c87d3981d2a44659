"""The nodes in one process: each test has a private rclpy Context and a domain id of its own.

The node under test and a fake peer (agents for the controller, a controller
for the simulator) spin on separate executors of the same context.  Waits are
bounded loops on a condition (matched endpoints, a message received), never
sleeps, and no test asserts a time.
"""

from __future__ import annotations

import itertools
import math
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
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_support import AGENTS, START, FakeRobots, spin_until
from rosgraph_msgs.msg import Clock

from coverage_controller.interface.frames import clock_message, stamp_to_seconds
from coverage_controller.interface.names import COMMAND_QOS as AGENT_QOS
from coverage_controller.interface.pose import odometry_to_pose
from coverage_controller.interface.twist import velocity_to_twist
from coverage_controller.nodes.controller_node import ControllerNode
from sim_agents.sim_node import SimAgentsNode


class FakeAgents(FakeRobots):
    """Robots that stand where they are told: :meth:`publish` takes the positions (default :data:`START`)."""

    def publish(self, positions: np.ndarray = START, *, only: list[str] | None = None, t: float = 0.0,
                yaw: float = 0.0) -> None:
        super().publish(positions, only=only, stamp=t, yaw=yaw)


def make_controller(context: Context, **overrides) -> tuple[ControllerNode, SingleThreadedExecutor]:
    # the fake agents stand where they are told, whatever they are commanded: a robot that does not follow its
    # commands, which the controller holds (follow_tolerance); the tests of that check switch it back on
    return ros_support.make_controller(context, **{"follow_tolerance": math.inf, **overrides})


@pytest.fixture
def graph(ctx):
    node, ex = make_controller(ctx, stale_timeout=0.3)
    fake = FakeAgents(ctx)
    yield node, ex, fake
    ex.shutdown()
    node.destroy_node()
    fake.destroy()


def test_controller_publishes_commands_and_status(graph) -> None:
    node, ex, fake = graph
    assert spin_until([ex, fake.executor], lambda: fake.matched())
    got = spin_until([ex, fake.executor], lambda: all(fake.cmds[a] for a in AGENTS) and fake.status,
                     between=fake.publish)
    assert got
    assert spin_until([ex, fake.executor], lambda: bool(fake.status) and not fake.status[-1].missing_agents,
                      between=fake.publish)
    st = fake.status[-1]
    assert st.agents == AGENTS and len(st.goals) == 3 and not st.stale_agents and not st.missing_agents
    last = np.array([fake.cmds[a][-1] for a in AGENTS])
    assert np.all(np.isfinite(last)) and np.all(np.linalg.norm(last[:, :2], axis=1) <= 0.5 + 1e-6)
    assert np.any(np.linalg.norm(last[:, :2], axis=1) > 1e-3)  # exploring agents move
    assert node.core.config.d_min == pytest.approx(0.64)       # the scenario's setting is the default


def test_agent_never_heard_from_is_missing_and_gets_zero_commands(graph) -> None:
    node, ex, fake = graph
    assert spin_until([ex, fake.executor], lambda: fake.matched())
    only = AGENTS[:2]
    assert spin_until([ex, fake.executor], lambda: len(fake.status) >= 3 and all(fake.cmds[a] for a in AGENTS),
                      between=lambda: fake.publish(only=only))
    assert fake.status[-1].missing_agents == ["agent_2"] and not fake.status[-1].stale_agents
    assert all(np.all(c == 0) for c in fake.cmds["agent_2"])
    assert any(np.linalg.norm(fake.cmds[a][-1]) > 0 for a in only)  # the others are controlled


def test_stale_agent_gets_zero_command(graph) -> None:
    node, ex, fake = graph
    assert spin_until([ex, fake.executor], lambda: fake.matched())
    assert spin_until([ex, fake.executor], lambda: bool(fake.status) and not fake.status[-1].missing_agents,
                      between=fake.publish)
    # agent_2 goes silent; the other two keep publishing
    assert spin_until([ex, fake.executor], lambda: bool(fake.status) and fake.status[-1].stale_agents == ["agent_2"],
                      between=lambda: fake.publish(only=AGENTS[:2]))
    n_before = len(fake.cmds["agent_2"])
    assert spin_until([ex, fake.executor], lambda: len(fake.cmds["agent_2"]) > n_before + 2,
                      between=lambda: fake.publish(only=AGENTS[:2]))
    assert np.all(fake.cmds["agent_2"][-1] == 0.0)
    assert any(np.linalg.norm(fake.cmds[a][-1]) > 0 for a in AGENTS[:2])
    assert node.n == 3


def test_zero_commands_on_shutdown(graph) -> None:
    node, ex, fake = graph
    assert spin_until([ex, fake.executor], lambda: fake.matched())
    assert spin_until([ex, fake.executor],
                      lambda: all(fake.cmds[a] and np.linalg.norm(fake.cmds[a][-1]) > 0 for a in AGENTS[:1]),
                      between=fake.publish)
    node.on_shutdown()  # what spin_node calls on SIGINT/SIGTERM before the context goes
    # the controller is not spun any more: the last command each agent gets must be the zero one
    assert spin_until([fake.executor], lambda: all(np.all(fake.cmds[a][-1] == 0.0) for a in AGENTS))


@pytest.mark.parametrize("name, value, words", [
    ("d_min", 0.0, "d_min: must be a positive"),
    ("d_min", -1.0, "d_min: must be a positive"),
    ("d_min", math.nan, "d_min: must be finite"),
    ("gamma", 30.0, "gamma * control period must be <= 1"),
    ("rate_hz", 0.0, "rate_hz: must be a positive"),
    ("density.center", "somewhere", "density.center"),
    ("cbf.speed_sides", 2, "out of range"),        # rclpy's range check (IntegerRange 4..1024)
    ("grid_resolution", 0.1, "read-only"),          # rasters are built once
    ("stale_timeout", -1.0, "stale_timeout"),
])
def test_bad_parameter_update_is_refused_and_the_old_value_kept(ctx, name, value, words) -> None:
    node, ex = make_controller(ctx)
    try:
        old = node.get_parameter(name).value
        old_cfg = node.core.config
        (result,) = node.set_parameters([Parameter(name, value=value)])
        assert not result.successful
        assert words in result.reason and "\n" not in result.reason
        assert node.get_parameter(name).value == old
        assert node.core.config is old_cfg
    finally:
        ex.shutdown()
        node.destroy_node()


def test_good_parameter_update_reaches_the_core(ctx) -> None:
    node, ex = make_controller(ctx)
    try:
        (r1,) = node.set_parameters([Parameter("gain", value=2.0)])
        r2 = node.set_parameters_atomically([Parameter("d_min", value=0.7), Parameter("rate_hz", value=10.0)])
        assert r1.successful and r2.successful
        assert node.core.config.gain == 2.0 and node.core.config.d_min == 0.7
        assert node.core.cbf.d_min == 0.7 and node.core.cbf.period == pytest.approx(0.1)
        # an update that is valid alone but not with the current values is refused: gamma * 0.1 s > 1
        (r3,) = node.set_parameters([Parameter("gamma", value=15.0)])
        assert not r3.successful and node.core.config.gamma == 5.0
    finally:
        ex.shutdown()
        node.destroy_node()


def test_unicycle_controller_inflates_d_min_and_turns(ctx) -> None:
    node, ex = make_controller(ctx, robot_model="unicycle", lookahead=0.1)
    fake = FakeAgents(ctx)
    try:
        assert node.core.config.d_min == pytest.approx(0.64 + 0.2)
        assert spin_until([ex, fake.executor], lambda: fake.matched())
        assert spin_until([ex, fake.executor],
                          lambda: bool(fake.status) and not fake.status[-1].missing_agents
                          and all(fake.cmds[a] for a in AGENTS),
                          between=lambda: fake.publish(yaw=0.5))
        last = np.array([fake.cmds[a][-1] for a in AGENTS])
        assert np.all(last[:, 1] == 0.0) and np.any(last[:, 2] != 0.0)
    finally:
        ex.shutdown()
        node.destroy_node()
        fake.destroy()


def test_sim_time_without_clock_gives_no_commands(ctx) -> None:
    node, ex = make_controller(ctx, use_sim_time=True)
    fake = FakeAgents(ctx, clock=True)
    try:
        assert spin_until([ex, fake.executor], lambda: fake.matched())
        spin_until([ex, fake.executor], lambda: False, limit_s=1.0, between=fake.publish)  # 1 s of odometry
        assert not any(fake.cmds[a] for a in AGENTS) and not fake.status
        t = itertools.count(1)

        def tick() -> None:
            now = next(t) * 0.05
            fake.publish(t=now)
            fake.clock_pub.publish(clock_message(now))

        assert spin_until([ex, fake.executor], lambda: all(fake.cmds[a] for a in AGENTS) and bool(fake.status),
                          between=tick)
        assert fake.status[-1].header.stamp.sec < 100  # stamped with simulated time
    finally:
        ex.shutdown()
        node.destroy_node()
        fake.destroy()


def test_the_first_step_waits_for_the_first_pose_of_every_agent(ctx) -> None:
    # agents never heard from are not fresh, and without this the first pose to arrive completed the set: the
    # first step ran on one agent, and two lockstep runs of covctl run paper_two_areas parted at t = 0.1 s
    node, ex = make_controller(ctx, use_sim_time=True, input_grace=30.0)
    fake = FakeAgents(ctx, clock=True)
    try:
        assert spin_until([ex, fake.executor], lambda: fake.matched())

        def at(t: float, only: list[str]) -> Callable[[], None]:
            def send() -> None:
                fake.clock_pub.publish(clock_message(t))
                fake.publish(t=t, only=only)
            return send

        spin_until([ex, fake.executor], lambda: False, limit_s=1.0, between=at(0.05, AGENTS[:1]))
        assert np.isfinite(node.tracker.stamp[0]) and node.steps == 0, "stepped on agent_0's pose alone"
        assert spin_until([ex, fake.executor], lambda: node.steps >= 1, between=at(0.05, AGENTS[1:]))
        assert spin_until([ex, fake.executor], lambda: fake.status and fake.status[0].step == 1)
        assert not fake.status[0].missing_agents
        np.testing.assert_allclose(fake.status[0].pose_times, [0.05] * 3)
    finally:
        ex.shutdown()
        node.destroy_node()
        fake.destroy()


def test_under_sim_time_a_step_waits_for_a_pose_of_every_agent_then_for_input_grace(ctx) -> None:
    # the clock may reach a time before that time's poses (a simulator publishes its time first): the step of
    # that time must run on them, not on the previous time's poses of the agents still to come
    node, ex = make_controller(ctx, use_sim_time=True, input_grace=30.0)
    fake = FakeAgents(ctx, clock=True)
    try:
        assert spin_until([ex, fake.executor], lambda: fake.matched())

        def at(t: float, only: list[str] | None = None) -> Callable[[], None]:
            def send() -> None:
                fake.clock_pub.publish(clock_message(t))
                fake.publish(t=t, only=only)
            return send

        # a simulator's held state (time 0, before any /clock) starts no step: the first one runs on the poses of
        # its own time, of all three agents
        assert spin_until([ex, fake.executor], lambda: np.all(node.tracker.stamp == 0.0),
                          between=lambda: fake.publish(t=0.0))
        assert spin_until([ex, fake.executor], lambda: node.steps >= 1, between=at(0.05))
        assert spin_until([ex, fake.executor], lambda: fake.status and fake.status[-1].step == 1)
        np.testing.assert_allclose(fake.status[-1].pose_times, [0.05] * 3)
        steps = node.steps
        two = AGENTS[:2]
        spin_until([ex, fake.executor], lambda: False, limit_s=1.0, between=at(0.10, only=two))
        assert node.steps == steps, "stepped without agent_2's pose of the new time"
        assert spin_until([ex, fake.executor], lambda: node.steps == steps + 1, between=at(0.10, only=AGENTS[2:]))
        assert spin_until([ex, fake.executor], lambda: fake.status and fake.status[-1].step == steps + 1)
        np.testing.assert_allclose(fake.status[-1].pose_times, [0.10] * 3)

        # a pose that never comes: the step runs after input_grace (wall seconds) on what it has
        node.set_parameters([Parameter("input_grace", value=0.2)])
        assert spin_until([ex, fake.executor], lambda: node.steps == steps + 2, between=at(0.15, only=two))
        assert spin_until([ex, fake.executor], lambda: fake.status and fake.status[-1].step == steps + 2)
        np.testing.assert_allclose(fake.status[-1].pose_times, [0.15, 0.15, 0.10])

        # a pose of a time already stepped (agent_2's late one of 0.15) completes no pose set: with it counted, the
        # next step ran as soon as agent_0's and agent_1's poses came, on agent_2's old one, and a graph could
        # lock into that phase for good (seen at 200 agents: every step on 199 poses a period old)
        node.set_parameters([Parameter("input_grace", value=30.0)])
        late = AGENTS[2:]
        spin_until([ex, fake.executor], lambda: False, limit_s=0.5, between=lambda: fake.publish(t=0.15, only=late))
        spin_until([ex, fake.executor], lambda: False, limit_s=1.0, between=at(0.20, only=two))
        assert node.steps == steps + 2, "stepped on agent_2's pose of a time already stepped"
        assert spin_until([ex, fake.executor], lambda: node.steps == steps + 3, between=at(0.20, only=AGENTS[2:]))
        assert spin_until([ex, fake.executor], lambda: fake.status and fake.status[-1].step == steps + 3)
        np.testing.assert_allclose(fake.status[-1].pose_times, [0.20] * 3)
    finally:
        ex.shutdown()
        node.destroy_node()
        fake.destroy()


def test_garbage_odometry_is_counted_and_dropped(graph) -> None:
    node, ex, fake = graph
    assert spin_until([ex, fake.executor], lambda: fake.matched())
    bad = START.copy()
    bad[1, 0] = math.nan
    assert spin_until([ex, fake.executor], lambda: any("agent_1" in k for k in node.drops),
                      between=lambda: fake.publish(bad))
    assert "position is not finite" in next(k for k in node.drops if "agent_1" in k)
    assert not np.isfinite(node.tracker.stamp[1])


class SimRig:
    """The simulator of paper_two_areas on its executor, and a fake controller on another: cmd_vel writers,
    each agent's odometry to :meth:`on_odometry`'s callback, the /clock times in :attr:`clocks`."""

    def __init__(self, context: Context, *, odom_qos: QoSProfile | int, clock_qos: QoSProfile | int,
                 **parameters: object) -> None:
        self.sim = SimAgentsNode(context=context, parameter_overrides=[
            Parameter("scenario", value="paper_two_areas"), *(Parameter(k, value=v) for k, v in parameters.items())])
        self.peer = Node("fake_controller", context=context)
        self.names = self.sim.agents
        self.cmd_pubs = [self.peer.create_publisher(Twist, f"/{a}/cmd_vel", AGENT_QOS) for a in self.names]
        self.odom_qos = odom_qos
        self.clocks: list[float] = []
        self.peer.create_subscription(Clock, "/clock", lambda m: self.clocks.append(stamp_to_seconds(m.clock)),
                                      clock_qos)
        self.executors = [SingleThreadedExecutor(context=context), SingleThreadedExecutor(context=context)]
        self.executors[0].add_node(self.sim)
        self.executors[1].add_node(self.peer)

    def on_odometry(self, callback: Callable[[str, Odometry], None]) -> None:
        for a in self.names:
            self.peer.create_subscription(Odometry, f"/{a}/odom", lambda m, a=a: callback(a, m), self.odom_qos)

    def command(self, velocity: tuple[float, float, float]) -> None:
        for p in self.cmd_pubs:
            p.publish(velocity_to_twist(velocity, stamped=False))

    def close(self) -> None:
        for ex in self.executors:
            ex.shutdown()
        self.sim.destroy_node()
        self.peer.destroy_node()


def test_sim_node_integrates_commands_and_publishes_clock(ctx) -> None:
    rig = SimRig(ctx, odom_qos=AGENT_QOS, clock_qos=10, real_time_factor=4.0, cmd_timeout=0.5)
    sim, names, clocks, executors = rig.sim, rig.names, rig.clocks, rig.executors
    odom: dict[str, Odometry] = {}
    rig.on_odometry(odom.__setitem__)
    try:
        # held at t = 0 until every cmd_vel has a publisher: poses flow, the clock does not
        assert sim.holding and spin_until(executors, lambda: len(odom) == len(names))
        start = {a: odometry_to_pose(odom[a])[0] for a in names}
        np.testing.assert_allclose(start["agent_0"][:2], [3.0, 4.5])
        assert spin_until(executors, lambda: bool(clocks) and clocks[-1] >= 1.0,
                          between=lambda: rig.command((0.2, 0.0, 0.0)))
        assert not sim.holding
        pose, _ = odometry_to_pose(odom["agent_0"])
        assert pose[0] > start["agent_0"][0] + 0.1 and pose[1] == pytest.approx(4.5)
        assert odom["agent_0"].header.frame_id == "world"
        assert odom["agent_0"].child_frame_id == "agent_0/base_link"
        # commands stop: after cmd_timeout of simulated time the agents stand still
        t_stop = clocks[-1]
        # (the simulator's own state: an odometry message in flight may be one step older than the world)
        assert spin_until(executors, lambda: clocks[-1] >= t_stop + 1.0)
        p1 = sim.world.positions[0].copy()
        assert spin_until(executors, lambda: clocks[-1] >= t_stop + 1.5)
        p2 = sim.world.positions[0].copy()
        np.testing.assert_allclose(p1, p2)
        assert spin_until(executors, lambda: odometry_to_pose(odom["agent_0"])[0][0] == pytest.approx(p2[0]))
    finally:
        rig.close()


def test_in_lockstep_the_sim_says_its_poses_again_until_the_controller_first_commands(ctx) -> None:
    """A controller's odometry readers are best effort: poses sent before they matched the simulator's writers
    are dropped unseen, though the simulator had matched them.  Until every agent has first been commanded the
    simulator sends the poses it waits on again (the same message) once a paced period; after that, never."""
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    rig = SimRig(ctx, odom_qos=deep, clock_qos=deep, lockstep=True, lockstep_timeout=60.0)
    sim, clocks, executors = rig.sim, rig.clocks, rig.executors
    stamps: dict[str, list[float]] = {a: [] for a in rig.names}
    rig.on_odometry(lambda a, m: stamps[a].append(stamp_to_seconds(m.header.stamp)))
    try:
        assert spin_until(executors, lambda: not sim.holding and bool(clocks))
        first = clocks[0]
        assert first > 0.0
        # nobody commands: the time stays, and the poses of that time come again and again
        assert spin_until(executors, lambda: all(s.count(first) >= 3 for s in stamps.values()))
        assert set(clocks) == {first}
        assert spin_until(executors, lambda: len(set(clocks)) >= 2, between=lambda: rig.command((0.1, 0.0, 0.0)))
        # commanded: waiting again once the commands in flight are used, the clock is said again, the poses not
        assert spin_until(executors, lambda: len(clocks) >= 5 and len(set(clocks[-5:])) == 1)
        last = clocks[-1]
        assert last > first
        assert all(s.count(last) == 1 for s in stamps.values()), {a: s.count(last) for a, s in stamps.items()}
    finally:
        rig.close()


@pytest.mark.parametrize("convention", ["namespaced", "prefixed"])
def test_controller_takes_poses_from_tf_and_refuses_bad_transforms_naming_the_robot(ctx: Context,
                                                                                     convention: str) -> None:
    """pose_source tf: each robot's map -> odom -> base_link in either convention gives its pose; a broken TF of one
    robot (undecodable bytes, a second parent, a non-normalised quaternion) is dropped with a warning naming it,
    and the others are commanded all the same."""
    from tf2_msgs.msg import TFMessage

    from coverage_controller.interface.tf import TF_QOS, TfNaming, tf_cdr

    node, ex = ros_support.make_controller(ctx, pose_source="tf", tf_convention=convention, world_frame="map",
                                           global_frame="map")
    naming = TfNaming(convention)
    robots = Node("tf_robots", context=ctx)
    topics = sorted({naming.topic(a, static=False) for a in AGENTS})
    pubs = {t: robots.create_publisher(TFMessage, f"/{t}", TF_QOS) for t in topics}
    rex = SingleThreadedExecutor(context=ctx)
    rex.add_node(robots)
    assert spin_until([ex, rex], lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))

    def publish() -> None:
        now = node.get_clock().now().nanoseconds * 1e-9
        for i, a in enumerate(AGENTS):
            _g, odom, base = naming.frames(a)
            edges = [("map", odom, (1.0, -0.5, 0.0), now + 0.2), ("map", odom, (1.0, -0.5, 0.0), now - 1.0),
                     (odom, base, (START[i, 0] - 1.0, START[i, 1] + 0.5, 0.0), now)]
            pubs[naming.topic(a, static=False)].publish(tf_cdr(edges))
        bad = naming.topic("agent_1", static=False)
        pubs[bad].publish(b"\x00\x01\x00\x00\xff\xff\xff\x7f")              # not a TFMessage
        _g, odom1, base1 = naming.frames("agent_1")
        pubs[bad].publish(tf_cdr([("elsewhere", odom1, (0.0, 0.0, 0.0), now)]))   # a second parent of odom

    def stepped() -> bool:
        if not (node.steps > 3 and all(np.isfinite(node.tracker.stamp))):
            publish()
            return False
        return True

    assert spin_until([ex, rex], stepped, limit_s=30.0)
    np.testing.assert_allclose(node.tracker.positions, START, atol=1e-9)     # map -> odom -> base_link composed
    # the undecodable message is agent_1's on its own topic, no robot's on the team's one; the second parent agent_1's
    undecodable = "TF of agent_1" if convention == "namespaced" else "TF of no agent"
    assert node.drops["TF of agent_1"] >= 1 and node.drops[undecodable] >= 1, dict(node.drops)
    assert not [k for k in node.drops if k.startswith(("TF of agent_0", "TF of agent_2"))], dict(node.drops)
    assert node.counts["dropped_messages"] >= 2
    robots.destroy_node()
    node.destroy_node()
