"""Multi-host benchmark: DDS discovery across a link, and odometry-to-command latency across it vs one host.

Run from the repository root, as root (it makes test hosts: network namespaces on a bridge, test/hosts.py)::

    .venv/bin/python benchmarks/bench_multihost.py discovery [--reps 10] [--window 10]
    .venv/bin/python benchmarks/bench_multihost.py latency [--window 20] [--cases 15:20,200:10]

``discovery``: for each DDS set-up (``multicast``: the ROS default, SIMPLE discovery over multicast;
``peers``: ``graph_env(peers=...)``, unicast to the listed peers with config/fastdds_multihost.xml;
``peers-3s``: the same without the profile, Fast DDS' 3 s announcement period; ``server``: the Fast DDS
discovery server that the wheels ship, ``fast-discovery-server``, on the base host) three participants
with a reader each start on ``base``, then one with a writer on ``robots``; the time from that
participant's rclpy init to its writer matching the three readers is its discovery time. Then, with
nothing published, the packets and bytes on the robots' link over ``window`` seconds are the cost of
staying discovered.

``latency``: the controller and the simulated agents free-running, on one host (``base``), then split
(controller on ``base``, simulator on ``robots``), for N agents at R Hz each: the controller's own
odometry-to-command latency (diagnostics, wall time from the latest odometry callback before a step to
its last command published) over ``window`` seconds, p50 and p99, and the packets and bytes on the link.

One JSON line per case; asserts nothing.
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
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if __package__ in (None, ""):
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test"))

PORT = 11811
SERVER_CLIENT_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"><profiles>
<participant profile_name="c" is_default_profile="true"><rtps><builtin><discovery_config>
<leaseDuration><sec>10</sec></leaseDuration><leaseAnnouncement><sec>1</sec></leaseAnnouncement>
<clientAnnouncementPeriod><nanosec>100000000</nanosec></clientAnnouncementPeriod>
</discovery_config></builtin></rtps></participant></profiles></dds>
"""


def probe(role: str, expect: int, domain: int) -> int:
    """One participant: a reader (``sub``) or a writer (``pub``) of ``/probe``; prints when matched."""
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import String

    t0 = time.monotonic()
    rclpy.init(domain_id=domain)
    node = Node(f"probe_{role}_{os.getpid()}")
    if role == "pub":
        ent = node.create_publisher(String, "/probe", 10)
        count = ent.get_subscription_count
    else:
        ent = node.create_subscription(String, "/probe", lambda _m: None, 10)
        count = ent.get_publisher_count
    print(json.dumps({"ready": True}), flush=True)
    deadline = t0 + 60.0
    while count() < expect and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.002)
    print(json.dumps({"matched_s": round(time.monotonic() - t0, 4) if count() >= expect else None}), flush=True)
    try:
        while True:
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    return 0


PEERS_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"><profiles>
<participant profile_name="p" is_default_profile="true"><rtps><builtin><discovery_config>
<leaseDuration><sec>10</sec></leaseDuration><leaseAnnouncement><sec>1</sec></leaseAnnouncement>
</discovery_config></builtin></rtps></participant></profiles></dds>
"""
PROFILE_KEYS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def discovery_env(variant: str, domain: int, lan, tmp: Path) -> dict[str, str]:
    """The environment of every participant of one discovery case."""
    from coverage_controller.interface.dds import graph_env

    if variant == "server":                                  # what covctl run --discovery-server ships
        env = graph_env(domain, discovery_server=f"{lan['base'].address}:{PORT}")
    elif variant == "server-default":                        # the same, Fast DDS' default timing
        env = graph_env(domain, discovery_server=f"{lan['base'].address}:{PORT}")
        for key in PROFILE_KEYS:
            env.pop(key)
    else:
        env = graph_env(domain)
        for key in PROFILE_KEYS:
            env.pop(key)
        if variant == "multicast":                           # ROS' default
            env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        elif variant in ("peers", "peers-3s"):               # unicast peer lists (1 s or 3 s announcements)
            env["ROS_STATIC_PEERS"] = ";".join(lan.addresses())
            if variant == "peers":
                (tmp / "peers.xml").write_text(PEERS_XML)
                for key in PROFILE_KEYS:
                    env[key] = str(tmp / "peers.xml")
        else:
            raise SystemExit(f"unknown variant {variant!r}")
    env["PYTHONPATH"] = str(ROOT)
    return env


class Procs:
    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[str]] = []

    def start(self, argv: Sequence[str], env: dict[str, str], *, quiet: bool = False) -> subprocess.Popen[str]:
        p = subprocess.Popen(list(argv), env=env, stdin=subprocess.DEVNULL,
                             stdout=subprocess.DEVNULL if quiet else subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True, start_new_session=True)
        self.procs.append(p)
        return p

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        self.procs.clear()


def _line(p: subprocess.Popen[str], key: str, timeout: float = 90.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = p.stdout.readline()
        if not line:
            break
        try:
            data = json.loads(line)
        except ValueError:
            continue
        if key in data:
            return data
    raise RuntimeError(f"no {key!r} from probe (exit {p.poll()})")


def run_discovery(variants: Sequence[str], reps: int, window: float, n_robots: int) -> None:
    from hosts import Lan

    from coverage_controller.interface.dds import discovery_server_command

    me = [sys.executable, str(Path(__file__).resolve()), "probe"]
    for variant in variants:
        times: list[float | None] = []
        traffic = []
        for rep in range(reps):
            names = ["base", "robots", *[f"robots{k}" for k in range(2, n_robots + 1)]]
            with Lan(names) as lan, tempfile.TemporaryDirectory() as tmp:
                base, robots = lan["base"], lan["robots"]
                domain = 1 + (os.getpid() + rep) % 200
                env = discovery_env(variant, domain, lan, Path(tmp))
                procs = Procs()
                try:
                    if variant.startswith("server"):
                        argv, senv = discovery_server_command(f"{base.address}:{PORT}", env)
                        procs.start([*base.prefix(), *argv], senv, quiet=True)
                    subs = [procs.start([*base.prefix(), *me, "sub", "1", str(domain)], env) for _ in range(3)]
                    others = [procs.start([*lan[n].prefix(), *me, "sub", "1", str(domain)], env) for n in names[2:]]
                    for s in subs + others:
                        _line(s, "ready")
                    for s in others:
                        _line(s, "matched_s")
                    c0 = robots.counters()
                    pub = procs.start([*robots.prefix(), *me, "pub", str(3 + len(others)), str(domain)], env)
                    times.append(_line(pub, "matched_s")["matched_s"])
                    c1 = robots.counters()
                    time.sleep(window)      # steady state: what staying discovered costs (nothing is published)
                    c2 = robots.counters()
                    traffic.append({k: (c2[k] - c1[k]) / window for k in c2})
                    startup = {k: c1[k] - c0[k] for k in c1}
                finally:
                    procs.stop()
        ok = sorted(t for t in times if t is not None)
        per_s = {k: round(sum(t[k] for t in traffic) / len(traffic), 1) for k in traffic[0]}
        print(json.dumps({
            "case": "discovery", "variant": variant, "robot_hosts": n_robots, "reps": reps, "matched": len(ok),
            "discovery_s_median": ok[len(ok) // 2] if ok else None, "discovery_s_max": ok[-1] if ok else None,
            "discovery_s": times, "startup_traffic_last_rep": startup,
            "steady_traffic_per_s": per_s}), flush=True)


def latency_scenario(name: str, hz: float, directory: Path) -> Path:
    """``name`` with the controller and the simulator at ``hz``."""
    import yaml

    from coverage_controller.scenarios import scenario_text

    text, _ = scenario_text(name)
    data = yaml.safe_load(text)
    data.setdefault("controller", {})["rate_hz"] = float(hz)
    data.setdefault("simulation", {})["dt"] = 1.0 / float(hz)
    path = directory / f"{name}_{hz:g}hz.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def run_latency(cases: Sequence[tuple[str, float]], window: float) -> None:
    from hosts import Lan

    driver = ROOT / "test" / "multihost_driver.py"
    for name, hz in cases:
        for placement in ("one host", "split"):
            with Lan(["base", "robots"]) as lan, tempfile.TemporaryDirectory() as tmp:
                base, robots = lan["base"], lan["robots"]
                server_host = base if placement == "split" else robots
                far = base.prefix() if placement == "split" else []
                spec = {"scenario": str(latency_scenario(name, hz, Path(tmp))), "duration": window,
                        "domain": 9, "out": str(Path(tmp) / "run"), "server": f"{server_host.address}:{PORT}",
                        "prefixes": {"discovery_server": far, "controller": far}, "bag": False,
                        "use_sim_time": False, "lockstep": False, "real_time_factor": 1.0}
                (Path(tmp) / "spec.json").write_text(json.dumps(spec))
                c0 = robots.counters()
                proc = subprocess.run([*robots.prefix(), sys.executable, str(driver), str(Path(tmp) / "spec.json")],
                                      capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
                c1 = robots.counters()
                if proc.returncode != 0:
                    print(json.dumps({"case": "latency", "scenario": name, "hz": hz, "placement": placement,
                                      "error": proc.stderr.strip().splitlines()[-1:]}), flush=True)
                    continue
                m = json.loads((Path(tmp) / "run" / "result.json").read_text())["metrics"]
                print(json.dumps({
                    "case": "latency", "scenario": name, "agents": m["agents"], "hz": hz, "placement": placement,
                    "window_s": window, "graph_matched_after_s": m["graph_matched_after_s"],
                    "latency_ms_p50": round(m["odom_to_cmd_latency_ms_p50"], 2),
                    "latency_ms_p99": round(m["odom_to_cmd_latency_ms_p99"], 2),
                    "controller_step_ms_median": round(m["controller_step_ms_median"], 2),
                    "controller_steps": m["controller_steps"], "qp_fallbacks": m["qp_fallbacks"],
                    "link_bytes_per_s": round((c1["tx_bytes"] + c1["rx_bytes"] - c0["tx_bytes"] - c0["rx_bytes"])
                                              / m["wall_time_s"]),
                }), flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    d = sub.add_parser("discovery")
    d.add_argument("--reps", type=int, default=10)
    d.add_argument("--window", type=float, default=10.0)
    d.add_argument("--variants", default="multicast,peers,peers-3s,server,server-default")
    d.add_argument("--robots", type=int, default=1, help="robot hosts (one participant each)")
    lt = sub.add_parser("latency")
    lt.add_argument("--window", type=float, default=20.0, help="seconds of each run")
    lt.add_argument("--cases", default="paper_three_areas:20,swarm_200:10", help="SCENARIO:HZ,...")
    p = sub.add_parser("probe")
    p.add_argument("role", choices=["pub", "sub"])
    p.add_argument("expect", type=int)
    p.add_argument("domain", type=int)
    a = ap.parse_args(argv)
    if a.what == "probe":
        return probe(a.role, a.expect, a.domain)
    from hosts import unavailable

    why = unavailable()
    if why:
        print(f"bench_multihost: cannot make test hosts: {why}", file=sys.stderr)
        return 2
    if a.what == "discovery":
        run_discovery(a.variants.split(","), a.reps, a.window, a.robots)
    elif a.what == "latency":
        cases = [(c.split(":")[0], float(c.split(":")[1])) for c in a.cases.split(",")]
        run_latency(cases, a.window)
    return 0


if __name__ == "__main__":
    sys.exit(main())
