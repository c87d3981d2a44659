"""The ``recorder`` node: in process (private context and domain), as a process stopped by a signal,
killed with SIGKILL, and with a disk that fills.

Every graph here has a domain of its own and localhost-only discovery
(:func:`coverage_controller.interface.dds.graph_env`); the tests wait for matched
endpoints and acknowledged messages, never for a fixed time, and assert no
duration except the data-loss bound of a kill (at most 1 s of messages).
"""

from __future__ import annotations

import json
import os
import random
import re
import resource
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from coverage_controller.bag import BagReader, info, validate
from coverage_controller.cli.main import main
from coverage_controller.interface.dds import graph_env
from coverage_controller.interface.detection import report_to_detection
from coverage_controller.interface.frames import base_link, clock_message, time_message
from coverage_controller.interface.pose import odometry_message
from coverage_controller.interface.status import status_message
from coverage_controller.interface.twist import velocity_to_twist
from coverage_controller.nodes.recorder_node import RecorderNode, recorder_command
from coverage_controller.scenarios import scenario_text

REPO = Path(__file__).resolve().parents[1]
_DDS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE",
        "FASTDDS_DEFAULT_PROFILES_FILE", "AMENT_PREFIX_PATH")


def _domain(offset: int) -> int:
    """A domain id of this test run (concurrent runs on the machine use other pids)."""
    return 1 + (os.getpid() * 13 + offset) % 230


@pytest.fixture
def graph(monkeypatch):
    """``make(offset) -> (domain, env)``: this process joins a private local graph (DDS settings in os.environ)."""
    def make(offset: int) -> tuple[int, dict[str, str]]:
        domain = _domain(offset)
        env = graph_env(domain)
        for key in _DDS:
            if key in env:
                monkeypatch.setenv(key, env[key])
        env["PYTHONPATH"] = str(REPO)
        return domain, env
    return make


class Graph:
    """A private rclpy context with one publishing node and an executor."""

    def __init__(self, domain: int, *, name: str = "rt_pub") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin_until(self, cond, *, timeout_s: float = 60.0, what: str = "") -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


class InProcessRecorder:
    """A recorder node in a context of its own beside the publishing :class:`Graph` ``g``: two DDS participants,
    as two processes would be (one participant may not hold a Twist subscription and a TwistStamped
    publisher of one topic)."""

    def __init__(self, domain: int, bag_dir: Path, **parameters) -> None:
        from rclpy.parameter import Parameter

        self.g = Graph(domain)
        self.r = Graph(domain, name="rt_recorder_host")
        self.rec = RecorderNode(context=self.r.ctx, parameter_overrides=[
            Parameter("bag_dir", value=str(bag_dir)), Parameter("scenario", value="paper_two_areas"),
            *(Parameter(k, value=v) for k, v in parameters.items())])
        self.r.executor.add_node(self.rec)

    def spin_until(self, cond, what: str) -> None:
        """Spin both contexts until ``cond()`` holds (60 s at most)."""
        deadline = time.monotonic() + 60
        while not cond():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.g.executor.spin_once(timeout_sec=0.01)
            self.r.executor.spin_once(timeout_sec=0.01)

    def stop(self) -> None:
        """The shutdown path of spin_node: drain, then close the bag."""
        self.rec.on_shutdown(self.r.executor)

    def close(self) -> None:
        self.r.executor.remove_node(self.rec)
        self.rec.destroy_node()
        self.r.close()
        self.g.close()


def _qos(*, best_effort: bool = False, depth: int = 1000):
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE)


def _odom(k: int, ns: str = "a0"):
    return odometry_message(position=(float(k), 0.0), yaw=0.0, velocity=(0.0, 0.0, 0.0),
                               stamp=time_message(0.05 * k), frame_id="world", child_frame_id=base_link(ns))


def _odom_indices(bag_dir: Path, topic: str) -> list[int]:
    with BagReader(bag_dir) as bag:
        return [int(round(m.message.pose.pose.position.x)) for m in bag.messages(topics=[topic])]


def _acked(pubs, timeout_s: float = 30.0) -> bool:
    from rclpy.duration import Duration

    return all(p.wait_for_all_acked(Duration(seconds=timeout_s)) for p in pubs)


# ---------------------------------------------------------------------------- in process


def test_recorder_in_process_records_every_message_and_describes_the_run(tmp_path, graph):
    from coverage_interfaces.msg import CoverageStatus, Detection
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock

    domain, _ = graph(1)
    bag_dir = tmp_path / "bag"
    run = InProcessRecorder(domain, bag_dir, agents=["a0", "a1"], capture_parameters_of=["/rt_pub"],
                            discovery_period_s=0.1)
    g, rec, spin_until = run.g, run.rec, run.spin_until
    g.node.declare_parameter("gain", 1.5)

    pubs = {
        "/a0/odom": g.node.create_publisher(Odometry, "/a0/odom", _qos()),
        "/a1/odom": g.node.create_publisher(Odometry, "/a1/odom", _qos(best_effort=True)),   # QoS adapted
        "/a0/detection": g.node.create_publisher(Detection, "/a0/detection", _qos()),
        "/a0/cmd_vel": g.node.create_publisher(TwistStamped, "/a0/cmd_vel", _qos()),         # type from the graph
        "/coverage/status": g.node.create_publisher(CoverageStatus, "/coverage/status", _qos()),
        "/clock": g.node.create_publisher(Clock, "/clock", _qos()),
        "/late/odom": g.node.create_publisher(Odometry, "/late/odom", _qos()),              # not in agents
    }
    ignored = g.node.create_publisher(Odometry, "/elsewhere", _qos())
    try:
        spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), "the recorder")

        def message(topic: str, k: int):
            if topic.endswith("/odom"):
                return _odom(k)
            if topic.endswith("/detection"):
                from coverage_controller.core.detected import SensorReport

                ring = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]) + k
                return report_to_detection(SensorReport(agent=0, origin=(k, k), radius=1.0, detected=True,
                                                           polygons=(ring,)),
                                              agent="a0", stamp=time_message(0.05 * k), frame_id="world")
            if topic.endswith("/cmd_vel"):
                return velocity_to_twist((0.01 * k, 0.0, 0.0), stamped=True, stamp=time_message(0.05 * k))
            if topic == "/clock":
                return clock_message(0.05 * k)
            from coverage_controller.core.controller import StepDiagnostics

            z = np.zeros(1)
            diag = StepDiagnostics(t=0.05 * k, cost=float(k), mass=z, centroid=np.zeros((1, 2)),
                                   goal=np.zeros((1, 2)), mode=np.zeros(1, dtype=int), assignment=-np.ones(1, int),
                                   sensing=np.zeros(1, bool), n_clusters=0, explorers=1, quotas=np.zeros(0, int),
                                   unexplored_area=0.0, qp_status="solved", qp_ok=True, qp_solve_time_s=0.0,
                                   qp_iterations=1, n_pairs=0, min_distance=float("inf"), step_time_s=0.0)
            return status_message(diag, agents=["a0"], step=k, stamp=time_message(0.05 * k), frame_id="world")

        rounds, burst = 40, 5
        for k in range(rounds):
            for topic, pub in pubs.items():
                pub.publish(message(topic, k))
            ignored.publish(_odom(k))
            spin_until(lambda k=k: rec.received >= (k + 1) * len(pubs), f"round {k}")
        for k in range(rounds, rounds + burst):           # still in flight when the stop comes
            for topic, pub in pubs.items():
                pub.publish(message(topic, k))
        run.stop()
    finally:
        run.close()

    report = validate(bag_dir)
    assert report.ok, report.summary()
    total = rounds + burst
    with BagReader(bag_dir) as bag:
        assert {name: t.count for name, t in bag.topics.items()} == dict.fromkeys(pubs, total)
        assert bag.topics["/a0/cmd_vel"].msgtype == "geometry_msgs/msg/TwistStamped"
        desc = bag.metadata()
        stamps = [m.message.clock.nanosec for m in bag.messages(topics=["/clock"])]
    assert _odom_indices(bag_dir, "/a0/odom") == list(range(total))       # in order, none lost
    assert _odom_indices(bag_dir, "/a1/odom") == list(range(total))
    assert len(stamps) == total
    assert desc.attachments["scenario.yaml"].text() == scenario_text("paper_two_areas")[0]
    assert json.loads(desc.metadata["coverage_run"]["agents"]) == ["a0", "a1"]
    assert desc.metadata["coverage_run"]["mode"] == "live"
    assert json.loads(desc.metadata["parameters:/rt_pub"]["gain"]) == 1.5
    assert json.loads(desc.metadata["parameters:/recorder"]["bag_dir"]) == str(bag_dir)
    qos = {t.name: t.qos for t in info(bag_dir).topics}
    assert qos["/a1/odom"][0]["reliability"] == "best_effort"
    assert qos["/a0/odom"][0]["reliability"] == "reliable"


def test_the_recorder_asks_for_parameters_only_once_a_nodes_services_answer(tmp_path, graph):
    """A node can be in the graph before its parameter services are matched; a request sent into that gap was
    never answered, and the bag of a loaded two-team run had no controller parameters.  Here the node is
    first present without its services (``start_parameter_services=False``), then comes back with them."""
    import rclpy

    domain, _ = graph(40)
    bag_dir = tmp_path / "bag"
    run = InProcessRecorder(domain, bag_dir, agents=["a0"], capture_parameters_of=["/late_params", "/absent"],
                            discovery_period_s=0.05)
    g, rec, spin_until = run.g, run.rec, run.spin_until
    mute = rclpy.create_node("late_params", context=g.ctx, start_parameter_services=False)
    g.executor.add_node(mute)

    def present() -> bool:
        return "late_params" in [name for name, _ in rec.get_node_names_and_namespaces()]

    try:
        spin_until(present, "the node without parameter services")
        seen = time.monotonic()
        spin_until(lambda: time.monotonic() - seen > 1.0, "a second of discovery")   # 20 discovery rounds
        g.executor.remove_node(mute)
        mute.destroy_node()
        spin_until(lambda: not present(), "the node gone")
        talker = rclpy.create_node("late_params", context=g.ctx)
        talker.declare_parameter("gain", 2.5)
        g.executor.add_node(talker)
        spin_until(lambda: "/late_params" in rec._captured, "the parameters of the node with its services")
        run.stop()
    finally:
        run.close()
    with BagReader(bag_dir) as bag:
        desc = bag.metadata()
    assert json.loads(desc.metadata["parameters:/late_params"]["gain"]) == 2.5
    assert "parameters:/absent" not in desc.metadata


# ---------------------------------------------------------------------------- as a process


def _start_recorder(bag_dir: Path, env: dict[str, str], log: Path, *, agents=("p0", "p1"), preexec=None,
                    **parameters) -> subprocess.Popen:
    cmd = recorder_command(bag_dir, agents=list(agents), scenario="paper_two_areas", capture_parameters_of=[],
                           parameters={"queue_depth": 2000, **parameters})
    return subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=log.open("wb"), stderr=subprocess.STDOUT,
                            preexec_fn=preexec, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=30)


@pytest.mark.parametrize(("sig", "options"), [
    (signal.SIGINT, {}),
    (signal.SIGTERM, {"compression": "zstd", "split_size_mb": 0.05}),     # and split into several files
], ids=["SIGINT", "SIGTERM-zstd-split"])
def test_recorder_process_closes_cleanly_on_a_signal_and_loses_nothing(tmp_path, graph, sig, options):
    from nav_msgs.msg import Odometry

    domain, env = graph(2 + int(sig))
    bag_dir, log = tmp_path / "bag", tmp_path / "recorder.log"
    proc = _start_recorder(bag_dir, env, log, **options)
    g = Graph(domain)
    try:
        pubs = [g.node.create_publisher(Odometry, f"/p{i}/odom", _qos()) for i in range(2)]
        g.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs), what="the recorder process")
        n = 300
        for k in range(n):
            for p in pubs:
                p.publish(_odom(k))
            if k % 50 == 49:
                assert _acked(pubs)           # in the recorder's reader queue, not yet necessarily written
        assert _acked(pubs)
        proc.send_signal(sig)
        assert proc.wait(timeout=60) == 0, log.read_text()
    finally:
        _stop(proc)
        g.close()
    text = log.read_text()
    assert "Traceback" not in text
    assert "none lost" in text
    assert validate(bag_dir).ok
    files = sorted(bag_dir.glob("*.mcap"))
    assert (len(files) > 1) == ("split_size_mb" in options)
    assert _odom_indices(bag_dir, "/p0/odom") == list(range(n))
    assert _odom_indices(bag_dir, "/p1/odom") == list(range(n))


def test_recorder_killed_then_recovered_loses_at_most_a_second(tmp_path, graph, capsys):
    from nav_msgs.msg import Odometry

    domain, env = graph(20)
    bag_dir, log = tmp_path / "bag", tmp_path / "recorder.log"
    proc = _start_recorder(bag_dir, env, log)
    g = Graph(domain)
    published = 0
    try:
        pubs = [g.node.create_publisher(Odometry, f"/p{i}/odom", _qos()) for i in range(2)]
        g.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs), what="the recorder process")
        kill_after = random.Random(20).uniform(1.0, 3.0)     # seeded: a failure replays
        start = time.monotonic()
        while time.monotonic() - start < kill_after:        # 200 Hz per topic, as a simulator would publish
            for p in pubs:
                p.publish(_odom(published))
            published += 1
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGKILL)
        killed_ns = time.time_ns()
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        _stop(proc)
        g.close()
    assert not validate(bag_dir).ok
    capsys.readouterr()
    assert main(["bag", "recover", str(bag_dir)]) == 0
    assert main(["bag", "validate", str(bag_dir)]) == 0
    with BagReader(bag_dir) as bag:
        last_ns = max(ts for _, _, ts, _ in bag.raw_messages())
    got = [_odom_indices(bag_dir, f"/p{i}/odom") for i in range(2)]
    for indices in got:
        assert indices == list(range(len(indices)))        # a prefix: no hole
        assert indices
    lost = 2 * published - sum(len(x) for x in got)
    lost_s = (killed_ns - last_ns) * 1e-9
    print(f"\nkilled after {kill_after:.2f} s: published {2 * published}, recovered {2 * published - lost}, "
          f"lost {lost} messages = {lost_s:.3f} s")
    assert lost >= 0
    assert lost_s <= 1.0


def test_recorder_counts_what_a_full_disk_loses_and_keeps_running(tmp_path, graph):
    """RLIMIT_FSIZE stands in for a full disk: writes fail with EFBIG; the node logs the loss and goes on."""
    from nav_msgs.msg import Odometry

    limit = 256 * 1024

    def small_disk() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))    # Python ignores SIGXFSZ: EFBIG instead

    domain, env = graph(30)
    bag_dir, log = tmp_path / "bag", tmp_path / "recorder.log"
    proc = _start_recorder(bag_dir, env, log, preexec=small_disk, stats_period_s=0.5)
    g = Graph(domain)
    try:
        pub = g.node.create_publisher(Odometry, "/p0/odom", _qos())
        g.spin_until(lambda: pub.get_subscription_count() >= 1, what="the recorder process")
        n = 0
        while "write failed" not in log.read_text(errors="replace"):
            assert proc.poll() is None, log.read_text()
            for _ in range(100):
                pub.publish(_odom(n))
                n += 1
            assert _acked([pub])
            assert n < 100_000, "the size limit never hit"
        for _ in range(200):                         # the publisher is not held up, the recorder still runs
            pub.publish(_odom(n))
            n += 1
        assert _acked([pub])
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
    finally:
        _stop(proc)
        g.close()
    text = log.read_text(errors="replace")
    assert "Traceback" not in text
    assert "messages lost so far" in text
    (final,) = [ln for ln in text.splitlines() if "was not finished" in ln]
    written, lost = (int(x) for x in re.search(r"(\d+) messages written, (\d+) messages lost", final).groups())
    assert written + lost == n                      # every message received is accounted for
    assert main(["bag", "recover", str(bag_dir)]) == 0
    assert validate(bag_dir).ok
    got = _odom_indices(bag_dir, "/p0/odom")
    assert got == list(range(len(got)))             # a prefix: what was before the failure
    assert written <= len(got) < n                  # the recorder's count is a lower bound of what is kept
    print(f"\nsize limit {limit} bytes: published {n}, kept {len(got)}, recorder counted {lost} lost")


def test_recorder_refuses_bad_parameters_in_one_line(tmp_path, graph):
    _, env = graph(40)
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "x").write_text("not empty")
    for params, words in (({"bag_dir": str(taken)}, "exists already"), ({"compression": "gzip"}, "compression")):
        bag = params.pop("bag_dir", str(tmp_path / "new"))
        cmd = recorder_command(bag, agents=["p0"], scenario="paper_two_areas", parameters=params)
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("recorder: error: ") and words in lines[0], proc.stderr


def test_recorder_counts_what_a_flood_beside_a_publisher_keeps_from_it(tmp_path, graph):
    """A flood of small detections beside a 20 Hz publisher of the same topic overflows the recorder's queue: what
    never reached it is counted from the publishers' sequence numbers, logged at close and stored in the bag.

    With two publishers the count is exact when each one's first message reaches the recorder (it then does not
    depend on how their interleaved numbers are told apart), as here; otherwise it is a lower bound."""
    from coverage_interfaces.msg import Detection
    from nav_msgs.msg import Odometry
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from coverage_controller.core.detected import SensorReport

    domain, env = graph(40)
    bag_dir, log = tmp_path / "bag", tmp_path / "recorder.log"
    proc = _start_recorder(bag_dir, env, log, queue_depth=10)
    g = Graph(domain)
    h = Graph(domain, name="rt_flood")                     # the flood: another participant, as another process
    try:
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
        steady = g.node.create_publisher(Detection, "/p0/detection", qos)
        flood = h.node.create_publisher(Detection, "/p0/detection", qos)
        odom = g.node.create_publisher(Odometry, "/p1/odom", _qos())
        g.spin_until(lambda: steady.get_subscription_count() >= 1 and flood.get_subscription_count() >= 1
                     and odom.get_subscription_count() >= 1, what="the recorder process")
        msg = report_to_detection(SensorReport(agent=0, origin=(1.0, 1.0), radius=1.0, detected=False),
                                  agent="p0", stamp=time_message(1.0), frame_id="world")
        # the 20 Hz publisher runs first (a simulator), then the flood joins: each one's first message arrives
        for k in range(3):
            steady.publish(msg)
            odom.publish(_odom(k))
            assert _acked([steady, odom])
        n_flood, n_steady = 20000, 3
        flood.publish(msg)
        assert _acked([flood])
        for k in range(1, n_flood):
            flood.publish(msg)
            if k % 200 == 0:                               # the 20 Hz publisher, in between
                steady.publish(msg)
                odom.publish(_odom(n_steady))
                n_steady += 1
        # the last message of each publisher arrives (slowly, acknowledged): every gap before it is known
        for pub in (flood, steady):
            pub.publish(msg)
            assert _acked([pub])
        n_flood, n_steady = n_flood + 1, n_steady + 1
        assert _acked([odom])
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0, log.read_text()
    finally:
        _stop(proc)
        g.close()
        h.close()
    text = log.read_text()
    with BagReader(bag_dir) as bag:
        in_bag = bag.topics["/p0/detection"].count
        losses = {t: json.loads(v) for t, v in bag.metadata().metadata["recording_losses"].items()}
    published = n_flood + n_steady
    print(f"\nflood: {published} published on /p0/detection, {in_bag} in the bag, counted missing "
          f"{losses['/p0/detection']}")
    assert in_bag < published
    assert in_bag + losses["/p0/detection"]["sequence_gaps"] == published
    # the odometry beside it, one publisher: what is in the bag and what is counted missing make up every message
    odom_in_bag = len(_odom_indices(bag_dir, "/p1/odom"))
    assert odom_in_bag + losses.get("/p1/odom", {}).get("sequence_gaps", 0) == n_steady - 1
    closing = [ln for ln in text.splitlines() if "closed" in ln][-1]
    total = published - in_bag + n_steady - 1 - odom_in_bag
    assert f"{total} messages not recorded: /p0/detection {published - in_bag} (" in closing, closing
    assert "sequence gaps" in closing and "none lost" not in text
