"""``covctl plot BAG --out DIR``: the figures of ``simulate``, and an animation, from a bag alone."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..bag import BagError
from ..recording import read_recorded, run_from_bag
from ..results import compute_metrics
from ..tools.animate import animate, frame_times
from .common import PROG, Staging, fail, nonneg_int, positive_float
from .outputs import report_figures, write_results

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="bag directory, its metadata.yaml, or an .mcap file")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory")
    p.add_argument("--no-animation", action="store_true", help="figures only, no animation.gif")
    p.add_argument("--fps", type=nonneg_int, default=10, help="frames per second of the animation (default 10)")
    p.add_argument("--frame-period", type=positive_float, default=0.5, metavar="S",
                   help="simulated seconds between animation frames (default 0.5)")


def run(args: argparse.Namespace) -> int:
    try:
        rec = read_recorded(args.bag)
        steps = [s.t for s in rec.steps if not s.waiting]
        frames = (frame_times(steps[0], steps[-1], period=args.frame_period)
                  if steps and not args.no_animation else None)
        data = run_from_bag(args.bag, recorded=rec, frame_times=frames)
    except BagError as exc:
        return fail(exc)
    out = Path(args.out)
    staging = Staging(out)
    try:
        metrics = compute_metrics(data, mode=rec.mode, source="bag", bag=str(rec.path))
        failed = write_results(staging, data, metrics)
        if frames:
            try:
                animate(data, staging.tmp / "animation.gif", fps=args.fps)
            except Exception as exc:  # noqa: BLE001 - a failed animation is named; the figures and results stay
                failed.append(f"animation.gif: {type(exc).__name__}: {' '.join(str(exc).split())}")
    except BaseException:
        kept = staging.keep()
        if kept is not None:
            print(f"{PROG}: kept what was written in {kept}/", file=sys.stderr)
        raise
    staging.close()
    return report_figures(out, f"metrics.json, run.npz, figures{', animation.gif' if frames else ''} from "
                          f"{rec.path} ({rec.mode} run, {len(data.t)} steps)", failed)
