"""The ``covctl`` entry point: the verb table, argument parsing and the one-line errors.

Every error a user can cause ends in one line on stderr and exit status 2
(1: the command ran and found a problem, e.g. a damaged bag or a failed
figure); no traceback reaches a user.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ..core.errors import CoverageError
from .common import PROG, Parser, UsageError

__all__ = ["VERBS", "build_parser", "main"]

#: verb -> (module under coverage_controller.cli, one-line help)
VERBS: dict[str, tuple[str, str]] = {
    "run": ("run", "run a scenario on the live ROS 2 graph (sim_agents, controller, recorder processes)"),
    "simulate": ("simulate", "run a scenario headless; write metrics.json, run.npz, the bag and the paper's figures"),
    "scenarios": ("scenarios", "list the built-in scenarios"),
    "bag": ("bag", "inspect, validate or recover a bag (like ros2 bag info)"),
    "replay": ("replay", "publish a bag's messages with their recorded timing (like ros2 bag play)"),
    "check": ("check", "re-run the controller on a bag's inputs; compare with its commands"),
    "plot": ("plot", "the figures of simulate, and an animation, from a bag alone"),
    "bench": ("bench", "controller-step timings (prints, asserts nothing)"),
    "campaign": ("campaign", "randomized safety campaign: random scenarios with injected faults"),
}


def _verb_of(argv: Sequence[str]) -> str | None:
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in VERBS else None
    return None


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``verb``'s module is imported and its arguments added (every verb when None)."""
    parser = Parser(prog=PROG, description="Detection and coverage of unknown target areas by a team of robots.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for name, (module, text) in VERBS.items():
        p = sub.add_parser(name, help=text, description=text)
        if verb is None or name == verb:
            mod = importlib.import_module(f"{__package__}.{module}")
            mod.add_arguments(p)
            p.set_defaults(func=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``covctl`` with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser(_verb_of(args_in) or "")
        args = parser.parse_args(args_in)
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except CoverageError as exc:
        print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"{PROG}: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return 1
