"""``covctl simulate SCENARIO``: the scenario headless and deterministic; metrics, run.npz, the bag, figures."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from sim_agents.plants import KINEMATIC, MUJOCO, PLANTS

from ..interface.map_io import with_map_file
from ..recording import HeadlessBagWriter
from ..results import compute_metrics
from ..scenarios import load_scenario, scenario_text
from ..tools.headless import run_headless
from ..tools.map_scenario import scenario_walls
from .common import Staging, UsageError, default_out, nonneg_int, positive_float, print_summary, progress_printer
from .outputs import report_figures, write_results

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="built-in scenario name or path to a scenario YAML")
    p.add_argument("--out", metavar="DIR", help="output directory (default: bags/simulate_<name>_<time>)")
    p.add_argument("--seed", type=nonneg_int, help="seed of the simulation's randomness")
    p.add_argument("--duration", type=positive_float, metavar="S", help="simulated seconds (default: scenario's)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--sim", choices=PLANTS, default=KINEMATIC, metavar="PLANT",
                   help="how the (holonomic) agents move: kinematic (default, the paper's) or mujoco (MuJoCo bodies "
                        "with mass and force-limited servos, default bodies)")
    p.add_argument("--max-accel", type=positive_float, metavar="A",
                   help="with --sim mujoco: the bodies' acceleration limit (m/s^2; default 0.5)")
    p.add_argument("--no-bag", action="store_true", help="do not write DIR/bag (the run's rosbag2/MCAP bag)")
    p.add_argument("--map", metavar="FILE",
                   help="a map_server YAML (+ its PGM/PNG): the walls, instead of the scenario's map or obstacles")


def run(args: argparse.Namespace) -> int:
    if args.max_accel is not None and args.sim != MUJOCO:
        raise UsageError("--max-accel is a body value of --sim mujoco")
    plant = {"plant": args.sim, "bodies": {"max_accel": args.max_accel} if args.max_accel is not None else None}
    scenario = load_scenario(args.scenario).with_overrides(duration=args.duration, seed=args.seed)
    scenario = with_map_file(scenario, args.map or "")
    scenario_walls(scenario)           # a map that cannot be run: one line, exit 2, before anything is written
    text, source = scenario_text(args.scenario)
    out = Path(args.out) if args.out else default_out("simulate", scenario.name)
    staging = Staging(out)
    try:
        wall = time.perf_counter()
        show = None if args.quiet else progress_printer(scenario.name)
        if args.no_bag:
            data = run_headless(scenario, scenario_text=text, progress=show, **plant)
        else:
            with HeadlessBagWriter(staging.tmp / "bag", scenario=scenario, scenario_text=text) as writer:
                data = run_headless(scenario, scenario_text=text, progress=show, **plant,
                                    on_step=lambda rec: writer.write_step(rec.step, positions=rec.positions,
                                                                          truth=rec.truth, truth_yaws=rec.truth_yaws))
        if show is not None:
            print(file=sys.stderr)
        wall = time.perf_counter() - wall
        metrics = compute_metrics(data, seed=scenario.simulation.seed, scenario_source=source,
                                  wall_time_s=round(wall, 3), mode="headless",
                                  **({"plant": args.sim} if args.sim != KINEMATIC else {}),
                                  **{k: data.extra[k] for k in ("wall_collisions", "min_wall_clearance")
                                     if k in data.extra})
        failed = write_results(staging, data, metrics)
    except BaseException:
        kept = staging.keep()
        if kept is not None:
            print(f"kept what the run wrote in {kept}/", file=sys.stderr)
        raise
    staging.close()
    print_summary(metrics)
    return report_figures(out, f"metrics.json, run.npz{'' if args.no_bag else ', bag/'}, figures; {wall:.1f} s",
                          failed)
