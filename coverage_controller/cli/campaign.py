"""``covctl campaign``: the randomized safety campaign over headless runs with injected faults, ``--fuzz N``, or
``--peer-faults N`` (live graphs with a faulty or hostile peer: :mod:`~coverage_controller.tools.peer_campaign`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..tools.campaign import run_campaign, run_fuzz_campaign
from ..tools.peer_campaign import PEER_FAULTS, run_peer_campaign
from .common import UsageError, default_out, domain_id, nonneg_int, positive_float

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=nonneg_int, default=100, help="number of random runs (default 100)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="campaign seed (default 0)")
    p.add_argument("--jobs", type=nonneg_int, default=0, help="worker processes (default: one per core)")
    p.add_argument("--json", action="store_true", help="one JSON object per run, then the totals")
    p.add_argument("--fuzz", type=nonneg_int, default=0, metavar="N",
                   help="instead: N seeded random inputs through the message codecs and the controller step")
    p.add_argument("--peer-faults", type=nonneg_int, default=0, metavar="N",
                   help=f"instead: N live runs, each with a peer fault injected from another node (in turn: "
                        f"{', '.join(PEER_FAULTS)})")
    p.add_argument("--kinds", metavar="K,K", help="with --peer-faults: only these fault kinds")
    p.add_argument("--scenario", default="paper_two_areas", help="with --peer-faults: the scenario (default "
                   "paper_two_areas)")
    p.add_argument("--duration", type=positive_float, default=30.0, metavar="S",
                   help="with --peer-faults: simulated seconds per run (default 30)")
    p.add_argument("--out", metavar="DIR", help="with --peer-faults: where each run's outputs stay (default "
                   "bags/peer_campaign_<scenario>_<time>)")
    p.add_argument("--domain-id", type=domain_id, metavar="ID", help="with --peer-faults: ROS domain id")


def run(args: argparse.Namespace) -> int:
    if args.peer_faults:
        kinds = tuple(k.strip() for k in args.kinds.split(",")) if args.kinds else PEER_FAULTS
        unknown = [k for k in kinds if k not in PEER_FAULTS]
        if unknown:
            raise UsageError(f"unknown peer fault {unknown[0]!r} (one of {', '.join(PEER_FAULTS)})")
        out = Path(args.out) if args.out else default_out("peer_campaign", args.scenario)
        totals = run_peer_campaign(runs=args.peer_faults, seed=args.seed, out=out, json_lines=args.json,
                                   kinds=kinds, scenario=args.scenario, duration=args.duration,
                                   domain_id=args.domain_id)
        return 1 if (totals["violations"] or totals["controller_exits"] or totals["outputs_lost"]
                     or totals["not_said"]) else 0
    if args.fuzz:
        fuzzed = run_fuzz_campaign(inputs=args.fuzz, seed=args.seed, json_lines=args.json, jobs=args.jobs)
        return 1 if fuzzed["failures"] else 0
    totals = run_campaign(runs=args.runs, seed=args.seed, json_lines=args.json, jobs=args.jobs)
    return 1 if totals["violations"] or totals["non_finite"] else 0
