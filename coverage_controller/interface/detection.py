"""Detections: ``coverage_interfaces/Detection`` <-> the core's :class:`~.core.detected.SensorReport`.

A detection is refused with a one-line reason when its header or origin is
unusable; garbage regions (fewer than 3 points, non-finite coordinates, no
area) are dropped and counted.  The limits below keep a flood of vertices
from stalling the control step, and they are checked on the bytes before
anything else is read (:func:`detection_problem`): a refusal costs a few
microseconds whatever the message holds.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Point32, Polygon

from ..core.detected import SensorReport
from . import _cdr
from .frames import COORDINATE_LIMIT, Reason, header, header_stamp_ns, nanoseconds_of

if TYPE_CHECKING:  # the generated package exists only once coverage_interfaces is built
    from coverage_interfaces.msg import Detection

__all__ = ["MAX_DETECTION_BYTES", "MAX_RADIUS_FACTOR", "MAX_REGIONS", "MAX_REGION_POINTS", "detection_cdr",
           "detection_origin", "detection_problem", "detection_to_report", "report_from_cdr", "report_to_detection"]

#: a detection may carry at most this many regions, each of at most this many points (a flood of vertices
#: would stall the control step); more is refused (regions) or dropped (points of one region)
MAX_REGIONS = 64
MAX_REGION_POINTS = 4096
#: a reported footprint radius above this multiple of the configured one is refused: a report claims what its
#: footprint holds, and an absurd footprint would clear the whole detected map
MAX_RADIUS_FACTOR = 4.0
#: the largest detection that can be valid: MAX_REGIONS regions of MAX_REGION_POINTS points (12 bytes each),
#: and 4 kB of header, agent name and fixed fields; larger bytes are refused unread
MAX_DETECTION_BYTES = 4096 + MAX_REGIONS * (4 + 12 * MAX_REGION_POINTS)

_ORIGIN_RADIUS = struct.Struct("<4d")


def detection_origin(data: bytes) -> tuple[int, tuple[float, float]] | None:
    """``(stamp_ns, (x, y))`` of a detection's header stamp and footprint origin, read from the bytes (None when
    they are not of the plain layout)."""
    try:
        body = _cdr.body(data)
        sec, nanosec, _frame_id, off = _cdr.header_fields(body)
        _agent, off = _cdr.string(body, off)
        off = (off + 1 + 7) & ~7
        ox, oy, _oz, _r = _ORIGIN_RADIUS.unpack_from(body, off)
    except _cdr.FAST_ERRORS:
        return None
    return nanoseconds_of(sec, nanosec), (float(ox), float(oy))


def detection_problem(data: bytes, *, expected_agent: str | None = None,
                      expected_frame: str | None = None) -> Reason:
    """Why the bytes of a ``coverage_interfaces/Detection`` are refused before they are decoded, or None.

    Reads only the size, the header, the agent name and the number of
    regions (a few microseconds: a 40 kB detection of 1,000 regions took
    9.6 ms to decode before it was refused).  None also when the bytes are
    not of the plain layout: :func:`report_from_cdr` then decides.
    """
    if len(data) > MAX_DETECTION_BYTES:
        return f"{len(data)} bytes (at most {MAX_DETECTION_BYTES})"
    try:
        body = _cdr.body(data)
        _sec, _nanosec, frame_id, off = _cdr.header_fields(body)
        agent, off = _cdr.string(body, off)
        off = (off + 1 + 7) & ~7
        (k,) = _cdr.U32.unpack_from(body, off + 32)
    except _cdr.FAST_ERRORS:
        return None
    return _header_problem(agent, frame_id, expected_agent, expected_frame) or (
        f"{k} regions (at most {MAX_REGIONS})" if k > MAX_REGIONS else None)


def _header_problem(agent: str, frame_id: str, expected_agent: str | None, expected_frame: str | None) -> Reason:
    if expected_agent is not None and agent != expected_agent:
        return f"agent {agent!r} on the topic of {expected_agent!r}"
    if expected_frame is not None and frame_id != expected_frame:
        return f"frame_id {frame_id!r} is not the world frame {expected_frame!r}"
    return None


def report_from_cdr(data: bytes, *, agent_index: int, expected_agent: str | None = None,
                    expected_frame: str | None = None, default_radius: float = 0.0
                    ) -> tuple[SensorReport | None, int | None, Reason, int]:
    """:func:`detection_to_report` of the bytes of a ``coverage_interfaces/Detection``: ``(report, stamp_ns,
    reason, dropped_polygons)``; the stamp is None when the bytes are no detection (or are refused unread:
    :func:`detection_problem`)."""
    if len(data) > MAX_DETECTION_BYTES:
        return None, None, f"{len(data)} bytes (at most {MAX_DETECTION_BYTES})", 0
    try:
        body = _cdr.body(data)
        sec, nanosec, frame_id, off = _cdr.header_fields(body)
        stamp_ns: int | None = nanoseconds_of(sec, nanosec)
        agent, off = _cdr.string(body, off)
        detected = body[off] != 0
        off = (off + 1 + 7) & ~7
        ox, oy, _oz, sensor_radius = _ORIGIN_RADIUS.unpack_from(body, off)
        off += 32
        (k,) = _cdr.U32.unpack_from(body, off)
        off += 4
        early = _header_problem(agent, frame_id, expected_agent, expected_frame)
        if early is not None or k > MAX_REGIONS:
            # refused before a region is read (a full decode of 1,000 regions took 9.6 ms)
            claimed = 0 if early else min(int(k), (len(body) - off) // 4)     # each region takes 4 bytes at least
            return None, stamp_ns, early or f"{k} regions (at most {MAX_REGIONS})", claimed
        regions = []
        for _ in range(k):
            (m,) = _cdr.U32.unpack_from(body, off)
            xyz = np.frombuffer(body, dtype="<f4", count=3 * m, offset=off + 4)
            regions.append(xyz.reshape(m, 3)[:, :2].astype(float))             # C-contiguous (m, 2)
            off += 4 + 12 * m
        report, why, dropped = _report(
            agent_index=agent_index, agent=agent, frame_id=frame_id, detected=detected, ox=ox, oy=oy,
            sensor_radius=sensor_radius, regions=regions, points=lambda xy: xy, expected_agent=expected_agent,
            expected_frame=expected_frame, default_radius=default_radius)
    except _cdr.FAST_ERRORS:
        from coverage_interfaces.msg import Detection

        msg, why = _cdr.decoder(Detection)(data)
        if msg is None:
            return None, None, why, 0
        stamp_ns = header_stamp_ns(msg)
        report, why, dropped = detection_to_report(msg, agent_index=agent_index, expected_agent=expected_agent,
                                                   expected_frame=expected_frame, default_radius=default_radius)
    return report, stamp_ns, why, dropped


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
    early = _header_problem(agent, frame_id, expected_agent, expected_frame)
    if early is not None:
        return None, early, 0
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

    msg = Detection(header=header(stamp, frame_id), agent=agent, detected=bool(report.detected),
                    origin=Point(x=float(report.origin[0]), y=float(report.origin[1]), z=0.0),
                    sensor_radius=float(report.radius))
    msg.regions = [Polygon(points=_points32(ring)) for ring in report.polygons]
    return msg


def detection_cdr(report: SensorReport, *, agent: str, stamp: Time, frame_id: str) -> bytes:
    """The CDR bytes of :func:`report_to_detection`'s message."""
    out = _cdr.begin(stamp, frame_id)
    _cdr.put_string(out, agent)
    out += b"\x01" if report.detected else b"\x00"
    _cdr.align(out, 8)
    out += _ORIGIN_RADIUS.pack(float(report.origin[0]), float(report.origin[1]), 0.0, float(report.radius))
    out += _cdr.U32.pack(len(report.polygons))
    for ring in report.polygons:
        ring = np.asarray(ring, dtype=float)
        xyz = np.zeros((len(ring), 3), dtype="<f4")
        xyz[:, :2] = ring
        out += _cdr.U32.pack(len(ring)) + xyz.tobytes()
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
