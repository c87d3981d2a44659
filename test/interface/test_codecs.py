"""Round trips of the message codecs (pure: no context, no spinning)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import Point, Point32, Polygon, PoseStamped, Quaternion, Twist, TwistStamped, Vector3
from nav_msgs.msg import Odometry

from coverage_controller.core.controller import CoverageController
from coverage_controller.core.detected import SensorReport
from coverage_controller.interface import _cdr
from coverage_controller.interface._cdr import RawDecoder
from coverage_controller.interface.detection import (
    detection_cdr,
    detection_to_report,
    report_from_cdr,
    report_to_detection,
)
from coverage_controller.interface.frames import (
    base_link,
    clock_message,
    header,
    header_stamp_ns,
    message_stamp,
    stamp_to_seconds,
    time_message,
    yaw_to_quaternion,
)
from coverage_controller.interface.pose import (
    odometry_cdr,
    odometry_message,
    odometry_to_pose,
    pose_array_cdr,
    pose_array_message,
    pose_array_to_poses,
    pose_from_cdr,
    pose_stamped_to_pose,
)
from coverage_controller.interface.status import diagnostics_message, diagnostics_values, status_message
from coverage_controller.interface.twist import twist_cdr, twist_to_velocity, velocity_from_cdr, velocity_to_twist
from coverage_controller.interface.viz import coverage_markers, density_grid, grid_to_density
from coverage_controller.scenarios import load_scenario
from sim_agents.world import World

STAMP = time_message(12.345)


def _odom(x: float = 1.0, y: float = 2.0, yaw: float = 0.3, frame: str = "world") -> Odometry:
    return odometry_message(position=(x, y), yaw=yaw, velocity=(0.1, 0.0, 0.2), stamp=STAMP, frame_id=frame,
                               child_frame_id=base_link("agent_3"))


def test_time_round_trip() -> None:
    assert stamp_to_seconds(time_message(12.345)) == pytest.approx(12.345, abs=1e-9)
    assert time_message(-1.0).sec == 0
    assert stamp_to_seconds(clock_message(3.5).clock) == 3.5


@pytest.mark.parametrize("yaw", [0.0, 0.5, -2.0, math.pi - 1e-6, 3.0])
def test_odometry_round_trip(yaw: float) -> None:
    msg = _odom(yaw=yaw)
    assert msg.header.frame_id == "world"
    assert msg.child_frame_id == "agent_3/base_link"
    pose, why = odometry_to_pose(msg, expected_frame="world")
    assert why is None
    np.testing.assert_allclose(pose[:2], [1.0, 2.0])
    assert math.remainder(pose[2] - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_odometry_non_unit_quaternion_is_normalised() -> None:
    msg = _odom()
    msg.pose.pose.orientation = Quaternion(x=0.0, y=0.0, z=2 * math.sin(0.4), w=2 * math.cos(0.4))
    pose, why = odometry_to_pose(msg)
    assert why is None and pose[2] == pytest.approx(0.8)


@pytest.mark.parametrize("breaker, reason", [
    (lambda m: setattr(m.pose.pose.position, "x", math.nan), "position is not finite"),
    (lambda m: setattr(m.pose.pose.position, "y", math.inf), "position is not finite"),
    (lambda m: setattr(m.pose.pose, "orientation", Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)), "zero quaternion"),
    (lambda m: setattr(m.pose.pose.orientation, "w", math.nan), "orientation is not finite"),
    (lambda m: setattr(m.header, "frame_id", "odom"), "not the world frame"),
])
def test_odometry_garbage_is_refused_with_a_reason(breaker, reason: str) -> None:
    msg = _odom()
    breaker(msg)
    pose, why = odometry_to_pose(msg, expected_frame="world")
    assert pose is None
    assert reason in why and "\n" not in why


def test_pose_stamped() -> None:
    msg = PoseStamped()
    msg.header.frame_id = "map"
    msg.pose.position.x, msg.pose.position.y = 4.0, -1.0
    msg.pose.orientation = yaw_to_quaternion(1.0)
    pose, why = pose_stamped_to_pose(msg, expected_frame="map")
    np.testing.assert_allclose(pose, [4.0, -1.0, 1.0])
    assert pose_stamped_to_pose(msg, expected_frame="world")[0] is None


def test_detection_round_trip_from_the_world() -> None:
    sc = load_scenario("paper_two_areas")
    world = World(targets=sc.targets, positions=np.array([[2.0, 7.0], [5.0, 5.0]]), sensor_radius=1.0,
                  max_speed=0.5)
    for rep in world.sense():
        msg = report_to_detection(rep, agent=f"agent_{rep.agent}", stamp=STAMP, frame_id="world")
        back, why, dropped = detection_to_report(msg, agent_index=rep.agent, expected_agent=f"agent_{rep.agent}",
                                                    expected_frame="world")
        assert why is None and dropped == 0
        assert back.detected == rep.detected and back.radius == rep.radius
        assert back.origin == pytest.approx(rep.origin)
        assert len(back.polygons) == len(rep.polygons)
        for a, b in zip(back.polygons, rep.polygons):
            np.testing.assert_allclose(a, b, atol=1e-5)  # Point32 is float32
    assert world.sense()[0].detected and not world.sense()[1].detected


def test_detection_drops_garbage_polygons() -> None:
    good = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    rep = SensorReport(agent=0, origin=(0.5, 0.5), radius=1.0, detected=True, polygons=(good,))
    msg = report_to_detection(rep, agent="agent_0", stamp=STAMP, frame_id="world")
    msg.regions.append(Polygon(points=[Point32(x=0.0, y=0.0), Point32(x=1.0, y=1.0)]))            # 2 points
    msg.regions.append(Polygon(points=[Point32(x=0.0, y=0.0), Point32(x=math.nan, y=1.0),
                                       Point32(x=1.0, y=0.0)]))                                    # NaN
    msg.regions.append(Polygon(points=[Point32(x=0.0, y=0.0), Point32(x=1.0, y=1.0),
                                       Point32(x=2.0, y=2.0)]))                                    # no area
    back, why, dropped = detection_to_report(msg, agent_index=0)
    assert why is None and dropped == 3
    assert len(back.polygons) == 1 and back.detected


def test_detection_refusals() -> None:
    rep = SensorReport(agent=0, origin=(0.5, 0.5), radius=1.0, detected=True,
                       polygons=(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),))
    msg = report_to_detection(rep, agent="agent_0", stamp=STAMP, frame_id="world")
    assert "agent_1" in detection_to_report(msg, agent_index=1, expected_agent="agent_1")[1]
    assert "world frame" in detection_to_report(msg, agent_index=0, expected_frame="map")[1]
    msg.regions = [Polygon(points=[Point32(x=0.0, y=0.0)])]
    report, why, dropped = detection_to_report(msg, agent_index=0)
    assert report is None and "malformed" in why and dropped == 1  # would erase the footprint
    msg.origin.x = math.inf
    assert "origin" in detection_to_report(msg, agent_index=0)[1]
    msg.origin.x, msg.sensor_radius = 0.0, 0.0
    msg.detected, msg.regions = False, []
    report, why, _ = detection_to_report(msg, agent_index=0, default_radius=1.5)
    assert report.radius == 1.5 and not report.detected
    assert detection_to_report(msg, agent_index=0)[0] is None  # no radius anywhere


@pytest.mark.parametrize("stamped", [False, True])
def test_twist_round_trip(stamped: bool) -> None:
    msg = velocity_to_twist((0.3, -0.2, 0.7), stamped=stamped, stamp=STAMP, frame_id="agent_0/base_link")
    assert isinstance(msg, TwistStamped if stamped else Twist)
    if stamped:
        assert msg.header.frame_id == "agent_0/base_link" and msg.header.stamp == STAMP
    vel, why = twist_to_velocity(msg)
    assert why is None
    np.testing.assert_allclose(vel, [0.3, -0.2, 0.7])
    stop = velocity_to_twist((math.nan, 0.0, 0.0), stamped=stamped)   # never a non-finite message out
    np.testing.assert_array_equal(twist_to_velocity(stop)[0], [0.0, 0.0, 0.0])
    bad = Twist()
    bad.linear.x = math.nan
    assert twist_to_velocity(TwistStamped(twist=bad) if stamped else bad)[0] is None


def test_status_markers_and_density() -> None:
    sc = load_scenario("paper_two_areas")
    ctl = CoverageController(sc.controller)
    world = World(targets=sc.targets, positions=np.array(sc.agents.positions), sensor_radius=1.0, max_speed=0.5)
    for _ in range(20):
        u, diag = ctl.step(world.positions, world.sense(), 0.0)
        world.step(u, 0.05)
    names = list(sc.agents.names)
    st = status_message(diag, agents=names, step=7, stamp=STAMP, frame_id="world", stale=["agent_2"])
    assert st.agents == names and st.step == 7 and st.stale_agents == ["agent_2"]
    assert len(st.mass) == len(st.goals) == len(st.centroids) == len(st.sensing) == len(st.assignment) == 10
    assert st.cost == pytest.approx(diag.cost) and st.min_pairwise_distance == pytest.approx(diag.min_distance)
    assert st.goals[3].x == pytest.approx(diag.goal[3, 0])

    dens = ctl.density_raster(world.positions)
    grid = density_grid(dens, inside=ctl.fine.inside, origin=ctl.fine.origin, resolution=ctl.fine.resolution,
                           stamp=STAMP, frame_id="world")
    assert (grid.info.height, grid.info.width) == dens.shape
    cells = np.asarray(grid.data, dtype=np.int8)
    assert cells.min() >= -1 and cells.max() == (100 if dens.max() > 0 else 0)
    back, origin, res = grid_to_density(grid)
    np.testing.assert_allclose(origin, ctl.fine.origin)
    if dens.max() > 0:
        np.testing.assert_allclose(back, dens / dens.max(), atol=0.006)

    cells_xy = ctl.fine.centres(np.flatnonzero(ctl.map.detected.ravel()))
    ma = coverage_markers(positions=world.positions, workspace=sc.workspace, centroids=diag.centroid,
                             goals=diag.goal, sensor_radius=1.0, detected_cells=cells_xy,
                             resolution=ctl.fine.resolution, stamp=STAMP, frame_id="world")
    by_ns = {}
    for m in ma.markers[1:]:
        by_ns.setdefault(m.ns, []).append(m)
    assert len(by_ns["voronoi"]) == 10 and len(by_ns["sensor"]) == 10
    assert all(len(m.points) >= 4 for m in by_ns["voronoi"])
    assert len(by_ns["detected"][0].points) == len(cells_xy)
    assert all(m.header.frame_id == "world" for m in ma.markers)


def test_ground_truth_pose_array_round_trip() -> None:
    pos = np.array([[1.0, 2.0], [3.0, 4.0]])
    msg = pose_array_message(positions=pos, yaws=np.array([0.0, 1.0]), stamp=STAMP, frame_id="world")
    poses, why = pose_array_to_poses(msg)
    np.testing.assert_allclose(poses, [[1.0, 2.0, 0.0], [3.0, 4.0, 1.0]])
    msg.poses[1].orientation = Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)
    assert "pose 1" in pose_array_to_poses(msg)[1]


def test_diagnostics_round_trip() -> None:
    msg = diagnostics_message(name="x", values={"step_time_ms": 1.25, "step": 3}, stamp=STAMP)
    vals = diagnostics_values(msg)
    assert float(vals["step_time_ms"]) == 1.25 and vals["step"] == "3"


# --------------------------------------------------------------------------- reuse and raw decoding


def _reports_of_random_worlds(seed: int = 3) -> list[SensorReport]:
    sc = load_scenario("swarm_200")
    rng = np.random.default_rng(seed)
    reports = []
    for _ in range(3):
        pos = rng.uniform(0.0, 40.0, (sc.agents.n, 2))
        reports += World(targets=sc.targets, positions=pos, sensor_radius=1.0, max_speed=0.5).sense()
    assert sum(r.detected for r in reports) > 20 and sum(not r.detected for r in reports) > 20
    return reports


def test_the_cdr_writers_give_what_rclpy_serialises() -> None:
    """odometry_cdr, detection_cdr, pose_array_cdr and twist_cdr (what the nodes publish) against rclpy's
    serialisation of the message functions' messages, compared as received (CDR padding is not zeroed, so the
    bytes themselves may differ)."""
    from coverage_interfaces.msg import Detection
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message, serialize_message

    def received(data: bytes, kind: type):
        return deserialize_message(data, kind)

    rng = np.random.default_rng(0)
    reports = _reports_of_random_worlds()
    for k, rep in enumerate(reports[:300]):
        stamp = time_message(0.05 * k)
        kw = dict(position=rng.normal(size=2), yaw=rng.uniform(-4, 4), velocity=rng.normal(size=3), stamp=stamp,
                  frame_id=["world", "map", ""][k % 3], child_frame_id=f"agent_{k}/base_link",
                  position_variance=[0.0, 0.01][k % 2])
        assert received(odometry_cdr(**kw), Odometry) == received(serialize_message(odometry_message(**kw)),
                                                                     Odometry)
        agent = ["agent_7", "ä", ""][k % 3]
        assert received(detection_cdr(rep, agent=agent, stamp=stamp, frame_id="world"), Detection) == received(
            serialize_message(report_to_detection(rep, agent=agent, stamp=stamp, frame_id="world")), Detection)
        vel = [*rng.normal(size=2), [rng.normal(), math.nan][k % 5 == 0]]
        for stamped, kind in ((False, Twist), (True, TwistStamped)):
            assert received(twist_cdr(vel, stamped=stamped, stamp=stamp, frame_id="b"), kind) == received(
                serialize_message(velocity_to_twist(vel, stamped=stamped, stamp=stamp, frame_id="b")), kind)
        positions, yaws = rng.normal(size=(k % 6, 2)), rng.normal(size=k % 6)
        assert received(pose_array_cdr(positions=positions, yaws=yaws, stamp=stamp, frame_id="world"),
                        PoseArray) == received(serialize_message(pose_array_message(
                            positions=positions, yaws=yaws, stamp=stamp, frame_id="world")), PoseArray)


def _same_report(a, b) -> None:
    assert a[1:] == b[1:], (a, b)
    if a[0] is None:
        assert b[0] is None
        return
    assert (a[0].agent, a[0].origin, a[0].radius, a[0].detected) == (b[0].agent, b[0].origin, b[0].radius,
                                                                     b[0].detected)
    assert len(a[0].polygons) == len(b[0].polygons)
    for p, q in zip(a[0].polygons, b[0].polygons):
        assert p.dtype == q.dtype and p.shape == q.shape and np.array_equal(p, q)


def _big_endian(msg, type_name: str) -> bytes:
    from rclpy.serialization import serialize_message

    from coverage_controller.interface.types import typestore

    store = typestore()
    ours = store.deserialize_cdr(serialize_message(msg), type_name)
    return bytes(store.serialize_cdr(ours, type_name, little_endian=False))


def _garbage_detections() -> list:
    from coverage_interfaces.msg import Detection

    def det(regions, *, agent="agent_7", frame="world", detected=True, origin=(1.0, 2.0), radius=1.0):
        return Detection(header=header(STAMP, frame), agent=agent, detected=detected,
                         origin=Point(x=float(origin[0]), y=float(origin[1]), z=0.0), sensor_radius=radius,
                         regions=[Polygon(points=[Point32(x=float(x), y=float(y), z=0.0) for x, y in r])
                                  for r in regions])

    tri = [(1, 1), (2, 1), (2, 2)]
    return [det([tri]), det([tri + [(1, 1)]]), det([[(0, 0), (1, 1), (2, 2), (0, 0)]]), det([[(1, 1), (1, 1)]]),
            det([[(math.nan, 1), (2, 1), (2, 2)]]), det([[(1e7, 1), (2, 1), (2, 2)]]), det([]), det([], detected=False),
            det([tri], agent="agent_8"), det([tri], frame="odom"), det([tri], origin=(math.inf, 0.0)),
            det([tri], radius=0.0), det([tri], radius=50.0), det([tri], radius=math.nan), det([tri] * 65),
            det([tri, [(1, 1), (1, 1)]]), det([[(float(i), float(i * i % 7)) for i in range(5000)]])]


def test_cdr_readers_decide_as_the_message_functions() -> None:
    """pose/report/velocity_from_cdr (the nodes' raw subscriptions) against rclpy's message and the functions
    on it, on random and garbage messages, little-endian (the fast path) and big-endian (RawDecoder)."""
    from coverage_interfaces.msg import Detection
    from rclpy.serialization import deserialize_message, serialize_message

    rng = np.random.default_rng(5)
    detections = [report_to_detection(r, agent="agent_7", stamp=STAMP, frame_id="world")
                  for r in _reports_of_random_worlds(seed=4)] + _garbage_detections()
    for msg in detections:
        want = detection_to_report(deserialize_message(serialize_message(msg), Detection), agent_index=7,
                                      expected_agent="agent_7", expected_frame="world", default_radius=1.0)
        for raw in (serialize_message(msg), _big_endian(msg, "coverage_interfaces/msg/Detection")):
            report, stamp_ns, *rest = report_from_cdr(raw, agent_index=7, expected_agent="agent_7",
                                                         expected_frame="world", default_radius=1.0)
            _same_report((report, *rest), want)
            assert stamp_ns == header_stamp_ns(msg)
    for k in range(300):
        yaw = rng.uniform(-4, 4)
        x, y = rng.choice([rng.normal(), math.nan, math.inf, 3e6]), rng.normal()
        msg = _odom(x=x, y=y, yaw=yaw, frame=["world", "odom"][k % 7 == 0])
        if k % 11 == 0:
            msg.pose.pose.orientation = Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)
        if k % 13 == 0:
            msg.header.stamp = time_message(0.0)
        stamped = PoseStamped(header=msg.header, pose=msg.pose.pose)
        for m, kind in ((msg, Odometry), (stamped, PoseStamped)):
            back = deserialize_message(serialize_message(m), kind)
            want = (odometry_to_pose if kind is Odometry else pose_stamped_to_pose)(back, expected_frame="world")
            for raw in (serialize_message(m), _big_endian(m, {Odometry: "nav_msgs/msg/Odometry",
                                                               PoseStamped: "geometry_msgs/msg/PoseStamped"}[kind])):
                pose, stamp, why = pose_from_cdr(raw, msg_type=kind, expected_frame="world")
                assert why == want[1] and (pose is None) == (want[0] is None)
                if pose is not None:
                    np.testing.assert_array_equal(pose, want[0])
                    assert stamp == message_stamp(back)
        vel = (rng.choice([rng.normal(), math.nan]), rng.normal(), rng.normal())
        for is_stamped in (False, True):
            tw = Twist(linear=Vector3(x=vel[0], y=vel[1], z=0.0), angular=Vector3(x=0.0, y=0.0, z=vel[2]))
            m = TwistStamped(header=header(STAMP, "b"), twist=tw) if is_stamped else tw
            want = twist_to_velocity(m)
            got, stamp_ns, why = velocity_from_cdr(serialize_message(m), stamped=is_stamped)
            assert why == want[1] and (got is None) == (want[0] is None)
            if got is not None:
                np.testing.assert_array_equal(got, want[0])
                assert stamp_ns == (header_stamp_ns(m) if is_stamped else None)


@pytest.mark.parametrize("data", [b"", b"\x00\x01\x00\x00", b"\x07\x07\x00\x00" + bytes(60), b"\x00\x01\x00\x00\xff"])
def test_bytes_that_are_no_message_are_refused_with_a_reason(data: bytes) -> None:
    msg, why = RawDecoder(Odometry)(data)
    assert msg is None and why.startswith("undecodable nav_msgs/msg/Odometry: ") and "\n" not in why
    pose, stamp, why = pose_from_cdr(data, msg_type=Odometry)
    assert pose is None and stamp is None and why.startswith("undecodable nav_msgs/msg/Odometry: ")
    report, stamp_ns, why, _ = report_from_cdr(data, agent_index=0)
    assert report is None and stamp_ns is None and why.startswith("undecodable coverage_interfaces/msg/Detection: ")
    vel, _, why = velocity_from_cdr(data, stamped=True)
    assert vel is None and why.startswith("undecodable geometry_msgs/msg/TwistStamped: ")


def test_a_truncated_message_is_refused_though_its_fields_in_use_are_there() -> None:
    from rclpy.serialization import serialize_message

    odom = serialize_message(_odom())
    detection = serialize_message(report_to_detection(
        SensorReport(agent=0, origin=(0.0, 0.0), radius=1.0, detected=True, polygons=(np.eye(3)[:, :2] + 1,)),
        agent="a", stamp=STAMP, frame_id="world"))
    twist = serialize_message(TwistStamped())
    assert pose_from_cdr(odom, msg_type=Odometry)[2] is None                     # whole, they are read
    assert report_from_cdr(detection, agent_index=0)[2] is None
    assert velocity_from_cdr(twist, stamped=True)[2] is None
    assert pose_from_cdr(odom[:-9], msg_type=Odometry)[2].startswith("undecodable")   # the twist part cut
    assert report_from_cdr(detection[:-3], agent_index=0)[2].startswith("undecodable")
    assert velocity_from_cdr(twist[:-5], stamped=True)[2].startswith("undecodable")


def test_little_endian_messages_are_read_without_rosbags(monkeypatch) -> None:
    """The fast path is the one taken for what a ROS 2 middleware sends (RawDecoder only for the rest)."""
    from rclpy.serialization import serialize_message

    def no_decoder(msg_type):
        raise AssertionError(f"RawDecoder used for {msg_type}")

    monkeypatch.setattr(_cdr, "decoder", no_decoder)
    rep = _reports_of_random_worlds()[0]
    assert pose_from_cdr(serialize_message(_odom()), msg_type=Odometry, expected_frame="world")[0] is not None
    stamped = PoseStamped(header=_odom().header, pose=_odom().pose.pose)
    assert pose_from_cdr(serialize_message(stamped), msg_type=PoseStamped)[0] is not None
    raw = serialize_message(report_to_detection(rep, agent="a", stamp=STAMP, frame_id="world"))
    assert report_from_cdr(raw, agent_index=rep.agent)[0] is not None
    for m, is_stamped in ((Twist(), False), (TwistStamped(), True)):
        assert velocity_from_cdr(serialize_message(m), stamped=is_stamped)[0] is not None
