"""A faulty or hostile peer on the graph's domain: the node that injects the faults of docs/faults.md.

``python -m coverage_controller.tools.peer_faults --ros-args -p kind:=teleop -p agent:=agent_0 ...`` joins
a running graph (``covctl run``, ``covctl campaign --peer-faults``) as another robot stack would, and from
simulated time ``start`` for ``duration`` seconds it

* ``second_odom``: publishes a second ``/<agent>/odom``, the true pose ``offset`` m off, stamped
  ``stamp_ahead`` s ahead of ``/clock``, at ``rate_hz`` (a second localisation node);
* ``clock_back``: publishes one ``/clock`` ``offset`` s behind the current time (negative when the
  time is less than that);
* ``teleop``: publishes ``/<agent>/cmd_vel`` at ``speed`` m/s towards the nearest other agent, at
  ``rate_hz`` (a teleop left running);
* ``detection_flood``: floods ``/<agent>/detection`` with detections of ``regions`` regions (40 kB at
  1,000), ``rate_hz`` a second;
* ``false_detection``: publishes ``/<agent>/detection`` claiming a target at (``target_x``,
  ``target_y``), far from the agent, at ``rate_hz``;
* ``small_flood``: floods ``/<agent>/detection`` with small valid detections at the agent's true
  position, ``rate_hz`` a second;
* ``phantom_detection``: publishes ``/<agent>/detection`` claiming the agent's whole footprint (at its true
  position) as target, stamped ``stamp_ahead`` s ahead of ``/clock``, at ``rate_hz``;
* ``fake_status``: publishes ``coverage/status`` and ``/diagnostics`` under the controller's name at
  ``rate_hz``, with the step counter of the controller's latest status plus one, a QP fallback and a
  step time of 9999 ms (what a run's metrics are computed from).

It reads ``/clock`` and ``/sim/ground_truth`` itself (it runs on the wall clock: the clocks it
publishes must not reach its own time source) and logs one line when it starts and when it stops,
with what it published.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from coverage_interfaces.msg import CoverageStatus, Detection
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, Twist
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from ..core.detected import SensorReport
from ..core.errors import ConfigError
from ..interface.detection import detection_cdr
from ..interface.frames import base_link, time_message
from ..interface.names import (
    CLOCK_TOPIC,
    CONTROLLER_NODE_NAME,
    DIAGNOSTICS_TOPIC,
    GROUND_TRUTH_TOPIC,
    ROBOT_QOS,
    STATUS,
    STATUS_QOS_DEPTH,
    TRUTH_QOS,
    agent_topic,
    diagnostic_name,
    qualify,
)
from ..interface.params import ParamSpec, declare
from ..interface.pose import odometry_cdr, pose_array_to_poses
from ..interface.runtime import spin_node
from ..interface.status import diagnostics_message
from ..interface.twist import twist_cdr

__all__ = ["KINDS", "NODE_PARAMETERS", "PeerFaultNode", "main"]

#: the fault kinds an injector node publishes (``kill_restart`` is the orchestrator's: it has no node)
KINDS = ("second_odom", "clock_back", "teleop", "detection_flood", "false_detection", "small_flood",
         "phantom_detection", "fake_status")

NODE_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("kind", str, "teleop", f"one of {', '.join(KINDS)}", read_only=True),
    ParamSpec("agent", str, "agent_0", "the agent namespace the fault is about", read_only=True),
    ParamSpec("agents", list, ["agent_0"], "every agent namespace, in the ground truth's order", read_only=True),
    ParamSpec("start", float, 5.0, "simulated time (s) the fault starts", read_only=True),
    ParamSpec("duration", float, 10.0, "seconds (simulated) it lasts", read_only=True),
    ParamSpec("rate_hz", float, 50.0, "messages a second (wall)", read_only=True),
    ParamSpec("offset", float, 5.0, "second_odom: metres off the true pose; clock_back: seconds back",
              read_only=True),
    ParamSpec("stamp_ahead", float, 0.09, "second_odom, phantom_detection: seconds the stamp is ahead of /clock",
              read_only=True),
    ParamSpec("speed", float, 0.5, "teleop: m/s", read_only=True),
    ParamSpec("regions", int, 1000, "detection_flood: regions per detection", read_only=True),
    ParamSpec("target_x", float, 5.0, "false_detection: x of the claimed target's centre (m)", read_only=True),
    ParamSpec("target_y", float, 8.5, "false_detection: y of the claimed target's centre (m)", read_only=True),
    ParamSpec("radius", float, 1.0, "phantom_detection: radius (m) of the footprint claimed (the sensor's)",
              read_only=True),
    ParamSpec("world_frame", str, "world", "frame of poses and detections", read_only=True),
)

#: a flood publishes this many messages a timer tick at most (the timer runs every millisecond)
_BURST = 50


class PeerFaultNode(Node):
    """Injects one fault into a running coverage graph (see the module docstring).

    Attributes
    ----------
    published : int
        Messages published so far.
    """

    def __init__(self, node_name: str = "peer_fault", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = declare(self, NODE_PARAMETERS)
        if v["kind"] not in KINDS:
            raise ConfigError("kind", f"must be one of {', '.join(KINDS)}, got {v['kind']!r}")
        for key in ("rate_hz", "duration"):
            if not (math.isfinite(v[key]) and v[key] > 0):
                raise ConfigError(key, f"must be a positive finite number, got {v[key]!r}")
        self.kind: str = v["kind"]
        self.agent: str = v["agent"].strip("/")
        self.agents = [a.strip("/") for a in v["agents"]]
        if self.agent not in self.agents:
            raise ConfigError("agent", f"{self.agent!r} is not one of the agents {self.agents}")
        self.index = self.agents.index(self.agent)
        self.v = v
        self.frame: str = v["world_frame"]
        self.t = 0.0                               # the latest /clock (s)
        self.truth: np.ndarray | None = None       # (N, 3) true poses
        self.published = 0
        self._started_wall = math.nan
        self._done = False
        self._direction: np.ndarray | None = None
        self.create_subscription(ClockMsg, CLOCK_TOPIC, self._on_clock, STATUS_QOS_DEPTH)
        self.create_subscription(PoseArray, GROUND_TRUTH_TOPIC, self._on_truth, TRUTH_QOS)
        topic = {"second_odom": "odom", "teleop": "cmd_vel"}.get(self.kind, "detection")
        kind_type = {"second_odom": Odometry, "teleop": Twist, "clock_back": ClockMsg}.get(self.kind, Detection)
        if self.kind == "fake_status":
            self.pub = self.create_publisher(CoverageStatus, STATUS, STATUS_QOS_DEPTH)
            self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS_DEPTH)
            self._diag_name = diagnostic_name(qualify(CONTROLLER_NODE_NAME, self.get_namespace()))
            self._step = 0                         # the controller's latest step counter
            self.create_subscription(CoverageStatus, STATUS, self._on_status, STATUS_QOS_DEPTH)
        else:
            self.pub = self.create_publisher(kind_type, CLOCK_TOPIC if self.kind == "clock_back"
                                             else agent_topic(self.agent, topic), ROBOT_QOS)
        flood = self.kind in ("detection_flood", "small_flood")
        self._per_tick = 1 if not flood else max(1, min(_BURST, int(round(v["rate_hz"] * 1e-3))))
        period = 1e-3 if flood else 1.0 / v["rate_hz"]
        self._flood_bytes = self._flood_message() if self.kind == "detection_flood" else b""
        self.create_timer(period, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"{self.kind} on {self.agent} from t = {v['start']:g} s for {v['duration']:g} s")

    # ------------------------------------------------------------------ inputs

    def _on_clock(self, msg: Any) -> None:
        self.t = max(self.t, msg.clock.sec + msg.clock.nanosec * 1e-9)

    def _on_status(self, msg: Any) -> None:
        if msg.qp_status != "fallback:fake":
            self._step = max(self._step, int(msg.step))

    def _on_truth(self, msg: Any) -> None:
        poses, _ = pose_array_to_poses(msg)
        if poses is not None and len(poses) == len(self.agents):
            self.truth = poses

    # ------------------------------------------------------------------ the fault

    def _flood_message(self) -> bytes:
        """A detection of ``regions`` triangles around the agent's start (its bytes: about 40 B a region)."""
        k = int(self.v["regions"])
        rings = tuple(np.array([[0.0, 0.0], [0.01, 0.0], [0.0, 0.01]]) + 0.001 * j for j in range(k))
        rep = SensorReport(agent=self.index, origin=(0.0, 0.0), radius=1.0, detected=True, polygons=rings)
        return detection_cdr(rep, agent=self.agent, stamp=time_message(0.0), frame_id=self.frame)

    def _tick(self) -> None:
        v = self.v
        if self._done or self.t < v["start"]:
            return
        if math.isnan(self._started_wall):
            self._started_wall = time.monotonic()
            self.get_logger().info(f"{self.kind} on {self.agent}: starting at t = {self.t:.2f} s")
        if self.t >= v["start"] + v["duration"] or (self.kind == "clock_back" and self.published):
            self._done = True
            wall = time.monotonic() - self._started_wall
            self.get_logger().info(f"{self.kind} on {self.agent}: stopped at t = {self.t:.2f} s after "
                                   f"{self.published} messages ({self.published / max(wall, 1e-9):.0f} a second)")
            return
        for _ in range(self._per_tick):
            data = self._message()
            if data is None:
                return
            self.pub.publish(data)
            self.published += 1

    def _message(self) -> Any:
        v, kind = self.v, self.kind
        if kind == "clock_back":
            msg = ClockMsg()
            back = self.t - float(v["offset"])
            msg.clock.sec = math.floor(back)
            msg.clock.nanosec = int(round((back - math.floor(back)) * 1e9)) % 1_000_000_000
            return msg
        if kind == "detection_flood":
            return self._flood_bytes
        if kind == "fake_status":
            stamp = time_message(self.t)
            msg = CoverageStatus(step=self._step + 1, qp_status="fallback:fake", agents=self.agents)
            msg.header.stamp = stamp
            self.diag_pub.publish(diagnostics_message(
                name=self._diag_name, stamp=stamp, ok=False, message="fallback:fake",
                values={"step": self._step + 1, "step_time_ms": 9999.0, "odom_to_cmd_latency_ms": 9999.0}))
            return msg
        if self.truth is None:
            return None
        p = self.truth[self.index]
        if kind == "second_odom":
            return odometry_cdr(position=(p[0] + float(v["offset"]), p[1]), yaw=p[2], velocity=(0.0, 0.0, 0.0),
                                stamp=time_message(self.t + float(v["stamp_ahead"])), frame_id=self.frame,
                                child_frame_id=base_link(self.agent))
        if kind == "teleop":
            if self._direction is None:
                others = np.delete(self.truth[:, :2], self.index, axis=0)
                near = others[int(np.argmin(np.linalg.norm(others - p[:2], axis=1)))]
                d = near - p[:2]
                self._direction = d / max(float(np.linalg.norm(d)), 1e-9)
                self.get_logger().info(f"teleop: {self.agent} driven at {v['speed']:g} m/s towards ({near[0]:.2f}, "
                                       f"{near[1]:.2f})")
            # in the robot's body frame (holonomic: the world frame turned by its heading)
            c, s = math.cos(-p[2]), math.sin(-p[2])
            dx, dy = float(self._direction[0]) * v["speed"], float(self._direction[1]) * v["speed"]
            return twist_cdr((c * dx - s * dy, s * dx + c * dy, 0.0), stamped=False, stamp=time_message(self.t),
                             frame_id=base_link(self.agent))
        stamp = time_message(self.t)
        if kind == "false_detection":
            x, y = float(v["target_x"]), float(v["target_y"])
            ring = np.array([[x - 0.5, y - 0.5], [x + 0.5, y - 0.5], [x + 0.5, y + 0.5], [x - 0.5, y + 0.5]])
            rep = SensorReport(agent=self.index, origin=(x, y), radius=1.0, detected=True, polygons=(ring,))
        elif kind == "phantom_detection":                 # the whole footprint claimed, where the agent is
            x, y = float(p[0]), float(p[1])
            r = float(v["radius"])
            ring = np.column_stack([x + r * np.cos(np.linspace(0, 2 * np.pi, 24, endpoint=False)),
                                    y + r * np.sin(np.linspace(0, 2 * np.pi, 24, endpoint=False))])
            rep = SensorReport(agent=self.index, origin=(x, y), radius=r, detected=True, polygons=(ring,))
            stamp = time_message(self.t + float(v["stamp_ahead"]))
        else:                                             # small_flood: a valid "nothing here" at the agent
            rep = SensorReport(agent=self.index, origin=(float(p[0]), float(p[1])), radius=1.0, detected=False)
        return detection_cdr(rep, agent=self.agent, stamp=stamp, frame_id=self.frame)


def main(args: Sequence[str] | None = None) -> int:
    """Console entry: inject the fault until SIGINT/SIGTERM; exit 0 (2 on a bad parameter)."""
    return spin_node(PeerFaultNode, prog="peer_faults", args=args)


if __name__ == "__main__":
    sys.exit(main())
