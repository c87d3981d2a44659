"""A run's outputs in their order: the results first, then each figure, so a failing figure loses nothing."""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..results import RunData, save_run
from ..tools.plotting import plot_all
from .common import PROG, Staging

__all__ = ["report_figures", "write_results"]


def write_results(staging: Staging, run: RunData, metrics: Mapping[str, Any]) -> list[str]:
    """metrics.json and run.npz, then the figures, each moved into place as soon as it exists.

    Returns
    -------
    list of str
        One line per figure that failed (its name and the reason); the others and the results stay.
    """
    save_run(run, staging.tmp, metrics)
    staging.commit()
    _, failed = plot_all(run, staging.tmp)
    staging.commit()
    return [f"{f.name}: {f.reason}" for f in failed]


def report_figures(out: Path, written: str, failed: list[str]) -> int:
    """Say what was written, and each figure that failed; 1 when one did."""
    print(f"wrote {out}/ ({written})", file=sys.stderr)
    for line in failed:
        print(f"{PROG}: error: figure {line} (the results above are written)", file=sys.stderr)
    return 1 if failed else 0
