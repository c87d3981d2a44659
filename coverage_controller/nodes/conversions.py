"""Conversions between ROS 2 messages and the core's numpy values.

This is the only module of the project that reads or writes message fields.
Every function is pure: it takes numpy values or message objects and returns
new ones; no node state, no spinning, no clock (stamps are passed in).

Frames (REP-105): poses are in a fixed world frame (``world`` by default,
``map`` where a localisation stack provides one; configurable in the nodes);
an agent's body frame is ``<ns>/base_link`` (:func:`base_link`).  Holonomic
agents keep yaw 0, so their body frame is parallel to the world frame and a
command ``(linear.x, linear.y)`` is a world-frame velocity.

Functions that parse incoming messages return ``(value, None)`` or
``(None, reason)`` with a one-line reason instead of raising, so a node can
count and log dropped messages and carry on.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (
    Point, Point32, Polygon, Pose, PoseArray, PoseStamped, Quaternion, Twist, TwistStamped, Vector3,
)
from nav_msgs.msg import OccupancyGrid, Odometry
from rosbags.serde import SerdeError
from rosgraph_msgs.msg import Clock
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ..bag.types import typestore
from ..core.detected import SensorReport
from ..core.partition import voronoi_cells

if TYPE_CHECKING:  # the generated package exists only once coverage_interfaces is built
    from coverage_interfaces.msg import CoverageStatus, Detection

    from ..core.controller import StepDiagnostics

__all__ = [
    "HOLONOMIC", "ROBOT_MODELS", "UNICYCLE", "base_link", "clock_message", "commands_to_velocities",
    "coverage_markers", "density_grid", "detection_cdr", "detection_to_report", "diagnostics_message",
    "diagnostics_values", "grid_to_density", "lookahead_points", "message_stamp", "odometry_cdr",
    "odometry_message", "odometry_to_pose", "pose_array_cdr", "pose_array_message", "pose_array_to_poses",
    "pose_from_cdr", "pose_stamped_to_pose", "RawDecoder", "report_from_cdr", "report_to_detection",
    "stamp_to_seconds", "status_message", "time_message", "twist_cdr", "twist_to_velocity", "velocity_from_cdr",
    "velocity_to_twist", "yaw_from_quaternion", "yaw_to_quaternion",
]

HOLONOMIC = "holonomic"
UNICYCLE = "unicycle"
ROBOT_MODELS = (HOLONOMIC, UNICYCLE)

Reason = str | None

#: |coordinate| (m) above which a pose or a detection point is refused as implausible: finite, but large
#: enough to overflow the squares and rasters downstream (no workspace of a robot team is 1000 km wide)
COORDINATE_LIMIT = 1e6
#: a detection may carry at most this many regions, each of at most this many points (a flood of vertices
#: would stall the control step); more is refused (regions) or dropped (points of one region)
MAX_REGIONS = 64
MAX_REGION_POINTS = 4096
#: a reported footprint radius above this multiple of the configured one is refused: a report claims what its
#: footprint holds, and an absurd footprint would clear the whole detected map
MAX_RADIUS_FACTOR = 4.0


# --------------------------------------------------------------------------- raw subscriptions


class RawDecoder:
    """Decodes the CDR bytes of a raw subscription into a message with the ROS fields.

    rclpy builds a received message through the generated Python classes,
    whose constructors and checked setters dominate: 37 us for an Odometry,
    43 us for a detection with a 27-point region.  rosbags' CDR deserializer
    (the typestore of :mod:`coverage_controller.bag.types`, which also knows
    ``coverage_interfaces``) builds plain dataclasses with the same field
    names in 15 and 23 us; at 200 agents that is 400 messages a control
    step.  Every parser of this module reads either kind of message.

    Parameters
    ----------
    msg_type : type
        The rclpy message class the topic carries (``nav_msgs.msg.Odometry``).
    """

    def __init__(self, msg_type: type) -> None:
        package = msg_type.__module__.split(".")[0]
        self.type_name = f"{package}/msg/{msg_type.__name__}"
        self._deserialize = typestore().deserialize_cdr

    def __call__(self, data: bytes) -> tuple[Any | None, Reason]:
        """``(message, None)``, or ``(None, reason)`` for bytes that are not a ``type_name``."""
        try:
            return self._deserialize(data, self.type_name), None
        except SerdeError as err:
            return None, f"undecodable {self.type_name}: {' '.join(str(err).split())}"


# The three streams a node takes per agent (poses, detections, commands: 200 agents, 600 messages a control step)
# are read from their bytes directly.  A CDR little-endian body (what every ROS 2 middleware on x86 and ARM
# sends) of the expected layout is parsed here with struct and numpy for the few fields in use: 0.8 us for an
# Odometry and 2.8 us for a detection with a 27-point region, against 13 and 19 us through RawDecoder.  Anything
# else (big-endian, a truncated or odd buffer, more regions than MAX_REGIONS) goes through RawDecoder and the
# message functions, which decide exactly as they do for a message object (tested on random messages).

_CDR_LE = b"\x00\x01"
_ENCAPSULATION = _CDR_LE + b"\x00\x00"          # CDR little-endian, no options
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_POSE7 = struct.Struct("<7d")
_ORIGIN_RADIUS = struct.Struct("<4d")
_TWIST = struct.Struct("<6d")


class _Odd(ValueError):
    """Not the plain layout the fast path reads (the caller falls back to RawDecoder)."""


def _body(data: bytes) -> memoryview:
    if data[:2] != _CDR_LE:
        raise _Odd("not CDR little-endian")
    return memoryview(data)[4:]


def _string(body: memoryview, off: int) -> tuple[str, int]:
    off = (off + 3) & ~3
    (n,) = _U32.unpack_from(body, off)
    end = off + 4 + n
    if n == 0 or end > len(body) or body[end - 1] != 0:
        raise _Odd("string")
    return bytes(body[off + 4:end - 1]).decode("utf-8"), end


def _cdr_header(body: memoryview) -> tuple[int, int, str, int]:
    sec, nanosec = _STAMP.unpack_from(body, 0)
    frame_id, off = _string(body, 8)
    return sec, nanosec, frame_id, off


@functools.cache
def _decoder(msg_type: type) -> RawDecoder:
    return RawDecoder(msg_type)


_FAST_ERRORS = (_Odd, struct.error, ValueError, UnicodeDecodeError)


def pose_from_cdr(data: bytes, *, msg_type: type, expected_frame: str | None = None
                  ) -> tuple[np.ndarray | None, float | None, Reason]:
    """``(x, y, yaw)``, the stamp (:func:`message_stamp`: seconds, None when zero) and ``None``, or
    ``(None, None, reason)``, of the bytes of a ``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped``
    (``msg_type``)."""
    try:
        body = _body(data)
        sec, nanosec, frame_id, off = _cdr_header(body)
        stamp = None if sec == 0 and nanosec == 0 else _seconds(sec, nanosec)
        if msg_type is Odometry:
            _, off = _string(body, off)                                        # child_frame_id
        off = (off + 7) & ~7
        # the whole message must be there, though only its pose is read: pose (7), then for an Odometry the
        # pose covariance (36), twist (6) and twist covariance (36) doubles
        if len(body) < off + 8 * (85 if msg_type is Odometry else 7):
            raise _Odd("short")
        x, y, _z, qx, qy, qz, qw = _POSE7.unpack_from(body, off)
        pose, why = _xyyaw(frame_id, expected_frame, x, y, qx, qy, qz, qw)
    except _FAST_ERRORS:
        msg, why = _decoder(msg_type)(data)
        if msg is None:
            return None, None, why
        stamp = message_stamp(msg)
        pose, why = (odometry_to_pose if msg_type is Odometry else pose_stamped_to_pose)(
            msg, expected_frame=expected_frame)
    if pose is None:
        return None, None, why
    return pose, stamp, None


def report_from_cdr(data: bytes, *, agent_index: int, expected_agent: str | None = None,
                    expected_frame: str | None = None, default_radius: float = 0.0
                    ) -> tuple[SensorReport | None, int | None, Reason, int]:
    """:func:`detection_to_report` of the bytes of a ``coverage_interfaces/Detection``: ``(report, stamp_ns,
    reason, dropped_polygons)``; the stamp is None when the bytes are no detection."""
    try:
        body = _body(data)
        sec, nanosec, frame_id, off = _cdr_header(body)
        stamp_ns = _nanoseconds(sec, nanosec)
        agent, off = _string(body, off)
        detected = body[off] != 0
        off = (off + 1 + 7) & ~7
        ox, oy, _oz, sensor_radius = _ORIGIN_RADIUS.unpack_from(body, off)
        off += 32
        (k,) = _U32.unpack_from(body, off)
        off += 4
        if k > MAX_REGIONS:
            raise _Odd("regions")
        regions = []
        for _ in range(k):
            (m,) = _U32.unpack_from(body, off)
            xyz = np.frombuffer(body, dtype="<f4", count=3 * m, offset=off + 4)
            regions.append(xyz.reshape(m, 3)[:, :2].astype(float))             # C-contiguous (m, 2)
            off += 4 + 12 * m
        report, why, dropped = _report(
            agent_index=agent_index, agent=agent, frame_id=frame_id, detected=detected, ox=ox, oy=oy,
            sensor_radius=sensor_radius, regions=regions, points=lambda xy: xy, expected_agent=expected_agent,
            expected_frame=expected_frame, default_radius=default_radius)
    except _FAST_ERRORS:
        from coverage_interfaces.msg import Detection

        msg, why = _decoder(Detection)(data)
        if msg is None:
            return None, None, why, 0
        stamp_ns = header_stamp_ns(msg)
        report, why, dropped = detection_to_report(msg, agent_index=agent_index, expected_agent=expected_agent,
                                                   expected_frame=expected_frame, default_radius=default_radius)
    return report, stamp_ns, why, dropped


def velocity_from_cdr(data: bytes, *, stamped: bool) -> tuple[np.ndarray | None, int | None, Reason]:
    """:func:`twist_to_velocity` of the bytes of a Twist (or TwistStamped): ``(velocity, stamp_ns, reason)``
    (stamp None unstamped)."""
    try:
        body = _body(data)
        stamp_ns, off = None, 0
        if stamped:
            sec, nanosec, _, off = _cdr_header(body)
            stamp_ns = _nanoseconds(sec, nanosec)
        vx, vy, _vz, _wx, _wy, wz = _TWIST.unpack_from(body, (off + 7) & ~7)
        vel, why = _velocity(vx, vy, wz)
    except _FAST_ERRORS:
        msg, why = _decoder(TwistStamped if stamped else Twist)(data)
        if msg is None:
            return None, None, why
        vel, why = twist_to_velocity(msg)
        stamp_ns = header_stamp_ns(msg)
    return vel, (stamp_ns if vel is not None else None), why


# --------------------------------------------------------------------------- time, frames


def time_message(seconds: float) -> Time:
    """``builtin_interfaces/Time`` of a time in seconds (>= 0)."""
    ns = int(round(max(seconds, 0.0) * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_to_seconds(stamp: Time) -> float:
    """Seconds of a ``builtin_interfaces/Time``."""
    return _seconds(stamp.sec, stamp.nanosec)


def _seconds(sec: int, nanosec: int) -> float:
    return float(sec) + 1e-9 * float(nanosec)


def _nanoseconds(sec: int, nanosec: int) -> int:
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


def clock_message(seconds: float) -> Clock:
    """``rosgraph_msgs/Clock`` for simulated time ``seconds``."""
    return Clock(clock=time_message(seconds))


def base_link(namespace: str) -> str:
    """The body frame of an agent: ``<ns>/base_link`` (no leading slash)."""
    return f"{namespace.strip('/')}/base_link"


def _header(stamp: Time, frame_id: str) -> Header:
    return Header(stamp=stamp, frame_id=frame_id)


# --------------------------------------------------------------------------- orientation


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """Unit quaternion of a rotation by ``yaw`` about z."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def yaw_from_quaternion(q: Quaternion) -> tuple[float | None, Reason]:
    """Yaw (rad) of a quaternion, normalised first; ``(None, reason)`` for a zero or non-finite one."""
    return _yaw(q.x, q.y, q.z, q.w)


def _yaw(x: float, y: float, z: float, w: float) -> tuple[float | None, Reason]:
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(norm):
        return None, "orientation is not finite"
    if norm < 1e-9:
        return None, "orientation is a zero quaternion"
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)), None


# --------------------------------------------------------------------------- poses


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
    yaw, why = _yaw(qx, qy, qz, qw)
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
    msg = Odometry(header=_header(stamp, frame_id), child_frame_id=child_frame_id)
    msg.pose.pose.position = Point(x=float(position[0]), y=float(position[1]), z=0.0)
    msg.pose.pose.orientation = yaw_to_quaternion(float(yaw))
    if position_variance > 0:
        cov = np.zeros(36)
        cov[0] = cov[7] = position_variance
        msg.pose.covariance = cov
    msg.twist.twist.linear = Vector3(x=float(velocity[0]), y=float(velocity[1]), z=0.0)
    msg.twist.twist.angular = Vector3(x=0.0, y=0.0, z=float(velocity[2]))
    return msg


def pose_array_message(*, positions: np.ndarray, yaws: np.ndarray, stamp: Time, frame_id: str) -> PoseArray:
    """All agents' poses in one ``geometry_msgs/PoseArray`` (the simulator's ground truth)."""
    msg = PoseArray(header=_header(stamp, frame_id))
    msg.poses = [Pose(position=Point(x=float(p[0]), y=float(p[1]), z=0.0), orientation=yaw_to_quaternion(float(th)))
                 for p, th in zip(np.asarray(positions, dtype=float), np.asarray(yaws, dtype=float))]
    return msg


def pose_array_to_poses(msg: PoseArray) -> tuple[np.ndarray | None, Reason]:
    """``(N, 3)`` array of ``(x, y, yaw)`` from a PoseArray, or ``(None, reason)``."""
    out = np.empty((len(msg.poses), 3))
    for i, pose in enumerate(msg.poses):
        xyyaw, why = _pose_to_xyyaw(pose, msg.header.frame_id, None)
        if xyyaw is None:
            return None, f"pose {i}: {why}"
        out[i] = xyyaw
    return out, None


# --------------------------------------------------------------------------- detections


def _points_xy(points: Any) -> np.ndarray | None:
    """``(n, 2)`` float of a region's Point32s (None beyond MAX_REGION_POINTS: not even read)."""
    if len(points) > MAX_REGION_POINTS:
        return None
    return np.ascontiguousarray(np.array(([p.x for p in points], [p.y for p in points]), dtype=float).T)


def _ring(arr: np.ndarray | None) -> np.ndarray | None:
    """A region's ring, or None for garbage: fewer than 3 or more than MAX_REGION_POINTS points, a coordinate
    not finite or beyond COORDINATE_LIMIT, no area.  ``arr`` is ``(n, 2)`` float; a repeated closing point goes."""
    # called for every region of every detection (200 agents: up to 200 times a step): a few whole-array
    # operations, no shapely geometry (building a Polygon for its area took 10 us)
    if arr is None or not 3 <= len(arr) <= MAX_REGION_POINTS:
        return None
    if not np.abs(arr).max() <= COORDINATE_LIMIT:          # NaN fails this too
        return None
    (x0, y0), (xn, yn) = arr[0].tolist(), arr[-1].tolist()
    # the closing point repeated (np.allclose's test, |a - b| <= 1e-8 + 1e-5 |b|, coordinate-wise)
    closed = len(arr) > 3 and abs(x0 - xn) <= 1e-8 + 1e-5 * abs(xn) and abs(y0 - yn) <= 1e-8 + 1e-5 * abs(yn)
    x, y = arr[:, 0], arr[:, 1]
    twice_area = abs(float(x[:-1] @ y[1:] - x[1:] @ y[:-1]) + xn * y0 - x0 * yn)     # shoelace
    if not (math.isfinite(twice_area) and twice_area > 0):
        return None
    return arr[:-1] if closed else arr


def detection_to_report(msg: Detection, *, agent_index: int, expected_agent: str | None = None,
                        expected_frame: str | None = None, default_radius: float = 0.0
                        ) -> tuple[SensorReport | None, Reason, int]:
    """A :class:`SensorReport` from a ``coverage_interfaces/Detection``.

    Garbage polygons (fewer than 3 points, non-finite coordinates, no area)
    are dropped, and counted; a report whose header or origin is unusable is
    refused with a reason.

    Parameters
    ----------
    msg : coverage_interfaces/Detection
    agent_index : int
        Index of the agent in the controller's order.
    expected_agent : str, optional
        Namespace the message must name in ``agent``.
    expected_frame : str, optional
        World frame the origin and regions must be given in.
    default_radius : float
        Footprint radius used when the message says 0.

    Returns
    -------
    report : SensorReport or None
    reason : str or None
    dropped_polygons : int
    """
    return _report(agent_index=agent_index, agent=msg.agent, frame_id=msg.header.frame_id, detected=msg.detected,
                   ox=msg.origin.x, oy=msg.origin.y, sensor_radius=msg.sensor_radius, regions=msg.regions,
                   points=lambda region: _points_xy(region.points), expected_agent=expected_agent,
                   expected_frame=expected_frame, default_radius=default_radius)


def _report(*, agent_index: int, agent: str, frame_id: str, detected: bool, ox: float, oy: float,
            sensor_radius: float, regions: Sequence[Any], points: Any, expected_agent: str | None,
            expected_frame: str | None, default_radius: float) -> tuple[SensorReport | None, Reason, int]:
    """:func:`detection_to_report` on a detection's values; ``points(region)`` gives a region's ``(n, 2)``."""
    if expected_agent is not None and agent != expected_agent:
        return None, f"agent {agent!r} on the topic of {expected_agent!r}", 0
    if expected_frame is not None and frame_id != expected_frame:
        return None, f"frame_id {frame_id!r} is not the world frame {expected_frame!r}", 0
    if not (math.isfinite(ox) and math.isfinite(oy)):
        return None, "origin is not finite", 0
    if abs(ox) > COORDINATE_LIMIT or abs(oy) > COORDINATE_LIMIT:
        return None, f"origin ({ox:.3g}, {oy:.3g}) is beyond {COORDINATE_LIMIT:g} m", 0
    radius = float(sensor_radius) if sensor_radius > 0 else float(default_radius)
    if not (math.isfinite(radius) and radius > 0):
        return None, f"sensor radius {sensor_radius!r} is not a positive number", 0
    if default_radius > 0 and radius > MAX_RADIUS_FACTOR * default_radius:
        return None, (f"sensor radius {radius:.3g} m is more than {MAX_RADIUS_FACTOR:g} x the configured "
                      f"{default_radius:g} m"), 0
    if len(regions) > MAX_REGIONS:
        return None, f"{len(regions)} regions (at most {MAX_REGIONS})", len(regions)
    polygons = []
    dropped = 0
    for region in regions:
        ring = _ring(points(region))
        if ring is None:
            dropped += 1
        else:
            polygons.append(ring)
    if detected and not polygons:
        # a detection without a usable region would clear the footprint: refuse rather than erase the map
        why = f"all {len(regions)} regions are malformed" if len(regions) else "no regions"
        return None, f"detected, but {why}", dropped
    detected = bool(detected)
    return (SensorReport(agent=int(agent_index), origin=(float(ox), float(oy)), radius=radius,
                         detected=detected, polygons=tuple(polygons) if detected else ()), None, dropped)


def report_to_detection(report: SensorReport, *, agent: str, stamp: Time, frame_id: str) -> Detection:
    """A ``coverage_interfaces/Detection`` of a :class:`SensorReport` (regions as Point32 polygons)."""
    from coverage_interfaces.msg import Detection

    msg = Detection(header=_header(stamp, frame_id), agent=agent, detected=bool(report.detected),
                    origin=Point(x=float(report.origin[0]), y=float(report.origin[1]), z=0.0),
                    sensor_radius=float(report.radius))
    msg.regions = [Polygon(points=_points32(ring)) for ring in report.polygons]
    return msg


# --------------------------------------------------------------------------- CDR writers
# What the nodes publish per agent and step (the simulator 400 messages at 200 agents, the controller 200) goes
# out as its CDR bytes, written here with struct and numpy: through rclpy's message classes, conversion and
# serialisation a detection with a 40-point region took 55 us, an odometry 13, the 200-pose ground truth 1 ms;
# written here 3.6, 3.7 and 8 us.  A test holds every writer to what rclpy serialises for the message functions'
# messages.  Alignment is relative to the CDR body, after the 4-byte encapsulation; padding is zero.


def _cdr_begin(stamp: Time, frame_id: str) -> bytearray:
    """Encapsulation (CDR little-endian) and a ``std_msgs/Header``."""
    out = bytearray(_ENCAPSULATION)
    out += _STAMP.pack(int(stamp.sec), int(stamp.nanosec))
    _cdr_put_string(out, frame_id)
    return out


def _cdr_put_string(out: bytearray, text: str) -> None:
    raw = text.encode("utf-8") + b"\x00"
    _cdr_align(out, 4)
    out += _U32.pack(len(raw)) + raw


def _cdr_align(out: bytearray, n: int) -> None:
    out += bytes(-(len(out) - 4) % n)


_ODOM_TAIL = struct.Struct("<7d36d6d36d")


def odometry_cdr(*, position: Sequence[float], yaw: float, velocity: Sequence[float], stamp: Time,
                 frame_id: str, child_frame_id: str, position_variance: float = 0.0) -> bytes:
    """The CDR bytes of :func:`odometry_message`'s message."""
    out = _cdr_begin(stamp, frame_id)
    _cdr_put_string(out, child_frame_id)
    _cdr_align(out, 8)
    cov = [0.0] * 36
    if position_variance > 0:
        cov[0] = cov[7] = float(position_variance)
    out += _ODOM_TAIL.pack(float(position[0]), float(position[1]), 0.0, 0.0, 0.0, math.sin(float(yaw) / 2.0),
                           math.cos(float(yaw) / 2.0), *cov, float(velocity[0]), float(velocity[1]), 0.0, 0.0, 0.0,
                           float(velocity[2]), *([0.0] * 36))
    return bytes(out)


def pose_array_cdr(*, positions: np.ndarray, yaws: np.ndarray, stamp: Time, frame_id: str) -> bytes:
    """The CDR bytes of :func:`pose_array_message`'s message."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    yaws = np.asarray(yaws, dtype=float).reshape(-1)
    out = _cdr_begin(stamp, frame_id)
    _cdr_align(out, 4)
    out += _U32.pack(len(positions))
    _cdr_align(out, 8)
    poses = np.zeros((len(positions), 7), dtype="<f8")
    poses[:, :2] = positions
    poses[:, 5], poses[:, 6] = np.sin(yaws / 2.0), np.cos(yaws / 2.0)
    return bytes(out) + poses.tobytes()


def detection_cdr(report: SensorReport, *, agent: str, stamp: Time, frame_id: str) -> bytes:
    """The CDR bytes of :func:`report_to_detection`'s message."""
    out = _cdr_begin(stamp, frame_id)
    _cdr_put_string(out, agent)
    out += b"\x01" if report.detected else b"\x00"
    _cdr_align(out, 8)
    out += _ORIGIN_RADIUS.pack(float(report.origin[0]), float(report.origin[1]), 0.0, float(report.radius))
    out += _U32.pack(len(report.polygons))
    for ring in report.polygons:
        ring = np.asarray(ring, dtype=float)
        xyz = np.zeros((len(ring), 3), dtype="<f4")
        xyz[:, :2] = ring
        out += _U32.pack(len(ring)) + xyz.tobytes()
    return bytes(out)


def _points32(ring: np.ndarray) -> list[Point32]:
    # set field by field: Point32's keyword constructor checks its keywords and took 96 us for 40 points, this 26
    ring = np.asarray(ring, dtype=float)
    out = []
    for x, y in zip(ring[:, 0].tolist(), ring[:, 1].tolist()):
        p = Point32()
        p.x = x
        p.y = y
        out.append(p)
    return out


# --------------------------------------------------------------------------- commands


def lookahead_points(poses: np.ndarray, lookahead: float) -> np.ndarray:
    """Points ``p + l (cos th, sin th)`` that the near-identity diffeomorphism controls, ``(N, 2)``."""
    pz = np.asarray(poses, dtype=float).reshape(-1, 3)
    return pz[:, :2] + lookahead * np.column_stack([np.cos(pz[:, 2]), np.sin(pz[:, 2])])


def commands_to_velocities(commands: np.ndarray, *, yaws: np.ndarray, robot_model: str, lookahead: float = 0.1,
                           max_angular_speed: float = math.inf) -> np.ndarray:
    """Body-frame ``(vx, vy, wz)`` per agent from the core's world-frame commands.

    Holonomic: ``(ux, uy, 0)`` (yaw is kept at 0, so body = world).
    Unicycle: the near-identity diffeomorphism with look-ahead ``l``,
    ``v = cos(th) ux + sin(th) uy``, ``w = (-sin(th) ux + cos(th) uy) / l``,
    with ``|w|`` clipped to ``max_angular_speed``.

    Parameters
    ----------
    commands : (N, 2) float
    yaws : (N,) float
    robot_model : {"holonomic", "unicycle"}
    lookahead : float
    max_angular_speed : float

    Returns
    -------
    (N, 3) float
    """
    u = np.asarray(commands, dtype=float).reshape(-1, 2)
    out = np.zeros((len(u), 3))
    if robot_model == HOLONOMIC:
        out[:, :2] = u
        return out
    if robot_model != UNICYCLE:
        raise ValueError(f"robot_model must be one of {', '.join(ROBOT_MODELS)}, got {robot_model!r}")
    if not lookahead > 0:
        raise ValueError(f"lookahead must be > 0, got {lookahead!r}")
    th = np.asarray(yaws, dtype=float).reshape(-1)
    c, s = np.cos(th), np.sin(th)
    out[:, 0] = c * u[:, 0] + s * u[:, 1]
    out[:, 2] = np.clip((-s * u[:, 0] + c * u[:, 1]) / lookahead, -max_angular_speed, max_angular_speed)
    return out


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
    return TwistStamped(header=_header(stamp if stamp is not None else Time(), frame_id), twist=tw)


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
        return _ENCAPSULATION + six
    out = _cdr_begin(stamp if stamp is not None else Time(), frame_id)
    _cdr_align(out, 8)
    return bytes(out) + six


def twist_to_velocity(msg: Twist | TwistStamped) -> tuple[np.ndarray | None, Reason]:
    """``(vx, vy, wz)`` of a Twist or TwistStamped, or ``(None, reason)`` when not finite."""
    tw = msg.twist if hasattr(msg, "header") else msg       # rclpy's or rosbags' (RawDecoder) TwistStamped
    return _velocity(tw.linear.x, tw.linear.y, tw.angular.z)


def _velocity(vx: float, vy: float, wz: float) -> tuple[np.ndarray | None, Reason]:
    if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(wz)):
        return None, "velocity is not finite"
    return np.array((vx, vy, wz), dtype=float), None


# --------------------------------------------------------------------------- status, diagnostics


def _point(p: Sequence[float]) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=0.0)


def _u32(value: int) -> int:
    return min(max(int(value), 0), 2**32 - 1)


def status_message(diag: StepDiagnostics, *, agents: Sequence[str], step: int, stamp: Time, frame_id: str,
                   stale: Sequence[str] = (), missing: Sequence[str] = (), step_time_s: float = math.nan,
                   input_latency_s: float = math.nan, qp_fallbacks: int = 0, dropped_messages: int = 0,
                   bad_stamps: int = 0, pose_times: Sequence[float] | None = None,
                   detection_stamps_ns: Sequence[int] | None = None,
                   actuation_delay_s: float = math.nan) -> CoverageStatus:
    """``coverage_interfaces/CoverageStatus`` of one step's diagnostics.

    ``step_time_s`` and ``input_latency_s`` are the node's (wall seconds); the counters are cumulative and
    saturate at 2^32 - 1.  ``pose_times`` ((N,) float seconds, non-finite = no pose) and
    ``detection_stamps_ns`` ((N,) int, 0 = none folded) name the inputs the step consumed; both are left
    empty when not given.
    """
    from coverage_interfaces.msg import CoverageStatus

    poses = [] if pose_times is None else [float(t) if math.isfinite(float(t)) else math.nan for t in pose_times]
    detections = [] if detection_stamps_ns is None else [
        Time(sec=int(ns) // 1_000_000_000, nanosec=int(ns) % 1_000_000_000) if int(ns) > 0 else Time()
        for ns in detection_stamps_ns]
    return CoverageStatus(
        pose_times=poses, detection_stamps=detections, actuation_delay_s=float(actuation_delay_s),
        step_time_s=float(step_time_s), input_latency_s=float(input_latency_s), qp_fallbacks=_u32(qp_fallbacks),
        dropped_messages=_u32(dropped_messages), bad_stamps=_u32(bad_stamps),
        header=_header(stamp, frame_id), step=int(step), cost=float(diag.cost), agents=list(agents),
        mass=[float(m) for m in diag.mass], centroids=[_point(c) for c in diag.centroid],
        goals=[_point(g) for g in diag.goal], sensing=[bool(s) for s in diag.sensing],
        assignment=[int(a) for a in diag.assignment], qp_status=str(diag.qp_status),
        qp_solve_time_s=float(diag.qp_solve_time_s), qp_iterations=max(int(diag.qp_iterations), 0),
        min_pairwise_distance=float(diag.min_distance), stale_agents=list(stale), missing_agents=list(missing),
    )


def diagnostics_message(*, name: str, values: dict[str, float | int | str], stamp: Time, ok: bool = True,
                        message: str = "") -> DiagnosticArray:
    """A one-status ``diagnostic_msgs/DiagnosticArray`` (numbers formatted with ``repr``)."""
    status = DiagnosticStatus(level=DiagnosticStatus.OK if ok else DiagnosticStatus.WARN, name=name,
                              message=message, hardware_id=name)
    status.values = [KeyValue(key=k, value=repr(v) if isinstance(v, float) else str(v)) for k, v in values.items()]
    return DiagnosticArray(header=_header(stamp, ""), status=[status])


def diagnostics_values(msg: DiagnosticArray) -> dict[str, str]:
    """Key/value pairs of every status in a DiagnosticArray (later statuses win)."""
    return {kv.key: kv.value for st in msg.status for kv in st.values}


# --------------------------------------------------------------------------- density grid


def density_grid(density: np.ndarray, *, inside: np.ndarray, origin: Sequence[float], resolution: float,
                 stamp: Time, frame_id: str) -> OccupancyGrid:
    """``nav_msgs/OccupancyGrid`` of a density raster, scaled to 0..100 by its maximum.

    Cells outside the workspace are -1 (unknown).  Row-major from the lower-left
    cell, as the core's Raster.
    """
    d = np.nan_to_num(np.asarray(density, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    ny, nx = d.shape
    top = float(d.max()) if d.size else 0.0
    scaled = np.rint(100.0 * d / top) if top > 0 else np.zeros_like(d)
    cells = np.where(np.asarray(inside, dtype=bool), np.clip(scaled, 0, 100), -1).astype(np.int8)
    msg = OccupancyGrid(header=_header(stamp, frame_id))
    msg.info.map_load_time = stamp
    msg.info.resolution = float(resolution)
    msg.info.width = nx
    msg.info.height = ny
    msg.info.origin.position = Point(x=float(origin[0]), y=float(origin[1]), z=0.0)
    msg.info.origin.orientation = Quaternion(w=1.0)
    msg.data = cells.ravel()
    return msg


def grid_to_density(msg: OccupancyGrid) -> tuple[np.ndarray, np.ndarray, float]:
    """Density scaled 0..1 ``(ny, nx)`` (unknown cells 0), origin ``(2,)`` and resolution of a grid."""
    cells = np.asarray(msg.data, dtype=np.int8).reshape(msg.info.height, msg.info.width).astype(float)
    origin = np.array([msg.info.origin.position.x, msg.info.origin.position.y])
    return np.where(cells < 0, 0.0, cells / 100.0), origin, float(msg.info.resolution)


# --------------------------------------------------------------------------- markers

_BLACK = ColorRGBA(r=0.0, g=0.0, b=0.0, a=1.0)
_BLUE = ColorRGBA(r=0.1, g=0.3, b=0.9, a=0.8)
_RED = ColorRGBA(r=0.9, g=0.1, b=0.1, a=1.0)
_GREEN = ColorRGBA(r=0.1, g=0.7, b=0.2, a=1.0)
_ORANGE = ColorRGBA(r=1.0, g=0.55, b=0.0, a=0.5)


def _marker(*, ns: str, mid: int, mtype: int, stamp: Time, frame_id: str, scale: float, color: ColorRGBA,
            points: np.ndarray | None = None) -> Marker:
    m = Marker(header=_header(stamp, frame_id), ns=ns, id=mid, type=mtype, action=Marker.ADD)
    m.pose.orientation = Quaternion(w=1.0)
    m.scale = Vector3(x=scale, y=scale, z=scale)
    m.color = color
    if points is not None:
        m.points = [Point(x=float(x), y=float(y), z=0.0) for x, y in points]
    return m


def _exterior(geom: shapely.Geometry) -> np.ndarray:
    if geom.is_empty:
        return np.zeros((0, 2))
    if isinstance(geom, shapely.Polygon):
        return np.asarray(geom.exterior.coords)[:, :2]
    parts = [g for g in shapely.get_parts(geom) if isinstance(g, shapely.Polygon) and not g.is_empty]
    return np.asarray(max(parts, key=lambda g: g.area).exterior.coords)[:, :2] if parts else np.zeros((0, 2))


def coverage_markers(*, positions: np.ndarray, workspace: Sequence[Sequence[float]], centroids: np.ndarray,
                     goals: np.ndarray, sensor_radius: float, detected_cells: np.ndarray, resolution: float,
                     stamp: Time, frame_id: str) -> MarkerArray:
    """RViz markers of the coverage state.

    Namespaces: ``voronoi`` (cells clipped to the workspace, LINE_STRIP per
    agent), ``sensor`` (disk footprints, LINE_STRIP per agent), ``centroids``
    and ``goals`` (SPHERE_LIST), ``detected`` (CUBE_LIST of detected cells).

    Parameters
    ----------
    positions, centroids, goals : (N, 2) float
    workspace : (V, 2) float
    sensor_radius : float
    detected_cells : (K, 2) float
        Centres of the detected raster cells.
    resolution : float
        Their side (m).
    stamp : builtin_interfaces/Time
    frame_id : str
    """
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    out = MarkerArray()
    delete_all = Marker(header=_header(stamp, frame_id), action=Marker.DELETEALL)
    out.markers.append(delete_all)
    for i, cell in enumerate(voronoi_cells(pos, workspace)):
        ring = _exterior(cell)
        if len(ring):
            out.markers.append(_marker(ns="voronoi", mid=i, mtype=Marker.LINE_STRIP, stamp=stamp,
                                       frame_id=frame_id, scale=0.03, color=_BLACK, points=ring))
    ang = np.linspace(0.0, 2.0 * math.pi, 33)
    circle = sensor_radius * np.column_stack([np.cos(ang), np.sin(ang)])
    for i, p in enumerate(pos):
        out.markers.append(_marker(ns="sensor", mid=i, mtype=Marker.LINE_STRIP, stamp=stamp, frame_id=frame_id,
                                   scale=0.02, color=_BLUE, points=p + circle))
    for ns, pts, color in (("centroids", centroids, _RED), ("goals", goals, _GREEN)):
        arr = np.asarray(pts, dtype=float).reshape(-1, 2)
        arr = arr[np.all(np.isfinite(arr), axis=1)]
        out.markers.append(_marker(ns=ns, mid=0, mtype=Marker.SPHERE_LIST, stamp=stamp, frame_id=frame_id,
                                   scale=0.12, color=color, points=arr))
    cells = np.asarray(detected_cells, dtype=float).reshape(-1, 2)
    det = _marker(ns="detected", mid=0, mtype=Marker.CUBE_LIST, stamp=stamp, frame_id=frame_id,
                  scale=float(resolution), color=_ORANGE, points=cells)
    det.scale.z = 0.01
    out.markers.append(det)
    return out


# --- conversions used by bag tools (bag engineer)
# Read-side helpers for coverage_controller.bagrun / check / plot (bag -> arrays); nothing else uses them.


def header_stamp_ns(msg: Any) -> int | None:
    """``header.stamp`` of a stamped message in integer nanoseconds, or None for a message without a header."""
    header = getattr(msg, "header", None)
    if header is None:
        return None
    return _nanoseconds(header.stamp.sec, header.stamp.nanosec)


def status_values(msg: CoverageStatus) -> dict[str, Any]:
    """Plain values of a ``coverage_interfaces/CoverageStatus``.

    Returns
    -------
    dict
        ``stamp_ns`` (int), ``step`` (int), ``cost`` (float), ``agents`` (list of str),
        ``mass`` ((N,) float), ``centroids`` and ``goals`` ((N, 2) float), ``sensing`` ((N,) bool),
        ``assignment`` ((N,) int), ``qp_status`` (str), ``qp_solve_time_s`` (float),
        ``qp_iterations`` (int), ``min_pairwise_distance`` (float), ``stale_agents`` and
        ``missing_agents`` (lists of str), the node's counters, and the inputs the step consumed:
        ``pose_times`` ((N,) float s, NaN = none) and ``detection_stamps_ns`` ((N,) int, 0 = none), both empty
        when not named, and
        ``actuation_delay_s`` (NaN when not named).
    """
    return {
        "stamp_ns": header_stamp_ns(msg), "step": int(msg.step), "cost": float(msg.cost), "agents": list(msg.agents),
        "mass": np.asarray(msg.mass, dtype=float),
        "centroids": np.array([(p.x, p.y) for p in msg.centroids], dtype=float).reshape(-1, 2),
        "goals": np.array([(p.x, p.y) for p in msg.goals], dtype=float).reshape(-1, 2),
        "sensing": np.asarray(msg.sensing, dtype=bool), "assignment": np.asarray(msg.assignment, dtype=int),
        "qp_status": str(msg.qp_status), "qp_solve_time_s": float(msg.qp_solve_time_s),
        "qp_iterations": int(msg.qp_iterations), "min_pairwise_distance": float(msg.min_pairwise_distance),
        "stale_agents": list(msg.stale_agents), "missing_agents": list(msg.missing_agents),
        # added with the safety fields (absent from older recordings: NaN / 0)
        "step_time_s": float(getattr(msg, "step_time_s", math.nan)),
        "input_latency_s": float(getattr(msg, "input_latency_s", math.nan)),
        "qp_fallbacks": int(getattr(msg, "qp_fallbacks", 0)),
        "dropped_messages": int(getattr(msg, "dropped_messages", 0)),
        "bad_stamps": int(getattr(msg, "bad_stamps", 0)),
        # the consumed inputs (empty / NaN when the publisher did not name them)
        "pose_times": np.asarray(msg.pose_times, dtype=float),
        "detection_stamps_ns": np.array([int(t.sec) * 1_000_000_000 + int(t.nanosec)
                                         for t in msg.detection_stamps], dtype=np.int64),
        "actuation_delay_s": float(msg.actuation_delay_s),
    }


def parameter_names_of(response: Any) -> list[str]:
    """Names in an ``rcl_interfaces/srv/ListParameters`` response."""
    return list(response.result.names)


def parameter_values_of(names: Sequence[str], response: Any) -> dict[str, Any]:
    """``{name: python value}`` of an ``rcl_interfaces/srv/GetParameters`` response to a request for ``names``."""
    from rclpy.parameter import parameter_value_to_python

    out: dict[str, Any] = {}
    for name, value in zip(names, response.values):
        v = parameter_value_to_python(value)
        out[name] = list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v
    return out


def clock_ns(msg: Clock) -> int:
    """The time of a ``rosgraph_msgs/Clock`` in integer nanoseconds."""
    return int(msg.clock.sec) * 1_000_000_000 + int(msg.clock.nanosec)
