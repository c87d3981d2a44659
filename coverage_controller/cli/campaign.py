"""``covctl campaign``: the randomized safety campaign over headless runs with injected faults, or instead
``--fuzz N`` (inputs through the codecs), ``--scenarios N`` (random workspaces, targets and layouts through
simulate, validate and check), ``--peer-faults N`` (live graphs with a faulty or hostile peer),
``--dynamics N`` (random scenarios crossed with random robot dynamics, headless) or ``--noise N`` (random
scenarios with a noisy sensor, headless)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..tools.campaign import run_campaign, run_fuzz_campaign
from ..tools.dynamics_campaign import run_dynamics_campaign
from ..tools.noise_campaign import run_noise_campaign
from ..tools.peer_campaign import PEER_FAULTS, run_peer_campaign
from .common import UsageError, default_out, domain_id, nonneg_int, positive_float
from .scenario_campaign import run_scenario_campaign

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=nonneg_int, default=100, help="number of random runs (default 100)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="campaign seed (default 0)")
    p.add_argument("--jobs", type=nonneg_int, default=0, help="worker processes (default: one per core)")
    p.add_argument("--json", action="store_true", help="one JSON object per run, then the totals")
    p.add_argument("--fuzz", type=nonneg_int, default=0, metavar="N",
                   help="instead: N seeded random inputs through the message codecs and the controller step")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="with --scenarios, --dynamics or --peer-faults: simulated seconds per run (default: "
                        "--scenarios and --dynamics from each scenario's seed, about the time to cross its "
                        "workspace once; --peer-faults 30)")
    p.add_argument("--out", metavar="DIR",
                   help="with --scenarios or --peer-faults: where run directories go (default: "
                        "bags/scenarios_<seed>_<time> or bags/peer_campaign_<scenario>_<time>)")
    p.add_argument("--noise", type=nonneg_int, default=0, metavar="N",
                   help="instead: N random scenarios, headless, each with a random noisy sensor (false positives, "
                        "false negatives, noise on the polygons' vertices and on the origins); every agent must end "
                        "on a real target, d_min hold, and no agent be parked on a phantom at the end (a run whose "
                        "agents off the targets are all still exploring is run on to twice its length)")
    p.add_argument("--noise-seed", type=nonneg_int, default=None, metavar="SEED",
                   help="instead: the noisy run of this seed alone (as a --noise campaign line names it)")
    s = p.add_argument_group("scenario fuzzing (--scenarios N)")
    s.add_argument("--scenarios", type=nonneg_int, default=0, metavar="N",
                   help="instead: N random scenarios (workspaces convex or not, odd targets, grids, lines, circles, "
                        "clusters) each through 'simulate', 'bag validate' and 'check'")
    s.add_argument("--scenario-seed", type=nonneg_int, default=None, metavar="SEED",
                   help="run the scenario of this seed alone (as a campaign line names it) and keep its directory")
    s.add_argument("--maps", type=nonneg_int, default=0, metavar="M",
                   help="M random map scenarios (besides the N of --scenarios, if given): rooms, doors >= 2 d_min, "
                        "scattered obstacles; agents start in one room, targets in others; they must also end with "
                        "every agent sensing, keep map.obstacle_margin from every wall and touch none")
    s.add_argument("--map-seed", type=nonneg_int, default=None, metavar="SEED",
                   help="run the map scenario of this seed alone (as a campaign line names it) and keep its directory")
    s.add_argument("--keep", action="store_true", help="keep every run's directory, not only the failed ones")
    s.add_argument("--isolated", action="store_true",
                   help="run every command in its own interpreter (slower; by default the commands run through the "
                        "CLI entry point inside the worker processes)")
    p.add_argument("--dynamics", type=nonneg_int, default=0, metavar="N",
                   help="instead: N random scenarios crossed with random dynamics (acceleration 0.3-3 m/s^2, "
                        "latency 0-150 ms, speed factor 0.5-1, holonomic or unicycle, declared or not), headless")
    f = p.add_argument_group("peer faults (--peer-faults N)")
    f.add_argument("--peer-faults", type=nonneg_int, default=0, metavar="N",
                   help=f"instead: N live runs, each with a peer fault injected from another node (in turn: "
                        f"{', '.join(PEER_FAULTS)})")
    f.add_argument("--kinds", metavar="K,K", help="only these fault kinds")
    f.add_argument("--scenario", default="paper_two_areas", help="the scenario (default paper_two_areas)")
    f.add_argument("--domain-id", type=domain_id, metavar="ID", help="ROS domain id")


def run(args: argparse.Namespace) -> int:
    scenario_mode = (bool(args.scenarios) or args.scenario_seed is not None or bool(args.maps)
                     or args.map_seed is not None)
    modes = [name for name, on in (("--fuzz", bool(args.fuzz)), ("--scenarios", scenario_mode),
                                   ("--peer-faults", bool(args.peer_faults)),
                                   ("--dynamics", bool(args.dynamics)),
                                   ("--noise", bool(args.noise) or args.noise_seed is not None)) if on]
    if len(modes) > 1:
        raise UsageError(f"{' and '.join(modes)} are different campaigns: give one")
    if args.peer_faults:
        kinds = tuple(k.strip() for k in args.kinds.split(",")) if args.kinds else PEER_FAULTS
        unknown = [k for k in kinds if k not in PEER_FAULTS]
        if unknown:
            raise UsageError(f"unknown peer fault {unknown[0]!r} (one of {', '.join(PEER_FAULTS)})")
        out = Path(args.out) if args.out else default_out("peer_campaign", args.scenario)
        totals = run_peer_campaign(runs=args.peer_faults, seed=args.seed, out=out, json_lines=args.json,
                                   kinds=kinds, scenario=args.scenario,
                                   duration=args.duration if args.duration is not None else 30.0,
                                   domain_id=args.domain_id)
        return 1 if (totals["violations"] or totals["controller_exits"] or totals["outputs_lost"]
                     or totals["not_said"]) else 0
    if args.dynamics:
        if args.out is not None:
            raise UsageError("--out belongs to --scenarios or --peer-faults")
        totals = run_dynamics_campaign(runs=args.dynamics, seed=args.seed, duration=args.duration,
                                       json_lines=args.json)
        return 1 if totals["d_min_violations"] else 0
    if args.noise or args.noise_seed is not None:
        for flag in ("duration", "out"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag} belongs to --scenarios or --peer-faults")
        if args.noise and args.noise_seed is not None:
            raise UsageError("--noise N runs a campaign, --noise-seed SEED one run: give one")
        one = None if args.noise_seed is None else [args.noise_seed]
        noisy = run_noise_campaign(runs=args.noise, seed=args.seed, json_lines=args.json, jobs=args.jobs,
                                   seeds=one)
        return 1 if noisy["failed"] else 0
    if args.fuzz:
        fuzzed = run_fuzz_campaign(inputs=args.fuzz, seed=args.seed, json_lines=args.json, jobs=args.jobs)
        return 1 if fuzzed["failures"] else 0
    if scenario_mode:
        name = (f"seed{args.scenario_seed}" if args.scenario_seed is not None
                else f"map{args.map_seed}" if args.map_seed is not None else str(args.seed))
        out = Path(args.out) if args.out else default_out("scenarios", name)
        totals = run_scenario_campaign(scenarios=args.scenarios, seed=args.seed, jobs=args.jobs, json_lines=args.json,
                                       out=out, keep=args.keep, duration=args.duration, isolated=args.isolated,
                                       only_seed=args.scenario_seed, maps=args.maps, only_map_seed=args.map_seed)
        return 1 if totals["failed_seeds"] else 0
    for flag in ("duration", "out"):
        if getattr(args, flag) is not None:
            raise UsageError(f"--{flag} belongs to --scenarios or --peer-faults")
    totals = run_campaign(runs=args.runs, seed=args.seed, json_lines=args.json, jobs=args.jobs)
    return 1 if totals["violations"] or totals["non_finite"] else 0
