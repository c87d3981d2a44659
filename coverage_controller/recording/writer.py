"""A headless run written to the bag a live run records, one control step at a time.

Every message is built by :mod:`coverage_controller.interface` exactly as
the live nodes build it, serialised with rclpy and written raw, on the
topics a live bag has (``/sim/ground_truth`` included).  Header stamps and
``/clock`` carry simulated time, as in a live run; the log times are the
wall clock at the start of the run plus the simulated time, so tools show
the bag at the date it was made (not 1970-01-01) and the steps keep their
spacing.  Messages of one step are in the order clock, ground truth,
odometry, detections, commands, status, diagnostics
(:data:`~coverage_controller.interface.names.KIND_ORDER`).
"""

from __future__ import annotations

import json
import time
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.serialization import serialize_message

from ..bag import BagWriter, qos_profile
from ..core.config import ScenarioConfig
from ..core.loop import LoopStep
from ..core.robot_model import RobotModel, saturate
from ..interface.detection import report_to_detection
from ..interface.frames import base_link, clock_message, time_message
from ..interface.map_io import map_to_occupancy_grid, scenario_world
from ..interface.map_source import MAP_TOPIC
from ..interface.names import (
    CLOCK_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    GROUND_TRUTH_TOPIC,
    MSGTYPES,
    PARAMETERS_PREFIX,
    RUN_METADATA,
    SCENARIO_ATTACHMENT,
    STATUS_TOPIC,
    agent_topic,
)
from ..interface.pose import odometry_message, pose_array_message
from ..interface.status import diagnostics_message, status_message
from ..interface.twist import velocity_to_twist
from .parameters import headless_controller_parameters, json_values

__all__ = ["HeadlessBagWriter"]


def _seconds_to_ns(t: float) -> int:
    return int(round(max(t, 0.0) * 1e9))


class HeadlessBagWriter:
    """Write a headless run to a bag, one control step at a time (:meth:`write_step`).

    Every message is built by :mod:`coverage_controller.interface` exactly as
    the live nodes build it, serialised with
    ``rclpy.serialization.serialize_message`` and written raw, its header
    stamped with the simulated time of its step and logged at
    ``start_time_ns`` plus that time.

    Parameters
    ----------
    bag_dir : pathlib.Path
        The bag directory to create.
    scenario : ScenarioConfig
    scenario_text : str
        The scenario YAML (stored as the attachment ``scenario.yaml``).
    compression : {None, "zstd", "lz4"}
    metadata : mapping, optional
        Extra entries for the ``coverage_run`` record.
    start_time_ns : int, optional
        Log time of simulated time 0, nanoseconds since the epoch (default:
        the wall clock now).  Recorded as ``start_time_ns`` in the
        ``coverage_run`` record.

    Raises
    ------
    BagError
        The directory exists and is not empty, or cannot be written.
    """

    def __init__(self, bag_dir: Path, *, scenario: ScenarioConfig, scenario_text: str,
                 compression: str | None = None, metadata: Mapping[str, str] | None = None,
                 start_time_ns: int | None = None) -> None:
        self.scenario = scenario
        #: log time (ns since the epoch) of simulated time 0
        self.start_ns = time.time_ns() if start_time_ns is None else int(start_time_ns)
        self.agents = [a.strip("/") for a in scenario.agents.names]
        self.frame = "world"
        self._max_speed = scenario.agents.max_speed
        self._applied = np.zeros((len(self.agents), 2))
        self._robot = RobotModel()
        self.steps = 0
        # No timed flush: nothing runs concurrently and a crash loses the run anyway.
        self.bag = BagWriter(bag_dir, compression=compression, flush_interval_s=None).open()
        try:
            self.bag.add_topic(CLOCK_TOPIC, MSGTYPES["clock"])
            self.bag.add_topic(GROUND_TRUTH_TOPIC, MSGTYPES["ground_truth"])
            for ns in self.agents:
                for kind in ("odom", "detection", "cmd_vel"):
                    self.bag.add_topic(agent_topic(ns, kind), MSGTYPES[kind])
            self.bag.add_topic(STATUS_TOPIC, MSGTYPES["status"])
            self.bag.add_topic(DIAGNOSTICS_TOPIC, MSGTYPES["diagnostics"])
            world = scenario_world(scenario)
            if world is not None:      # the walls, as the live controller re-publishes them (docs/maps.md)
                self.bag.add_topic("/" + MAP_TOPIC, "nav_msgs/msg/OccupancyGrid",
                                   qos=qos_profile(reliability="reliable", durability="transient_local"))
            self.bag.attach(SCENARIO_ATTACHMENT, scenario_text.encode("utf-8"), "application/yaml")
            self.bag.write_metadata(RUN_METADATA, {"mode": "headless", "scenario": scenario.name,
                                                   "agents": json.dumps(self.agents),
                                                   "time": "simulated (header stamps); log time = start_time_ns + "
                                                           "simulated time",
                                                   "start_time_ns": str(self.start_ns),
                                                   **dict(metadata or {})})
            self.bag.write_metadata(PARAMETERS_PREFIX + CONTROLLER_NODE,
                                    json_values(headless_controller_parameters(scenario)))
            if world is not None:
                self._write("/" + MAP_TOPIC, self.start_ns, map_to_occupancy_grid(
                    world, stamp=time_message(0.0), frame_id=self.frame))
        except BaseException:
            self.bag.close()
            raise

    def _write(self, topic: str, ts: int, msg: Any, data: bytes | None = None) -> None:
        """Write ``msg`` (``data``: its CDR bytes, already serialised)."""
        self.bag.write_raw(topic, ts, serialize_message(msg) if data is None else data)

    def write_step(self, step: LoopStep, *, positions: np.ndarray, truth: np.ndarray | None = None,
                   truth_yaws: np.ndarray | None = None) -> None:
        """Write one control step: clock, ground truth, odometry, detections, commands, status, diagnostics.

        Parameters
        ----------
        step : LoopStep
            The control loop's step (its reports are written as the detections it received).
        positions : (N, 2) float
            The positions the robots reported for this step; a row with NaN
            (a silent agent) writes no odometry.
        truth : (N, 2) float, optional
            The simulated world's true positions at the step, written to
            ``/sim/ground_truth`` as the simulator node publishes them (none
            written when not given).
        truth_yaws : (N,) float, optional
            Their headings (default 0).
        """
        ts = self.start_ns + _seconds_to_ns(step.t)
        stamp = time_message(step.t)
        self._write(CLOCK_TOPIC, ts, clock_message(step.t))
        if truth is not None:
            true_xy = np.asarray(truth, dtype=float).reshape(len(self.agents), 2)
            yaws = np.zeros(len(true_xy)) if truth_yaws is None else np.asarray(truth_yaws, dtype=float)
            self._write(GROUND_TRUTH_TOPIC, ts, pose_array_message(positions=true_xy, yaws=yaws, stamp=stamp,
                                                                    frame_id=self.frame))
        for i, ns in enumerate(self.agents):
            if not np.all(np.isfinite(positions[i])):
                continue
            vel = (self._applied[i, 0], self._applied[i, 1], 0.0)
            self._write(agent_topic(ns, "odom"), ts, odometry_message(
                position=positions[i], yaw=0.0, velocity=vel, stamp=stamp, frame_id=self.frame,
                child_frame_id=base_link(ns)))
        digests = np.zeros(len(self.agents), dtype=np.int64)
        for rep in step.reports:
            ns = self.agents[rep.agent]
            # serialised once: the digest must be that of the bytes in the bag (CDR padding is not always zeroed)
            det = report_to_detection(rep, agent=ns, stamp=stamp, frame_id=self.frame)
            data = serialize_message(det)
            self._write(agent_topic(ns, "detection"), ts, det, data)
            digests[rep.agent] = zlib.crc32(data)
        for i, ns in enumerate(self.agents):
            self._write(agent_topic(ns, "cmd_vel"), ts, velocity_to_twist(step.velocities[i], stamped=False))
        self.steps += 1
        diag = step.diagnostics
        if diag is None:
            return                     # a failed step: the commands (zero) went out, no status (as the node)
        # the consumed inputs are named by stamp, and a zero stamp means "none": the step at t = 0 names nothing
        # (its inputs are unambiguous anyway: everything published at t = 0)
        named = _seconds_to_ns(step.t) > 0
        self._write(STATUS_TOPIC, ts, status_message(
            diag, agents=self.agents, step=self.steps, stamp=stamp, frame_id=self.frame,
            pose_times=step.pose_times if named else None,
            detection_stamps_ns=step.detection_stamps_ns if named else None,
            detection_digests=np.where(step.detection_stamps_ns != 0, digests, 0) if named else None))
        self._write(DIAGNOSTICS_TOPIC, ts, diagnostics_message(
            name="coverage_controller", stamp=stamp, ok=bool(diag.qp_ok), message=diag.qp_status,
            values={"step": self.steps, "step_time_ms": diag.step_time_s * 1e3,
                    "qp_solve_time_ms": diag.qp_solve_time_s * 1e3, "stale_agents": len(step.state.stale),
                    "dropped": 0}))
        self._applied = saturate(self._robot.to_world(step.velocities, np.zeros(len(self.agents))), self._max_speed)

    def close(self) -> None:
        """Finish the bag (idempotent)."""
        self.bag.close()

    def __enter__(self) -> HeadlessBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
