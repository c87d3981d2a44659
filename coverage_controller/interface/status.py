"""The controller's status: ``coverage_interfaces/CoverageStatus`` and ``diagnostic_msgs/DiagnosticArray``.

One status per control step: the step's :class:`~coverage_controller.core.controller.StepDiagnostics`,
the node's counters, and the inputs the step consumed (``pose_times``,
``detection_stamps``, ``actuation_delay_s``), so a recording can re-run
exactly that step (``covctl check``).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point

from .frames import header, header_stamp_ns

if TYPE_CHECKING:
    from coverage_interfaces.msg import CoverageStatus

    from ..core.controller import StepDiagnostics

__all__ = ["diagnostics_message", "diagnostics_values", "status_message", "status_values"]


def _point(p: Sequence[float]) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=0.0)


def _u32(value: int) -> int:
    return min(max(int(value), 0), 2**32 - 1)


def status_message(diag: StepDiagnostics, *, agents: Sequence[str], step: int, stamp: Time, frame_id: str,
                   stale: Sequence[str] = (), missing: Sequence[str] = (), step_time_s: float = math.nan,
                   input_latency_s: float = math.nan, qp_fallbacks: int = 0, dropped_messages: int = 0,
                   bad_stamps: int = 0, pose_times: Sequence[float] | None = None,
                   detection_stamps_ns: Sequence[int] | None = None, detection_digests: Sequence[int] | None = None,
                   actuation_delay_s: float = math.nan, inconsistent: Sequence[str] = (),
                   uncontrolled: Sequence[str] = (), hold: str = "", executor_lag_s: float = math.nan,
                   overload: str = "") -> CoverageStatus:
    """``coverage_interfaces/CoverageStatus`` of one step's diagnostics.

    ``step_time_s`` and ``input_latency_s`` are the node's (wall seconds); the counters are cumulative and
    saturate at 2^32 - 1.  ``pose_times`` ((N,) float seconds, non-finite = no pose) and
    ``detection_stamps_ns`` ((N,) int, 0 = none folded) name the inputs the step consumed, and
    ``detection_digests`` ((N,) int, CRC-32 of each folded detection's CDR bytes) tell which of several
    detections with one stamp it was; each is left empty when not given.  ``inconsistent``,
    ``uncontrolled``, ``hold``, ``executor_lag_s`` and ``overload`` say what the other nodes got wrong
    (docs/faults.md).
    """
    from coverage_interfaces.msg import CoverageStatus

    poses = [] if pose_times is None else [float(t) if math.isfinite(float(t)) else math.nan for t in pose_times]
    detections = [] if detection_stamps_ns is None else [
        Time(sec=int(ns) // 1_000_000_000, nanosec=int(ns) % 1_000_000_000) if int(ns) > 0 else Time()
        for ns in detection_stamps_ns]
    return CoverageStatus(
        pose_times=poses, detection_stamps=detections,
        detection_digests=[] if detection_digests is None else [_u32(d) for d in detection_digests],
        actuation_delay_s=float(actuation_delay_s),
        step_time_s=float(step_time_s), input_latency_s=float(input_latency_s), qp_fallbacks=_u32(qp_fallbacks),
        dropped_messages=_u32(dropped_messages), bad_stamps=_u32(bad_stamps),
        header=header(stamp, frame_id), step=int(step), cost=float(diag.cost), agents=list(agents),
        mass=[float(m) for m in diag.mass], centroids=[_point(c) for c in diag.centroid],
        goals=[_point(g) for g in diag.goal], sensing=[bool(s) for s in diag.sensing],
        assignment=[int(a) for a in diag.assignment], qp_status=str(diag.qp_status),
        qp_solve_time_s=float(diag.qp_solve_time_s), qp_iterations=max(int(diag.qp_iterations), 0),
        min_pairwise_distance=float(diag.min_distance), stale_agents=list(stale), missing_agents=list(missing),
        inconsistent_agents=list(inconsistent), uncontrolled_agents=list(uncontrolled), hold=str(hold),
        executor_lag_s=float(executor_lag_s), overload=str(overload),
    )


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
        ``pose_times`` ((N,) float s, NaN = none), ``detection_stamps_ns`` ((N,) int, 0 = none) and
        ``detection_digests`` ((N,) int, 0 = none), each empty when not named, and
        ``actuation_delay_s`` (NaN when not named); the peer faults ``inconsistent_agents``,
        ``uncontrolled_agents`` (lists of str), ``hold`` and ``overload`` (str), ``executor_lag_s`` (float).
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
        "detection_digests": np.asarray(getattr(msg, "detection_digests", ()), dtype=np.int64),
        "actuation_delay_s": float(msg.actuation_delay_s),
        "inconsistent_agents": list(msg.inconsistent_agents), "uncontrolled_agents": list(msg.uncontrolled_agents),
        "hold": str(msg.hold), "executor_lag_s": float(msg.executor_lag_s), "overload": str(msg.overload),
    }


def diagnostics_message(*, name: str, values: dict[str, float | int | str], stamp: Time, ok: bool = True,
                        message: str = "") -> DiagnosticArray:
    """A one-status ``diagnostic_msgs/DiagnosticArray`` (numbers formatted with ``repr``)."""
    status = DiagnosticStatus(level=DiagnosticStatus.OK if ok else DiagnosticStatus.WARN, name=name,
                              message=message, hardware_id=name)
    status.values = [KeyValue(key=k, value=repr(v) if isinstance(v, float) else str(v)) for k, v in values.items()]
    return DiagnosticArray(header=header(stamp, ""), status=[status])


def diagnostics_values(msg: DiagnosticArray, *, names: Collection[str] | None = None) -> dict[str, str]:
    """Key/value pairs of every status in a DiagnosticArray (later statuses win), or only of the statuses
    named in ``names`` (``/diagnostics`` is one topic for the whole domain)."""
    return {kv.key: kv.value for st in msg.status if names is None or st.name in names for kv in st.values}
