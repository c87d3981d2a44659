"""Sustained throughput of the live ``recorder`` node (prints one JSON line per offered rate; asserts nothing).

Two processes in a private local graph (:func:`coverage_controller.interface.dds.graph_env`):
a publisher floods odometry-sized messages (a serialised nav_msgs/Odometry
with its covariances, published as raw bytes, reliable keep-last 1000) on
``--topics`` topics at an offered total rate, and the recorder process (the
real node, started with :func:`~coverage_controller.nodes.recorder_node.recorder_command`)
writes them.  After ``--duration`` s the publisher waits until every message
is acknowledged, the recorder is stopped with SIGINT (it drains and closes
the bag) and the bag is counted.  ``recorded_per_s`` is what the recorder
wrote per second of publishing; ``lost`` what the publisher sent that is not
in the bag (dropped from a full subscription queue when the recorder falls
behind).

Run from the repository root::

    .venv/bin/python benchmarks/bench_recorder_node.py [--duration 5] [--topics 10] [--rates 1000 4000 0]

A rate of 0 means as fast as the publisher can.  Measured on the project machine (2 cores, the
publisher and the recorder sharing them): no loss up to 12000 messages/s offered (9.3 MB/s of
bag); at 16000/s offered the recorder wrote about 8600/s and lost the rest; flooding (59000/s
offered) it wrote about 5800/s.  The coverage graph of paper_two_areas records about 660
messages/s.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

REPO = Path(__file__).resolve().parents[1]


def _publisher(domain: int, topics: int, rate: float, duration: float) -> int:
    """The flooding process: prints ``{"published": n, "seconds": s, "bytes": b}``."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.duration import Duration
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message

    from coverage_controller.interface.frames import time_message
    from coverage_controller.interface.pose import odometry_message

    rclpy.init(domain_id=domain)
    node = rclpy.create_node("bench_publisher")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = [node.create_publisher(Odometry, f"/b{i}/odom", qos) for i in range(topics)]
    raw = serialize_message(odometry_message(position=(1.0, 2.0), yaw=0.3, velocity=(0.1, 0.2, 0.0),
                                                stamp=time_message(1.0), frame_id="world",
                                                child_frame_id="b0/base_link", position_variance=1e-4))
    deadline = time.monotonic() + 60
    while any(p.get_subscription_count() == 0 for p in pubs):
        if time.monotonic() > deadline:
            print(json.dumps({"error": "the recorder never subscribed"}))
            return 1
        rclpy.spin_once(node, timeout_sec=0.05)
    n = 0
    start = time.monotonic()
    end = start + duration
    while True:
        now = time.monotonic()
        if now >= end:
            break
        due = int((now - start) * rate) if rate > 0 else n + topics
        while n < due:
            pubs[n % topics].publish(raw)
            n += 1
        if rate > 0:
            time.sleep(0.0005)
    seconds = time.monotonic() - start
    for p in pubs:
        p.wait_for_all_acked(Duration(seconds=30))
    print(json.dumps({"published": n, "seconds": seconds, "bytes": len(raw)}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _one(rate: float, *, topics: int, duration: float, domain: int, workdir: Path) -> dict:
    from coverage_controller.bag import BagReader
    from coverage_controller.interface.dds import graph_env
    from coverage_controller.nodes.recorder_node import recorder_command

    env = graph_env(domain)
    env["PYTHONPATH"] = str(REPO)
    bag_dir = workdir / f"bag_{int(rate)}"
    log = workdir / f"recorder_{int(rate)}.log"
    rec = subprocess.Popen(recorder_command(bag_dir, agents=[f"b{i}" for i in range(topics)], scenario="",
                                            capture_parameters_of=[], parameters={"queue_depth": 1000}),
                           env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT, start_new_session=True)
    try:
        pub = subprocess.run([sys.executable, __file__, "--role", "publisher", "--domain", str(domain),
                              "--topics", str(topics), "--rate", str(rate), "--duration", str(duration)],
                             env=env, capture_output=True, text=True, timeout=duration + 180)
        sent = json.loads(pub.stdout.strip().splitlines()[-1]) if pub.stdout.strip() else {"error": pub.stderr}
        rec.send_signal(signal.SIGINT)
        code = rec.wait(timeout=120)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    if "error" in sent:
        return {"offered_per_s": rate, "error": sent["error"][-300:]}
    with BagReader(bag_dir) as bag:
        recorded = bag.message_count
    size = sum(f.stat().st_size for f in bag_dir.glob("*.mcap"))
    return {
        "offered_per_s": rate if rate > 0 else None, "topics": topics, "message_bytes": sent["bytes"],
        "published": sent["published"], "published_per_s": round(sent["published"] / sent["seconds"], 1),
        "recorded": recorded, "recorded_per_s": round(recorded / sent["seconds"], 1),
        "lost": sent["published"] - recorded, "bag_mb_per_s": round(size / sent["seconds"] / 1e6, 2),
        "recorder_exit": code,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (or, with ``--role publisher``, be its publisher); returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0, help="seconds of publishing per rate")
    parser.add_argument("--topics", type=int, default=10, help="odometry topics, round-robin")
    parser.add_argument("--rates", type=float, nargs="+", default=[1000, 2000, 4000, 8000, 0],
                        help="offered total messages per second (0: as fast as possible)")
    parser.add_argument("--role", choices=("bench", "publisher"), default="bench", help=argparse.SUPPRESS)
    parser.add_argument("--domain", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=float, default=0.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == "publisher":
        return _publisher(args.domain, args.topics, args.rate, args.duration)
    domain = 1 + (os.getpid() * 11) % 230
    with tempfile.TemporaryDirectory(prefix="bench_recorder_node_") as tmp:
        for rate in args.rates:
            print(json.dumps(_one(rate, topics=args.topics, duration=args.duration, domain=domain,
                                  workdir=Path(tmp))), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
