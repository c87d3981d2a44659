"""``covctl run SCENARIO``: the live ROS 2 graph (simulated agents, controller, recorder) measured from outside."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim_agents.plants import PLANTS

from ..interface.dds import server_locator
from ..interface.map_io import with_map_file
from ..interface.tf import TF_CONVENTIONS
from ..results import compute_metrics
from ..scenarios import load_scenario, scenario_text
from ..tools.description import DescriptionError, check_namespace, tf_parameters
from ..tools.graph import GraphError, foreign_lines, run_graph
from ..tools.map_scenario import scenario_walls
from .common import Staging, UsageError, default_out, domain_id, positive_float, print_summary, progress_printer
from .outputs import report_figures, write_results

__all__ = ["add_arguments", "run"]


def _namespace(text: str) -> str:
    try:
        return check_namespace(text)
    except DescriptionError as exc:
        raise argparse.ArgumentTypeError(exc.problem) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="built-in scenario name or path to a scenario YAML")
    p.add_argument("--out", metavar="DIR", help="output directory (default: bags/run_<name>_<time>)")
    p.add_argument("--duration", type=positive_float, metavar="S", help="simulated seconds (default: scenario's)")
    p.add_argument("--real-time-factor", type=positive_float, default=1.0, metavar="F",
                   help="simulated seconds per wall second (default 1)")
    p.add_argument("--robot-model", choices=("holonomic", "unicycle"), default="holonomic",
                   help="agent kinematics (default holonomic)")
    p.add_argument("--sim", choices=PLANTS, metavar="PLANT",
                   help="how the simulated agents move: kinematic (at the commanded velocity) or mujoco (MuJoCo "
                        "bodies with mass and torque-limited wheels, parameters mujoco.* of sim_agents; "
                        "docs/ros.md); default: the params file's, else kinematic")
    p.add_argument("--free-running", action="store_true",
                   help="the simulator does not wait for the controller's commands (default: lockstep)")
    p.add_argument("--domain-id", type=domain_id, metavar="ID", help="ROS domain id (default: from the pid)")
    p.add_argument("--namespace", type=_namespace, default="", metavar="NS",
                   help="run the team under this namespace (/NS/agent_0/odom, ..., its own /NS/clock), so that "
                        "teams share a domain (default: none)")
    p.add_argument("--params-file", metavar="YAML",
                   help="the nodes' ROS params file (default: the package's config/params.yaml, as ros2 launch)")
    p.add_argument("--no-bag", action="store_true", help="do not record DIR/bag with the recorder node")
    p.add_argument("--discovery-server", type=_server, metavar="ADDR[:PORT]",
                   help="multi-host DDS (docs/multihost.md): every node is a client of the Fast DDS discovery "
                        "server at ADDR (port 11811 by default), with config/fastdds_multihost.xml; robots on "
                        "other computers set ROS_DISCOVERY_SERVER to the same (default: this host only)")
    p.add_argument("--start-discovery-server", action="store_true",
                   help="with --discovery-server: also run that server here, listening on ADDR:PORT")
    p.add_argument("--pose-source", choices=("odom", "tf"), default="odom",
                   help="tf: the simulator publishes each robot's TF the nav2 way (drifting odometry, a localiser's "
                        "map -> odom with relocalisation jumps) and the controller looks its poses up in map")
    p.add_argument("--tf-convention", choices=TF_CONVENTIONS, default="namespaced",
                   help="with --pose-source tf: namespaced (<ns>/tf, frames map/odom/base_link) or prefixed "
                        "(/tf, frames <ns>/odom, <ns>/base_link)")
    p.add_argument("--map", metavar="FILE",
                   help="a map_server YAML (+ its PGM/PNG): the walls, instead of the scenario's map or obstacles "
                        "(the map parameter of the controller and the simulator, as launch's map:=FILE)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def _server(text: str) -> str:
    try:
        host, port = server_locator(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return f"{host}:{port}"


def run(args: argparse.Namespace) -> int:
    if args.start_discovery_server and args.discovery_server is None:
        raise UsageError("--start-discovery-server needs --discovery-server ADDR[:PORT] (where it listens)")
    scenario = with_map_file(load_scenario(args.scenario).with_overrides(duration=args.duration), args.map or "")
    scenario_walls(scenario)           # a map that cannot be run: one line, exit 2, before anything starts
    _, source = scenario_text(args.scenario)
    out = Path(args.out) if args.out else default_out("run", scenario.name)
    staging = Staging(out)
    try:
        show = None if args.quiet else progress_printer(f"{scenario.name} (live, x{args.real_time_factor:g})")
        data, info = run_graph(args.scenario, log_dir=staging.tmp / "logs", duration=args.duration,
                               node_parameters=tf_parameters(args.pose_source, args.tf_convention) or None,
                               real_time_factor=args.real_time_factor, domain_id=args.domain_id,
                               robot_model=args.robot_model, lockstep=not args.free_running, progress=show,
                               bag_dir=None if args.no_bag else staging.tmp / "bag", namespace=args.namespace,
                               params_file=args.params_file, discovery_server=args.discovery_server,
                               start_discovery_server=args.start_discovery_server, plant=args.sim,
                               map_file=args.map)
        if show is not None:
            print(file=sys.stderr)
        metrics = compute_metrics(data, seed=scenario.simulation.seed, scenario_source=source, mode="graph", **info)
        failed = write_results(staging, data, metrics)
    except BaseException as exc:
        # a node that died, a stalled graph, Ctrl-C: the logs, the bag, and the metrics of what was measured
        # until then (metrics.json says "failed") stay
        wrote = ""
        if isinstance(exc, GraphError) and exc.partial is not None:
            data, info = exc.partial
            try:
                metrics = compute_metrics(data, seed=scenario.simulation.seed, scenario_source=source,
                                          mode="graph", **info)
                write_results(staging, data, metrics)
                wrote = f"; metrics.json and run.npz of the {data.t[-1] if len(data.t) else 0:.1f} s measured"
            except (OSError, ValueError) as werr:     # the logs and the bag are kept all the same
                wrote = f"; the metrics of what was measured could not be written: {werr}"
        kept = staging.keep()
        if kept is not None:
            left = ", ".join(sorted(f"{p.name}/" if p.is_dir() else p.name for p in kept.iterdir()))
            print(f"kept what the run left ({left}{wrote}) in {kept}/", file=sys.stderr)
        raise
    staging.close()
    for line in foreign_lines(metrics):
        print(line, file=sys.stderr)
    print_summary(metrics, "odom_to_cmd_latency_ms_p50")
    return report_figures(out, f"metrics.json, run.npz, logs/{'' if args.no_bag else ', bag/'}, figures; "
                          f"{info['wall_time_s']:.1f} s", failed)
