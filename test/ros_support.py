"""Helpers shared by the in-process node tests (test_nodes.py, test_safety_nodes.py)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

from rclpy.executors import SingleThreadedExecutor

from coverage_controller.interface.dds import graph_env


def use_local_discovery() -> None:
    """Localhost discovery and the fast-announcement profile for the nodes of this process."""
    for key, value in graph_env(0).items():
        if key.startswith(("ROS_AUTOMATIC", "RMW_", "FASTRTPS_", "FASTDDS_")):
            os.environ[key] = value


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
