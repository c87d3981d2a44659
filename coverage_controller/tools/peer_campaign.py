"""``covctl campaign --peer-faults N``: live graphs with a faulty or hostile peer on their domain.

Each run is ``covctl run``'s graph (simulated agents, controller, recorder; lockstep) of a scenario with
one fault of docs/faults.md injected from another process (:mod:`.peer_faults`), or the controller
killed with SIGKILL and restarted (``kill_restart``).  A run is judged from outside:

* ``violation``: the smallest distance between two agents on ``/sim/ground_truth`` below ``d_min``
  (less 1 mm of numerical slack; for ``teleop``, whose victim must flee a robot as fast as itself,
  ``d_min - 5 cm``);
* ``controller_exits``: the controller (or another node) died, or did not exit 0 when stopped;
* ``outputs_lost``: a log, the bag (validated), ``metrics.json`` or ``run.npz`` of the run missing;
* ``said``: the line the controller (the recorder, for ``small_flood``; covctl run's metrics, for ``fake_status``)
  was to log about the fault.

Every run's outputs stay in ``<out>/run_<k>_<kind>/``.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from ..bag import validate
from ..results import compute_metrics, save_run
from ..scenarios import load_scenario
from .graph import GraphControl, GraphError, ProcessSpec, foreign_lines, run_graph
from .peer_faults import KINDS as INJECTED

__all__ = ["PEER_FAULTS", "PeerFault", "draw_peer_fault", "peer_fault_run", "run_peer_campaign"]

#: every peer fault kind: those an injector node publishes, and the controller's crash and restart
PEER_FAULTS = (*INJECTED, "kill_restart")
VIOLATION_TOL = 1e-3
#: the foreign cmd_vel drives its victim's neighbour at full speed: judged against d_min less this
TELEOP_SLACK = 0.05


@dataclass(frozen=True)
class PeerFault:
    """One fault of a run: what, on which agent, from when, for how long, with which injector parameters."""

    kind: str
    agent: str
    start: float
    duration: float
    parameters: dict[str, Any]

    def expected_line(self) -> tuple[str, str]:
        """``(log, text)``: the log (``controller``, ``recorder``, or ``metrics``: covctl run's lines) and the text it
        must hold about the fault."""
        a = self.agent
        return {
            "second_odom": ("controller", f"publishers on /{a}/odom"),
            "clock_back": ("controller", "refused /clock at a negative time"),
            "teleop": ("controller", f"{a} is not following its commands"),
            "detection_flood": ("controller", f"dropped detection of {a}: 1000 regions (at most 64)"),
            "false_detection": ("controller", f"dropped a detection of {a}: its origin"),
            "small_flood": ("recorder", f"/{a}/detection"),
            "phantom_detection": ("controller", f"dropped detection of {a}: stamped ahead of the clock"),
            "fake_status": ("metrics", "messages on /coverage/status were not the controller's own"),
            "kill_restart": ("controller.1", "resumed the maps of"),
        }[self.kind]


def draw_peer_fault(kind: str, seed: int, *, agents: list[str], duration: float) -> PeerFault:
    """The fault ``kind`` of run ``seed``: a random agent, a start in the first half of the run (after 5 s)."""
    if kind not in PEER_FAULTS:
        raise ValueError(f"unknown peer fault {kind!r} (one of {', '.join(PEER_FAULTS)})")
    rng = np.random.default_rng(seed)
    agent = str(agents[int(rng.integers(0, len(agents)))])
    start = float(np.round(rng.uniform(5.0, max(5.0, 0.5 * duration - 5.0)), 2))
    length = float(min(10.0, max(duration - start - 2.0, 1.0)))
    params: dict[str, Any] = {
        "second_odom": {"rate_hz": 50.0, "offset": 5.0, "stamp_ahead": 0.09},
        "clock_back": {"rate_hz": 20.0, "offset": 30.0},
        "teleop": {"rate_hz": 100.0, "speed": 0.5},
        "detection_flood": {"rate_hz": 2000.0, "regions": 1000},
        "false_detection": {"rate_hz": 20.0, "target_x": 5.0, "target_y": 8.5},
        "small_flood": {"rate_hz": 2000.0},
        # the whole footprint claimed at the agent's place, stamped 100 s ahead (it passed the origin check once)
        "phantom_detection": {"rate_hz": 20.0, "stamp_ahead": 100.0},
        "fake_status": {"rate_hz": 20.0},
        "kill_restart": {},
    }[kind]
    return PeerFault(kind=kind, agent=agent, start=start, duration=length, parameters=params)


def _injector(fault: PeerFault, agents: list[str]) -> ProcessSpec:
    return ProcessSpec("peer_fault", "coverage_controller.tools.peer_faults", {
        "kind": fault.kind, "agent": fault.agent, "agents": agents, "start": fault.start,
        "duration": fault.duration, **fault.parameters})


def _restart_at(t_kill: float) -> Callable[[float, GraphControl], None]:
    done = [False]

    def during(t: float, control: GraphControl) -> None:
        if not done[0] and t >= t_kill:
            done[0] = True
            control.kill_and_restart("controller", t)
    return during


def peer_fault_run(fault: PeerFault, *, out: Path, scenario: str = "paper_two_areas", duration: float = 30.0,
                   real_time_factor: float = 1.0, domain_id: int | None = None) -> dict[str, Any]:
    """Run ``scenario`` live with ``fault`` injected; keep its outputs in ``out``; judge it (module docstring).

    Returns
    -------
    dict
        ``kind``, ``agent``, ``start``, ``min_distance_m``, ``limit_m``, ``violation`` (bool),
        ``controller_exits`` (int), ``outputs_lost`` (list of str), ``said`` (bool), ``line`` (the
        first log line naming the fault, or ""), ``sensing_at_end``, ``error`` ("" or the graph's),
        ``events``, ``exit_codes``.
    """
    sc = load_scenario(scenario)
    agents = list(sc.agents.names)
    out.mkdir(parents=True, exist_ok=True)
    extra = [] if fault.kind == "kill_restart" else [_injector(fault, agents)]
    ctl: dict[str, Any] = {}
    during = None
    if fault.kind == "kill_restart":
        ctl["state_file"] = str(out / "controller_state.npz")
        during = _restart_at(fault.start)
    error = ""
    data = info = None
    try:
        data, info = run_graph(scenario, log_dir=out / "logs", duration=duration, real_time_factor=real_time_factor,
                               domain_id=domain_id, extra=extra, bag_dir=out / "bag",
                               node_parameters={"controller": ctl}, during=during)
    except GraphError as exc:
        error = str(exc)
        if exc.partial is not None:
            data, info = exc.partial
    metrics: dict[str, Any] = {}
    if data is not None and info is not None:
        metrics = compute_metrics(data, mode="graph", peer_fault=fault.kind, **info)
        save_run(data, out, metrics)
    limit = sc.controller.d_min - (TELEOP_SLACK if fault.kind == "teleop" else VIOLATION_TOL)
    finite = data.min_distance[np.isfinite(data.min_distance)] if data is not None else np.zeros(0)
    min_d = float(finite.min()) if len(finite) else math.nan
    codes = dict(info["exit_codes"]) if info is not None else {}
    exits = int(bool(error)) + sum(1 for c in codes.values() if c != 0)
    lost = [name for name in ("logs/controller.log", "logs/sim_agents.log", "logs/recorder.log", "metrics.json",
                              "run.npz") if not (out / name).is_file()]
    if fault.kind == "kill_restart" and not (out / "logs/controller.1.log").is_file():
        lost.append("logs/controller.1.log")
    if not (out / "bag").is_dir() or not validate(out / "bag").ok:
        lost.append("bag")
    log, text = fault.expected_line()
    path = out / "logs" / f"{log}.log"
    if log == "metrics":                    # what covctl run says of the foreign statuses it left out
        lines = foreign_lines(metrics)
    else:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines() if path.is_file() else []
    said = [ln for ln in lines if text in ln and (log != "recorder" or "closed" in ln)]
    if fault.kind == "small_flood" and said and "none lost" in said[0]:
        said = []                           # the recorder must count what the flood kept from the bag
    return {
        "kind": fault.kind, "agent": fault.agent, "start": fault.start, "min_distance_m": round(min_d, 4),
        "limit_m": round(limit, 4), "violation": bool(not math.isfinite(min_d) or min_d < limit),
        "controller_exits": exits, "outputs_lost": lost, "said": bool(said),
        "line": said[0].split("]: ", 1)[-1] if said else "",
        "sensing_at_end": int(data.sensing[-1].sum()) if data is not None and len(data.t) else 0,
        "error": error, "events": list(info["events"]) if info is not None else [], "exit_codes": codes,
    }


def run_peer_campaign(*, runs: int, seed: int, out: Path, json_lines: bool, kinds: tuple[str, ...] = PEER_FAULTS,
                      scenario: str = "paper_two_areas", duration: float = 30.0, real_time_factor: float = 1.0,
                      domain_id: int | None = None, stream: TextIO = sys.stdout) -> dict[str, Any]:
    """``runs`` live runs, the fault kinds in turn (run ``k`` has ``kinds[k % len(kinds)]``); returns the totals.

    Prints one line (or JSON object) per run and the totals: ``runs``, ``violations``, ``controller_exits``,
    ``outputs_lost`` (runs with an output missing), ``not_said`` (runs whose fault no log line names) and the
    smallest distance margin.
    """
    sc = load_scenario(scenario)
    agents = list(sc.agents.names)
    totals: dict[str, Any] = {"runs": 0, "violations": 0, "controller_exits": 0, "outputs_lost": 0, "not_said": 0,
                              "min_margin_m": math.inf}
    for k in range(runs):
        kind = kinds[k % len(kinds)]
        fault = draw_peer_fault(kind, seed * 100_003 + k, agents=agents, duration=duration)
        r = peer_fault_run(fault, out=out / f"run_{k}_{kind}", scenario=scenario, duration=duration,
                           real_time_factor=real_time_factor, domain_id=domain_id)
        totals["runs"] += 1
        totals["violations"] += int(r["violation"])
        totals["controller_exits"] += r["controller_exits"]
        totals["outputs_lost"] += int(bool(r["outputs_lost"]))
        totals["not_said"] += int(not r["said"])
        if math.isfinite(r["min_distance_m"]):
            margin = r["min_distance_m"] - (r["limit_m"] + (TELEOP_SLACK if kind == "teleop" else VIOLATION_TOL))
            totals["min_margin_m"] = min(totals["min_margin_m"], margin)
        if json_lines:
            print(json.dumps({"run": k, **r}), file=stream, flush=True)
        else:
            print(f"run {k:3d} {kind:16s} {fault.agent} from {fault.start:5.2f} s: min distance "
                  f"{r['min_distance_m']:.3f} m (limit {r['limit_m']:.3f}){' VIOLATION' if r['violation'] else ''}"
                  f"  exits {r['controller_exits']}  lost {','.join(r['outputs_lost']) or '-'}  "
                  f"said: {r['line'] or 'NOTHING'}", file=stream, flush=True)
    totals["min_margin_m"] = round(totals["min_margin_m"], 4) if math.isfinite(totals["min_margin_m"]) else None
    print(json.dumps(totals) if json_lines else
          f"total: {totals['runs']} live runs with a peer fault, {totals['violations']} d_min violations, "
          f"{totals['controller_exits']} controller exits, {totals['outputs_lost']} runs with outputs lost, "
          f"{totals['not_said']} faults not named in a log, smallest margin to d_min {totals['min_margin_m']} m "
          f"(outputs in {out}/)", file=stream, flush=True)
    return totals
