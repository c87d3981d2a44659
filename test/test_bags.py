"""Tests of coverage_controller.bag: writing, reading, recovering and validating bags."""

from __future__ import annotations

import dataclasses
import json
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter

from coverage_controller.bag import (
    BagError,
    BagFormatError,
    BagNotFoundError,
    BagReader,
    BagWriter,
    format_info,
    info,
    qos_profile,
    recover,
    typestore,
    validate,
)
from coverage_controller.bag.errors import BagExistsError, BagWriteError, UnknownTypeError
from coverage_controller.interface.types import (
    custom_type_names,
    find_msg_dir,
    message_definition,
    type_hash,
)

REPO = Path(__file__).resolve().parents[1]
DETECTION = "coverage_interfaces/msg/Detection"
STATUS = "coverage_interfaces/msg/CoverageStatus"
ODOM = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"


# ---------------------------------------------------------------------------- message factories
T = typestore().types


def _time(ns: int):
    return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(ns: int, frame: str = "world"):
    return T["std_msgs/msg/Header"](stamp=_time(ns), frame_id=frame)


def _vec(x: float, y: float, z: float):
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _point(x: float, y: float, z: float = 0.0):
    return T["geometry_msgs/msg/Point"](x=x, y=y, z=z)


def make_odometry(i: int, ns: int):
    return T[ODOM](
        header=_header(ns),
        child_frame_id=f"agent_{i % 3}",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=_point(0.1 * i, -0.2 * i, 0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.6, w=0.8),
            ),
            covariance=np.arange(36, dtype=np.float64) * (i + 1),
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T[TWIST](linear=_vec(0.5, 0.0, 0.0), angular=_vec(0.0, 0.0, 0.25 * i)),
            covariance=np.full(36, 0.01),
        ),
    )


def make_twist(i: int):
    return T[TWIST](linear=_vec(1.0 + i, 2.0, 3.0), angular=_vec(0.0, 0.0, -0.5 * i))


def make_twist_stamped(i: int, ns: int):
    return T[TWIST_STAMPED](header=_header(ns, f"agent_{i}"), twist=make_twist(i))


def make_detection(i: int, ns: int):
    p32 = T["geometry_msgs/msg/Point32"]
    polygons = [
        T["geometry_msgs/msg/Polygon"](
            points=[p32(x=0.5 * k + i, y=0.25 * k, z=0.0) for k in range(3 + j)]
        )
        for j in range(i % 3)
    ]
    return T[DETECTION](
        header=_header(ns),
        agent=f"agent_{i % 4}",
        detected=bool(polygons),
        origin=_point(1.25 * i, -0.75),
        sensor_radius=1.5,
        regions=polygons,
    )


def make_status(i: int, ns: int):
    n = 3
    return T[STATUS](
        header=_header(ns),
        step=1000 + i,
        cost=12.5 - 0.125 * i,
        agents=[f"agent_{k}" for k in range(n)],
        mass=np.array([0.25, 0.5, 0.25]),
        centroids=[_point(k, k + 0.5) for k in range(n)],
        goals=[_point(-k, 2.0 * k) for k in range(n)],
        sensing=np.array([True, False, i % 2 == 0]),
        assignment=np.array([-1, 0, 1], dtype=np.int32),
        qp_status="solved" if i % 5 else "fallback:max_iter",
        qp_solve_time_s=0.001 * i,
        qp_iterations=25 + i,
        min_pairwise_distance=0.75,
        stale_agents=["agent_2"] if i % 2 else [],
        missing_agents=[],
        step_time_s=0.002 * i,
        input_latency_s=0.003 * i,
        qp_fallbacks=i // 5,
        dropped_messages=2 * i,
        bad_stamps=i % 3,
        pose_times=np.array([k + i + 5e-9 * k for k in range(n)], dtype=float),
        detection_stamps=[T["builtin_interfaces/msg/Time"](sec=0 if k else i, nanosec=7) for k in range(n)],
        detection_digests=np.array([0 if k else 4_000_000_000 + i for k in range(n)], dtype=np.uint32),
        actuation_delay_s=0.05 + 0.001 * i,
        inconsistent_agents=["agent_1"] if i % 3 == 1 else [],
        uncontrolled_agents=["agent_0"] if i % 4 == 1 else [],
        hold="clock: a test" if i == 2 else "",
        executor_lag_s=0.001 * i,
        overload="",
    )


# ---------------------------------------------------------------------------- helpers
def to_plain(value):
    """Normalise a rosbags dataclass or an mcap_ros2 decoded object to plain Python data."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: to_plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if not f.name.startswith("__") and f.name != "structure_needs_at_least_one_member"
        }
    if hasattr(value, "__slots__") and not isinstance(value, (str, bytes)):
        return {
            name: to_plain(getattr(value, name))
            for name in value.__slots__
            if name != "structure_needs_at_least_one_member"
        }
    if isinstance(value, np.ndarray):
        return [to_plain(x) for x in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [to_plain(x) for x in value]
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value)
    return value


SAMPLES = {
    "/agent_0/odom": (ODOM, lambda i, ns: make_odometry(i, ns)),
    "/agent_0/cmd_vel": (TWIST, lambda i, ns: make_twist(i)),
    "/agent_0/cmd_vel_stamped": (TWIST_STAMPED, lambda i, ns: make_twist_stamped(i, ns)),
    "/agent_0/detection": (DETECTION, lambda i, ns: make_detection(i, ns)),
    "/coverage/status": (STATUS, lambda i, ns: make_status(i, ns)),
}
T0 = 1_700_000_000_000_000_000


def write_sample_bag(path: Path, *, n: int = 20, **kwargs) -> dict[tuple[str, int], object]:
    """Write every SAMPLES topic n times; return {(topic, timestamp): message}."""
    written = {}
    with BagWriter(path, **kwargs) as bag:
        for topic, (msgtype, _) in SAMPLES.items():
            bag.add_topic(topic, msgtype)
        for i in range(n):
            for k, (topic, (_, make)) in enumerate(SAMPLES.items()):
                ns = T0 + i * 100_000_000 + k * 1000
                msg = make(i, ns)
                bag.write(topic, ns, msg)
                written[(topic, ns)] = msg
    return written


# ---------------------------------------------------------------------------- types
def test_typestore_registers_custom_types_from_msg_files():
    assert find_msg_dir() == REPO / "msg_defs" / "msg"
    assert custom_type_names() == [STATUS, DETECTION]
    text = message_definition(DETECTION)
    # The .msg text is kept verbatim (comments too), dependencies follow as rosbag2 writes them.
    assert text.startswith((REPO / "msg_defs/msg/Detection.msg").read_text().splitlines()[0])
    for dep in (
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/Polygon",
        "geometry_msgs/Point32",
        "geometry_msgs/Point",
    ):
        assert f"{'=' * 80}\nMSG: {dep}\n" in text
    assert type_hash(STATUS).startswith("RIHS01_")
    with pytest.raises(UnknownTypeError):
        message_definition("coverage_interfaces/msg/Nope")


def _share_json(package: str, name: str) -> Path | None:
    candidates = [Path(sys.prefix) / "share" / package / "msg" / f"{name}.json"]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(package)) / "msg" / f"{name}.json")
    except (ImportError, LookupError, OSError, ValueError):
        pass
    return next((c for c in candidates if c.is_file()), None)


@pytest.mark.parametrize(
    ("package", "name"),
    [
        ("nav_msgs", "Odometry"),
        ("geometry_msgs", "TwistStamped"),
        ("coverage_interfaces", "Detection"),
        ("coverage_interfaces", "CoverageStatus"),
    ],
)
def test_type_hash_matches_rosidl_generated_hash(package, name):
    path = _share_json(package, name)
    # the set-up installs the wheels' and builds our own interfaces, which ship these files: missing, the
    # environment is broken, and a skip would hide it (CI must check every hash)
    assert path is not None, f"no generated {package}/msg/{name}.json installed"
    expected = json.loads(path.read_text())["type_hashes"][0]["hash_string"]
    assert type_hash(f"{package}/msg/{name}") == expected


# ---------------------------------------------------------------------------- round trips
def test_typed_round_trip_rosbags_and_mcap_ros2(tmp_path):
    bag_dir = tmp_path / "run"
    written = write_sample_bag(bag_dir, n=12)

    # 1. rosbags' AnyReader on the bag directory (metadata.yaml + embedded schemas).
    seen = 0
    with AnyReader([bag_dir]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            t: m for t, (m, _) in SAMPLES.items()
        }
        for conn, ns, raw in reader.messages():
            got = reader.deserialize(raw, conn.msgtype)
            assert to_plain(got) == to_plain(written[(conn.topic, ns)])
            seen += 1
    assert seen == len(written)

    # 2. mcap + mcap_ros2's decoder straight from the .mcap file (schemas embedded as ros2msg).
    (mcap_file,) = sorted(bag_dir.glob("*.mcap"))
    seen = 0
    with mcap_file.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert channel.message_encoding == "cdr"
            assert "offered_qos_profiles" in channel.metadata
            assert channel.metadata["topic_type_hash"] == type_hash(schema.name)
            assert to_plain(decoded) == to_plain(written[(channel.topic, message.log_time)])
            seen += 1
    assert seen == len(written)

    # 3. Our reader, with the topic filter and the time range.
    with BagReader(bag_dir) as bag:
        assert bag.message_count == len(written)
        assert bag.topics["/coverage/status"] == (STATUS, 12)
        got = list(bag.messages(topics=["/agent_0/detection"]))
        assert [m.topic for m in got] == ["/agent_0/detection"] * 12
        for m in got:
            assert m.msgtype == DETECTION
            assert to_plain(m.message) == to_plain(written[(m.topic, m.timestamp_ns)])
        lo, hi = T0 + 300_000_000, T0 + 600_000_000
        window = list(bag.messages(start_ns=lo, stop_ns=hi))
        assert window
        assert all(lo <= m.timestamp_ns < hi for m in window)
        assert len(window) == sum(1 for (_, ns) in written if lo <= ns < hi)
        stamps = [m.timestamp_ns for m in bag.messages()]
        assert stamps == sorted(stamps)


def test_detection_polygons_survive_round_trip(tmp_path):
    msg = make_detection(5, T0)
    assert len(msg.regions) == 2 and len(msg.regions[1].points) == 4
    with BagWriter(tmp_path / "d") as bag:
        bag.add_topic("/det", DETECTION)
        bag.write("/det", T0, msg)
    with BagReader(tmp_path / "d") as bag:
        (got,) = list(bag.messages())
    regions = got.message.regions
    assert [[(p.x, p.y, p.z) for p in poly.points] for poly in regions] == [
        [(p.x, p.y, p.z) for p in poly.points] for poly in msg.regions
    ]


def test_write_raw_bytes_round_trip(tmp_path):
    store = typestore()
    raws = [bytes(store.serialize_cdr(make_odometry(i, T0 + i), ODOM)) for i in range(50)]
    with BagWriter(tmp_path / "raw") as bag:
        bag.add_topic("/odom", ODOM, qos=qos_profile(reliability="best_effort"))
        for i, raw in enumerate(raws):
            bag.write_raw("/odom", T0 + i * 1000, raw, publish_time_ns=T0 + i * 1000 - 7)
    with BagReader(tmp_path / "raw") as bag:
        got = list(bag.raw_messages())
        decoded = list(bag.messages())
    assert [g[3] for g in got] == raws
    assert [g[2] for g in got] == [T0 + i * 1000 for i in range(50)]
    assert to_plain(decoded[3].message) == to_plain(make_odometry(3, T0 + 3))
    with (tmp_path / "raw" / "raw_0.mcap").open("rb") as fh:
        msgs = [m for _, _, m in make_reader(fh).iter_messages()]
    assert [m.publish_time for m in msgs] == [T0 + i * 1000 - 7 for i in range(50)]
    assert [m.sequence for m in msgs] == list(range(1, 51))
    meta = yaml.safe_load((tmp_path / "raw" / "metadata.yaml").read_text())
    qos = meta["rosbag2_bagfile_information"]["topics_with_message_count"][0]["topic_metadata"][
        "offered_qos_profiles"
    ]
    assert qos[0]["reliability"] == "best_effort"


def test_metadata_and_attachments_round_trip(tmp_path):
    scenario = (REPO / "msg_defs/msg/CoverageStatus.msg").read_text()  # any text file
    params = {"controller.k_gain": "1.5", "controller.use_sim_time": "true"}
    with BagWriter(tmp_path / "m", custom_data={"run_id": "42"}, max_bag_size_bytes=20_000) as bag:
        bag.add_topic("/cmd", TWIST)
        bag.write_metadata("parameters", params)
        bag.attach("scenario.yaml", scenario.encode(), "application/yaml")
        for i in range(500):
            bag.write("/cmd", T0 + i * 1000, make_twist(i))
    files = sorted((tmp_path / "m").glob("*.mcap"))
    assert len(files) > 1
    # Every split file carries the self-description as MCAP Metadata / Attachment records.
    for path in files:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
            atts = {a.name: a for a in reader.iter_attachments()}
        assert meta["parameters"] == params
        assert "serialized_metadata" in meta["rosbag2"]
        assert atts["scenario.yaml"].data == scenario.encode()
        assert atts["scenario.yaml"].media_type == "application/yaml"
    with BagReader(tmp_path / "m") as bag:
        desc = bag.metadata()
    assert desc.metadata == {"parameters": params}
    assert desc.attachments["scenario.yaml"].text() == scenario
    assert desc.custom_data == {"run_id": "42"}
    assert info(tmp_path / "m").custom_data == {"run_id": "42"}


def test_split_by_size_gives_several_files_read_as_one_bag(tmp_path):
    bag_dir = tmp_path / "split"
    raw = bytes(typestore().serialize_cdr(make_odometry(1, T0), ODOM))
    n = 3000
    with BagWriter(bag_dir, max_bag_size_bytes=256 * 1024) as bag:
        bag.add_topic("/a/odom", ODOM)
        bag.add_topic("/b/odom", ODOM)
        for i in range(n):
            bag.write_raw("/a/odom" if i % 2 else "/b/odom", T0 + i * 1_000_000, raw)
    files = sorted(bag_dir.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    assert len(files) >= 5
    assert [f.name for f in files] == [f"split_{i}.mcap" for i in range(len(files))]
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == [f.name for f in files]
    assert sum(f["message_count"] for f in meta["files"]) == n
    for f in files:
        with f.open("rb") as fh:  # each file stands alone with its own summary
            assert make_reader(fh).get_summary().statistics.message_count > 0
    with AnyReader([bag_dir]) as reader:
        stamps = [ns for _, ns, _ in reader.messages()]
    assert stamps == [T0 + i * 1_000_000 for i in range(n)]
    with BagReader(bag_dir) as bag:
        assert bag.message_count == n
        assert bag.topics == {"/a/odom": (ODOM, n // 2), "/b/odom": (ODOM, n // 2)}
    assert validate(bag_dir).problems == []


def test_split_by_duration(tmp_path):
    with BagWriter(tmp_path / "dur", max_bag_duration_s=1.0) as bag:
        bag.add_topic("/cmd", TWIST)
        for i in range(50):  # 0.1 s apart: 4.9 s of messages
            bag.write("/cmd", T0 + i * 100_000_000, make_twist(i))
    meta = yaml.safe_load((tmp_path / "dur" / "metadata.yaml").read_text())
    files = meta["rosbag2_bagfile_information"]["files"]
    assert [f["message_count"] for f in files] == [10, 10, 10, 10, 10]
    assert all(f["duration"]["nanoseconds"] < 1_000_000_000 for f in files)
    assert validate(tmp_path / "dur").ok


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_compression_round_trip(tmp_path, compression):
    bag_dir = tmp_path / compression
    written = write_sample_bag(bag_dir, n=30, compression=compression, chunk_size=8 * 1024)
    with (bag_dir / f"{compression}_0.mcap").open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary.chunk_indexes
    assert {c.compression for c in summary.chunk_indexes} == {compression}
    with BagReader(bag_dir) as bag:
        got = {(m.topic, m.timestamp_ns): to_plain(m.message) for m in bag.messages()}
    assert got == {k: to_plain(v) for k, v in written.items()}
    assert validate(bag_dir).ok


def _keys(value, prefix=""):
    """Recursive key paths of nested mappings (lists: first element)."""
    if isinstance(value, dict):
        out = set()
        for k, v in value.items():
            out.add(prefix + k)
            out |= _keys(v, prefix + k + ".")
        return out
    if isinstance(value, list) and value:
        return _keys(value[0], prefix + "[].")
    return set()


def test_metadata_yaml_layout_matches_rosbags_version_9(tmp_path):
    """Field by field against what rosbags' own Writer writes for version 9 + MCAP."""
    store = typestore()
    qos = qos_profile()
    raw = bytes(store.serialize_cdr(make_twist(1), TWIST))
    ours = tmp_path / "ours"
    with BagWriter(ours) as bag:
        bag.add_topic("/cmd", TWIST, qos=qos)
        bag.write_raw("/cmd", T0, raw)
        bag.write_raw("/cmd", T0 + 5, raw)
    ref = tmp_path / "ref"
    with RosbagsWriter(ref, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/cmd", TWIST, typestore=store, offered_qos_profiles=[qos])
        writer.write(conn, T0, raw)
        writer.write(conn, T0 + 5, raw)
    a = yaml.safe_load((ours / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    b = yaml.safe_load((ref / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert _keys(a) == _keys(b)
    for key in (
        "version",
        "storage_identifier",
        "duration",
        "starting_time",
        "message_count",
        "topics_with_message_count",
        "compression_format",
        "compression_mode",
    ):
        assert a[key] == b[key], key
    assert a["files"][0]["message_count"] == b["files"][0]["message_count"] == 2
    assert a["custom_data"] == {} and a["ros_distro"] == "jazzy"
    # rosbags' plain rosbag2 Reader reads our bag, QoS and hash included.
    with RosbagsReader(ours) as reader:
        (conn,) = reader.connections
        assert conn.ext.offered_qos_profiles == [qos]
        assert conn.digest == type_hash(TWIST)
        assert [ns for _, ns, _ in reader.messages()] == [T0, T0 + 5]


def test_info_and_format_info(tmp_path):
    bag_dir = tmp_path / "inf"
    write_sample_bag(bag_dir, n=10)
    data = info(bag_dir)
    assert data.source == "metadata.yaml"
    assert data.message_count == 50
    assert data.storage_identifier == "mcap" and data.ros_distro == "jazzy"
    assert [f.path for f in data.files] == ["inf_0.mcap"]
    assert data.size == (bag_dir / "inf_0.mcap").stat().st_size
    assert data.start_ns == T0
    assert data.duration_ns == 9 * 100_000_000 + 4 * 1000
    assert {t.name: (t.msgtype, t.count) for t in data.topics} == {
        t: (m, 10) for t, (m, _) in SAMPLES.items()
    }
    text = format_info(data)
    assert "Files:             inf_0.mcap\n" in text
    assert "Storage id:        mcap\n" in text
    assert "Messages:          50\n" in text
    assert (
        "Topic: /coverage/status | Type: coverage_interfaces/msg/CoverageStatus | Count: 10 | "
        "Serialization Format: cdr" in text
    )
    # Without metadata.yaml the same numbers come from the files.
    (bag_dir / "metadata.yaml").rename(tmp_path / "moved.yaml")
    scanned = info(bag_dir)
    assert scanned.source == "scan"
    assert (scanned.message_count, scanned.start_ns, scanned.duration_ns) == (
        data.message_count,
        data.start_ns,
        data.duration_ns,
    )


# ------------------------------------------------------------------ kill, recover, validate
KILL_CHILD = textwrap.dedent(
    """
    import os, struct, sys, time
    sys.path[:0] = [sys.argv[1], os.path.join(sys.argv[1], "test")]
    from coverage_controller.bag import BagWriter
    from test_bags import make_odometry, make_detection
    bag_dir, progress, rate = sys.argv[2], sys.argv[3], float(sys.argv[4])
    fd = os.open(progress, os.O_RDWR | os.O_CREAT, 0o644)
    writer = BagWriter(bag_dir)  # default chunk size and flush policy
    writer.open()
    writer.add_topic("/agent_0/odom", "nav_msgs/msg/Odometry")
    writer.add_topic("/agent_0/detection", "coverage_interfaces/msg/Detection")
    writer.write_metadata("parameters", {"rate": str(rate)})
    writer.attach("scenario.yaml", b"agents: 1\\n", "application/yaml")
    period = 1.0 / rate
    count = 0
    next_t = time.monotonic()
    while True:
        ns = time.time_ns()
        if count % 10 == 9:
            writer.write("/agent_0/detection", ns, make_detection(count, ns))
        else:
            writer.write("/agent_0/odom", ns, make_odometry(count, ns))
        count += 1
        os.pwrite(fd, struct.pack("<QQ", count, ns), 0)  # what was handed to the writer
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    """
)


@pytest.mark.parametrize("rate_hz", [2000.0, 20.0], ids=["busy-2kHz", "quiet-20Hz"])
def test_sigkill_then_recover_then_validate(tmp_path, rate_hz):
    bag_dir = tmp_path / "killed"
    progress = tmp_path / "progress.bin"
    progress.write_bytes(bytes(16))
    child = subprocess.Popen(
        [sys.executable, "-c", KILL_CHILD, str(REPO), str(bag_dir), str(progress), str(rate_hz)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60
        while struct.unpack("<QQ", progress.read_bytes())[0] == 0:
            assert child.poll() is None, child.stderr.read().decode()
            assert time.monotonic() < deadline, "child never started writing"
            time.sleep(0.05)
        time.sleep(random.Random(int(rate_hz)).uniform(1.0, 3.0))     # seeded: a failure replays
        assert child.poll() is None, child.stderr.read().decode()
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == -signal.SIGKILL
    written, last_ns = struct.unpack("<QQ", progress.read_bytes())

    # Before recovery the bag is not readable, and validate says why.
    assert not (bag_dir / "metadata.yaml").exists()
    with pytest.raises(BagFormatError, match="recover"):
        BagReader(bag_dir)
    assert not validate(bag_dir).ok

    report = recover(bag_dir)
    print("\n" + report.summary())
    assert report.files[0].status == "recovered"
    assert report.files[0].damaged_path.is_file()  # the original is kept
    recovered = report.message_count
    lost = written - recovered
    lost_s = (last_ns - report.end_ns) / 1e9
    print(
        f"rate {rate_hz:g} Hz: written {written}, recovered {recovered}, lost {lost} "
        f"messages = {lost_s:.3f} s of data, {report.bytes_dropped} bytes dropped"
    )
    assert 0 < recovered <= written + 1  # +1: killed between write and the progress update
    assert lost_s <= 1.0

    check = validate(bag_dir)
    assert check.problems == []
    with BagReader(bag_dir) as bag:
        msgs = list(bag.raw_messages())
        desc = bag.metadata()
    assert len(msgs) == recovered
    assert desc.metadata["parameters"] == {"rate": str(rate_hz)}
    assert desc.attachments["scenario.yaml"].data == b"agents: 1\n"
    # What survived is a prefix of what was written: no holes.
    assert report.messages["/agent_0/detection"] == recovered // 10
    # A second recovery finds nothing to do.
    assert not recover(bag_dir).changed


def test_recover_split_bag_snapshot_taken_while_recording(tmp_path):
    """A copy of a split bag taken mid-recording (what a kill leaves) recovers to a valid bag."""
    live = tmp_path / "live"
    raw = bytes(typestore().serialize_cdr(make_odometry(2, T0), ODOM))
    writer = BagWriter(live, max_bag_size_bytes=64 * 1024, custom_data={"run": "7"})
    writer.open()
    writer.add_topic("/odom", ODOM)
    writer.write_metadata("parameters", {"k": "v"})
    for i in range(400):
        writer.write_raw("/odom", T0 + i * 1000, raw)
    writer.flush()
    snapshot = tmp_path / "snapshot"
    shutil.copytree(live, snapshot)
    writer.close()
    assert len(list(snapshot.glob("*.mcap"))) >= 3
    assert info(snapshot).source == "scan" and info(snapshot).message_count == 400
    report = recover(snapshot)
    assert [f.status for f in report.files][-1] == "recovered"
    assert {f.status for f in report.files[:-1]} == {"ok"}
    assert report.message_count == 400 and report.bytes_dropped == 0
    assert validate(snapshot).ok
    with BagReader(snapshot) as bag:
        assert [m[2] for m in bag.raw_messages()] == [T0 + i * 1000 for i in range(400)]
        assert bag.metadata().metadata == {"parameters": {"k": "v"}}
    recovered_meta = yaml.safe_load((snapshot / "metadata.yaml").read_text())
    closed_meta = yaml.safe_load((live / "metadata.yaml").read_text())
    assert recovered_meta == closed_meta  # custom_data included


def test_recover_truncated_file_drops_only_the_tail(tmp_path):
    bag_dir = tmp_path / "t"
    write_sample_bag(bag_dir, n=200, chunk_size=4096)
    mcap_file = bag_dir / "t_0.mcap"
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) * 2 // 3])
    report = recover(bag_dir)
    assert report.stale_metadata is not None and report.stale_metadata.is_file()
    assert 0 < report.message_count < 1000
    assert report.bytes_dropped > 0
    assert validate(bag_dir).ok
    with BagReader(bag_dir) as bag:
        assert bag.message_count == report.message_count


@pytest.fixture(scope="module")
def small_bag_bytes(tmp_path_factory):
    """One closed single-file bag with small chunks: (file bytes, timestamps written)."""
    bag_dir = tmp_path_factory.mktemp("small") / "s"
    written = write_sample_bag(bag_dir, n=40, chunk_size=2048)
    return (bag_dir / "s_0.mcap").read_bytes(), sorted(ns for _, ns in written)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cut=st.floats(min_value=0.0, max_value=1.0), flip=st.booleans(), where=st.floats(0, 1))
def test_recover_any_truncation_or_flip_gives_valid_prefix(small_bag_bytes, cut, flip, where):
    data, stamps = small_bag_bytes
    damaged = bytearray(data[: int(len(data) * cut)])
    if flip and damaged:
        damaged[int((len(damaged) - 1) * where)] ^= 0x5A
    with tempfile.TemporaryDirectory() as tmp:
        bag_dir = Path(tmp) / "s"
        bag_dir.mkdir()
        (bag_dir / "s_0.mcap").write_bytes(bytes(damaged))
        try:
            report = recover(bag_dir)
        except BagFormatError:
            return  # nothing usable (no MCAP header left): refused with a clear error
        assert validate(bag_dir).ok
        if report.files[0].status == "ok":
            assert bytes(damaged) == data  # only the intact file is left as it was
        else:
            assert (bag_dir / "s_0.mcap.damaged").read_bytes() == bytes(damaged)
        with BagReader(bag_dir) as bag:
            got = [m[2] for m in bag.raw_messages()]
        assert len(got) == report.message_count
        if not flip:
            assert got == stamps[: len(got)]  # a truncation keeps exactly a prefix
        else:
            assert set(got) <= set(stamps)


def test_recover_complete_bag_changes_nothing(tmp_path):
    bag_dir = tmp_path / "c"
    write_sample_bag(bag_dir, n=5)
    before = sorted(p.name for p in bag_dir.iterdir())
    report = recover(bag_dir)
    assert not report.changed
    assert report.message_count == 25
    assert sorted(p.name for p in bag_dir.iterdir()) == before


def test_validate_accepts_a_clean_bag(tmp_path):
    write_sample_bag(tmp_path / "ok", n=5)
    report = validate(tmp_path / "ok")
    assert report.ok, report.summary()
    assert report.files[0].messages_scanned == report.files[0].messages_in_statistics == 25


def test_validate_detects_truncated_file(tmp_path):
    bag_dir = tmp_path / "trunc"
    write_sample_bag(bag_dir, n=50)
    mcap_file = bag_dir / "trunc_0.mcap"
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[:-100])
    report = validate(bag_dir)
    assert not report.ok
    assert any("trunc_0.mcap" in p and ("truncated" in p or "footer" in p) for p in report.problems)
    with pytest.raises(BagFormatError):
        BagReader(bag_dir)


def test_info_of_a_truncated_bag_says_the_file_is_shorter_and_points_to_validate(tmp_path, capsys):
    from coverage_controller.cli.main import main

    bag_dir = tmp_path / "trunc"
    write_sample_bag(bag_dir, n=50)
    clean = info(bag_dir)
    assert clean.warnings == ()
    mcap_file = bag_dir / "trunc_0.mcap"
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) // 2])
    got = info(bag_dir)
    assert got.message_count == clean.message_count            # still metadata.yaml's counts, as ros2 bag info
    (warning,) = got.warnings
    assert "trunc_0.mcap" in warning and "shorter than metadata.yaml claims" in warning
    capsys.readouterr()
    assert main(["bag", "info", str(bag_dir)]) == 0
    out, err = capsys.readouterr()
    assert f"Messages:          {clean.message_count}" in out
    lines = err.splitlines()
    assert len(lines) == 2 and all(line.startswith("covctl: warning: ") for line in lines)
    assert "shorter than metadata.yaml claims" in lines[0] and "covctl bag validate" in lines[1]
    mcap_file.unlink()                                           # and a file that is gone
    assert "missing" in info(bag_dir).warnings[0]


def test_info_says_when_a_complete_file_holds_fewer_messages_than_metadata_counts(tmp_path):
    bag_dir = tmp_path / "count"
    write_sample_bag(bag_dir, n=5)
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["files"][0]["message_count"] += 7
    (bag_dir / "metadata.yaml").write_text(yaml.safe_dump(meta))
    (warning,) = info(bag_dir).warnings
    assert "holds 25 messages, but metadata.yaml counts 32" in warning


def test_validate_detects_wrong_count_in_metadata_yaml(tmp_path):
    bag_dir = tmp_path / "count"
    write_sample_bag(bag_dir, n=5)
    path = bag_dir / "metadata.yaml"
    meta = yaml.safe_load(path.read_text())
    info_ = meta["rosbag2_bagfile_information"]
    info_["message_count"] = 24
    info_["topics_with_message_count"][0]["message_count"] = 4
    path.write_text(yaml.safe_dump(meta, sort_keys=False))
    problems = validate(bag_dir).problems
    assert any("message_count 24, full scan finds 25" in p for p in problems)
    assert any("/agent_0/odom: message_count 4, full scan finds 5" in p for p in problems)


def test_validate_detects_corrupted_chunk(tmp_path):
    bag_dir = tmp_path / "crc"
    write_sample_bag(bag_dir, n=50, chunk_size=4096)
    mcap_file = bag_dir / "crc_0.mcap"
    data = bytearray(mcap_file.read_bytes())
    data[len(data) // 3] ^= 0xFF
    mcap_file.write_bytes(bytes(data))
    assert not validate(bag_dir).ok


# ------------------------------------------------------------------ reader and writer errors
def test_reader_errors_on_missing_dir(tmp_path):
    with pytest.raises(BagNotFoundError) as err:
        BagReader(tmp_path / "nope")
    assert isinstance(err.value, FileNotFoundError)
    assert "\n" not in str(err.value) and "nope" in str(err.value)
    with pytest.raises(BagNotFoundError):
        validate(tmp_path / "nope")
    with pytest.raises(BagNotFoundError):
        info(tmp_path / "nope")
    with pytest.raises(BagNotFoundError):
        recover(tmp_path / "nope")


def test_reader_errors_on_empty_dir(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagFormatError) as err:
        BagReader(tmp_path / "empty")
    assert isinstance(err.value, ValueError) and "not a bag" in str(err.value)
    assert "\n" not in str(err.value)
    assert not validate(tmp_path / "empty").ok
    with pytest.raises(BagFormatError):
        recover(tmp_path / "empty")


def test_reader_errors_on_random_bytes(tmp_path):
    rng = np.random.default_rng(7)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(rng.bytes(4096))
    with pytest.raises(BagFormatError) as err:
        BagReader(junk)
    assert "not an MCAP file" in str(err.value) and "\n" not in str(err.value)
    other = tmp_path / "junk.bin"
    other.write_bytes(rng.bytes(100))
    with pytest.raises(BagFormatError):
        BagReader(other)
    # A bag directory whose storage file is random bytes, and a metadata.yaml that is junk.
    bag_dir = tmp_path / "bag"
    write_sample_bag(bag_dir, n=2)
    (bag_dir / "bag_0.mcap").write_bytes(rng.bytes(4096))
    with pytest.raises(BagFormatError, match=r"bag_0\.mcap"):
        BagReader(bag_dir)
    (bag_dir / "metadata.yaml").write_bytes(b"\x00\xff: [unclosed")
    with pytest.raises(BagFormatError, match=r"metadata\.yaml"):
        BagReader(bag_dir)


def test_recover_moves_unreadable_file_aside(tmp_path):
    bag_dir = tmp_path / "bag"
    write_sample_bag(bag_dir, n=2, max_bag_size_bytes=1500)
    files = sorted(bag_dir.glob("*.mcap"))
    assert len(files) > 2
    files[-1].write_bytes(b"not an mcap file at all")
    report = recover(bag_dir)
    statuses = {f.path.name: f.status for f in report.files}
    assert statuses[files[-1].name] == "unreadable"
    assert (bag_dir / (files[-1].name + ".damaged")).read_bytes() == b"not an mcap file at all"
    assert validate(bag_dir).ok


def test_writer_errors(tmp_path):
    bag = BagWriter(tmp_path / "w")
    with pytest.raises(BagWriteError, match="not open"):
        bag.add_topic("/x", TWIST)
    bag.open()
    bag.add_topic("/x", TWIST)
    bag.add_topic("/x", TWIST)  # idempotent
    with pytest.raises(BagWriteError, match="already added"):
        bag.add_topic("/x", ODOM)
    with pytest.raises(UnknownTypeError):
        bag.add_topic("/y", "my_msgs/msg/Unknown")
    with pytest.raises(BagWriteError, match="not added"):
        bag.write_raw("/nope", T0, b"\x00\x01\x00\x00")
    with pytest.raises(BagWriteError, match="type"):
        bag.write("/x", T0, make_odometry(1, T0))
    with pytest.raises(BagWriteError, match="reserved"):
        bag.write_metadata("rosbag2", {"a": "b"})
    with pytest.raises(BagWriteError, match="integers"):
        bag.write("/x", 1.5, make_twist(1))
    with pytest.raises(BagWriteError, match="outside"):
        bag.write("/x", -1, make_twist(1))
    bag.write("/x", np.int64(T0), make_twist(1))  # numpy integers are fine
    bag.close()
    bag.close()  # idempotent
    with pytest.raises(BagWriteError, match="closed"):
        bag.write("/x", T0, make_twist(1))
    with pytest.raises(BagExistsError):
        BagWriter(tmp_path / "w").open()
    with pytest.raises(BagWriteError, match="compression"):
        BagWriter(tmp_path / "z", compression="bz2")
    assert issubclass(BagExistsError, BagError) and issubclass(BagWriteError, BagError)


def test_writer_closes_cleanly_when_the_block_raises(tmp_path):
    with pytest.raises(RuntimeError, match="boom"), BagWriter(tmp_path / "e") as bag:
        bag.add_topic("/x", TWIST)
        bag.write("/x", T0, make_twist(1))
        raise RuntimeError("boom")
    assert validate(tmp_path / "e").ok
    with BagReader(tmp_path / "e") as reader:
        assert reader.message_count == 1


def test_raw_topic_of_a_type_outside_the_typestore(tmp_path):
    msgdef = "float64 value\n"
    with BagWriter(tmp_path / "x") as bag:
        bag.add_topic("/v", "my_msgs/msg/Value", msgdef=msgdef, rihs01="RIHS01_" + "0" * 64)
        bag.write_raw("/v", T0, b"\x00\x01\x00\x00" + struct.pack("<d", 2.5))
    with (tmp_path / "x" / "x_0.mcap").open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        ((_, _, _, decoded),) = list(reader.iter_decoded_messages())
    assert decoded.value == 2.5
    assert validate(tmp_path / "x").ok


def test_bag_copy_is_independent(tmp_path):
    """A copied bag directory stays valid (no absolute paths in metadata.yaml)."""
    write_sample_bag(tmp_path / "orig", n=3)
    shutil.copytree(tmp_path / "orig", tmp_path / "copy")
    with BagReader(tmp_path / "copy") as bag:
        assert bag.message_count == 15


def _record_offsets(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, offset, length) of every top-level record after the magic."""
    out, pos = [], 8
    while pos < len(data) - 8:
        op, ln = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((op, pos, ln))
        pos += 9 + ln
    return out


@pytest.mark.parametrize("opcode", [0x0C, 0x03])   # a data-section Metadata record; the summary's Schema
def test_a_flipped_byte_in_a_record_without_its_own_crc_is_found_and_recovered(small_bag_bytes, tmp_path, opcode):
    """Metadata, Schema and Channel records carry no CRC: the data-section CRC (DataEnd) and the summary CRC
    (Footer) are what catch them (hypothesis found both passing validation as intact)."""
    data, stamps = small_bag_bytes
    recs = _record_offsets(data)
    data_end = next(off for op, off, _ in recs if op == 0x0F)
    op, off, ln = next(r for r in recs if r[0] == opcode and (r[1] > data_end) == (opcode == 0x03))
    damaged = bytearray(data)
    damaged[off + 9 + ln // 2] ^= 0x5A
    bag_dir = tmp_path / "s"
    bag_dir.mkdir()
    (bag_dir / "s_0.mcap").write_bytes(bytes(damaged))
    assert not validate(bag_dir).ok
    report = recover(bag_dir)
    assert report.files[0].status == "recovered"
    assert (bag_dir / "s_0.mcap.damaged").read_bytes() == bytes(damaged)
    assert validate(bag_dir).ok
    with BagReader(bag_dir) as bag:
        assert sorted(m[2] for m in bag.raw_messages()) == stamps
