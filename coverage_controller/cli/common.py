"""What the verbs share: argument types, progress lines, staged outputs and the run summary."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["PROG", "Parser", "Staging", "UsageError", "default_out", "domain_id", "fail", "nonneg_float",
           "nonneg_int", "positive_float", "print_summary", "progress_printer"]

PROG = "covctl"
#: highest ROS domain id whose ports fit Fast DDS' default port mapping
MAX_DOMAIN_ID = 232


class UsageError(Exception):
    """A bad command line (exit status 2)."""


class Parser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line, with no usage dump."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{message} (see '{self.prog} --help')")


def default_out(kind: str, name: str) -> Path:
    """``bags/<kind>_<scenario>_<time>`` under the working directory."""
    return Path.cwd() / "bags" / f"{kind}_{Path(name).stem}_{time.strftime('%Y%m%d-%H%M%S')}"


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def nonneg_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def domain_id(text: str) -> int:
    value = nonneg_int(text)
    if value > MAX_DOMAIN_ID:
        raise argparse.ArgumentTypeError(f"must be in 0..{MAX_DOMAIN_ID}, got {text!r}")
    return value


def fail(exc: BaseException) -> int:
    """One line on stderr for an error the command expected (a missing or damaged bag); exit status 2."""
    print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
    return 2


def progress_printer(label: str, *, every_s: float = 5.0) -> Callable[[float, float, int, int, float], None]:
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


class Staging:
    """Outputs are written into a temporary sibling directory, then moved into place.

    :meth:`commit` moves what is there into the output directory; it is
    called after each result, so a later failure (a figure, a node that died)
    never takes results already written with it.  :meth:`keep` is the
    failure path: whatever the run left (logs, the bag, metrics) is moved
    into place too, and the caller names the directory.
    """

    def __init__(self, out: Path) -> None:
        self.out = out
        out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))

    def commit(self) -> Path:
        """Move everything written so far into the output directory (the staging directory stays)."""
        self.out.mkdir(parents=True, exist_ok=True)
        for item in self.tmp.iterdir():
            target = self.out / item.name
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            item.replace(target)
        return self.out

    def close(self) -> Path:
        """The last :meth:`commit`; removes the staging directory."""
        out = self.commit()
        self.tmp.rmdir()
        return out

    def keep(self) -> Path | None:
        """On failure: keep what exists (:meth:`close`); None when nothing was written at all."""
        if not self.out.exists() and not any(self.tmp.iterdir()):
            self.tmp.rmdir()
            return None
        return self.close()


SUMMARY_KEYS = ("scenario", "all_sensing", "time_all_sensing_s", "min_pairwise_distance_m", "d_min_m",
                "agents_per_target", "controller_step_ms_median")


def print_summary(metrics: Mapping[str, Any], *extra: str) -> None:
    """The headline metrics of a run, one JSON line on stdout."""
    print(json.dumps({k: metrics[k] for k in (*SUMMARY_KEYS, *extra) if k in metrics}))
