"""TFMessage codec, the two multi-robot conventions, and poses from TF (interface/tf.py), against rosbags and rclpy."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader, Writer
from rosbags.typesys import Stores, get_typestore
from tf2_msgs.msg import TFMessage

from coverage_controller.core.config import scenario_from_mapping
from coverage_controller.core.loop import ControlLoop
from coverage_controller.interface.tf import TF_MSGTYPE, TfNaming, TfPoses, tf_cdr, transforms_from_cdr
from coverage_controller.interface.types import type_hash

STORE = get_typestore(Stores.ROS2_JAZZY)


def rosbags_tf(edges) -> bytes:
    """A TFMessage serialised by rosbags (not by the code under test)."""
    T = STORE.types
    out = []
    for parent, child, (x, y, z), (qx, qy, qz, qw), (sec, nsec) in edges:
        out.append(T["geometry_msgs/msg/TransformStamped"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                            frame_id=parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
                rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))))
    return bytes(STORE.serialize_cdr(T[TF_MSGTYPE](transforms=out), TF_MSGTYPE))


def yaw_q(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def test_the_fallback_tf2_msgs_is_the_wire_type_rosbags_knows() -> None:
    """The interface setup_env.sh builds has the real type's hash (rosbags computes it from its Jazzy store)."""
    assert type_hash(TF_MSGTYPE) == STORE.hash_rihs01(TF_MSGTYPE)
    data = tf_cdr([("map", "odom", (1.0, 2.0, 0.5), 3.25)])
    msg = deserialize_message(data, TFMessage)           # rclpy's C type support reads our bytes
    assert msg.transforms[0].header.frame_id == "map" and msg.transforms[0].header.stamp.nanosec == 250_000_000
    # and what rclpy writes reads back the same (its padding bytes are not zeroed, so the bytes may differ there)
    assert transforms_from_cdr(serialize_message(msg)) == transforms_from_cdr(data)


def test_codec_reads_what_rosbags_writes() -> None:
    data = rosbags_tf([("map", "odom", (1.0, 2.0, 0.0), yaw_q(0.3), (5, 500_000_000))])
    edges, why = transforms_from_cdr(data)
    assert why is None and len(edges) == 1
    parent, child, tr = edges[0]
    assert (parent, child, tr.stamp) == ("map", "odom", 5.5)
    assert tr.xy_yaw() == pytest.approx((1.0, 2.0, 0.3))


@pytest.mark.parametrize("data", [b"", b"\x00\x01\x00\x00\x05", b"\x00\x01\x00\x00" + b"\xff" * 40])
def test_bytes_that_are_no_tfmessage_are_refused_with_a_reason(data: bytes) -> None:
    edges, why = transforms_from_cdr(data)
    assert edges == [] and why and "TFMessage" in why


def test_namings_of_both_conventions() -> None:
    ns, px = TfNaming("namespaced"), TfNaming("prefixed")
    assert ns.frames("robot1") == ("map", "odom", "base_link")
    assert px.frames("robot1") == ("map", "robot1/odom", "robot1/base_link")
    assert ns.sources(["a", "b"]) == [("a/tf", False), ("a/tf_static", True), ("b/tf", False), ("b/tf_static", True)]
    assert px.sources(["a", "b"]) == [("tf", False), ("tf_static", True)]
    with pytest.raises(ValueError, match="tf_convention"):
        TfNaming("global")
    with pytest.raises(ValueError, match="odom_frame"):
        TfNaming(odom_frame="/odom")


def _robot_edges(prefix: str, k: int, x: float):
    """map -> odom (post-dated 0.2 s) and odom -> base_footprint at t = 0.1 k."""
    sec, nsec = divmod(int(round(0.1 * k * 1e9)), 1_000_000_000)
    post = divmod(int(round((0.1 * k + 0.2) * 1e9)), 1_000_000_000)
    edges = [("map", f"{prefix}odom", (1.0, 0.0, 0.0), yaw_q(0.0), post), ("map", f"{prefix}odom", (1.0, 0.0, 0.0),
                                                                             yaw_q(0.0), (sec, nsec))]
    edges.append((f"{prefix}odom", f"{prefix}base_footprint", (x, 0.0, 0.0), yaw_q(0.0), (sec, nsec)))
    return edges


def test_a_bag_of_tf_written_by_rosbags_gives_the_poses_in_both_conventions(tmp_path: Path) -> None:
    """Round trip: rosbags writes a rosbag2 bag of TF (dynamic and static), TfPoses reads the poses from it."""
    for convention in ("namespaced", "prefixed"):
        path = tmp_path / convention
        agents = ["robot1", "robot2"]
        naming = TfNaming(convention)
        with Writer(path, version=8) as w:
            conns = {}
            for topic, _static in naming.sources(agents):
                conns[topic] = w.add_connection(f"/{topic}", TF_MSGTYPE, typestore=STORE)
            for k in range(5):
                for j, a in enumerate(agents):
                    prefix = f"{a}/" if convention == "prefixed" else ""
                    if k == 0:
                        static = rosbags_tf([(f"{prefix}base_footprint", f"{prefix}base_link", (0.0, 0.0, 0.1),
                                              yaw_q(0.0), (0, 0))])
                        w.write(conns[naming.topic(a, static=True)], k * 100 + j, static)
                    w.write(conns[naming.topic(a, static=False)], k * 100 + j + 1,
                            rosbags_tf(_robot_edges(prefix, k, 0.1 * k + j)))
        poses = TfPoses(agents, naming)
        index = {f"/{topic}": s for s, (topic, _) in enumerate(poses.sources)}
        got: dict[int, list] = {0: [], 1: []}
        with Reader(path) as r:
            for con, _ts, raw in r.messages():
                update = poses.feed(index[con.topic], raw)
                assert update.refused == ()
                for i, located in update.poses:
                    got[i].append(located)
        for j in range(2):
            assert [p.stamp for p in got[j]] == pytest.approx([0.1 * k for k in range(5)])
            assert [p.pose[0] for p in got[j]] == pytest.approx([1.0 + 0.1 * k + j for k in range(5)])
            assert got[j][-1].frame == pytest.approx((1.0, 0.0, 0.0))


@pytest.mark.parametrize(("edges", "reason"), [
    ([("map", "odom", (math.nan, 0.0, 0.0), yaw_q(0.0), (1, 0))], "not finite"),
    ([("map", "odom", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.5), (1, 0))], "not normalised"),
    ([("base_link", "map", (0.0, 0.0, 0.0), yaw_q(0.0), (1, 0))], "cycle"),
    ([("world", "odom", (0.0, 0.0, 0.0), yaw_q(0.0), (1, 0))], "two parents"),
])
def test_bad_transforms_are_refused_naming_the_robot(edges, reason: str) -> None:
    poses = TfPoses(["robot1", "robot2"], TfNaming("namespaced"))
    poses.feed(2, rosbags_tf(_robot_edges("", 0, 0.0) + [("base_footprint", "base_link", (0, 0, 0), yaw_q(0), (0, 0))]))
    update = poses.feed(2, rosbags_tf(edges))
    assert update.poses == ()
    assert [i for i, _ in update.refused] == [1] and reason in update.refused[0][1]


def test_a_frame_not_in_the_tree_and_a_prefix_of_no_robot_are_refused() -> None:
    poses = TfPoses(["robot1"], TfNaming("namespaced", base_frame="base_link"))
    update = poses.feed(0, rosbags_tf(_robot_edges("", 0, 0.0)))
    assert update.refused and "'base_link' (source) is not in the tree" in update.refused[0][1]
    px = TfPoses(["robot1"], TfNaming("prefixed"))
    update = px.feed(0, rosbags_tf([("map", "stranger/odom", (0, 0, 0), (0.0, 0.0, 0.0, 3.0), (1, 0))]))
    assert update.refused[0][0] == -1 and "not normalised" in update.refused[0][1]


def test_a_robot_whose_map_to_odom_stops_is_stale_within_stale_timeout() -> None:
    """Odometry goes on, the localiser's map -> odom stops: no lookup is extrapolated, so no newer pose comes,
    and the loop's tracker calls the robot stale once stale_timeout has passed since its last pose."""
    cfg = scenario_from_mapping({"name": "t", "workspace": [[0, 0], [10, 0], [10, 10], [0, 10]],
                                 "targets": [[[1, 1], [3, 1], [3, 3], [1, 3]]],
                                 "agents": {"positions": [[4, 5]], "sensor_radius": 1.0, "max_speed": 0.5}}).controller
    loop = ControlLoop(cfg)
    poses = TfPoses(["robot1"], TfNaming("namespaced", base_frame="base_footprint"))
    stop_k = 20
    last = -math.inf
    refusals = []
    for k in range(60):
        t = 0.05 * k
        edges = _robot_edges("", 0, 0.0)[:0]
        sec, nsec = divmod(int(round(t * 1e9)), 1_000_000_000)
        if k <= stop_k:
            post = divmod(int(round((t + 0.2) * 1e9)), 1_000_000_000)
            edges.append(("map", "odom", (1.0, 0.0, 0.0), yaw_q(0.0), post if k else (sec, nsec)))
            if k == 0:
                edges.append(("map", "odom", (1.0, 0.0, 0.0), yaw_q(0.0), post))
        edges.append(("odom", "base_footprint", (0.01 * k, 0.0, 0.0), yaw_q(0.0), (sec, nsec)))
        update = poses.feed(0, rosbags_tf(edges))
        refusals += [why for _, why in update.refused]
        for i, located in update.poses:
            loop.pose(i, np.array(located.pose), located.stamp, t, frame=located.frame)
            last = located.stamp
        state = loop.tracker.state(t)
        stopped_at = 0.05 * stop_k + 0.2                    # the last map -> odom holds until its post-dated stamp
        if t - stopped_at > cfg.stale_timeout + 1e-9:
            assert state.stale == (0,), t
        elif t <= stopped_at:
            assert state.active[0], t
    assert last == pytest.approx(0.05 * stop_k + 0.2)
    # tf2's "latest" is the latest common time: the chain stays at the localiser's last time, never extrapolated
    assert refusals == []
    got, why = poses.buffers[0].lookup("map", "base_footprint", 0.05 * 59)
    assert got is None and "extrapolation into the future" in why


def test_tf_cdr_round_trip_seeded() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        x, y, yaw, stamp = rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-3, 3), rng.uniform(0, 1e5)
        (edge,), why = transforms_from_cdr(tf_cdr([("map", "r/odom", (x, y, yaw), stamp)]))
        assert why is None
        assert edge[2].xy_yaw() == pytest.approx((x, y, yaw), abs=1e-9)
        assert edge[2].stamp == pytest.approx(stamp, abs=1e-9)
