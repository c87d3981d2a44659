"""Runs as bags: ``covctl simulate`` writes DIR/bag; ``bag``, ``check``, ``plot`` and ``replay`` read it.

Every test writes into ``tmp_path``.  The bags are decoded by two readers
that are not ours (rosbags' AnyReader, mcap_ros2's decoder) and compared,
message by message and field by field, with the rclpy messages the headless
writer built.
"""

from __future__ import annotations

import array
import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image
from rosbags.highlevel import AnyReader

from coverage_controller.bag import BagReader, BagWriter, validate
from coverage_controller.cli.main import main
from coverage_controller.core.detected import SensorReport
from coverage_controller.interface.detection import detection_cdr
from coverage_controller.interface.names import agent_topic
from coverage_controller.recording import (
    HeadlessBagWriter,
    controller_parameters,
    headless_controller_parameters,
    read_recorded,
    run_from_bag,
)
from coverage_controller.results import load_run
from coverage_controller.scenarios import load_scenario, scenario_text
from coverage_controller.tools.check import check_bag, check_recorded
from coverage_controller.tools.headless import run_headless

REPO = Path(__file__).resolve().parents[1]
SCENARIO = "paper_two_areas"
DURATION = 6.0          # simulated seconds: the first detections come after ~0.5 s


# ---------------------------------------------------------------------------- helpers


def to_plain(value):
    """An rclpy message, a rosbags dataclass or an mcap_ros2 object as plain Python data (NaN as 'nan')."""
    if hasattr(value, "get_fields_and_field_types"):            # rclpy: float32 fields as they are sent
        out = {}
        for name, kind in value.get_fields_and_field_types().items():
            v = getattr(value, name)
            if kind == "float":
                v = np.float32(v)
            elif kind in ("byte", "octet") and isinstance(v, bytes):
                v = v[0]
            elif kind.startswith("sequence<float") and kind.rstrip(">").endswith("float") or kind.startswith("float["):
                v = np.asarray(v, dtype=np.float32)
            out[name] = to_plain(v)
        return out
    if dataclasses.is_dataclass(value) and not isinstance(value, type):   # rosbags
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not f.name.startswith("__") and f.name != "structure_needs_at_least_one_member"
                and not f.name.isupper()}                               # constants (OK, WARN, ...)
    if hasattr(value, "__slots__") and not isinstance(value, (str, bytes)):  # mcap_ros2
        return {name: to_plain(getattr(value, name)) for name in value.__slots__
                if name != "structure_needs_at_least_one_member" and not name.isupper()}
    if isinstance(value, (np.ndarray, array.array)):
        return [to_plain(x) for x in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [to_plain(x) for x in value]
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return "nan" if math.isnan(value) else float(value)
    return value


class CapturingWriter(HeadlessBagWriter):
    """The headless writer, also keeping every message object it wrote."""

    def __init__(self, *args, **kwargs) -> None:
        self.written: list[tuple[str, int, object]] = []
        super().__init__(*args, **kwargs)

    def _write(self, topic, ts, msg, data=None) -> None:
        self.written.append((topic, ts, msg))
        super()._write(topic, ts, msg, data)


def cli(*args: str) -> subprocess.CompletedProcess:
    """``coverage ARGS`` as a user runs it (own interpreter), output captured."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "coverage_controller.cli", *args], capture_output=True,
                          text=True, env=env, timeout=600)


def assert_one_line_error(proc: subprocess.CompletedProcess, *, code: int = 2, contains: str = "") -> None:
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("covctl: error: ")
    assert contains in lines[0]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """``covctl simulate --out DIR`` of a short run: DIR holds run.npz, the figures and bag/."""
    out = tmp_path_factory.mktemp("sim") / "run"
    assert main(["simulate", SCENARIO, "--duration", str(DURATION), "--out", str(out), "--quiet"]) == 0
    return out


# ---------------------------------------------------------------------------- the headless bag


def test_headless_bag_decodes_to_what_was_written(tmp_path):
    scenario = load_scenario(SCENARIO).with_overrides(duration=2.0)
    text, _ = scenario_text(SCENARIO)
    bag_dir = tmp_path / "bag"
    before = time.time_ns()
    with CapturingWriter(bag_dir, scenario=scenario, scenario_text=text) as writer:
        run = run_headless(scenario, scenario_text=text,
                           on_step=lambda rec: writer.write_step(rec.step, positions=rec.positions,
                                                                 truth=rec.truth, truth_yaws=rec.truth_yaws))
    written = writer.written
    expected = {(topic, ts, i): to_plain(msg) for i, (topic, ts, msg) in enumerate(written)}
    by_key: dict[tuple[str, int], list] = {}
    for topic, ts, msg in written:
        by_key.setdefault((topic, ts), []).append(to_plain(msg))
    assert any(m["detected"] for (t, _), ms in by_key.items() if t.endswith("/detection") for m in ms)
    agents = list(scenario.agents.names)
    expected_types = {"/clock": "rosgraph_msgs/msg/Clock", "/coverage/status": "coverage_interfaces/msg/CoverageStatus",
                      "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
                      "/sim/ground_truth": "geometry_msgs/msg/PoseArray"}
    for ns in agents:
        expected_types[agent_topic(ns, "odom")] = "nav_msgs/msg/Odometry"
        expected_types[agent_topic(ns, "detection")] = "coverage_interfaces/msg/Detection"
        expected_types[agent_topic(ns, "cmd_vel")] = "geometry_msgs/msg/Twist"
    steps = int(round(2.0 / scenario.simulation.dt)) + 1
    assert len(written) == len(expected)

    # 1. rosbags' AnyReader: types from the schemas embedded in the bag
    seen: dict[tuple[str, int], list] = {}
    with AnyReader([bag_dir]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == expected_types
        for conn, ts, raw in reader.messages():
            seen.setdefault((conn.topic, ts), []).append(to_plain(reader.deserialize(raw, conn.msgtype)))
    assert seen == by_key

    # 2. mcap + mcap_ros2's decoder, straight from the storage file
    seen = {}
    (mcap_file,) = sorted(bag_dir.glob("*.mcap"))
    with mcap_file.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema.name == expected_types[channel.topic]
            seen.setdefault((channel.topic, message.log_time), []).append(to_plain(decoded))
    assert seen == by_key

    # every topic once per control step; header stamps in simulated time, log times from the wall clock at the
    # start of the run (tools show the date the bag was made, not 1970-01-01) plus the simulated time
    with BagReader(bag_dir) as bag:
        assert {name: t.count for name, t in bag.topics.items()} == dict.fromkeys(expected_types, steps)
        assert before <= bag.start_ns == writer.start_ns <= time.time_ns()
        desc = bag.metadata()
    dt_ns = round(scenario.simulation.dt * 1e9)
    for topic, ts, msg in written:
        if topic == "/clock":
            stamp = msg.clock
        elif hasattr(msg, "header"):
            stamp = msg.header.stamp
        else:
            continue                                           # Twist: no stamp
        assert stamp.sec * 10**9 + stamp.nanosec == ts - writer.start_ns
        assert (ts - writer.start_ns) % dt_ns == 0
    # the ground truth is the world's true positions, as the simulator node publishes them
    truth = [m for topic, _, m in written if topic == "/sim/ground_truth"]
    np.testing.assert_array_equal([[(p.position.x, p.position.y) for p in m.poses] for m in truth], run.positions)
    assert json.loads(desc.metadata["coverage_run"]["start_time_ns"]) == writer.start_ns
    assert desc.attachments["scenario.yaml"].text() == text
    assert desc.metadata["coverage_run"]["mode"] == "headless"
    assert json.loads(desc.metadata["coverage_run"]["agents"]) == agents
    assert json.loads(desc.metadata["parameters:/controller"]["d_min"]) == scenario.controller.d_min


def test_simulate_writes_a_valid_bag_that_check_reproduces_exactly(simulated, capsys):
    bag = simulated / "bag"
    assert validate(bag).ok
    capsys.readouterr()
    assert main(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "Topic: /coverage/status | Type: coverage_interfaces/msg/CoverageStatus" in out
    assert main(["bag", "validate", str(bag)]) == 0
    assert capsys.readouterr().out.startswith("valid: ")
    assert main(["check", str(bag), "--json", "--quiet"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["ok"] and result["mode"] == "headless"
    assert result["steps_checked"] == int(round(DURATION / 0.05)) + 1
    assert result["max_difference"] == 0.0
    assert result["steps_skipped"] == result["commands_missing"] == result["step_gaps"] == 0
    report = check_bag(bag)
    assert report.positions_differ == 0 and report.map_differs == 0
    assert np.all(report.differences == 0.0)


def _late_detection_copy(src: Path, dst: Path) -> tuple[str, int]:
    """A copy of a headless bag, marked live, where one detection reaches the bag just after its step's status.

    The controller folded it in that step (its status names its stamp); publish order alone would fold
    it one step late.  Returns ``(topic, stamp_ns)`` of the moved detection (its header stamp: the log time less
    the run's start time).
    """
    with BagReader(src) as bag:
        desc = bag.metadata()
        topics = {name: t.msgtype for name, t in bag.topics.items()}
        messages = list(bag.raw_messages())
    times = sorted({ts for topic, _, ts, _ in messages if topic == "/coverage/status"})
    moved_at = times[len(times) // 2]
    moved = next(topic for topic, _, ts, _ in messages if topic.endswith("/detection") and ts == moved_at)
    with BagWriter(dst) as out:
        for name, msgtype in topics.items():
            out.add_topic(name, msgtype)
        for topic, _, ts, raw in messages:
            late = (topic, ts) == (moved, moved_at)
            out.write_raw(topic, ts + 1 if late else ts, raw, publish_time_ns=ts + 1 if late else ts)
        for name, values in desc.metadata.items():
            out.write_metadata(name, {**values, "mode": "live"} if name == "coverage_run" else values)
        for name, att in desc.attachments.items():
            out.attach(name, att.data, att.media_type)
    return moved, moved_at - int(desc.metadata["coverage_run"]["start_time_ns"])


def test_check_uses_the_inputs_the_status_names_not_publish_order(simulated, tmp_path):
    bag = tmp_path / "late"
    topic, stamp_ns = _late_detection_copy(simulated / "bag", bag)
    rec = read_recorded(bag)
    assert rec.mode == "live"
    step = next(s for s in rec.steps if round(s.t * 1e9) == stamp_ns)
    agent = rec.agents.index(topic.strip("/").split("/")[0])
    # the moved detection is folded where the controller folded it
    assert step.named_inputs and agent in [r.agent for r in step.reports]
    assert all(s.named_inputs for s in rec.steps[1:])      # t = 0 names nothing (a zero stamp means "none")
    report = check_bag(bag, tolerance=1e-9)
    assert report.ok and report.max_difference <= 1e-9, report.summary()
    assert report.map_differs == 0 and report.positions_differ == 0


def _foreign_copy(src: Path, dst: Path, *, agent: str = "agent_1", digests: bool = True) -> int:
    """A copy of a headless bag, marked live and recorded with publication sequence numbers, with a second
    publisher on ``/<agent>/detection`` (each of the agent's detections followed by a claim of its whole
    footprint with the same stamp) and fake statuses and diagnostics (another writer's sequence, the
    controller's step + 1, a fallback, 9999 ms).  ``digests`` False: the statuses name no detection digests
    (a controller older than them).  Returns the number of foreign detections written."""
    from coverage_interfaces.msg import CoverageStatus, Detection
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message, serialize_message

    from coverage_controller.interface.status import diagnostics_message

    with BagReader(src) as bag:
        desc = bag.metadata()
        topics = {name: t.msgtype for name, t in bag.topics.items()}
        messages = list(bag.raw_messages())
    foreign = 0
    with BagWriter(dst) as out:
        for name, msgtype in topics.items():
            out.add_topic(name, msgtype)
        fake_seq = 0
        for topic, _, ts, raw in messages:
            if topic == "/coverage/status":
                msg = deserialize_message(raw, CoverageStatus)
                if not digests:
                    msg.detection_digests = []
                out.write_raw(topic, ts, serialize_message(msg), sequence=int(msg.step))
                fake_seq += 1
                fake = CoverageStatus(step=int(msg.step) + 1, qp_status="fallback:fake", agents=list(msg.agents))
                fake.header.stamp = msg.header.stamp
                out.write_raw(topic, ts + 1, serialize_message(fake), sequence=fake_seq)
                arr = diagnostics_message(name="coverage_controller", stamp=msg.header.stamp, ok=False,
                                          values={"step": int(msg.step) + 1, "step_time_ms": 9999.0})
                out.write_raw("/diagnostics", ts + 1, serialize_message(arr), sequence=fake_seq)
                continue
            if topic == "/diagnostics":
                step = int({kv.key: kv.value for kv in deserialize_message(raw, DiagnosticArray).status[0].values}
                           ["step"])
                out.write_raw(topic, ts, raw, sequence=step)
                continue
            out.write_raw(topic, ts, raw)
            if topic == f"/{agent}/detection":
                det = deserialize_message(raw, Detection)
                if det.header.stamp.sec or det.header.stamp.nanosec:
                    x, y = det.origin.x, det.origin.y
                    ring = [(x + np.cos(a), y + np.sin(a)) for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)]
                    claim = SensorReport(agent=1, origin=(x, y), radius=1.0, detected=True,
                                         polygons=(np.array(ring),))
                    out.write_raw(topic, ts + 1, detection_cdr(claim, agent=agent, stamp=det.header.stamp,
                                                               frame_id=det.header.frame_id))
                    foreign += 1
        for name, values in desc.metadata.items():
            out.write_metadata(name, {**values, "mode": "live", "sequence": "publication"}
                               if name == "coverage_run" else values)
        for name, att in desc.attachments.items():
            out.attach(name, att.data, att.media_type)
    return foreign


def test_check_reproduces_a_bag_with_a_foreign_detection_publisher_and_fake_statuses_exactly(simulated, tmp_path):
    bag = tmp_path / "foreign"
    claims = _foreign_copy(simulated / "bag", bag)
    rec = read_recorded(bag)
    plain = read_recorded(simulated / "bag")
    assert claims > 10 and len(rec.steps) == len(plain.steps)
    assert rec.foreign == {"/coverage/status": len(plain.steps), "/diagnostics": len(plain.steps)}
    report = check_bag(bag, tolerance=1e-9)
    assert report.ok and report.max_difference <= 1e-9 and not report.unresolved, report.summary()
    assert report.map_differs == 0 and report.positions_differ == 0
    assert f"left out as another publisher's, not the controller's: {len(plain.steps)} messages on /coverage/status" \
        in report.summary()


def test_check_fails_with_the_reason_when_the_bag_cannot_tell_which_detection_was_folded(simulated, tmp_path):
    bag = tmp_path / "undigested"
    _foreign_copy(simulated / "bag", bag, digests=False)
    report = check_bag(bag, tolerance=1e-9)
    assert not report.ok and report.unresolved
    last = report.summary().splitlines()[-1]
    assert last.startswith("FAILED: the inputs of ") and "2 different detections of agent 1 are stamped" in last


def test_the_check_re_runs_without_a_qp_time_limit(simulated):
    # a re-run is a computation: with the recorded wall-clock limit, a loaded machine cut its own QPs (a
    # 200-agent lockstep bag: 541 of 600 steps identical; 600 of 600 without the limit)
    rec = read_recorded(simulated / "bag")
    values = headless_controller_parameters(rec.scenario)
    values["cbf.time_limit_fraction"] = 1e-6               # 50 ns of a 50 ms period: every solve would be cut
    setup = controller_parameters(rec.scenario, values, n_agents=len(rec.agents))
    assert setup.config.cbf.time_limit_fraction == 0.0
    report = check_recorded(dataclasses.replace(rec, setup=setup))
    assert report.ok and report.max_difference == 0.0, report.summary()


def test_check_fails_when_the_commands_do_not_match(simulated, tmp_path, capsys):
    """A controller configured otherwise than recorded gives other commands: exit 1."""
    rec = read_recorded(simulated / "bag")
    bag = tmp_path / "other"
    scenario = rec.scenario
    with BagWriter(bag) as out, BagReader(simulated / "bag") as src:
        desc = src.metadata()
        for name, topic in src.topics.items():
            out.add_topic(name, topic.msgtype)
        for name, att in desc.attachments.items():
            out.attach(name, att.data, att.media_type)
        params = dict(desc.metadata["parameters:/controller"])
        params["gain"] = json.dumps(2.0 * scenario.controller.gain)
        out.write_metadata("parameters:/controller", params)
        out.write_metadata("coverage_run", desc.metadata["coverage_run"])
        for topic, _, ts, raw in src.raw_messages():
            out.write_raw(topic, ts, raw)
    capsys.readouterr()
    assert main(["check", str(bag), "--quiet"]) == 1
    text = capsys.readouterr().out
    assert "FAILED" in text
    assert main(["check", str(bag), "--quiet", "--tolerance", "10"]) == 0


def test_plot_from_the_bag_alone_gives_the_figures_of_simulate(simulated, tmp_path, capsys):
    out = tmp_path / "plots"
    assert main(["plot", str(simulated / "bag"), "--out", str(out)]) == 0
    for name in ("snapshots.png", "min_distance.png", "trajectories.png"):
        with Image.open(out / name) as got, Image.open(simulated / name) as want:
            assert got.size == want.size
    with Image.open(out / "animation.gif") as gif:
        assert gif.n_frames == len(np.arange(0.0, DURATION, 0.5)) + 1
    sim = load_run(simulated)
    bag = load_run(out)
    # the run of the bag is the run of simulate at its control steps (here every step)
    np.testing.assert_allclose(bag.t, sim.t, rtol=0, atol=1e-9)     # stamps are integer nanoseconds
    np.testing.assert_array_equal(bag.positions, sim.positions)
    np.testing.assert_array_equal(bag.commands, sim.commands)
    np.testing.assert_array_equal(bag.sensing, sim.sensing)
    np.testing.assert_array_equal(bag.cost, sim.cost)
    assert len(bag.snapshots) == len(sim.snapshots)
    for a, b in zip(bag.snapshots, sim.snapshots):
        assert a.t == pytest.approx(b.t, abs=1e-9)
        np.testing.assert_array_equal(a.density, b.density)
    m_sim = json.loads((simulated / "metrics.json").read_text())
    m_bag = json.loads((out / "metrics.json").read_text())
    for key in ("agents_per_target", "all_sensing", "sensing_at_end", "min_pairwise_distance_m", "d_min_m",
                "d_min_violations", "final_cost", "steps", "qp_fallbacks"):
        assert m_bag[key] == m_sim[key], key
    assert m_bag["mode"] == "headless" and m_bag["source"] == "bag"


def test_run_from_bag_reads_a_single_mcap_file(simulated):
    (mcap_file,) = sorted((simulated / "bag").glob("*.mcap"))
    run = run_from_bag(mcap_file)
    assert run.positions.shape[1] == load_scenario(SCENARIO).agents.n


# ---------------------------------------------------------------------------- damaged, missing, foreign


def test_missing_damaged_and_foreign_bags_give_one_line_errors(simulated, tmp_path):
    missing = tmp_path / "nothing_here"
    for args in (("check", str(missing)), ("plot", str(missing), "--out", str(tmp_path / "p")),
                 ("bag", "info", str(missing)), ("replay", str(missing))):
        assert_one_line_error(cli(*args), contains="not found")

    damaged = tmp_path / "damaged"
    shutil.copytree(simulated / "bag", damaged)
    (mcap_file,) = sorted(damaged.glob("*.mcap"))
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) // 2])
    assert_one_line_error(cli("check", str(damaged)), contains="recover")
    proc = cli("bag", "validate", str(damaged))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr and "invalid" in proc.stdout

    foreign = tmp_path / "foreign"
    with BagWriter(foreign) as bag:
        bag.add_topic("/chatter", "std_msgs/msg/String")
    assert_one_line_error(cli("check", str(foreign)), contains="not a covctl run bag")
    assert_one_line_error(cli("plot", str(foreign), "--out", str(tmp_path / "p2")), contains="not a covctl run")
    assert not (tmp_path / "p2").exists()

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(4096))
    assert_one_line_error(cli("check", str(junk)), contains="not an MCAP file")
    text = tmp_path / "notes"
    text.mkdir()
    (text / "readme.txt").write_text("hello\n")
    assert_one_line_error(cli("bag", "info", str(text)), contains="not a bag")


def test_recover_a_cut_bag_then_check_what_is_left(simulated, tmp_path, capsys):
    """A recording that ended without closing (no footer, no metadata.yaml) is recovered and still checks."""
    cut = tmp_path / "cut"
    shutil.copytree(simulated / "bag", cut)
    (cut / "metadata.yaml").unlink()
    (mcap_file,) = sorted(cut.glob("*.mcap"))
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: int(len(data) * 0.7)])
    capsys.readouterr()
    assert main(["bag", "validate", str(cut)]) == 1
    assert main(["bag", "recover", str(cut)]) == 0
    assert main(["bag", "validate", str(cut)]) == 0
    report = check_bag(cut)
    assert 0 < report.steps_checked < int(round(DURATION / 0.05)) + 1
    assert report.max_difference == 0.0


# ---------------------------------------------------------------------------- replay


def _counting_subscriber(domain: int, topics: dict[str, type]):
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import QoSProfile

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("replay_counter", context=ctx)
    counts = dict.fromkeys(topics, 0)

    def count(topic, _msg):
        counts[topic] += 1

    subs = [node.create_subscription(cls, topic, lambda m, t=topic: count(t, m), QoSProfile(depth=5000))
            for topic, cls in topics.items()]
    return ctx, node, counts, subs


def test_replay_publishes_every_recorded_message_with_clock(simulated, tmp_path, monkeypatch):
    import rclpy
    from coverage_interfaces.msg import CoverageStatus, Detection
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    from coverage_controller.interface.dds import graph_env

    domain = 180 + os.getpid() % 40
    env = graph_env(domain)
    for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        monkeypatch.setenv(key, env[key])
    bag = simulated / "bag"
    topics = {"/coverage/status": CoverageStatus, "/agent_0/odom": Odometry, "/agent_3/detection": Detection,
              "/clock": Clock}
    with BagReader(bag) as b:
        want = {t: b.topics[t].count for t in topics if t != "/clock"}
    ctx, node, counts, subs = _counting_subscriber(domain, topics)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    proc = subprocess.Popen(
        [sys.executable, "-m", "coverage_controller.cli", "replay", str(bag), "--rate", "10", "--clock", "50",
         "--delay", "2", "--quiet", "--domain-id", str(domain), "--topics", *want],
        env=dict(env, PYTHONPATH=str(REPO)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        out, err = proc.communicate(timeout=60)
        quiet_until = time.monotonic() + 1.0        # what is still in flight
        while time.monotonic() < quiet_until:
            ex.spin_once(timeout_sec=0.05)
    finally:
        if proc.poll() is None:
            proc.kill()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert proc.returncode == 0, err
    stats = json.loads(out)
    assert stats["published"] == sum(want.values())
    assert {t: counts[t] for t in want} == want
    assert counts["/clock"] >= want["/coverage/status"]       # one before each message, at least


def test_replay_loop_stops_cleanly_on_sigint(simulated, monkeypatch):
    import rclpy
    from coverage_interfaces.msg import CoverageStatus
    from rclpy.executors import SingleThreadedExecutor

    from coverage_controller.interface.dds import graph_env

    domain = 140 + os.getpid() % 40
    env = graph_env(domain)
    for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        monkeypatch.setenv(key, env[key])
    with BagReader(simulated / "bag") as b:
        per_loop = b.topics["/coverage/status"].count
    ctx, node, counts, subs = _counting_subscriber(domain, {"/coverage/status": CoverageStatus})
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    proc = subprocess.Popen(
        [sys.executable, "-m", "coverage_controller.cli", "replay", str(simulated / "bag"), "--rate", "20",
         "--loop", "--quiet", "--topics", "/coverage/status", "--domain-id", str(domain)],
        env=dict(env, PYTHONPATH=str(REPO)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while counts["/coverage/status"] < 1.5 * per_loop and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stderr.read()
            ex.spin_once(timeout_sec=0.05)
        assert counts["/coverage/status"] >= 1.5 * per_loop       # past the end of the bag: it looped
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert proc.returncode == 0, err
    assert json.loads(out)["loops"] >= 2


# ---------------------------------------------------------------------------- a live run




@pytest.mark.slow
def test_live_coverage_run_records_a_bag_that_passes_check_and_plot(tmp_path):
    out = tmp_path / "live"
    proc = cli("run", SCENARIO, "--duration", "12", "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr[-2000:]
    bag = out / "bag"
    report = validate(bag)
    assert report.ok, report.summary()
    chk = cli("check", str(bag), "--json", "--quiet")
    result = json.loads(chk.stdout)
    print("\nlive check:", result)
    assert chk.returncode == 0, chk.stdout + chk.stderr
    assert result["mode"] == "live"
    # the statuses name the inputs each step consumed, and the bag has them: the core reproduces the live
    # commands exactly (measured: 239/239 steps, 2e-15 m/s); before, a report reaching the controller one
    # step after publish order put it changed a command by 0.99 m/s in one CI run
    assert result["exact_inputs"] == result["steps_checked"]
    assert result["tolerance"] == 1e-9
    assert result["steps_checked"] >= 0.9 * 12 * 20          # about one status per control period
    assert result["commands_missing"] == 0 and result["step_gaps"] == 0
    rec = read_recorded(bag)
    assert rec.setup.source == "bag"                         # the controller's parameters travelled along
    # recorded from the controller's first step: the recorder lets the simulator start time only once it has
    # matched the status and every agent topic (before, its status subscription matched up to 6 steps late)
    assert rec.steps[0].step == 1
    plots = tmp_path / "plots"
    plot = cli("plot", str(bag), "--out", str(plots))
    assert plot.returncode == 0, plot.stderr
    for name in ("snapshots.png", "min_distance.png", "trajectories.png", "metrics.json", "animation.gif"):
        assert (plots / name).is_file(), name
    metrics = json.loads((plots / "metrics.json").read_text())
    assert metrics["mode"] == "live"
    assert metrics["d_min_violations"] == 0
