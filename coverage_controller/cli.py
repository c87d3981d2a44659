"""``coverage``: the command line of the project.

Subcommands: ``simulate`` (headless run, metrics and figures), ``scenarios``
(list the built-ins), ``bench`` (controller-step timings).  Every error a
user can cause ends in one line on stderr and exit status 2; nothing is left
half-written.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from .core.errors import CoverageError

__all__ = ["main"]

PROG = "coverage"


class UsageError(Exception):
    """A bad command line (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _repo_bags_dir() -> Path:
    return Path.cwd() / "bags"


def _default_out(kind: str, name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return _repo_bags_dir() / f"{kind}_{Path(name).stem}_{stamp}"


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _progress_printer(label: str, *, every_s: float = 5.0):
    """Progress on stderr: one rewritten line on a terminal, a line every ``every_s`` simulated s otherwise."""
    tty = sys.stderr.isatty()
    last = [-float("inf")]

    def show(t: float, duration: float, sensing: int, n: int, min_distance: float) -> None:
        text = (f"{label}: t = {t:5.1f} / {duration:g} s   sensing {sensing:3d}/{n}   "
                f"min distance {min_distance:.3f} m")
        if tty:
            print(f"\r{text}", end="", file=sys.stderr, flush=True)
        elif t - last[0] >= every_s or t >= duration:
            last[0] = t
            print(text, file=sys.stderr, flush=True)
    return show


class _Staging:
    """Write outputs into a temporary sibling directory, then move them into place."""

    def __init__(self, out: Path) -> None:
        self.out = out
        out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))

    def commit(self) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        for item in self.tmp.iterdir():
            target = self.out / item.name
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            item.replace(target)
        self.tmp.rmdir()
        return self.out

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)


def _save_outputs(staging: _Staging, run, metrics) -> None:
    """metrics.json, run.npz and the figures into the staging directory, then move them into place."""
    from .plotting import plot_all
    from .results import save_run

    save_run(run, staging.tmp, metrics)
    plot_all(run, staging.tmp)
    staging.commit()


_SUMMARY_KEYS = ("scenario", "all_sensing", "time_all_sensing_s", "min_pairwise_distance_m", "d_min_m",
                 "agents_per_target", "controller_step_ms_median")


def _print_summary(metrics, *extra: str) -> None:
    """The headline metrics of a run, one JSON line on stdout."""
    print(json.dumps({k: metrics[k] for k in (*_SUMMARY_KEYS, *extra)}))


def cmd_simulate(args: argparse.Namespace) -> int:
    from .results import compute_metrics
    from .scenarios import load_scenario, scenario_text
    from .simulate import run_headless

    scenario = load_scenario(args.scenario).with_overrides(duration=args.duration, seed=args.seed)
    text, source = scenario_text(args.scenario)
    out = Path(args.out) if args.out else _default_out("simulate", scenario.name)
    staging = _Staging(out)
    try:
        wall = time.perf_counter()
        show = None if args.quiet else _progress_printer(scenario.name)
        # --- the run's bag, DIR/bag: the topics a live run records (bag engineer; see bagrun.py)
        if args.no_bag:
            run = run_headless(scenario, scenario_text=text, progress=show)
        else:
            from .bagrun import HeadlessBagWriter

            with HeadlessBagWriter(staging.tmp / "bag", scenario=scenario, scenario_text=text) as bag_writer:
                run = run_headless(scenario, scenario_text=text, progress=show, on_step=bag_writer.on_step)
        # --- end of the bag hook
        if show is not None:
            print(file=sys.stderr)
        wall = time.perf_counter() - wall
        metrics = compute_metrics(run, seed=scenario.simulation.seed, scenario_source=source,
                                  wall_time_s=round(wall, 3), mode="headless")
        _save_outputs(staging, run, metrics)
    except BaseException:
        staging.abort()
        raise
    _print_summary(metrics)
    print(f"wrote {out}/ (metrics.json, run.npz, snapshots.png, min_distance.png, trajectories.png"
          f"{'' if args.no_bag else ', bag/'}) in {wall:.1f} s", file=sys.stderr)
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    from .scenarios import builtin_names, load_scenario

    for name in builtin_names():
        sc = load_scenario(name)
        print(f"{name:20s} {sc.agents.n:4d} agents  {len(sc.targets)} targets  d_min {sc.controller.d_min:g} m")
    return 0


def _case_arg(text: str) -> tuple[int, int]:
    """``N,CELLS`` of ``coverage bench --case``: agents >= 1, cells >= 1024."""
    parts = text.split(",")
    try:
        n, cells = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,CELLS (two integers), got {text!r}") from None
    if n < 1 or cells < 1024:
        raise argparse.ArgumentTypeError(f"expected N >= 1 agents and CELLS >= 1024, got {text!r}")
    return n, cells


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run_bench

    if args.anchor_venv is not None and not Path(args.anchor_venv, "bin", "python").exists():
        raise UsageError(f"--anchor-venv {args.anchor_venv}: no bin/python there")
    return run_bench(json_lines=args.json, repeat=args.repeat, quick=args.quick, cases=args.case,
                     steady=args.steady, steps=args.steps or None, anchor_venv=args.anchor_venv,
                     anchor_steps=max(args.anchor_steps, 1), window=args.window)


def cmd_campaign(args: argparse.Namespace) -> int:
    from .campaign import run_campaign, run_fuzz_campaign

    if args.fuzz:
        fuzzed = run_fuzz_campaign(inputs=args.fuzz, seed=args.seed, json_lines=args.json, jobs=args.jobs)
        return 1 if fuzzed["failures"] else 0
    totals = run_campaign(runs=args.runs, seed=args.seed, json_lines=args.json, jobs=args.jobs)
    return 1 if totals["violations"] or totals["non_finite"] else 0


# --------------------------------------------------------------------------- run (the live ROS 2 graph)


def cmd_run(args: argparse.Namespace) -> int:
    """``coverage run``: sim_agents + controller as processes over DDS, measured like ``simulate``."""
    from .graph import run_graph
    from .results import compute_metrics
    from .scenarios import load_scenario, scenario_text

    scenario = load_scenario(args.scenario).with_overrides(duration=args.duration)
    _, source = scenario_text(args.scenario)
    out = Path(args.out) if args.out else _default_out("run", scenario.name)
    staging = _Staging(out)
    try:
        show = None if args.quiet else _progress_printer(f"{scenario.name} (live, x{args.real_time_factor:g})")
        run, info = run_graph(args.scenario, log_dir=staging.tmp / "logs", duration=args.duration,
                              real_time_factor=args.real_time_factor, domain_id=args.domain_id,
                              robot_model=args.robot_model, lockstep=not args.free_running, progress=show,
                              bag_dir=None if args.no_bag else staging.tmp / "bag")
        if show is not None:
            print(file=sys.stderr)
        metrics = compute_metrics(run, seed=scenario.simulation.seed, scenario_source=source, mode="graph", **info)
        _save_outputs(staging, run, metrics)
    except BaseException:
        staging.abort()
        raise
    _print_summary(metrics, "odom_to_cmd_latency_ms_p50")
    print(f"wrote {out}/ (metrics.json, run.npz, snapshots.png, min_distance.png, trajectories.png, logs/"
          f"{'' if args.no_bag else ', bag/'}) in {info['wall_time_s']:.1f} s", file=sys.stderr)
    return 0


def _domain_id(text: str) -> int:
    value = _nonneg_int(text)
    if value > 232:
        raise argparse.ArgumentTypeError(f"must be in 0..232, got {text!r}")
    return value


def _add_run_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a scenario on the live ROS 2 graph (sim_agents + controller processes)")
    p.add_argument("scenario", help="built-in scenario name or path to a scenario YAML")
    p.add_argument("--out", metavar="DIR", help="output directory (default: bags/run_<name>_<time>)")
    p.add_argument("--duration", type=_positive_float, metavar="S", help="simulated seconds (default: scenario's)")
    p.add_argument("--real-time-factor", type=_positive_float, default=1.0, metavar="F",
                   help="simulated seconds per wall second (default 1)")
    p.add_argument("--robot-model", choices=("holonomic", "unicycle"), default="holonomic",
                   help="agent kinematics (default holonomic)")
    p.add_argument("--free-running", action="store_true",
                   help="the simulator does not wait for the controller's commands (default: lockstep)")
    p.add_argument("--domain-id", type=_domain_id, metavar="ID", help="ROS domain id (default: from the pid)")
    p.add_argument("--no-bag", action="store_true", help="do not record DIR/bag with the recorder node")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_run)


# --------------------------------------------------------------------------- bags: bag, replay, check, plot
# (bag engineer) Every command takes a bag directory, its metadata.yaml or one .mcap file.  A missing,
# damaged or foreign bag ends in one line on stderr and exit status 2.


def _bag_failed(exc: Exception) -> int:
    print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
    return 2


def cmd_bag(args: argparse.Namespace) -> int:
    """``coverage bag info|validate|recover BAG``."""
    from .bag import BagError, format_info, info, recover, validate

    try:
        if args.bag_command == "info":
            print(format_info(info(args.bag)))
            return 0
        if args.bag_command == "validate":
            report = validate(args.bag)
            print(report.summary())
            return 0 if report.ok else 1
        result = recover(args.bag)
        print(result.summary())
        return 0
    except BagError as exc:
        return _bag_failed(exc)


def cmd_replay(args: argparse.Namespace) -> int:
    """``coverage replay BAG``: publish a bag's messages with their recorded timing."""
    from .bag import BagError
    from .replay import replay

    try:
        stats = replay(args.bag, rate=args.rate, loop=args.loop, topics=args.topics, clock_hz=args.clock,
                       domain_id=args.domain_id, start_offset_s=args.start_offset, delay_s=args.delay,
                       quiet=args.quiet)
    except BagError as exc:
        return _bag_failed(exc)
    print(json.dumps(stats))
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    """``coverage check BAG``: re-run the core on the recorded inputs and compare the commands."""
    from .bag import BagError
    from .check import check_bag

    def show(done: int, total: int) -> None:
        if done % 50 == 0 or done == total:
            print(f"\rcheck: step {done} / {total}", end="", file=sys.stderr, flush=True)

    try:
        report = check_bag(args.bag, tolerance=args.tolerance, progress=None if args.quiet else show)
    except BagError as exc:
        return _bag_failed(exc)
    if not args.quiet:
        print(file=sys.stderr)
    if args.json:
        print(json.dumps({"bag": str(report.path), "mode": report.mode, "ok": report.ok,
                          "steps_checked": report.steps_checked, "steps_skipped": report.steps_skipped,
                          "commands_missing": report.commands_missing, "step_gaps": report.step_gaps,
                          "max_difference": report.max_difference, "tolerance": report.tolerance,
                          "worst": list(report.worst) if report.worst else None,
                          "positions_differ": report.positions_differ, "map_differs": report.map_differs,
                          "exact_inputs": report.exact_inputs, "time_limited": report.time_limited,
                          "startup_steps": report.startup_steps,
                          "startup_difference": report.startup_difference}))
    else:
        print(report.summary())
    return 0 if report.ok else 1


def cmd_plot(args: argparse.Namespace) -> int:
    """``coverage plot BAG --out DIR``: the figures of ``simulate`` (and an animation) from a bag alone."""
    from .animate import animate, frame_times
    from .bag import BagError
    from .bagrun import read_recorded, run_from_bag
    from .plotting import plot_all
    from .results import compute_metrics, save_run

    try:
        rec = read_recorded(args.bag)
        steps = [s.t for s in rec.steps if not s.waiting]
        frames = frame_times(steps[0], steps[-1], period=args.frame_period) if steps and not args.no_animation \
            else None
        run = run_from_bag(args.bag, recorded=rec, frame_times=frames)
    except BagError as exc:
        return _bag_failed(exc)
    out = Path(args.out)
    staging = _Staging(out)
    written = []
    try:
        written += [p.name for p in plot_all(run, staging.tmp)]
        metrics = compute_metrics(run, mode=rec.mode, source="bag", bag=str(rec.path))
        save_run(run, staging.tmp, metrics)
        written += ["metrics.json", "run.npz"]
        if frames:
            written.append(animate(run, staging.tmp / "animation.gif", fps=args.fps).name)
        staging.commit()
    except BaseException:
        staging.abort()
        raise
    print(f"wrote {out}/ ({', '.join(written)}) from {rec.path} ({rec.mode} run, {len(run.t)} steps)",
          file=sys.stderr)
    return 0


def _tolerance(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _add_bag_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bag", help="inspect, validate or recover a bag (like ros2 bag info)")
    bag_sub = p.add_subparsers(dest="bag_command", metavar="ACTION", parser_class=_Parser)
    bag_sub.required = True
    for name, text in (("info", "topics, counts, duration, size (like ros2 bag info)"),
                       ("validate", "check every file, record and count; exit 1 when damaged"),
                       ("recover", "repair a bag whose recorder was killed (the original is kept)")):
        q = bag_sub.add_parser(name, help=text)
        q.add_argument("bag", help="bag directory, its metadata.yaml, or an .mcap file")
        q.set_defaults(func=cmd_bag)

    p = sub.add_parser("replay", help="publish a bag's messages with their recorded timing (like ros2 bag play)")
    p.add_argument("bag", help="bag directory, its metadata.yaml, or an .mcap file")
    p.add_argument("--rate", type=_positive_float, default=1.0, metavar="R", help="speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end (until Ctrl-C)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics (default: all)")
    p.add_argument("--clock", type=_positive_float, nargs="?", const=40.0, metavar="HZ",
                   help="publish /clock from the bag time (default 40 Hz when given without a rate)")
    p.add_argument("--start-offset", type=_tolerance, default=0.0, metavar="S",
                   help="skip the first S seconds of the bag")
    p.add_argument("--delay", type=_tolerance, default=0.0, metavar="S",
                   help="wait S seconds after creating the publishers (discovery) before playing")
    p.add_argument("--domain-id", type=_nonneg_int, metavar="ID", help="ROS domain id (default: ROS_DOMAIN_ID)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("check", help="re-run the controller on a bag's inputs; compare with its commands")
    p.add_argument("bag", help="bag directory, its metadata.yaml, or an .mcap file")
    p.add_argument("--tolerance", type=_tolerance, default=None, metavar="X",
                   help="largest accepted difference in m/s (default: 1e-9 for a headless bag, which reproduces "
                        "exactly; 0.25 for a live one)")
    p.add_argument("--json", action="store_true", help="one JSON object instead of the summary")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("plot", help="the figures of simulate, and an animation, from a bag alone")
    p.add_argument("bag", help="bag directory, its metadata.yaml, or an .mcap file")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory")
    p.add_argument("--no-animation", action="store_true", help="figures only, no animation.gif")
    p.add_argument("--fps", type=_nonneg_int, default=10, help="frames per second of the animation (default 10)")
    p.add_argument("--frame-period", type=_positive_float, default=0.5, metavar="S",
                   help="simulated seconds between animation frames (default 0.5)")
    p.set_defaults(func=cmd_plot)

# --------------------------------------------------------------------------- end of the bag commands


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Detection and coverage of unknown target areas by a team of robots.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("simulate", help="run a scenario headless; write metrics.json and the paper's figures")
    p.add_argument("scenario", help="built-in scenario name or path to a scenario YAML")
    p.add_argument("--out", metavar="DIR", help="output directory (default: bags/simulate_<name>_<time>)")
    p.add_argument("--seed", type=_nonneg_int, help="seed of the simulation's randomness")
    p.add_argument("--duration", type=_positive_float, metavar="S", help="simulated seconds (default: scenario's)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--no-bag", action="store_true", help="do not write DIR/bag (the run's rosbag2/MCAP bag)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("bench", help="controller-step timings (prints, asserts nothing)")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--repeat", type=_nonneg_int, default=20, help="with --window: timed steps per case (default 20)")
    p.add_argument("--quick", action="store_true", help="small cases only")
    p.add_argument("--case", type=_case_arg, action="append", metavar="N,CELLS",
                   help="a run of N agents on CELLS raster cells (repeatable; replaces the default cases)")
    p.add_argument("--steady", type=_case_arg, action="append", metavar="N,CELLS",
                   help="a run of N agents inside one fixed target on CELLS cells (repeatable)")
    p.add_argument("--steps", type=_nonneg_int, default=0,
                   help="control steps per run (default: the scenario's whole run, 1280)")
    p.add_argument("--anchor-venv", metavar="PATH",
                   help="a venv with coverage-control: time its CentralizedCVT on each case's map and robots")
    p.add_argument("--anchor-steps", type=_nonneg_int, default=100, help="timed anchor steps (default 100)")
    p.add_argument("--window", action="store_true",
                   help="the older figure: --repeat steps after a 40-step warm-up, with the dense baseline")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("campaign", help="randomized safety campaign: random scenarios with injected faults")
    p.add_argument("--runs", type=_nonneg_int, default=100, help="number of random runs (default 100)")
    p.add_argument("--seed", type=_nonneg_int, default=0, help="campaign seed (default 0)")
    p.add_argument("--jobs", type=_nonneg_int, default=0, help="worker processes (default: one per core)")
    p.add_argument("--json", action="store_true", help="one JSON object per run, then the totals")
    p.add_argument("--fuzz", type=_nonneg_int, default=0, metavar="N",
                   help="instead: N seeded random inputs through the message conversions and the controller step")
    p.set_defaults(func=cmd_campaign)

    _add_run_parser(sub)
    _add_bag_parsers(sub)  # bag engineer: bag, replay, check, plot
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except CoverageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"{PROG}: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
