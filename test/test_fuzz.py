"""Hypothesis fuzzing of the message conversions and the controller step: 10^4 inputs in the suite.

8000 messages (Odometry 2000, PoseStamped 1000, Detection 3000, Twist/TwistStamped and the
command mapping 2000) and 2000 controller steps on small grids.  For every input: no
unhandled exception, nothing non-finite out, limits kept.  Derandomized (the same inputs in
every run, so CI never fails on a new draw); ``covctl campaign --fuzz N`` explores further with
plain seeded random inputs (:mod:`coverage_controller.tools.fuzz`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from coverage_interfaces.msg import Detection
from geometry_msgs.msg import Point32, Polygon, PoseStamped, Quaternion, Twist, TwistStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry

from coverage_controller.core.config import controller_from_mapping
from coverage_controller.core.controller import CoverageController
from coverage_controller.core.robot_model import ROBOT_MODELS, UNICYCLE, RobotModel
from coverage_controller.interface.detection import detection_to_report
from coverage_controller.interface.frames import COORDINATE_LIMIT, message_stamp, time_message
from coverage_controller.interface.pose import odometry_to_pose, pose_stamped_to_pose
from coverage_controller.interface.twist import twist_to_velocity, velocity_to_twist
from coverage_controller.tools.fuzz import fuzz_one, run_fuzz

FUZZ = dict(deadline=None, derandomize=True, database=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
coord = st.one_of(st.floats(-20, 20), any_float, st.sampled_from([1e300, -1e300, 1e6 + 1, 5e-324, -0.0]))
frames = st.sampled_from(["world", "world", "odom", "", "map", "wörld"])


@st.composite
def quaternions(draw) -> Quaternion:
    kind = draw(st.integers(0, 2))
    if kind == 0:
        yaw = draw(st.floats(-10, 10))
        return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    if kind == 1:
        return Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)
    return Quaternion(x=draw(any_float), y=draw(any_float), z=draw(any_float), w=draw(any_float))


def _fill_header(draw, msg) -> None:
    msg.header.frame_id = draw(frames)
    msg.header.stamp.sec = draw(st.integers(-2**31, 2**31 - 1))
    msg.header.stamp.nanosec = draw(st.integers(0, 10**9 - 1))


@st.composite
def odometries(draw) -> Odometry:
    msg = Odometry()
    _fill_header(draw, msg)
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = draw(coord), draw(coord), \
        draw(coord)
    msg.pose.pose.orientation = draw(quaternions())
    return msg


def _pose_ok(pose, why) -> None:
    if pose is None:
        assert isinstance(why, str) and why and "\n" not in why
    else:
        assert why is None and pose.shape == (3,) and np.all(np.isfinite(pose))
        assert np.abs(pose[:2]).max() <= COORDINATE_LIMIT


@settings(max_examples=2000, **FUZZ)
@given(odometries(), st.sampled_from(["world", None]))
def test_fuzz_odometry(msg: Odometry, frame) -> None:
    _pose_ok(*odometry_to_pose(msg, expected_frame=frame))


@settings(max_examples=1000, **FUZZ)
@given(odometries(), st.sampled_from(["world", None]))
def test_fuzz_pose_stamped(odom: Odometry, frame) -> None:
    msg = PoseStamped(header=odom.header, pose=odom.pose.pose)
    _pose_ok(*pose_stamped_to_pose(msg, expected_frame=frame))
    stamp = message_stamp(msg)
    assert stamp is None or math.isfinite(stamp)


@st.composite
def detections(draw) -> Detection:
    msg = Detection(agent=draw(st.sampled_from(["agent_0", "agent_0", "agent_1", ""])), detected=draw(st.booleans()))
    _fill_header(draw, msg)
    msg.origin.x, msg.origin.y = draw(coord), draw(coord)
    msg.sensor_radius = draw(st.one_of(st.just(0.0), st.floats(0.1, 3.0), any_float))
    rings = draw(st.lists(st.lists(st.tuples(coord, coord), max_size=10), max_size=5))
    msg.regions = [Polygon(points=[Point32(x=x, y=y, z=0.0) for x, y in ring]) for ring in rings]
    return msg


@settings(max_examples=3000, **FUZZ)
@given(detections(), st.sampled_from([0.0, 1.0, 1.5]), st.booleans())
def test_fuzz_detection(msg: Detection, default_radius: float, strict: bool) -> None:
    report, why, dropped = detection_to_report(msg, agent_index=0, expected_agent="agent_0" if strict else None,
                                                  expected_frame="world" if strict else None,
                                                  default_radius=default_radius)
    assert isinstance(dropped, int) and dropped >= 0
    if report is None:
        assert isinstance(why, str) and why and "\n" not in why
        return
    assert why is None and np.all(np.isfinite(report.origin)) and math.isfinite(report.radius) and report.radius > 0
    assert not report.detected or report.polygons
    for ring in report.polygons:
        arr = np.asarray(ring)
        assert arr.ndim == 2 and arr.shape[1] == 2 and len(arr) >= 3 and np.all(np.isfinite(arr))
        assert np.abs(arr).max() <= COORDINATE_LIMIT


@settings(max_examples=2000, **FUZZ)
@given(st.tuples(any_float, any_float, any_float), st.booleans(),
       st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-50, 50)), min_size=1, max_size=6),
       st.floats(0.01, 1.0), st.floats(0.1, 5.0))
def test_fuzz_twist_out(vel, stamped: bool, cmds, lookahead: float, wmax: float) -> None:
    msg = velocity_to_twist(vel, stamped=stamped, stamp=time_message(1.0), frame_id="agent_0/base_link")
    assert isinstance(msg, TwistStamped if stamped else Twist)
    back, why = twist_to_velocity(msg)
    assert why is None and np.all(np.isfinite(back))          # never a non-finite message out
    if np.all(np.isfinite(vel)):
        np.testing.assert_array_equal(back, vel)
    arr = np.array(cmds)
    for model in ROBOT_MODELS:
        out = RobotModel(kind=model, lookahead=lookahead, max_angular_speed=wmax).to_body(arr[:, :2], arr[:, 2])
        assert np.all(np.isfinite(out))
        assert np.all(np.abs(out[:, 0]) <= np.linalg.norm(arr[:, :2], axis=1) * (1 + 1e-12) + 1e-12)
        if model == UNICYCLE:
            assert np.all(np.abs(out[:, 2]) <= wmax) and np.all(out[:, 1] == 0.0)


# --------------------------------------------------------------------------- the controller step

_CONTROLLERS: dict[tuple, CoverageController] = {}


def _controller(n: int, w: float, h: float, gain: float, max_iter: int) -> CoverageController:
    """Controllers on small grids, kept between examples (their detected maps build up)."""
    key = (n, w, h, gain, max_iter)
    if key not in _CONTROLLERS:
        cfg = controller_from_mapping({"d_min": 0.4, "gain": gain, "gamma": 10.0, "rate_hz": 10.0,
                                       "grid_resolution": 0.2, "exploration": {"resolution": 0.4},
                                       "cbf": {"max_iter": max_iter}},
                                      workspace=[[0, 0], [w, 0], [w, h], [0, h]], n_agents=n, sensor_radius=0.8,
                                      max_speed=0.5)
        _CONTROLLERS[key] = CoverageController(cfg)
    return _CONTROLLERS[key]


position = st.one_of(st.floats(-1.0, 5.0), st.floats(-1e5, 1e5), st.sampled_from([0.0, 2.0, 4.0, -0.3]))


@st.composite
def steps(draw):
    n = draw(st.integers(1, 6))
    ctl = _controller(n, draw(st.sampled_from([3.0, 4.0])), draw(st.sampled_from([3.0, 4.0])),
                      draw(st.sampled_from([1.0, 100.0])), draw(st.sampled_from([4000, 2])))
    pos = np.array(draw(st.lists(st.tuples(position, position), min_size=n, max_size=n)))
    active = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    unknown = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n))) & ~active
    pos[unknown] = np.nan
    extra = np.array(draw(st.lists(st.one_of(st.floats(0.0, 1.0), any_float), min_size=n, max_size=n)))
    dets = draw(st.lists(detections(), max_size=3))
    return ctl, pos, active, extra if draw(st.booleans()) else None, dets


@settings(max_examples=2000, **FUZZ)
@given(steps())
def test_fuzz_controller_step(case) -> None:
    ctl, pos, active, extra, dets = case
    reports = []
    for k, msg in enumerate(dets):
        rep, _, _ = detection_to_report(msg, agent_index=k % ctl.n, default_radius=0.8)
        if rep is not None:
            reports.append(rep)
    u, diag = ctl.step(pos, reports, float(ctl.steps) * 0.1, active=active, extra_radius=extra)
    assert u.shape == (ctl.n, 2) and np.all(np.isfinite(u))
    assert np.all(np.linalg.norm(u, axis=1) <= ctl.config.max_speed * (1 + 1e-6))
    assert np.all(u[~active] == 0.0)
    assert isinstance(diag.qp_status, str)


# --------------------------------------------------------------------------- the campaign's plain fuzzer


def test_plain_fuzzer_is_deterministic_and_finds_nothing_in_a_short_run() -> None:
    result = run_fuzz(inputs=600, seed=5, jobs=1)
    assert result["inputs"] == 600 and result["failures"] == 0, result["examples"]
    assert set(result["per_kind"]) == {"odometry", "pose", "detection", "twist", "step"}
    assert [fuzz_one(5, i) for i in range(30)] == [fuzz_one(5, i) for i in range(30)]


@pytest.mark.parametrize("index", [0, 1, 2])
def test_fuzz_one_replays_a_single_input(index: int) -> None:
    kind, problem = fuzz_one(11, index)
    assert kind in {"odometry", "pose", "detection", "twist", "step"} and problem == ""
