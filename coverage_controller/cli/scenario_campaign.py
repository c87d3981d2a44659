"""``covctl campaign --scenarios N``: random scenarios through the user's own commands, in worker processes.

Each run draws its scenario from its own seed (:func:`~coverage_controller.tools.scenario_fuzz.random_scenario`),
writes it as ``scenario.yaml`` and runs, as a user would::

    covctl simulate scenario.yaml --out sim --quiet      (metrics.json, run.npz, the bag, the figures)
    covctl bag validate sim/bag
    covctl check sim/bag --json --quiet                  (must reproduce the bag exactly)

Each command goes through the CLI entry point (:func:`~coverage_controller.cli.main.main`) inside a
worker process, with the process's stdout and stderr file descriptors redirected to files, so what a user
would see is what is judged: the exit status, and a traceback if one is printed or an exception escapes
``main`` (the interpreter would print it and exit 1).  A worker that dies (a crash in C code) is replaced,
and the runs it had are run again with every command in its own interpreter (``isolated``), where a crash
is a negative exit status.  ``isolated=True`` runs every command so from the start (slower: an
interpreter start per command).

The totals are the campaign's verdict: exits other than 0, tracebacks, ``d_min`` violations, samples
outside the workspace, runs without their figures, invalid bags, checks that did not reproduce exactly;
and, reported with their seeds but not a failure, the runs where not every agent ends sensing (short
runs on layouts nobody tuned for).  A failed run's directory is kept, with the command that replays it.

``maps=M`` adds M random map scenarios (:func:`~coverage_controller.tools.map_fuzz.random_map_scenario`:
rooms, doors, scattered obstacles), run through the same commands; a map run must besides end with every
agent sensing a target, keep every agent ``map.obstacle_margin`` from every obstacle and touch none
(:func:`~coverage_controller.tools.map_fuzz.judge_map_run`), or it fails.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import numpy as np
import yaml

from ..tools.map_fuzz import judge_map_run, random_map_scenario
from ..tools.scenario_fuzz import FIGURES, judge_run, random_scenario, scenario_seed
from .common import PROG
from .main import main

__all__ = ["CommandResult", "run_cli", "run_scenario", "run_scenario_campaign"]

#: a command that runs longer than this (s) is stopped and counted as a failure
COMMAND_TIMEOUT_S = 900.0
#: what stderr shows when Python printed a traceback
_TRACEBACK = "Traceback (most recent call last)"


@dataclass
class CommandResult:
    """One ``covctl`` command of a run: exit status, what it printed, whether a traceback reached the user."""

    argv: list[str]
    returncode: int
    stdout: str
    stderr: str
    traceback: bool
    seconds: float


class _Timeout(BaseException):
    """Raised in the worker when a command overruns :data:`COMMAND_TIMEOUT_S` (not an Exception: nothing in the
    command may catch it)."""


@contextlib.contextmanager
def _captured_output() -> Iterator[dict[str, str]]:
    """Send stdout and stderr to files, Python's streams and file descriptors 1 and 2 (C code's output) alike;
    the text is in the yielded dict afterwards (``stdout``, ``stderr``)."""
    box: dict[str, str] = {}
    sys.stdout.flush()
    sys.stderr.flush()
    saved_fds = os.dup(1), os.dup(2)
    saved_streams = sys.stdout, sys.stderr
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        sys.stdout = open(out.fileno(), "w", encoding="utf-8", buffering=1, closefd=False)
        sys.stderr = open(err.fileno(), "w", encoding="utf-8", buffering=1, closefd=False)
        try:
            yield box
        finally:
            sys.stdout.close()
            sys.stderr.close()
            sys.stdout, sys.stderr = saved_streams
            os.dup2(saved_fds[0], 1)
            os.dup2(saved_fds[1], 2)
            os.close(saved_fds[0])
            os.close(saved_fds[1])
            for name, f in (("stdout", out), ("stderr", err)):
                f.seek(0)
                box[name] = f.read().decode("utf-8", errors="replace")


def _in_process(argv: list[str], timeout: float) -> CommandResult:
    """``covctl ARGV`` through :func:`main` in this process, as ``python -m coverage_controller.cli`` runs it."""
    t0 = time.perf_counter()
    escaped = ""

    def overrun(signum: int, frame: FrameType | None) -> None:
        raise _Timeout(f"{PROG} {' '.join(argv)}: still running after {timeout:g} s")

    old = signal.signal(signal.SIGALRM, overrun)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        with _captured_output() as box:
            try:
                rc = int(main(argv) or 0)
            except SystemExit as exc:              # what sys.exit() inside a command would exit with
                rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except _Timeout as exc:
                rc, escaped = 124, f"timeout: {exc}\n"
            except BaseException:                  # noqa: BLE001 - the interpreter would print it and exit 1
                rc, escaped = 1, traceback.format_exc()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    err = box["stderr"] + escaped
    return CommandResult(argv, rc, box["stdout"], err, _TRACEBACK in err, time.perf_counter() - t0)


def _isolated(argv: list[str], timeout: float) -> CommandResult:
    """``python -m coverage_controller.cli ARGV`` in its own interpreter."""
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "coverage_controller.cli", *argv], capture_output=True,
                              text=True, timeout=timeout, env=dict(os.environ), check=False)
        rc, out, err = proc.returncode, proc.stdout, proc.stderr
    except subprocess.TimeoutExpired as exc:
        rc, out = 124, str(exc.stdout or "")
        err = f"{exc.stderr or ''}timeout: {PROG} {' '.join(argv)}: still running after {timeout:g} s\n"
    return CommandResult(argv, rc, out, err, _TRACEBACK in err, time.perf_counter() - t0)


def run_cli(argv: list[str], *, isolated: bool = False, timeout: float = COMMAND_TIMEOUT_S) -> CommandResult:
    """Run one ``covctl`` command, in this process through :func:`main` or in its own interpreter."""
    return (_isolated if isolated else _in_process)(list(argv), timeout)


#: the kinds of run: a random scenario (:mod:`~coverage_controller.tools.scenario_fuzz`), a random map
#: (:mod:`~coverage_controller.tools.map_fuzz`)
PLAIN, MAP = "plain", "map"


def replay_command(seed: int, duration: float | None, kind: str = PLAIN) -> str:
    """The command that runs the scenario of ``seed`` (of ``kind``) again, alone, and keeps its directory."""
    flag = "--map-seed" if kind == MAP else "--scenario-seed"
    return f"./covctl campaign {flag} {seed}" + (f" --duration {duration:g}" if duration else "")


def run_scenario(seed: int, *, out_root: str, duration: float | None = None, keep: bool = False,
                 isolated: bool = False, kind: str = PLAIN) -> dict[str, Any]:
    """Draw the scenario of ``seed`` and run it through ``simulate``, ``bag validate`` and ``check``.

    Parameters
    ----------
    seed : int
    out_root : str
        The run's directory ``run_<seed>`` is made in it: ``scenario.yaml``, ``sim/`` (simulate's output)
        and ``commands.log`` (every command's exit status and output).  Removed afterwards unless the run
        failed or ``keep``.
    duration : float, optional
        Simulated seconds (default: drawn from the seed).
    keep : bool
    isolated : bool
        Every command in its own interpreter.
    kind : {"plain", "map"}
        A random scenario, or a random map scenario (judged besides by its walls, and failed when not every
        agent ends sensing a target).

    Returns
    -------
    dict
        The seed, the scenario's description, each command's exit status (``exit``), ``traceback``,
        the judgement of :func:`~coverage_controller.tools.scenario_fuzz.judge_run`, ``bag_valid``,
        ``check_exact`` (check exited 0 with every difference 0.0, no step skipped, positions and map the
        controller's), ``failed`` (the reasons), ``replay``, ``dir`` (kept) and ``wall_s``; for a map run
        also :func:`~coverage_controller.tools.map_fuzz.judge_map_run`'s entries.
    """
    t0 = time.perf_counter()
    data, info = (random_map_scenario if kind == MAP else random_scenario)(seed, duration=duration)
    run_dir = Path(out_root) / (f"map_{seed}" if kind == MAP else f"run_{seed}")
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    yaml_file = run_dir / "scenario.yaml"
    yaml_file.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None), encoding="utf-8")
    sim, bag = run_dir / "sim", run_dir / "sim" / "bag"
    commands = [run_cli(["simulate", str(yaml_file), "--out", str(sim), "--quiet"], isolated=isolated)]
    bag_valid = check_exact = False
    max_difference = None
    if bag.is_dir():
        commands.append(run_cli(["bag", "validate", str(bag)], isolated=isolated))
        bag_valid = commands[-1].returncode == 0
        commands.append(run_cli(["check", str(bag), "--json", "--quiet"], isolated=isolated))
        try:
            chk = json.loads(commands[-1].stdout)
        except json.JSONDecodeError:
            chk = {}
        max_difference = chk.get("max_difference")
        check_exact = (commands[-1].returncode == 0 and chk.get("ok") is True and max_difference == 0.0
                       and chk.get("steps_skipped") == 0 and chk.get("positions_differ") == 0
                       and chk.get("map_differs") == 0 and chk.get("steps_checked", 0) > 0)
    judged = judge_run(sim, np.asarray(data["workspace"], dtype=float))
    failed = [f"{c.argv[0] if c.argv[0] != 'bag' else 'bag validate'} exit {c.returncode}"
              for c in commands if c.returncode != 0]
    failed += [f"traceback in {c.argv[0]}" for c in commands if c.traceback]
    if len(commands) < 3:
        failed.append("no bag")
    elif bag_valid and not check_exact:
        failed.append(f"check not exact (max difference {max_difference})")
    if judged["figures"] < len(FIGURES):
        failed.append(f"{len(FIGURES) - judged['figures']} figures missing")
    if not judged["metrics"]:
        failed.append("no metrics.json/run.npz")
    if judged["d_min_violations"]:
        failed.append(f"{judged['d_min_violations']} steps below d_min")
    if judged["outside_workspace"]:
        failed.append(f"{judged['outside_workspace']} samples outside the workspace")
    if kind == MAP:
        judged.update(judge_map_run(sim, yaml_file))
        if judged["sensing_at_end"] is not None and judged["sensing_at_end"] < judged["agents"]:
            failed.append(f"{judged['agents'] - judged['sensing_at_end']} agents not sensing at the end")
        if judged["wall_collisions"]:
            failed.append(f"{judged['wall_collisions']} wall collisions")
        if judged["wall_clearance_violations"]:
            failed.append(f"{judged['wall_clearance_violations']} samples nearer a wall than map.obstacle_margin")
    with (run_dir / "commands.log").open("w", encoding="utf-8") as log:
        for c in commands:
            log.write(f"$ {PROG} {' '.join(c.argv)}\nexit {c.returncode} after {c.seconds:.1f} s\n"
                      f"--- stdout\n{c.stdout}--- stderr\n{c.stderr}\n")
    kept = keep or bool(failed)
    if not kept:
        shutil.rmtree(run_dir)
    warnings = sum(line.count("Warning:") for c in commands for line in c.stderr.splitlines())
    return {
        "seed": seed, "kind": kind, **info, "exit": {c.argv[0] if c.argv[0] != "bag" else "validate": c.returncode
                                       for c in commands},
        "traceback": any(c.traceback for c in commands), "python_warnings": warnings,
        **judged, "bag_valid": bag_valid, "check_exact": check_exact, "max_difference": max_difference,
        "failed": failed, "replay": replay_command(seed, duration, kind), "dir": str(run_dir) if kept else None,
        "stderr": [c.stderr[-2000:] for c in commands if c.returncode != 0 or c.traceback],
        "wall_s": round(time.perf_counter() - t0, 2),
    }


def _harness_failure(seed: int, duration: float | None, exc: BaseException, kind: str = PLAIN) -> dict[str, Any]:
    """The result of a run whose drawing or judging raised (not one of the user's commands): counted as a
    traceback and a failure."""
    return {"seed": seed, "kind": kind, "workspace": "?", "convex": True, "layout": "?", "agents": 0, "targets": [],
            "d_min_m": None, "duration_s": duration or 0.0, "exit": {"campaign": 1}, "traceback": True,
            "python_warnings": 0, "figures": 0, "metrics": False, "d_min_violations": None, "min_margin_m": None,
            "outside_workspace": None, "min_boundary_m": None, "sensing_at_end": None, "bag_valid": False,
            "check_exact": False, "max_difference": None,
            "failed": [f"the campaign itself failed on this run: {type(exc).__name__}: {exc}"],
            "replay": replay_command(seed, duration, kind), "dir": None, "stderr": [repr(exc)], "wall_s": 0.0}


def _worker_init() -> None:
    """Workers leave Ctrl-C to the campaign (which stops them); a command would otherwise take it as its own."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _new_pool(jobs: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=jobs, initializer=_worker_init)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate the pool's worker processes (ProcessPoolExecutor has no public way before Python 3.14)."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        with contextlib.suppress(OSError, ValueError):
            proc.terminate()


def _line(i: int, r: dict[str, Any]) -> str:
    sensing = f"{r['sensing_at_end']}/{r['agents']}" if r["sensing_at_end"] is not None else "-"
    margin = f"{r['min_margin_m']:+.4f}" if r["min_margin_m"] is not None else "-"
    boundary = f"{r['min_boundary_m']:.4f}" if r["min_boundary_m"] is not None else "-"
    exits = "/".join(str(v) for v in r["exit"].values())
    verdict = "FAILED: " + "; ".join(r["failed"]) if r["failed"] else "ok"
    walls = ""
    if r.get("kind") == MAP:
        clear = r.get("min_wall_clearance_m")
        walls = (f"  walls {clear:.4f} m, {r.get('wall_collisions')} collisions" if clear is not None else "  walls -")
    return (f"run {i:4d} seed {r['seed']}: {r['workspace']:9s}{' ' if r['convex'] else '*'} {r['layout']:7s} "
            f"{r['agents']:2d} agents {len(r['targets'])} targets  {r['duration_s']:4.1f} s  exits {exits}  "
            f"figures {r['figures']}  margin {margin} m  boundary {boundary} m{walls}  sensing {sensing}  "
            f"{r['wall_s']:5.1f} s  {verdict}")


_SUMMED = ("runs", "nonzero_exits", "tracebacks", "d_min_violations", "outside_workspace", "without_figures",
           "invalid_bags", "check_not_exact", "not_all_sensing")


def _totals(results: list[dict[str, Any]], wall: float, jobs: int) -> dict[str, Any]:
    t: dict[str, Any] = dict.fromkeys(_SUMMED, 0)
    t["runs"] = len(results)
    for r in results:
        t["nonzero_exits"] += any(v != 0 for v in r["exit"].values())
        t["tracebacks"] += bool(r["traceback"])
        t["d_min_violations"] += bool(r["d_min_violations"])
        t["outside_workspace"] += bool(r["outside_workspace"])
        t["without_figures"] += r["figures"] < len(FIGURES)
        t["invalid_bags"] += not r["bag_valid"]
        t["check_not_exact"] += not r["check_exact"]
    # a map run not all sensing at the end is a failure (listed with them); a plain one only said
    short = [r for r in results if r["sensing_at_end"] is not None and r["sensing_at_end"] < r["agents"]
             and r.get("kind", PLAIN) != MAP]
    t["not_all_sensing"] = len(short)
    t["not_all_sensing_seeds"] = [r["seed"] for r in short]
    t["failed_seeds"] = [r["seed"] for r in results if r["failed"]]
    t["non_convex_runs"] = sum(not r["convex"] for r in results)
    maps = [r for r in results if r.get("kind") == MAP]
    t["map_runs"] = len(maps)
    t["map_not_all_sensing"] = sum(r["sensing_at_end"] is None or r["sensing_at_end"] < r["agents"] for r in maps)
    t["wall_collisions"] = sum(bool(r.get("wall_collisions")) for r in maps)
    t["wall_clearance_violations"] = sum(bool(r.get("wall_clearance_violations")) for r in maps)
    clears = [r["min_wall_clearance_m"] for r in maps if r.get("min_wall_clearance_m") is not None]
    t["min_wall_clearance_m"] = round(min(clears), 6) if clears else None
    t["map_check_not_exact"] = sum(not r["check_exact"] for r in maps)
    t["python_warnings"] = sum(r["python_warnings"] for r in results)
    margins = [r["min_margin_m"] for r in results if r["min_margin_m"] is not None]
    t["min_margin_m"] = round(min(margins), 6) if margins else None
    bounds = [r["min_boundary_m"] for r in results if r["min_boundary_m"] is not None]
    t["min_boundary_m"] = round(min(bounds), 6) if bounds else None
    t["wall_time_s"] = round(wall, 1)
    t["jobs"] = jobs
    return t


def run_scenario_campaign(*, scenarios: int, seed: int, jobs: int | None = None, json_lines: bool = False,
                          out: Path, keep: bool = False, duration: float | None = None, isolated: bool = False,
                          only_seed: int | None = None, stream: TextIO | None = None, maps: int = 0,
                          only_map_seed: int | None = None) -> dict[str, Any]:
    """Run ``scenarios`` random scenarios (or the one of ``only_seed``) and print a line per run and the totals.

    Parameters
    ----------
    scenarios : int
    seed : int
        Campaign seed: run ``i`` has the seed :func:`~coverage_controller.tools.scenario_fuzz.scenario_seed`
        ``(seed, i)``.
    jobs : int, optional
        Worker processes (default one per core).
    json_lines : bool
        One JSON object per run, then the totals.
    out : pathlib.Path
        Where the run directories go (failed ones are kept; ``keep``: all).  Removed at the end when empty.
    keep, duration, isolated
        See :func:`run_scenario`.
    only_seed : int, optional
        Run the scenario of this seed alone (and keep it).
    stream : text file, optional
        Where to print (default stdout).
    maps : int
        Random map scenarios run after the ``scenarios`` (run ``i`` of them has the seed
        ``scenario_seed(seed, i)``, drawn by :func:`~coverage_controller.tools.map_fuzz.random_map_scenario`).
    only_map_seed : int, optional
        Run the map scenario of this seed alone (and keep it).

    Returns
    -------
    dict
        The totals (see :data:`_SUMMED`), the seeds of failed runs and of runs not all sensing, the
        smallest distance margin and boundary distance, wall time.
    """
    stream = stream or sys.stdout
    if only_seed is not None or only_map_seed is not None:
        runs = ([(only_seed, PLAIN)] if only_seed is not None else []) + \
               ([(only_map_seed, MAP)] if only_map_seed is not None else [])
    else:
        runs = [(scenario_seed(seed, i), PLAIN) for i in range(scenarios)]
        runs += [(scenario_seed(seed, i), MAP) for i in range(maps)]
    seeds = [s for s, _ in runs]
    keep = keep or only_seed is not None or only_map_seed is not None
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(seeds)))
    out.mkdir(parents=True, exist_ok=True)
    kw: dict[str, Any] = {"out_root": str(out), "duration": duration, "keep": keep}
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    pool = _new_pool(jobs)
    try:
        futures: list[Future[dict[str, Any]]] = [pool.submit(run_scenario, s, isolated=isolated, kind=kd, **kw)
                                                 for s, kd in runs]
        for i, ((s, kd), fut) in enumerate(zip(runs, futures)):
            try:
                r = fut.result()
            except BrokenProcessPool:
                # a worker died (a crash in C code): this run, and those it took down, again with every command
                # in its own interpreter, where a crash is an exit status; the rest on a fresh pool
                pool.shutdown(wait=True, cancel_futures=True)
                r = run_scenario(s, isolated=True, kind=kd, **kw)
                pool = _new_pool(jobs)
                futures[i + 1:] = [pool.submit(run_scenario, t, isolated=isolated, kind=tk, **kw)
                                   for t, tk in runs[i + 1:]]
            except Exception as exc:   # noqa: BLE001 - the campaign's own machinery failed on this run: a failure too
                r = _harness_failure(s, duration, exc, kd)
            results.append(r)
            print(json.dumps({"run": i, **r}) if json_lines else _line(i, r), file=stream, flush=True)
            if r["failed"] and not json_lines:
                print(f"    kept in {r['dir']}/; replay: {r['replay']}", file=stream, flush=True)
    except BaseException:                         # Ctrl-C: the runs in flight go with the workers
        _stop_workers(pool)
        raise
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
    totals = _totals(results, time.perf_counter() - t0, jobs)
    with contextlib.suppress(OSError):
        out.rmdir()                                    # only when no run was kept
    totals["out"] = str(out) if out.exists() else None
    if json_lines:
        print(json.dumps(totals), file=stream, flush=True)
    else:
        print(f"total: {totals['runs']} runs ({totals['non_convex_runs']} non-convex workspaces) in "
              f"{totals['wall_time_s']:.0f} s on {jobs} processes: {totals['nonzero_exits']} with an exit other "
              f"than 0, {totals['tracebacks']} with a traceback, {totals['d_min_violations']} with a d_min "
              f"violation, {totals['outside_workspace']} with an agent outside the workspace, "
              f"{totals['without_figures']} without their figures, {totals['invalid_bags']} invalid bags, "
              f"{totals['check_not_exact']} not reproduced exactly by check; smallest margin to d_min "
              f"{totals['min_margin_m']} m, to the boundary {totals['min_boundary_m']} m", file=stream, flush=True)
        if totals["map_runs"]:
            print(f"maps: {totals['map_runs']} runs: {totals['map_not_all_sensing']} with an agent not sensing at the "
                  f"end, {totals['wall_collisions']} with a wall collision, {totals['wall_clearance_violations']} "
                  f"nearer a wall than map.obstacle_margin; smallest wall clearance "
                  f"{totals['min_wall_clearance_m']} m; "
                  f"{totals['map_check_not_exact']} not reproduced exactly by check", file=stream, flush=True)
        print(f"not every agent sensing at the end: {totals['not_all_sensing']} runs"
              + (f" (seeds {' '.join(map(str, totals['not_all_sensing_seeds']))}; look at one with "
                 f"{replay_command(totals['not_all_sensing_seeds'][0], duration)})"
                 if totals["not_all_sensing"] else ""), file=stream, flush=True)
        if totals["failed_seeds"]:
            first = next(r for r in results if r["failed"])
            print(f"failed: seeds {' '.join(map(str, totals['failed_seeds']))} (kept in {out}/; replay one with "
                  f"{replay_command(first['seed'], duration, first.get('kind', PLAIN))})", file=stream, flush=True)
        elif keep:
            print(f"kept in {out}/", file=stream, flush=True)
    return totals
