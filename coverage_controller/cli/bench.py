"""``covctl bench``: controller-step timings per phase of whole runs, beside a baseline measured in the same run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..tools.bench import run_bench
from ..tools.bench_maps import LAYOUTS, bench_map_case
from .common import UsageError, nonneg_int

__all__ = ["add_arguments", "run"]


def _case(text: str) -> tuple[int, int]:
    """``N,CELLS``: agents >= 1, cells >= 1024."""
    try:
        n, cells = (int(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,CELLS (two integers), got {text!r}") from None
    if n < 1 or cells < 1024:
        raise argparse.ArgumentTypeError(f"expected N >= 1 agents and CELLS >= 1024, got {text!r}")
    return n, cells


def _map_case(text: str) -> tuple[int, int, str]:
    """``N,CELLS[,LAYOUT]``: a case, drawn as a warehouse (default) or an office."""
    parts = text.split(",")
    layout = parts.pop() if len(parts) == 3 else "warehouse"
    if layout not in LAYOUTS:
        raise argparse.ArgumentTypeError(f"expected a layout of {', '.join(sorted(LAYOUTS))}, got {layout!r}")
    n, cells = _case(",".join(parts))
    return n, cells, layout


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--repeat", type=nonneg_int, default=20, help="with --window: timed steps per case (default 20)")
    p.add_argument("--quick", action="store_true", help="small cases only")
    p.add_argument("--case", type=_case, action="append", metavar="N,CELLS",
                   help="a run of N agents on CELLS raster cells (repeatable; replaces the default cases)")
    p.add_argument("--steady", type=_case, action="append", metavar="N,CELLS",
                   help="a run of N agents inside one fixed target on CELLS cells (repeatable)")
    p.add_argument("--steps", type=nonneg_int, default=0,
                   help="control steps per run (default: the scenario's whole run, 1280)")
    p.add_argument("--anchor-venv", metavar="PATH",
                   help="a venv with coverage-control: time its CentralizedCVT on each case's map and robots")
    p.add_argument("--anchor-steps", type=nonneg_int, default=100, help="timed anchor steps (default 100)")
    p.add_argument("--map-case", type=_map_case, action="append", metavar="N,CELLS[,LAYOUT]",
                   help="N agents on a map of CELLS cells (LAYOUT warehouse, the default, or office): the step with"
                        " its geodesic partition, beside the baseline of full runs (repeatable; only these cases run)")
    p.add_argument("--window", action="store_true",
                   help="the older figure: --repeat steps after a 40-step warm-up, with the dense baseline")


def run(args: argparse.Namespace) -> int:
    if args.map_case:
        for n, cells, layout in args.map_case:
            print(json.dumps(bench_map_case(n, cells, steps=args.steps or 200, layout=layout)), flush=True)
        return 0
    if args.anchor_venv is not None and not Path(args.anchor_venv, "bin", "python").exists():
        raise UsageError(f"--anchor-venv {args.anchor_venv}: no bin/python there")
    return run_bench(json_lines=args.json, repeat=args.repeat, quick=args.quick, cases=args.case,
                     steady=args.steady, steps=args.steps or None, anchor_venv=args.anchor_venv,
                     anchor_steps=max(args.anchor_steps, 1), window=args.window)
