"""Plain seeded random fuzzing of the message codecs and the controller step (``covctl campaign --fuzz N``).

Numpy's generator draws every input (no hypothesis: that is ``test/test_fuzz.py``), so 10^6 inputs fit
in minutes; input ``i`` of seed ``s`` comes from ``numpy.random.default_rng([s, i])`` alone and replays
with :func:`fuzz_one` ``(s, i)``.  Kinds (:data:`MIX`): odometry and poses with special values, unit and
degenerate quaternions, other frames; detections with 0..70 regions of 0..12 (sometimes 5000) points;
twists and the robot models' body mapping; and controller steps on small random workspaces with
positions inside, outside, coincident or closer than ``d_min``, random active masks and extra radii.
A failure is an exception, a non-finite output or a broken limit, reported with its ``(seed, index)``.
"""

from __future__ import annotations

import math
import os
import time
import traceback
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
import shapely
from coverage_interfaces.msg import Detection
from geometry_msgs.msg import Point32, Polygon, PoseStamped
from nav_msgs.msg import Odometry

from ..core.config import controller_from_mapping
from ..core.controller import CoverageController
from ..core.robot_model import ROBOT_MODELS, UNICYCLE, RobotModel
from ..interface.detection import detection_to_report
from ..interface.frames import COORDINATE_LIMIT, message_stamp, time_message
from ..interface.pose import odometry_to_pose, pose_stamped_to_pose
from ..interface.twist import twist_to_velocity, velocity_to_twist

__all__ = ["MIX", "STEPS_PER_CONTROLLER", "fuzz_one", "run_fuzz"]

#: share of each kind among the inputs
MIX: tuple[tuple[str, float], ...] = (("odometry", 0.25), ("pose", 0.10), ("detection", 0.30), ("twist", 0.20),
                                      ("step", 0.15))
STEPS_PER_CONTROLLER = 40
_CHUNK = 2000

_SPECIAL = (math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, -0.0, 0.0, 1e6 + 1.0, -1e6 - 1.0, 1e15,
            2.0**31, 5e-324)


def _value(rng: np.random.Generator, scale: float = 10.0) -> float:
    """A float: mostly ordinary, sometimes special."""
    r = rng.random()
    if r < 0.7:
        return float(rng.normal(0.0, scale))
    if r < 0.85:
        return float(rng.uniform(-1e4, 1e4))
    return float(_SPECIAL[int(rng.integers(len(_SPECIAL)))])


def _frame(rng: np.random.Generator) -> str:
    return str(rng.choice(["world", "world", "world", "odom", "", "map", "wörld", "/world"]))


def _stamp(rng: np.random.Generator, msg: Any) -> None:
    msg.header.stamp.sec = int(rng.integers(-2**31, 2**31)) if rng.random() < 0.3 else int(rng.integers(0, 1000))
    msg.header.stamp.nanosec = int(rng.integers(0, 10**9))


def _quaternion(rng: np.random.Generator, q: Any) -> None:
    r = rng.random()
    if r < 0.1:
        q.x = q.y = q.z = q.w = 0.0
    elif r < 0.6:
        yaw = float(rng.uniform(-10, 10))
        q.x, q.y, q.z, q.w = 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)
    else:
        q.x, q.y, q.z, q.w = (_value(rng, 1.0) for _ in range(4))


def _check_pose(pose: Any, why: Any) -> str:
    if pose is None:
        return "" if isinstance(why, str) and why and "\n" not in why else f"refused without a one-line reason: {why!r}"
    if why is not None:
        return f"a pose and a reason: {why!r}"
    arr = np.asarray(pose, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        return f"non-finite or malformed pose {arr!r}"
    if np.abs(arr[:2]).max() > COORDINATE_LIMIT:
        return f"pose beyond the coordinate limit {arr!r}"
    return ""


def _fuzz_odometry(rng: np.random.Generator) -> str:
    msg = Odometry()
    msg.header.frame_id = _frame(rng)
    _stamp(rng, msg)
    p = msg.pose.pose.position
    p.x, p.y, p.z = _value(rng), _value(rng), _value(rng)
    _quaternion(rng, msg.pose.pose.orientation)
    expected = "world" if rng.random() < 0.8 else None
    pose, why = odometry_to_pose(msg, expected_frame=expected)
    return _check_pose(pose, why)


def _fuzz_pose(rng: np.random.Generator) -> str:
    msg = PoseStamped()
    msg.header.frame_id = _frame(rng)
    _stamp(rng, msg)
    msg.pose.position.x, msg.pose.position.y = _value(rng), _value(rng)
    _quaternion(rng, msg.pose.orientation)
    pose, why = pose_stamped_to_pose(msg, expected_frame="world" if rng.random() < 0.8 else None)
    if not _check_pose(pose, why):
        stamp = message_stamp(msg)
        if stamp is not None and not math.isfinite(stamp):
            return f"non-finite stamp {stamp!r}"
    return _check_pose(pose, why)


def random_detection(rng: np.random.Generator, *, agent: str = "agent_0", centre: tuple[float, float] = (0.0, 0.0),
                     radius: float = 1.0) -> Any:
    """A ``coverage_interfaces/Detection``, from sensible (around ``centre``) to garbage."""
    msg = Detection()
    msg.header.frame_id = _frame(rng)
    _stamp(rng, msg)
    msg.agent = agent if rng.random() < 0.9 else str(rng.choice(["", "agent_9", "x" * 300]))
    msg.detected = bool(rng.random() < 0.6)
    sane = rng.random() < 0.6
    if sane:
        msg.origin.x, msg.origin.y = centre[0] + float(rng.normal(0, 0.3)), centre[1] + float(rng.normal(0, 0.3))
        msg.sensor_radius = float(rng.choice([0.0, radius, radius * rng.uniform(0.5, 1.5)]))
    else:
        msg.origin.x, msg.origin.y = _value(rng), _value(rng)
        msg.sensor_radius = _value(rng, 2.0)
    n_regions = int(rng.integers(0, 4)) if rng.random() < 0.95 else int(rng.integers(0, 70))
    regions = []
    for _ in range(n_regions):
        k = int(rng.integers(0, 12)) if rng.random() < 0.995 else 5000
        if sane and rng.random() < 0.7:
            ang = np.sort(rng.uniform(0, 2 * math.pi, k))
            rad = rng.uniform(0.0, 1.2 * radius, k)
            xs = msg.origin.x + rad * np.cos(ang)
            ys = msg.origin.y + rad * np.sin(ang)
        else:
            xs = np.array([_value(rng) for _ in range(min(k, 16))] + list(rng.normal(0, 5, max(k - 16, 0))))
            ys = np.array([_value(rng) for _ in range(min(k, 16))] + list(rng.normal(0, 5, max(k - 16, 0))))
        regions.append(Polygon(points=[Point32(x=float(x), y=float(y), z=0.0) for x, y in zip(xs, ys)]))
    msg.regions = regions
    return msg


def _check_report(report: Any, why: Any, dropped: int) -> str:
    if not (isinstance(dropped, int) and dropped >= 0):
        return f"bad dropped-polygon count {dropped!r}"
    if report is None:
        return "" if isinstance(why, str) and why and "\n" not in why else f"refused without a one-line reason: {why!r}"
    if not (np.all(np.isfinite(report.origin)) and math.isfinite(report.radius) and report.radius > 0):
        return f"report with a bad origin or radius {report.origin!r} {report.radius!r}"
    for ring in report.polygons:
        arr = np.asarray(ring, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 3 or not np.all(np.isfinite(arr)):
            return f"report with a malformed ring of shape {arr.shape}"
    if report.detected and not report.polygons:
        return "a detected report without polygons"
    return ""


def _fuzz_detection(rng: np.random.Generator) -> str:
    msg = random_detection(rng)
    report, why, dropped = detection_to_report(msg, agent_index=0, expected_agent="agent_0" if rng.random() < 0.8
                                                  else None, expected_frame="world" if rng.random() < 0.8 else None,
                                                  default_radius=float(rng.choice([0.0, 1.0, 1.5])))
    return _check_report(report, why, dropped)


def _fuzz_twist(rng: np.random.Generator) -> str:
    vel = [_value(rng, 1.0) for _ in range(3)]
    for stamped in (False, True):
        msg = velocity_to_twist(vel, stamped=stamped, stamp=time_message(1.0), frame_id="a/base_link")
        back, why = twist_to_velocity(msg)
        if back is None or not np.all(np.isfinite(back)):
            return f"velocity_to_twist({vel!r}) gave a non-finite message"
        if np.all(np.isfinite(vel)) and not np.allclose(back, vel, rtol=1e-12, atol=0.0):
            return f"velocity_to_twist({vel!r}) changed a finite velocity to {back!r}"
    n = int(rng.integers(1, 6))
    u = rng.normal(0, 1, (n, 2)) * float(rng.choice([1e-6, 0.5, 100.0]))
    yaws = rng.uniform(-50, 50, n)
    wmax = float(rng.uniform(0.1, 5.0))
    for model in ROBOT_MODELS:
        robot = RobotModel(kind=model, lookahead=float(rng.uniform(0.01, 0.5)), max_angular_speed=wmax)
        out = robot.to_body(u, yaws)
        if out.shape != (n, 3) or not np.all(np.isfinite(out)):
            return f"RobotModel({model}).to_body gave non-finite output"
        if model == UNICYCLE and np.abs(out[:, 2]).max() > wmax * (1 + 1e-12):
            return "unicycle angular speed above the limit"
        if np.abs(out[:, 0]).max() > np.linalg.norm(u, axis=1).max() * (1 + 1e-9) + 1e-15:
            return "forward speed above the commanded speed"
    return ""


# --------------------------------------------------------------------------- controller step


class _StepFuzzer:
    """A random small controller, stepped with random inputs; replaced every STEPS_PER_CONTROLLER steps."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.n = int(rng.integers(1, 9))
        w, h = float(rng.uniform(2.0, 6.0)), float(rng.uniform(2.0, 6.0))
        if rng.random() < 0.5:
            ws = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]
        else:  # a convex pentagon-ish hull
            ang = np.sort(rng.uniform(0, 2 * math.pi, 7))
            pts = np.column_stack([w / 2 + w / 2 * np.cos(ang), h / 2 + h / 2 * np.sin(ang)])
            hull = shapely.convex_hull(shapely.MultiPoint(pts))
            ws = np.asarray(hull.exterior.coords)[:-1].tolist() if hull.area > 0.5 else [[0, 0], [w, 0], [w, h],
                                                                                          [0, h]]
        rate = float(rng.choice([5.0, 10.0, 20.0]))
        data: dict[str, Any] = {
            "d_min": float(rng.uniform(0.1, 0.8)), "gain": float(rng.uniform(0.1, 200.0)),
            "gamma": float(rng.uniform(0.05, 1.0)) * rate, "rate_hz": rate,
            "grid_resolution": float(rng.choice([0.1, 0.2])),
            "exploration": {"resolution": 0.4},
            "density": {"center": str(rng.choice(["agent", "detection"]))},
        }
        if rng.random() < 0.2:
            data["cbf"] = {"max_iter": int(rng.integers(1, 30))}       # make the QP fail now and then
        self.max_speed = float(rng.uniform(0.1, 1.5))
        self.radius = float(rng.uniform(0.3, 1.5))
        self.config = controller_from_mapping(data, workspace=ws, n_agents=self.n, sensor_radius=self.radius,
                                              max_speed=self.max_speed)
        self.ctl = CoverageController(self.config)
        self.ws = np.asarray(self.config.workspace)
        self.lo, self.hi = self.ws.min(axis=0), self.ws.max(axis=0)
        self.t = 0.0

    def positions(self, rng: np.random.Generator) -> np.ndarray:
        size = self.hi - self.lo
        kind = rng.random()
        if kind < 0.5:
            pos = self.lo + rng.random((self.n, 2)) * size
        elif kind < 0.7:                               # near and outside the edges
            pos = self.lo - 0.5 + rng.random((self.n, 2)) * (size + 1.0)
        elif kind < 0.8:                               # far outside
            pos = rng.normal(0, 1, (self.n, 2)) * float(rng.choice([10.0, 1e3, 1e5]))
        else:                                          # bunched up: closer than d_min, sometimes coincident
            c = self.lo + rng.random(2) * size
            pos = c + rng.normal(0, self.config.d_min * float(rng.choice([0.0, 0.1, 0.5])), (self.n, 2))
        return pos

    def step(self, rng: np.random.Generator) -> str:
        pos = self.positions(rng)
        active = rng.random(self.n) < 0.85 if rng.random() < 0.5 else np.ones(self.n, dtype=bool)
        unknown = ~active & (rng.random(self.n) < 0.5)
        pos[unknown] = np.nan
        extra = None
        if rng.random() < 0.5:
            extra = np.where(np.isfinite(pos[:, 0]), rng.exponential(0.05, self.n), 0.0)
            if rng.random() < 0.05:
                extra[int(rng.integers(self.n))] = float(rng.choice([math.nan, math.inf, 50.0]))
        reports = []
        for i in range(self.n):
            if rng.random() < 0.6:
                centre = tuple(pos[i]) if np.all(np.isfinite(pos[i])) else (0.0, 0.0)
                msg = random_detection(rng, agent=f"agent_{i}", centre=centre, radius=self.radius)
                msg.header.frame_id = "world"
                rep, _, _ = detection_to_report(msg, agent_index=i, expected_agent=None, expected_frame="world",
                                                   default_radius=self.radius)
                if rep is not None:
                    reports.append(rep)
        self.t += self.config.period
        u, diag = self.ctl.step(pos, reports, self.t, active=active, extra_radius=extra)
        u = np.asarray(u)
        if u.shape != (self.n, 2) or not np.all(np.isfinite(u)):
            return f"non-finite or malformed commands {u!r}"
        speed = np.linalg.norm(u, axis=1)
        if speed.max(initial=0.0) > self.max_speed * (1 + 1e-6):
            return f"command speed {speed.max():.6g} above max_speed {self.max_speed:.6g}"
        if np.any(u[~active] != 0.0):
            return "an inactive agent got a non-zero command"
        if not isinstance(diag.qp_status, str):
            return "no QP status"
        vel = RobotModel(kind=UNICYCLE, max_angular_speed=2.0).to_body(u, rng.uniform(-4, 4, self.n))
        if not np.all(np.isfinite(vel)):
            return "non-finite unicycle velocities"
        return ""


# --------------------------------------------------------------------------- driver


def _kind(rng: np.random.Generator) -> str:
    r = rng.random()
    acc = 0.0
    for kind, share in MIX:
        acc += share
        if r < acc:
            return kind
    return MIX[-1][0]


_FUZZERS: dict[str, Callable[[np.random.Generator, Any], str]] = {
    "odometry": _fuzz_odometry, "pose": _fuzz_pose, "detection": _fuzz_detection, "twist": _fuzz_twist,
}


def fuzz_one(seed: int, index: int, *, stepper: _StepFuzzer | None = None) -> tuple[str, str]:
    """Input ``index`` of campaign ``seed``: ``(kind, problem)``, problem ``""`` when it passed.

    A ``step`` input replayed alone runs on a fresh controller drawn from the same generator.
    """
    rng = np.random.default_rng([seed, index])
    kind = _kind(rng)
    try:
        if kind == "step":
            if stepper is None:
                stepper = _StepFuzzer(rng)
            return kind, stepper.step(rng)
        return kind, _FUZZERS[kind](rng)
    except Exception as exc:  # noqa: BLE001 - an unhandled exception is what we look for
        tb = traceback.extract_tb(exc.__traceback__)[-1]
        return kind, f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]} ({tb.filename}:{tb.lineno})"


def _chunk(args: tuple[int, int, int]) -> dict[str, Any]:
    seed, start, stop = args
    counts: Counter[str] = Counter()
    failures: list[dict[str, Any]] = []
    stepper: _StepFuzzer | None = None
    steps_on_it = 0
    for i in range(start, stop):
        rng_peek = np.random.default_rng([seed, i])
        if _kind(rng_peek) == "step" and (stepper is None or steps_on_it >= STEPS_PER_CONTROLLER):
            stepper = _StepFuzzer(np.random.default_rng([seed, i, 1]))
            steps_on_it = 0
        kind, problem = fuzz_one(seed, i, stepper=stepper)
        if kind == "step":
            steps_on_it += 1
        counts[kind] += 1
        if problem:
            counts["failures"] += 1
            if len(failures) < 20:
                failures.append({"seed": seed, "index": i, "kind": kind, "problem": problem})
    return {"counts": dict(counts), "failures": failures}


def run_fuzz(*, inputs: int, seed: int = 0, jobs: int | None = None,
             progress: Callable[[int, int, float], None] | None = None) -> dict[str, Any]:
    """Run ``inputs`` random inputs in chunks over ``jobs`` processes.

    Returns
    -------
    dict
        ``inputs``, ``per_kind`` (counts), ``failures`` (count), ``examples`` (up to 20, each with
        ``seed`` and ``index`` for :func:`fuzz_one`), ``wall_time_s``, ``inputs_per_s``.
    """
    t0 = time.perf_counter()
    chunks = [(seed, s, min(s + _CHUNK, inputs)) for s in range(0, inputs, _CHUNK)]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(chunks) or 1))
    per_kind: Counter[str] = Counter()
    examples: list[dict[str, Any]] = []
    done = 0
    if jobs == 1:
        results = map(_chunk, chunks)
        pool = None
    else:
        pool = ProcessPoolExecutor(max_workers=jobs)
        results = pool.map(_chunk, chunks)
    try:
        for (_, start, stop), r in zip(chunks, results):
            per_kind.update(r["counts"])
            examples.extend(r["failures"][: max(0, 20 - len(examples))])
            done += stop - start
            if progress is not None:
                progress(done, inputs, time.perf_counter() - t0)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    wall = time.perf_counter() - t0
    failures = per_kind.pop("failures", 0)
    return {"inputs": done, "seed": seed, "jobs": jobs, "per_kind": dict(sorted(per_kind.items())),
            "failures": int(failures), "examples": examples, "wall_time_s": round(wall, 3),
            "inputs_per_s": round(done / wall, 1) if wall > 0 else None}
