"""``covctl campaign``: the randomized safety campaign over headless runs with injected faults, ``--fuzz N``, or
``--scenarios N`` (random workspaces, targets and layouts through simulate, validate and check)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..tools.campaign import run_campaign, run_fuzz_campaign
from .common import UsageError, default_out, nonneg_int, positive_float
from .scenario_campaign import run_scenario_campaign

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=nonneg_int, default=100, help="number of random runs (default 100)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="campaign seed (default 0)")
    p.add_argument("--jobs", type=nonneg_int, default=0, help="worker processes (default: one per core)")
    p.add_argument("--json", action="store_true", help="one JSON object per run, then the totals")
    p.add_argument("--fuzz", type=nonneg_int, default=0, metavar="N",
                   help="instead: N seeded random inputs through the message codecs and the controller step")
    s = p.add_argument_group("scenario fuzzing (--scenarios N)")
    s.add_argument("--scenarios", type=nonneg_int, default=0, metavar="N",
                   help="instead: N random scenarios (workspaces convex or not, odd targets, grids, lines, circles, "
                        "clusters) each through 'simulate', 'bag validate' and 'check'")
    s.add_argument("--scenario-seed", type=nonneg_int, default=None, metavar="SEED",
                   help="run the scenario of this seed alone (as a campaign line names it) and keep its directory")
    s.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="simulated seconds of every scenario (default: from its seed, about the time to cross "
                        "its workspace once, 10 to 40)")
    s.add_argument("--out", metavar="DIR", help="where run directories go (default: bags/scenarios_<seed>_<time>; "
                                                "only failed runs are kept)")
    s.add_argument("--keep", action="store_true", help="keep every run's directory, not only the failed ones")
    s.add_argument("--isolated", action="store_true",
                   help="run every command in its own interpreter (slower; by default the commands run through the "
                        "CLI entry point inside the worker processes)")


def run(args: argparse.Namespace) -> int:
    scenario_mode = args.scenarios or args.scenario_seed is not None
    if args.fuzz and scenario_mode:
        raise UsageError("--fuzz and --scenarios/--scenario-seed are different campaigns: give one")
    if args.fuzz:
        fuzzed = run_fuzz_campaign(inputs=args.fuzz, seed=args.seed, json_lines=args.json, jobs=args.jobs)
        return 1 if fuzzed["failures"] else 0
    if scenario_mode:
        name = f"seed{args.scenario_seed}" if args.scenario_seed is not None else str(args.seed)
        out = Path(args.out) if args.out else default_out("scenarios", name)
        totals = run_scenario_campaign(scenarios=args.scenarios, seed=args.seed, jobs=args.jobs, json_lines=args.json,
                                       out=out, keep=args.keep, duration=args.duration, isolated=args.isolated,
                                       only_seed=args.scenario_seed)
        return 1 if totals["failed_seeds"] else 0
    for flag in ("duration", "out"):
        if getattr(args, flag) is not None:
            raise UsageError(f"--{flag} belongs to --scenarios")
    totals = run_campaign(runs=args.runs, seed=args.seed, json_lines=args.json, jobs=args.jobs)
    return 1 if totals["violations"] or totals["non_finite"] else 0
