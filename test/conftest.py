"""Fixtures of the in-process node tests (helpers in ros_support.py)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import rclpy
from rclpy.context import Context
from ros_support import next_domain, use_local_discovery

# every context of this process discovers on localhost with the fast-announcement profile (set before any
# rclpy.init, as collection imports the test modules first)
use_local_discovery()


@pytest.fixture
def ctx() -> Iterator[Context]:
    """A private rclpy context on a domain of its own, shut down after the test."""
    context = Context()
    rclpy.init(context=context, domain_id=next_domain())
    yield context
    rclpy.try_shutdown(context=context)
