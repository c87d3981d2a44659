"""Poses: ``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped`` and the ground truth's ``PoseArray``.

Parsers return ``(x, y, yaw)`` and ``None``, or ``None`` and a one-line
reason (a pose in another frame, not finite, beyond :data:`.frames.COORDINATE_LIMIT`,
a zero quaternion), so a node can count and log a dropped message and carry on.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, Vector3
from nav_msgs.msg import Odometry

from . import _cdr
from .frames import (
    COORDINATE_LIMIT,
    Reason,
    header,
    message_stamp,
    seconds_of,
    yaw_of,
    yaw_to_quaternion,
)

__all__ = ["MAX_POSE_BYTES", "odometry_cdr", "odometry_message", "odometry_to_pose", "pose_array_cdr",
           "pose_array_message", "pose_array_to_poses", "pose_from_cdr", "pose_stamped_to_pose"]

#: a pose message larger than this is refused unread (an Odometry is about 750 bytes with its frame names)
MAX_POSE_BYTES = 65536

_POSE7 = struct.Struct("<7d")
_ODOM_TAIL = struct.Struct("<7d36d6d36d")


def pose_from_cdr(data: bytes, *, msg_type: type, expected_frame: str | None = None
                  ) -> tuple[np.ndarray | None, float | None, Reason]:
    """``(x, y, yaw)``, the stamp (:func:`message_stamp`: seconds, None when zero) and ``None``, or
    ``(None, None, reason)``, of the bytes of a ``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped``
    (``msg_type``); bytes larger than :data:`MAX_POSE_BYTES` are refused unread."""
    if len(data) > MAX_POSE_BYTES:
        return None, None, f"{len(data)} bytes (at most {MAX_POSE_BYTES})"
    try:
        body = _cdr.body(data)
        sec, nanosec, frame_id, off = _cdr.header_fields(body)
        stamp = None if sec == 0 and nanosec == 0 else seconds_of(sec, nanosec)
        if msg_type is Odometry:
            _, off = _cdr.string(body, off)                                        # child_frame_id
        off = (off + 7) & ~7
        # the whole message must be there, though only its pose is read: pose (7), then for an Odometry the
        # pose covariance (36), twist (6) and twist covariance (36) doubles
        if len(body) < off + 8 * (85 if msg_type is Odometry else 7):
            raise _cdr.Odd("short")
        x, y, _z, qx, qy, qz, qw = _POSE7.unpack_from(body, off)
        pose, why = _xyyaw(frame_id, expected_frame, x, y, qx, qy, qz, qw)
    except _cdr.FAST_ERRORS:
        msg, why = _cdr.decoder(msg_type)(data)
        if msg is None:
            return None, None, why
        stamp = message_stamp(msg)
        pose, why = (odometry_to_pose if msg_type is Odometry else pose_stamped_to_pose)(
            msg, expected_frame=expected_frame)
    if pose is None:
        return None, None, why
    return pose, stamp, None


def _pose_to_xyyaw(pose: Pose, frame_id: str, expected_frame: str | None) -> tuple[np.ndarray | None, Reason]:
    p, q = pose.position, pose.orientation
    return _xyyaw(frame_id, expected_frame, p.x, p.y, q.x, q.y, q.z, q.w)


def _xyyaw(frame_id: str, expected_frame: str | None, x: float, y: float, qx: float, qy: float, qz: float,
           qw: float) -> tuple[np.ndarray | None, Reason]:
    if expected_frame is not None and frame_id != expected_frame:
        return None, f"frame_id {frame_id!r} is not the world frame {expected_frame!r}"
    if not (math.isfinite(x) and math.isfinite(y)):
        return None, "position is not finite"
    if abs(x) > COORDINATE_LIMIT or abs(y) > COORDINATE_LIMIT:
        return None, f"position ({x:.3g}, {y:.3g}) is beyond {COORDINATE_LIMIT:g} m"
    yaw, why = yaw_of(qx, qy, qz, qw)
    if yaw is None:
        return None, why
    return np.array([x, y, yaw], dtype=float), None


def odometry_to_pose(msg: Odometry, *, expected_frame: str | None = None) -> tuple[np.ndarray | None, Reason]:
    """``(x, y, yaw)`` of an odometry message, or ``(None, reason)``.

    Parameters
    ----------
    msg : nav_msgs/Odometry
    expected_frame : str, optional
        The world frame the pose must be given in (``header.frame_id``); None accepts any.
    """
    return _pose_to_xyyaw(msg.pose.pose, msg.header.frame_id, expected_frame)


def pose_stamped_to_pose(msg: PoseStamped, *, expected_frame: str | None = None
                         ) -> tuple[np.ndarray | None, Reason]:
    """``(x, y, yaw)`` of a ``geometry_msgs/PoseStamped``, or ``(None, reason)``."""
    return _pose_to_xyyaw(msg.pose, msg.header.frame_id, expected_frame)


def odometry_message(*, position: Sequence[float], yaw: float, velocity: Sequence[float], stamp: Time,
                     frame_id: str, child_frame_id: str, position_variance: float = 0.0) -> Odometry:
    """An odometry message (REP-105: pose in ``frame_id``, twist in ``child_frame_id``).

    Parameters
    ----------
    position : (2,) float
    yaw : float
    velocity : (3,) float
        ``(vx, vy, wz)`` in the body frame.
    stamp : builtin_interfaces/Time
    frame_id, child_frame_id : str
    position_variance : float
        Variance (m^2) put on the x and y diagonal of the pose covariance.
    """
    msg = Odometry(header=header(stamp, frame_id), child_frame_id=child_frame_id)
    msg.pose.pose.position = Point(x=float(position[0]), y=float(position[1]), z=0.0)
    msg.pose.pose.orientation = yaw_to_quaternion(float(yaw))
    if position_variance > 0:
        cov = np.zeros(36)
        cov[0] = cov[7] = position_variance
        msg.pose.covariance = cov
    msg.twist.twist.linear = Vector3(x=float(velocity[0]), y=float(velocity[1]), z=0.0)
    msg.twist.twist.angular = Vector3(x=0.0, y=0.0, z=float(velocity[2]))
    return msg


def odometry_cdr(*, position: Sequence[float], yaw: float, velocity: Sequence[float], stamp: Time,
                 frame_id: str, child_frame_id: str, position_variance: float = 0.0) -> bytes:
    """The CDR bytes of :func:`odometry_message`'s message."""
    out = _cdr.begin(stamp, frame_id)
    _cdr.put_string(out, child_frame_id)
    _cdr.align(out, 8)
    cov = [0.0] * 36
    if position_variance > 0:
        cov[0] = cov[7] = float(position_variance)
    out += _ODOM_TAIL.pack(float(position[0]), float(position[1]), 0.0, 0.0, 0.0, math.sin(float(yaw) / 2.0),
                           math.cos(float(yaw) / 2.0), *cov, float(velocity[0]), float(velocity[1]), 0.0, 0.0, 0.0,
                           float(velocity[2]), *([0.0] * 36))
    return bytes(out)


def pose_array_message(*, positions: np.ndarray, yaws: np.ndarray, stamp: Time, frame_id: str) -> PoseArray:
    """All agents' poses in one ``geometry_msgs/PoseArray`` (the simulator's ground truth)."""
    msg = PoseArray(header=header(stamp, frame_id))
    msg.poses = [Pose(position=Point(x=float(p[0]), y=float(p[1]), z=0.0), orientation=yaw_to_quaternion(float(th)))
                 for p, th in zip(np.asarray(positions, dtype=float), np.asarray(yaws, dtype=float))]
    return msg


def pose_array_cdr(*, positions: np.ndarray, yaws: np.ndarray, stamp: Time, frame_id: str) -> bytes:
    """The CDR bytes of :func:`pose_array_message`'s message."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    yaws = np.asarray(yaws, dtype=float).reshape(-1)
    out = _cdr.begin(stamp, frame_id)
    _cdr.align(out, 4)
    out += _cdr.U32.pack(len(positions))
    _cdr.align(out, 8)
    poses = np.zeros((len(positions), 7), dtype="<f8")
    poses[:, :2] = positions
    poses[:, 5], poses[:, 6] = np.sin(yaws / 2.0), np.cos(yaws / 2.0)
    return bytes(out) + poses.tobytes()


def pose_array_to_poses(msg: PoseArray) -> tuple[np.ndarray | None, Reason]:
    """``(N, 3)`` array of ``(x, y, yaw)`` from a PoseArray, or ``(None, reason)``."""
    out = np.empty((len(msg.poses), 3))
    for i, pose in enumerate(msg.poses):
        xyyaw, why = _pose_to_xyyaw(pose, msg.header.frame_id, None)
        if xyyaw is None:
            return None, f"pose {i}: {why}"
        out[i] = xyyaw
    return out, None
