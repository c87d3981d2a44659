"""Velocity commands: ``geometry_msgs/Twist`` and ``TwistStamped`` (Jazzy's diff_drive_controller takes the latter).

A velocity is the body-frame ``(vx, vy, wz)`` of
:meth:`coverage_controller.core.robot_model.RobotModel.to_body`; a velocity
with a non-finite component goes out as the zero twist (a stop).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist, TwistStamped, Vector3

from . import _cdr
from .frames import Reason, header, header_stamp_ns, nanoseconds_of

__all__ = ["twist_cdr", "twist_to_velocity", "velocity_from_cdr", "velocity_to_twist"]

_TWIST = struct.Struct("<6d")


def velocity_from_cdr(data: bytes, *, stamped: bool) -> tuple[np.ndarray | None, int | None, Reason]:
    """:func:`twist_to_velocity` of the bytes of a Twist (or TwistStamped): ``(velocity, stamp_ns, reason)``
    (stamp None unstamped)."""
    try:
        body = _cdr.body(data)
        stamp_ns, off = None, 0
        if stamped:
            sec, nanosec, _, off = _cdr.header_fields(body)
            stamp_ns = nanoseconds_of(sec, nanosec)
        vx, vy, _vz, _wx, _wy, wz = _TWIST.unpack_from(body, (off + 7) & ~7)
        vel, why = _velocity(vx, vy, wz)
    except _cdr.FAST_ERRORS:
        msg, why = _cdr.decoder(TwistStamped if stamped else Twist)(data)
        if msg is None:
            return None, None, why
        vel, why = twist_to_velocity(msg)
        stamp_ns = header_stamp_ns(msg)
    return vel, (stamp_ns if vel is not None else None), why


def velocity_to_twist(velocity: Sequence[float], *, stamped: bool, stamp: Time | None = None,
                      frame_id: str = "") -> Twist | TwistStamped:
    """``Twist`` (or ``TwistStamped``, which Jazzy's diff_drive_controller requires) of ``(vx, vy, wz)``.

    A velocity with a non-finite component becomes the zero twist (a stop): no message of this function
    is ever non-finite.
    """
    vx, vy, wz = _command(velocity)
    tw = Twist(linear=Vector3(x=vx, y=vy, z=0.0), angular=Vector3(x=0.0, y=0.0, z=wz))
    if not stamped:
        return tw
    return TwistStamped(header=header(stamp if stamp is not None else Time(), frame_id), twist=tw)


def _command(velocity: Sequence[float]) -> tuple[float, float, float]:
    """``(vx, vy, wz)`` to send: the zero twist (a stop) for a velocity with a non-finite component."""
    vx, vy, wz = (float(v) for v in velocity[:3])
    if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(wz)):
        return 0.0, 0.0, 0.0
    return vx, vy, wz


def twist_cdr(velocity: Sequence[float], *, stamped: bool, stamp: Time | None = None, frame_id: str = "") -> bytes:
    """The CDR bytes of :func:`velocity_to_twist`'s message (the same zero twist for a non-finite velocity)."""
    vx, vy, wz = _command(velocity)
    six = _TWIST.pack(vx, vy, 0.0, 0.0, 0.0, wz)
    if not stamped:
        return _cdr.ENCAPSULATION + six
    out = _cdr.begin(stamp if stamp is not None else Time(), frame_id)
    _cdr.align(out, 8)
    return bytes(out) + six


def twist_to_velocity(msg: Twist | TwistStamped) -> tuple[np.ndarray | None, Reason]:
    """``(vx, vy, wz)`` of a Twist or TwistStamped, or ``(None, reason)`` when not finite."""
    tw = msg.twist if hasattr(msg, "header") else msg       # rclpy's or rosbags' (RawDecoder) TwistStamped
    return _velocity(tw.linear.x, tw.linear.y, tw.angular.z)


def _velocity(vx: float, vy: float, wz: float) -> tuple[np.ndarray | None, Reason]:
    if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(wz)):
        return None, "velocity is not finite"
    return np.array((vx, vy, wz), dtype=float), None
