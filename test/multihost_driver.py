"""One run of the graph split over test hosts: ``python test/multihost_driver.py SPEC.json``.

Started on the robots host (under :meth:`hosts.Host.prefix`) by test_multihost.py and
benchmarks/bench_multihost.py: this process observes the run there, next to the simulator (ground truth
is measured where it is made, so a cut link does not hide it), and :func:`run_graph` starts the
simulator here and the discovery server, the controller and the recorder on the base host through the
spec's ``prefixes``. Faults happen at simulated times from :func:`run_graph`'s ``during``:

* ``{"kind": "link", "netns": NS, "at": T, "for_s": S}``: ``eth0`` of that namespace down at T for S wall
  seconds, then up again;
* ``{"kind": "loss", "netns": NS, "at": T, "percent": P}``: from T on, P % of the packets in and out of
  that namespace's ``eth0`` dropped (nftables, :func:`hosts.apply_loss`);
* ``{"kind": "restart", "child": NAME, "at": T, "down_s": S}``: SIGKILL that child at T, start it again
  S wall seconds later (``t_end`` is then the simulated time of the kill: this process does not sample
  while it waits).

Writes ``OUT/result.json`` (metrics, run info, each fault's simulated and wall times) and ``OUT/run.npz``
(t, positions, commands, min_distance). Exit 0 after a run, 1 with one line on stderr when it failed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test"))

import numpy as np  # noqa: E402
from hosts import apply_loss  # noqa: E402

from coverage_controller.results import compute_metrics  # noqa: E402
from coverage_controller.tools.graph import GraphControl, GraphError, run_graph  # noqa: E402


class Faults:
    """The spec's faults, made from ``during``; each one's record says when it happened."""

    def __init__(self, faults: list[dict[str, Any]]) -> None:
        self.todo = [dict(f, state="pending") for f in faults]

    def __call__(self, t: float, control: GraphControl) -> None:
        wall = time.monotonic()
        for f in self.todo:
            if f["state"] == "pending" and t >= f["at"]:
                f.update(state="on", t_start=t, wall_start=wall)
                if f["kind"] == "link":
                    _ip(f["netns"], "down")
                elif f["kind"] == "loss":          # to the end of the run (the LAN goes with it)
                    apply_loss(f["netns"], f["percent"])
                    f.update(state="done", t_end=None, wall_end=None)
                else:       # killed and, down_s later, started again, in this call: run_graph checks its
                    control.kill(f["child"], t)        # children after during (the truth queues meanwhile)
                    time.sleep(f.get("down_s", 0.0))
                    control.restart(f["child"], t)
                    f.update(state="done", t_end=t, wall_end=time.monotonic())
            elif f["state"] == "on":
                length = f.get("for_s", f.get("down_s", 0.0))
                if wall - f["wall_start"] >= length:
                    _ip(f["netns"], "up")
                    f.update(state="done", t_end=t, wall_end=wall)

    def finish(self) -> None:
        for f in self.todo:            # a run that ended during a cut: the link comes back for the next one
            if f["state"] == "on" and f["kind"] == "link":
                _ip(f["netns"], "up")


def _ip(netns: str, updown: str) -> None:
    subprocess.run(["ip", "-n", netns, "link", "set", "eth0", updown], check=True, capture_output=True, timeout=30)


def main(spec_path: str) -> int:
    spec = json.loads(Path(spec_path).read_text())
    out = Path(spec["out"])
    out.mkdir(parents=True, exist_ok=True)
    faults = Faults(spec.get("faults", []))
    try:
        run, info = run_graph(
            spec["scenario"], log_dir=out / "logs", duration=spec.get("duration"),
            real_time_factor=spec.get("real_time_factor", 1.0), domain_id=spec["domain"],
            lockstep=spec.get("lockstep", True), bag_dir=out / "bag" if spec.get("bag", True) else None,
            discovery_server=spec["server"], start_discovery_server=True, prefixes=spec["prefixes"],
            during=faults, node_parameters=spec.get("node_parameters"), use_sim_time=spec.get("use_sim_time", True),
            startup_timeout_s=spec.get("startup_timeout_s", 90.0), stall_timeout_s=30.0)
    except GraphError as exc:
        print(f"multihost_driver: {exc}", file=sys.stderr)
        return 1
    finally:
        faults.finish()
    metrics = compute_metrics(run, mode="graph", **info)
    np.savez_compressed(out / "run.npz", t=run.t, positions=run.positions, commands=run.commands,
                        min_distance=run.min_distance, sensing=run.sensing)
    (out / "result.json").write_text(json.dumps({"metrics": metrics, "faults": faults.todo,
                                                 "pid": os.getpid()}, default=str, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
