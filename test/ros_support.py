"""Helpers shared by the in-process node tests (test_nodes, test_safety_nodes, test_peer_nodes,
test_parameter_guard): local discovery, a domain id per context, bounded spinning, the controller under
test and fake robots around it.  The ``ctx`` fixture is in conftest.py."""

from __future__ import annotations

import itertools
import math
import os
import time
from collections.abc import Callable, Sequence

import numpy as np
from coverage_interfaces.msg import CoverageStatus, Detection
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from coverage_controller.interface.dds import graph_env
from coverage_controller.interface.frames import base_link, time_message
from coverage_controller.interface.names import COMMAND_QOS
from coverage_controller.interface.pose import odometry_message
from coverage_controller.interface.twist import twist_to_velocity
from coverage_controller.nodes.controller_node import ControllerNode

#: the three agents of the node tests, and where they start (in paper_two_areas' workspace)
AGENTS = ["agent_0", "agent_1", "agent_2"]
START = np.array([[3.0, 4.5], [5.0, 4.5], [7.0, 5.5]])
# one sequence for the whole pytest process, so that no two contexts of it share a domain; apart from other
# pytest processes on the machine by the pid
_DOMAINS = itertools.count(os.getpid() % 50 * 4)


def use_local_discovery() -> None:
    """Localhost discovery and the fast-announcement profile for the nodes of this process."""
    for key, value in graph_env(0).items():
        if key.startswith(("ROS_AUTOMATIC", "RMW_", "FASTRTPS_", "FASTDDS_")):
            os.environ[key] = value


def next_domain() -> int:
    """A ROS domain id (1-200) no other context of this process has had lately."""
    return next(_DOMAINS) % 200 + 1


def spin_until(executors: list[SingleThreadedExecutor], cond: Callable[[], bool], *, limit_s: float = 20.0,
               between: Callable[[], None] | None = None) -> bool:
    """Spin every executor until ``cond()`` holds (True) or ``limit_s`` passes (False)."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if between is not None:
            between()
        for ex in executors:
            ex.spin_once(timeout_sec=0.005)
        if cond():
            return True
    return False


def controller(context: Context, **overrides: object) -> ControllerNode:
    """The controller of paper_two_areas for :data:`AGENTS`, without markers and density, with ``overrides``."""
    params = {"scenario": "paper_two_areas", "agents": AGENTS, "publish_markers": False, "publish_density": False,
              **overrides}
    return ControllerNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def make_controller(context: Context, **overrides: object) -> tuple[ControllerNode, SingleThreadedExecutor]:
    """:func:`controller` on an executor of its own."""
    node = controller(context, **overrides)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    return node, ex


class FakeRobots:
    """Robots on an executor of their own: odometry and detection writers, cmd_vel readers (Twist, or
    TwistStamped when ``stamped``) that keep every command, the controller's status, and /clock when
    ``clock``.  They stand at :attr:`positions` whatever they are commanded."""

    def __init__(self, context: Context, *, agents: Sequence[str] = AGENTS, name: str = "fake_agents",
                 stamped: bool = False, clock: bool = False) -> None:
        self.node = Node(name, context=context)
        self.agents = list(agents)
        self.odom = {a: self.node.create_publisher(Odometry, f"/{a}/odom", COMMAND_QOS) for a in self.agents}
        self.det = {a: self.node.create_publisher(Detection, f"/{a}/detection", COMMAND_QOS) for a in self.agents}
        self.cmds: dict[str, list[np.ndarray]] = {a: [] for a in self.agents}
        self.cmd = np.zeros((len(self.agents), 2))          # each agent's latest command (vx, vy)
        self.status: list[CoverageStatus] = []
        kind = TwistStamped if stamped else Twist
        self.cmd_subs = [self.node.create_subscription(kind, f"/{a}/cmd_vel", self._store(i), COMMAND_QOS)
                         for i, a in enumerate(self.agents)]
        self.node.create_subscription(CoverageStatus, "/coverage/status", self.status.append, 10)
        self.clock_pub = self.node.create_publisher(Clock, "/clock", 10) if clock else None
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.positions = START[: len(self.agents)].copy()
        self._last_tick = -math.inf

    def _store(self, i: int) -> Callable[[Twist | TwistStamped], None]:
        def store(msg: Twist | TwistStamped) -> None:
            vel = twist_to_velocity(msg)[0]
            self.cmds[self.agents[i]].append(vel)
            self.cmd[i] = vel[:2]
        return store

    def publish(self, positions: np.ndarray | None = None, *, only: Sequence[str] | None = None,
                stamp: float = 0.0, yaw: float = 0.0) -> None:
        """Odometry of every agent (or of ``only``) at ``positions`` (default :attr:`positions`), stamped ``stamp``."""
        at = self.positions if positions is None else positions
        for a, p in zip(self.agents, at):
            if only is None or a in only:
                self.odom[a].publish(odometry_message(position=p, yaw=yaw, velocity=(0.0, 0.0, 0.0),
                                                      stamp=time_message(stamp), frame_id="world",
                                                      child_frame_id=base_link(a)))

    def due(self, period_s: float = 0.025) -> bool:
        """Whether ``period_s`` (wall) has passed since the last True: a loop spinning one callback per turn
        publishes at 40 Hz at most and never overflows the controller's keep-last queues."""
        now = time.monotonic()
        if now - self._last_tick < period_s:
            return False
        self._last_tick = now
        return True

    def matched(self) -> bool:
        return (all(p.get_subscription_count() > 0 for p in self.odom.values())
                and all(p.get_subscription_count() > 0 for p in self.det.values())
                and all(s.get_publisher_count() > 0 for s in self.cmd_subs))

    def destroy(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
