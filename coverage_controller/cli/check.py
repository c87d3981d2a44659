"""``covctl check BAG``: re-run the control loop on a bag's recorded inputs and compare with its commands."""

from __future__ import annotations

import argparse
import json
import sys

from ..bag import BagError
from ..tools.check import check_bag
from .common import fail, nonneg_float

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="bag directory, its metadata.yaml, or an .mcap file")
    p.add_argument("--tolerance", type=nonneg_float, default=None, metavar="X",
                   help="largest accepted difference in m/s (default: 1e-9 for a headless bag, which reproduces "
                        "exactly; 0.25 for a live one)")
    p.add_argument("--json", action="store_true", help="one JSON object instead of the summary")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def run(args: argparse.Namespace) -> int:
    def show(done: int, total: int) -> None:
        if done % 50 == 0 or done == total:
            print(f"\rcheck: step {done} / {total}", end="", file=sys.stderr, flush=True)

    try:
        report = check_bag(args.bag, tolerance=args.tolerance, progress=None if args.quiet else show)
    except BagError as exc:
        return fail(exc)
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
