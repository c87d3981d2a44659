"""``covctl bench``: controller-step timings against a straightforward baseline measured in the same run."""

from __future__ import annotations

import argparse

from ..tools.bench import run_bench
from .common import nonneg_int

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--repeat", type=nonneg_int, default=20, help="timed steps per case (default 20)")
    p.add_argument("--quick", action="store_true", help="small cases only")


def run(args: argparse.Namespace) -> int:
    return run_bench(json_lines=args.json, repeat=args.repeat, quick=args.quick)
