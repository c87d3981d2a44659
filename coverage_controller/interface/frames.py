"""Time stamps, frames and orientations of the messages (REP-103/105), shared by every codec.

Poses are in a fixed world frame (``world`` by default, ``map`` where a
localisation stack provides one); an agent's body frame is
``<ns>/base_link``.  Holonomic agents keep yaw 0, so their body frame is
parallel to the world frame.  A zero stamp means "unstamped": the caller
decides what it means (:mod:`coverage_controller.core.loop`'s stamp policy).
"""

from __future__ import annotations

import math
from typing import Any

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Quaternion
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

__all__ = [
    "COORDINATE_LIMIT", "Reason", "base_link", "clock_message", "clock_ns", "header", "header_stamp_ns",
    "message_stamp", "nanoseconds_of", "seconds_of", "stamp_to_seconds", "time_message", "yaw_from_quaternion",
    "yaw_of", "yaw_to_quaternion",
]

#: a parser's refusal: a one-line reason, or None when the value is good
Reason = str | None

#: |coordinate| (m) above which a pose or a detection point is refused as implausible: finite, but large
#: enough to overflow the squares and rasters downstream (no workspace of a robot team is 1000 km wide)
COORDINATE_LIMIT = 1e6


def time_message(seconds: float) -> Time:
    """``builtin_interfaces/Time`` of a time in seconds (>= 0)."""
    ns = int(round(max(seconds, 0.0) * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_to_seconds(stamp: Time) -> float:
    """Seconds of a ``builtin_interfaces/Time``."""
    return seconds_of(stamp.sec, stamp.nanosec)


def seconds_of(sec: int, nanosec: int) -> float:
    """Seconds of a ``(sec, nanosec)`` stamp, as every reader of the project computes them."""
    return float(sec) + 1e-9 * float(nanosec)


def nanoseconds_of(sec: int, nanosec: int) -> int:
    """Integer nanoseconds of a ``(sec, nanosec)`` stamp."""
    return int(sec) * 1_000_000_000 + int(nanosec)


def message_stamp(msg: Any) -> float | None:
    """``header.stamp`` of a stamped message in seconds; None for an unstamped (zero) stamp.

    A zero stamp is what a driver that never sets the stamp sends (and what
    diff_drive_controller replaces by the receipt time); the caller decides what it means.
    """
    stamp = msg.header.stamp
    if stamp.sec == 0 and stamp.nanosec == 0:
        return None
    return stamp_to_seconds(stamp)


def header_stamp_ns(msg: Any) -> int | None:
    """``header.stamp`` of a stamped message in integer nanoseconds, or None for a message without a header."""
    hdr = getattr(msg, "header", None)
    if hdr is None:
        return None
    return nanoseconds_of(hdr.stamp.sec, hdr.stamp.nanosec)


def clock_message(seconds: float) -> Clock:
    """``rosgraph_msgs/Clock`` for simulated time ``seconds``."""
    return Clock(clock=time_message(seconds))


def clock_ns(msg: Clock) -> int:
    """The time of a ``rosgraph_msgs/Clock`` in integer nanoseconds."""
    return int(msg.clock.sec) * 1_000_000_000 + int(msg.clock.nanosec)


def base_link(namespace: str) -> str:
    """The body frame of an agent: ``<ns>/base_link`` (no leading slash)."""
    return f"{namespace.strip('/')}/base_link"


def header(stamp: Time, frame_id: str) -> Header:
    """A ``std_msgs/Header``."""
    return Header(stamp=stamp, frame_id=frame_id)


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """Unit quaternion of a rotation by ``yaw`` about z."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def yaw_from_quaternion(q: Quaternion) -> tuple[float | None, Reason]:
    """Yaw (rad) of a quaternion, normalised first; ``(None, reason)`` for a zero or non-finite one."""
    return yaw_of(q.x, q.y, q.z, q.w)


def yaw_of(x: float, y: float, z: float, w: float) -> tuple[float | None, Reason]:
    """Yaw (rad) of the quaternion ``(x, y, z, w)`` (see :func:`yaw_from_quaternion`)."""
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(norm):
        return None, "orientation is not finite"
    if norm < 1e-9:
        return None, "orientation is a zero quaternion"
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)), None
