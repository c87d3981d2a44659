"""``covctl campaign``: the randomized safety campaign over headless runs with injected faults, or ``--fuzz N``."""

from __future__ import annotations

import argparse

from ..tools.campaign import run_campaign, run_fuzz_campaign
from .common import nonneg_int

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=nonneg_int, default=100, help="number of random runs (default 100)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="campaign seed (default 0)")
    p.add_argument("--jobs", type=nonneg_int, default=0, help="worker processes (default: one per core)")
    p.add_argument("--json", action="store_true", help="one JSON object per run, then the totals")
    p.add_argument("--fuzz", type=nonneg_int, default=0, metavar="N",
                   help="instead: N seeded random inputs through the message codecs and the controller step")


def run(args: argparse.Namespace) -> int:
    if args.fuzz:
        fuzzed = run_fuzz_campaign(inputs=args.fuzz, seed=args.seed, json_lines=args.json, jobs=args.jobs)
        return 1 if fuzzed["failures"] else 0
    totals = run_campaign(runs=args.runs, seed=args.seed, json_lines=args.json, jobs=args.jobs)
    return 1 if totals["violations"] or totals["non_finite"] else 0
