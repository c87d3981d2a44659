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


def replay_command(seed: int, duration: float | None) -> str:
    """The command that runs the scenario of ``seed`` again, alone, and keeps its directory."""
    return f"./covctl campaign --scenario-seed {seed}" + (f" --duration {duration:g}" if duration else "")


def run_scenario(seed: int, *, out_root: str, duration: float | None = None, keep: bool = False,
                 isolated: bool = False) -> dict[str, Any]:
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

    Returns
    -------
    dict
        The seed, the scenario's description, each command's exit status (``exit``), ``traceback``,
        the judgement of :func:`~coverage_controller.tools.scenario_fuzz.judge_run`, ``bag_valid``,
        ``check_exact`` (check exited 0 with every difference 0.0, no step skipped, positions and map the
        controller's), ``failed`` (the reasons), ``replay``, ``dir`` (kept) and ``wall_s``.
    """
    t0 = time.perf_counter()
    data, info = random_scenario(seed, duration=duration)
    run_dir = Path(out_root) / f"run_{seed}"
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
    with (run_dir / "commands.log").open("w", encoding="utf-8") as log:
        for c in commands:
            log.write(f"$ {PROG} {' '.join(c.argv)}\nexit {c.returncode} after {c.seconds:.1f} s\n"
                      f"--- stdout\n{c.stdout}--- stderr\n{c.stderr}\n")
    kept = keep or bool(failed)
    if not kept:
        shutil.rmtree(run_dir)
    warnings = sum(line.count("Warning:") for c in commands for line in c.stderr.splitlines())
    return {
        "seed": seed, **info, "exit": {c.argv[0] if c.argv[0] != "bag" else "validate": c.returncode
                                       for c in commands},
        "traceback": any(c.traceback for c in commands), "python_warnings": warnings,
        **judged, "bag_valid": bag_valid, "check_exact": check_exact, "max_difference": max_difference,
        "failed": failed, "replay": replay_command(seed, duration), "dir": str(run_dir) if kept else None,
        "stderr": [c.stderr[-2000:] for c in commands if c.returncode != 0 or c.traceback],
        "wall_s": round(time.perf_counter() - t0, 2),
    }


def _harness_failure(seed: int, duration: float | None, exc: BaseException) -> dict[str, Any]:
    """The result of a run whose drawing or judging raised (not one of the user's commands): counted as a
    traceback and a failure."""
    return {"seed": seed, "workspace": "?", "convex": True, "layout": "?", "agents": 0, "targets": [],
            "d_min_m": None, "duration_s": duration or 0.0, "exit": {"campaign": 1}, "traceback": True,
            "python_warnings": 0, "figures": 0, "metrics": False, "d_min_violations": None, "min_margin_m": None,
            "outside_workspace": None, "min_boundary_m": None, "sensing_at_end": None, "bag_valid": False,
            "check_exact": False, "max_difference": None,
            "failed": [f"the campaign itself failed on this run: {type(exc).__name__}: {exc}"],
            "replay": replay_command(seed, duration), "dir": None, "stderr": [repr(exc)], "wall_s": 0.0}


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
    return (f"run {i:4d} seed {r['seed']}: {r['workspace']:9s}{' ' if r['convex'] else '*'} {r['layout']:7s} "
            f"{r['agents']:2d} agents {len(r['targets'])} targets  {r['duration_s']:4.1f} s  exits {exits}  "
            f"figures {r['figures']}  margin {margin} m  boundary {boundary} m  sensing {sensing}  "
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
    short = [r for r in results if r["sensing_at_end"] is not None and r["sensing_at_end"] < r["agents"]]
    t["not_all_sensing"] = len(short)
    t["not_all_sensing_seeds"] = [r["seed"] for r in short]
    t["failed_seeds"] = [r["seed"] for r in results if r["failed"]]
    t["non_convex_runs"] = sum(not r["convex"] for r in results)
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
                          only_seed: int | None = None, stream: TextIO | None = None) -> dict[str, Any]:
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

    Returns
    -------
    dict
        The totals (see :data:`_SUMMED`), the seeds of failed runs and of runs not all sensing, the
        smallest distance margin and boundary distance, wall time.
    """
    stream = stream or sys.stdout
    seeds = [only_seed] if only_seed is not None else [scenario_seed(seed, i) for i in range(scenarios)]
    keep = keep or only_seed is not None
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(seeds)))
    out.mkdir(parents=True, exist_ok=True)
    kw: dict[str, Any] = {"out_root": str(out), "duration": duration, "keep": keep}
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    pool = _new_pool(jobs)
    try:
        futures: list[Future[dict[str, Any]]] = [pool.submit(run_scenario, s, isolated=isolated, **kw) for s in seeds]
        for i, (s, fut) in enumerate(zip(seeds, futures)):
            try:
                r = fut.result()
            except BrokenProcessPool:
                # a worker died (a crash in C code): this run, and those it took down, again with every command
                # in its own interpreter, where a crash is an exit status; the rest on a fresh pool
                pool.shutdown(wait=True, cancel_futures=True)
                r = run_scenario(s, isolated=True, **kw)
                pool = _new_pool(jobs)
                futures[i + 1:] = [pool.submit(run_scenario, t, isolated=isolated, **kw) for t in seeds[i + 1:]]
            except Exception as exc:   # noqa: BLE001 - the campaign's own machinery failed on this run: a failure too
                r = _harness_failure(s, duration, exc)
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
        print(f"not every agent sensing at the end: {totals['not_all_sensing']} runs"
              + (f" (seeds {' '.join(map(str, totals['not_all_sensing_seeds']))}; look at one with "
                 f"{replay_command(totals['not_all_sensing_seeds'][0], duration)})"
                 if totals["not_all_sensing"] else ""), file=stream, flush=True)
        if totals["failed_seeds"]:
            print(f"failed: seeds {' '.join(map(str, totals['failed_seeds']))} (kept in {out}/; replay one with "
                  f"{replay_command(totals['failed_seeds'][0], duration)})", file=stream, flush=True)
        elif keep:
            print(f"kept in {out}/", file=stream, flush=True)
    return totals
