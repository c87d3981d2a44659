"""``covctl scenarios``: the built-in scenarios, one line each."""

from __future__ import annotations

import argparse

from ..scenarios import builtin_names, load_scenario

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """No arguments."""


def run(args: argparse.Namespace) -> int:
    for name in builtin_names():
        sc = load_scenario(name)
        print(f"{name:20s} {sc.agents.n:4d} agents  {len(sc.targets)} targets  d_min {sc.controller.d_min:g} m")
    return 0
