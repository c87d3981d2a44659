"""``covctl run``: the live ROS 2 graph as separate processes, measured from outside.

:func:`run_graph` starts the nodes :func:`~.description.describe_graph` gives (the graph
``ros2 launch coverage_controller coverage.launch.py`` starts) as OS processes (``python -m ...``
with the params file, the node's parameters as a second params file, the namespace and the
remappings, in the environment of :func:`~coverage_controller.interface.dds.graph_env`), waits until
the graph is matched, runs the scenario's duration in simulated time, stops the children (SIGINT,
SIGTERM, SIGKILL) and returns a :class:`~.results.RunData` of what the graph did.

It is measured by a small observer node in the team's namespace: one sample per ``sim/ground_truth``
message (the true poses), with the latest commands, status, diagnostics and density it heard.
Sensing and distances are computed from the true positions and the scenario's targets, as in the
headless runner: the orchestrator is the experimenter and may know the targets; the controller never
does.  A ``during`` hook can kill and restart nodes mid-run (:class:`GraphControl`).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import shapely
from coverage_interfaces.msg import CoverageStatus
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, Twist
from nav_msgs.msg import OccupancyGrid
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from sim_agents.plants import KINEMATIC

from ..core.errors import CoverageError
from ..core.geometry import min_distances, min_pairwise_distance, sensing
from ..core.grid import Raster
from ..core.robot_model import RobotModel
from ..core.visibility import LineOfSight
from ..core.world_map import WorldMap
from ..interface.dds import discovery_server_command, graph_env
from ..interface.frames import stamp_to_seconds
from ..interface.map_io import scenario_world, with_map_file
from ..interface.map_source import walls_status_name
from ..interface.names import (
    COMMAND_QOS,
    CONTROLLER_NODE_NAME,
    DENSITY,
    DIAGNOSTICS_TOPIC,
    GROUND_TRUTH,
    STATUS,
    STATUS_QOS_DEPTH,
    TRUTH_QOS,
    agent_name,
    diagnostic_name,
    normalize_namespace,
    qualify,
)
from ..interface.pose import pose_array_to_poses
from ..interface.runtime import stream_events
from ..interface.status import diagnostics_values
from ..interface.twist import twist_to_velocity
from ..interface.viz import grid_to_density
from ..recording.streams import OwnSteps
from ..results import RunData, Snapshot, WallImage
from ..scenarios import load_scenario, scenario_text
from .description import SIM_NODE, NodeDescription, describe_graph, params_file_values

__all__ = ["CommandSpec", "GraphControl", "GraphError", "Observer", "OwnSteps", "ProcessSpec", "foreign_lines",
           "pick_domain_id", "run_graph"]

_REPO = Path(__file__).resolve().parents[2]
_DDS_KEYS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE",
             "FASTDDS_DEFAULT_PROFILES_FILE", "AMENT_PREFIX_PATH", "ROS_DISCOVERY_SERVER")
DISCOVERY_SERVER_CHILD = "discovery_server"


class GraphError(CoverageError):
    """The live graph did not come up, a node died, or it stalled (one line).

    Attributes
    ----------
    partial : (RunData, dict) or None
        What the observer had measured until then, as :func:`run_graph` returns it (``info`` says
        ``failed``); None when it had nothing.
    """

    def __init__(self, message: str, partial: tuple[RunData, dict[str, Any]] | None = None) -> None:
        super().__init__(message)
        self.partial = partial


@dataclass(frozen=True)
class ProcessSpec:
    """One child process of the graph: ``python -m module --ros-args ...`` (:meth:`.NodeDescription.ros_arguments`).

    The hook for further nodes: pass them as ``extra`` to :func:`run_graph`.
    """

    name: str
    module: str
    parameters: dict[str, Any] = field(default_factory=dict)
    namespace: str = ""
    params_file: str | None = None
    remappings: tuple[tuple[str, str], ...] = ()

    @classmethod
    def of(cls, node: NodeDescription, namespace: str = "") -> ProcessSpec:
        """The process of a node of the graph description."""
        return cls(node.name, node.module, dict(node.parameters), namespace, node.params_file, node.remappings)

    def argv(self, params_dir: Path | None = None) -> list[str]:
        """The command line; with ``params_dir``, the parameters go to ``<params_dir>/<name>.parameters.yaml``."""
        node = NodeDescription(self.name, executable=self.name, module=self.module, parameters=self.parameters,
                               params_file=self.params_file, remappings=self.remappings)
        file = None
        if params_dir is not None and self.parameters:
            file = params_dir / f"{self.name}.parameters.yaml"
            file.write_text(node.parameters_yaml(self.namespace), encoding="utf-8")
        return [sys.executable, "-m", self.module, *node.ros_arguments(self.namespace, file)]


@dataclass(frozen=True)
class CommandSpec:
    """A child process that is not a node of this package: its whole argv (the discovery server)."""

    name: str
    command: tuple[str, ...]

    def argv(self, params_dir: Path | None = None) -> list[str]:
        return list(self.command)


def pick_domain_id(seed: int | None = None) -> int:
    """A ROS domain id for a graph of its own, from the process id (1..200)."""
    return 1 + (os.getpid() if seed is None else seed) % 200


class _Child:
    def __init__(self, spec: ProcessSpec | CommandSpec, *, env: dict[str, str], log_dir: Path,
                 prefix: Sequence[str] = (), generation: int = 0) -> None:
        self.spec = spec
        self.env = env
        self.generation = generation
        # a restarted node writes a log of its own: the first one's is evidence too
        self.log_path = log_dir / (f"{spec.name}.log" if not generation else f"{spec.name}.{generation}.log")
        self._log = self.log_path.open("wb")
        self.prefix = tuple(prefix)
        self.proc = subprocess.Popen([*self.prefix, *spec.argv(log_dir)], env=env, stdin=subprocess.DEVNULL,
                                     stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def last_line(self) -> str:
        if not self._log.closed:
            self._log.flush()
        lines = [ln for ln in self.log_path.read_text(encoding="utf-8", errors="replace").splitlines() if ln.strip()]
        return lines[-1].strip() if lines else "(no output)"

    def kill(self) -> int:
        """SIGKILL (a crash), wait; the exit status."""
        if self.proc.poll() is None:
            self.proc.kill()
        code = self.proc.wait(timeout=30)
        self._log.close()
        return code

    def stop(self, *, timeout_s: float) -> int:
        """SIGINT, wait; SIGTERM, wait; SIGKILL.  Returns the exit status."""
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, timeout_s / 2), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        self._log.close()
        return self.proc.returncode if self.proc.returncode is not None else -9


class GraphControl:
    """What a ``during`` hook of :func:`run_graph` may do to the running graph (a crash, a restart).

    Attributes
    ----------
    events : list of str
        What it did, one line each (``"t = 20.00 s: killed controller (exit -9)"``), kept in the run's info.
    """

    def __init__(self, children: list[_Child], log_dir: Path) -> None:
        self._children = children
        self._log_dir = log_dir
        self.events: list[str] = []

    def is_running(self, name: str) -> bool:
        return self._child(name).alive()

    def _child(self, name: str) -> _Child:
        for c in self._children:
            if c.spec.name == name:
                return c
        raise GraphError(f"no node {name!r} in the graph")

    def kill(self, name: str, t: float) -> None:
        """SIGKILL node ``name`` (a crash; the run then ends with a GraphError naming it)."""
        code = self._child(name).kill()
        self.events.append(f"t = {t:.2f} s: killed {name} (exit {code})")

    def restart(self, name: str, t: float) -> None:
        """Start node ``name``, killed before, again with the same command line (a log of its own)."""
        old = self._child(name)
        if old.alive():
            raise GraphError(f"{name} is still running (pid {old.proc.pid}): kill it first")
        new = _Child(old.spec, env=old.env, log_dir=self._log_dir, prefix=old.prefix, generation=old.generation + 1)
        self._children[self._children.index(old)] = new
        self.events.append(f"t = {t:.2f} s: restarted {name} (log {self._log_dir.name}/{new.log_path.name})")

    def kill_and_restart(self, name: str, t: float) -> None:
        """SIGKILL node ``name`` and start it again at once with the same command line (a log of its own)."""
        old = self._child(name)
        code = old.kill()
        new = _Child(old.spec, env=old.env, log_dir=self._log_dir, prefix=old.prefix, generation=old.generation + 1)
        self._children[self._children.index(old)] = new
        self.events.append(f"t = {t:.2f} s: killed {name} (exit {code}), restarted it (log "
                           f"{self._log_dir.name}/{new.log_path.name})")


class Observer:
    """An rclpy node in the orchestrating process that samples what the graph does.

    Parameters
    ----------
    context : rclpy.context.Context
    agents : sequence of str
    robot_model : str
    namespace : str
        The team's (its topics are relative names in it; of ``/diagnostics`` only its controller's status counts).
    """

    def __init__(self, *, context: Any, agents: Sequence[str], robot_model: str, namespace: str = "/") -> None:
        self.node = Node("coverage_run_observer", namespace=normalize_namespace(namespace), context=context,
                         start_parameter_services=False)
        self._diagnostic_names = {diagnostic_name(qualify(CONTROLLER_NODE_NAME, normalize_namespace(namespace)))}
        self._walls_name = walls_status_name(qualify(SIM_NODE, normalize_namespace(namespace)))
        #: the simulator's latest wall report (``wall_collisions``, ``min_wall_clearance``); empty without a map
        self.walls: dict[str, float] = {}
        self.t0: float | None = 0.0     # stamp of time 0 (None: the next sample's, see restart_clock)
        self.agents = list(agents)
        self.robot = RobotModel(kind=robot_model)
        n = len(self.agents)
        self.cmd = np.zeros((n, 3))
        self.status: Any = None
        self.density: tuple[np.ndarray, np.ndarray, float] | None = None
        self.t: list[float] = []
        self.poses: list[np.ndarray] = []
        self.commands: list[np.ndarray] = []
        self.cost: list[float] = []
        self.qp_ok: list[bool] = []
        self.step_ms: list[float] = []
        self.latency_ms: list[float] = []
        self.densities: dict[int, tuple[np.ndarray, np.ndarray, float] | None] = {}
        self.status_count = 0
        self.own = {STATUS: OwnSteps(), DIAGNOSTICS_TOPIC: OwnSteps()}
        self.foreign: dict[str, set[str]] = {STATUS: set(), DIAGNOSTICS_TOPIC: set()}
        self._controller = qualify(CONTROLLER_NODE_NAME, normalize_namespace(namespace))
        self._named_wall = -math.inf
        self._resolved = {topic: self.node.resolve_topic_name(topic) for topic in self.own}
        n_sub = self.node.create_subscription
        self.truth_sub = n_sub(PoseArray, GROUND_TRUTH, self._on_truth, TRUTH_QOS)
        # rclpy's default QoS event handlers on the first agent's topic only, as in the nodes
        self.cmd_subs = [n_sub(Twist, agent_name(ns, "cmd_vel"), self._cmd_callback(i), COMMAND_QOS,
                               event_callbacks=stream_events(i, publisher=False))
                         for i, ns in enumerate(self.agents)]
        self.status_sub = n_sub(CoverageStatus, STATUS, self._on_status, STATUS_QOS_DEPTH)
        # with the message info: its publication sequence number tells the controller's own (OwnSteps)
        self.diag_sub = n_sub(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 50)
        n_sub(OccupancyGrid, DENSITY, self._on_density, 2)

    def _cmd_callback(self, i: int) -> Callable[[Any], None]:
        def store(msg: Any) -> None:
            vel, _ = twist_to_velocity(msg)
            if vel is not None:
                self.cmd[i] = vel
        return store

    def _foreign(self, topic: str) -> None:
        """A message on ``topic`` was not the controller's: name the other publishers there (once a second)."""
        wall = time.monotonic()
        if wall - self._named_wall < 1.0:
            return
        self._named_wall = wall
        for key, sub in ((STATUS, self.status_sub), (DIAGNOSTICS_TOPIC, self.diag_sub)):
            for p in self.node.get_publishers_info_by_topic(sub.topic_name):
                name = qualify(p.node_name, p.node_namespace)
                if name != self._controller:
                    self.foreign[key].add(name)

    def _on_status(self, msg: Any, info: Mapping[str, Any]) -> None:
        if not self.own[STATUS].take(int(msg.step), info.get("publication_sequence_number"),
                                     info.get("received_timestamp")):
            self._foreign(STATUS)
            return
        self.status = msg
        self.status_count += 1

    def _on_diagnostics(self, msg: Any, info: Mapping[str, Any]) -> None:
        walls = diagnostics_values(msg, names={self._walls_name})
        if "wall_collisions" in walls:
            try:
                self.walls = {"wall_collisions": int(walls["wall_collisions"]),
                              "min_wall_clearance": float(walls["min_wall_clearance"])}
            except (KeyError, ValueError):
                pass                              # not the simulator's report
            return
        values = diagnostics_values(msg, names=self._diagnostic_names)
        if "step_time_ms" not in values:
            return                                # another node's diagnostics: not the controller's name
        try:
            step = int(values.get("step", "-1"))
        except ValueError:
            step = -1
        if not self.own[DIAGNOSTICS_TOPIC].take(step, info.get("publication_sequence_number"),
                                                info.get("received_timestamp")):
            self._foreign(DIAGNOSTICS_TOPIC)
            return
        self.step_ms.append(float(values["step_time_ms"]))
        self.latency_ms.append(float(values["odom_to_cmd_latency_ms"]))

    def foreign_report(self) -> dict[str, Any]:
        """``{topic: {"refused": n, "publishers": [...]}}`` of the messages left out as not the controller's
        (``metrics.json``'s ``foreign_publishers``), with the ``unverified`` ones taken without a sequence."""
        return {self._resolved[topic]: {"refused": own.refused, "unverified": own.unverified,
                                        "publishers": sorted(self.foreign[topic])}
                for topic, own in self.own.items()}

    def _on_density(self, msg: Any) -> None:
        self.density = grid_to_density(msg)

    def _on_truth(self, msg: Any) -> None:
        poses, why = pose_array_to_poses(msg)
        if poses is None or len(poses) != len(self.agents):
            return
        t = stamp_to_seconds(msg.header.stamp)
        if self.t0 is None:
            self.t0 = t
        t -= self.t0
        if self.t and t <= self.t[-1]:
            return  # held time (t = 0 repeated while the graph comes up)
        self.t.append(t)
        self.poses.append(poses)
        self.commands.append(self.robot.to_world(self.cmd, poses[:, 2]))
        st = self.status
        self.cost.append(float(st.cost) if st is not None else math.nan)
        self.qp_ok.append(not st.qp_status.startswith("fallback") if st is not None else True)
        self.densities[len(self.t) - 1] = self.density

    def restart_clock(self) -> None:
        """Forget the samples so far; the next one is time 0 (a run on the wall clock starts when it is matched)."""
        self.t0 = None
        for seq in (self.t, self.poses, self.commands, self.cost, self.qp_ok):
            seq.clear()
        self.densities.clear()

    def matched(self) -> list[str]:
        """What is not matched yet (empty when the whole graph is up)."""
        missing = []
        if self.truth_sub.get_publisher_count() == 0:
            missing.append(self.truth_sub.topic_name)
        if self.status_sub.get_publisher_count() == 0:
            missing.append(self.status_sub.topic_name)
        unmatched = [ns for ns, s in zip(self.agents, self.cmd_subs) if s.get_publisher_count() == 0]
        if unmatched:
            missing.append(f"cmd_vel of {len(unmatched)} agents")
        return missing

    def destroy(self) -> None:
        self.node.destroy_node()


def run_graph(scenario_name: str, *, log_dir: Path, duration: float | None = None, real_time_factor: float = 1.0,
              domain_id: int | None = None, robot_model: str = "holonomic", lockstep: bool = True,
              progress: Callable[[float, float, int, int, float], None] | None = None,
              extra: Sequence[ProcessSpec] = (), bag_dir: Path | None = None, namespace: str = "",
              params_file: str | Path | None = None, startup_timeout_s: float = 60.0, stall_timeout_s: float = 30.0,
              stop_timeout_s: float = 10.0, node_parameters: Mapping[str, Mapping[str, Any]] | None = None,
              during: Callable[[float, GraphControl], None] | None = None, discovery_server: str | None = None,
              start_discovery_server: bool = False, prefixes: Mapping[str, Sequence[str]] | None = None,
              use_sim_time: bool = True, plant: str | None = None,
              map_file: str | Path | None = None) -> tuple[RunData, dict[str, Any]]:
    """Run a scenario on the live graph and measure it.

    Parameters
    ----------
    scenario_name : str
        Built-in name or YAML path.
    log_dir : Path
        Where each child's output goes (``<name>.log``).
    duration : float, optional
        Simulated seconds (default: the scenario's).
    real_time_factor : float
        Simulated seconds per wall second.
    domain_id : int, optional
        ROS domain of the graph (default: :func:`pick_domain_id`).
    robot_model : {"holonomic", "unicycle"}
    lockstep : bool
        The simulator steps only once the controller has answered the last step (when both run at the
        same rate), so the command is held for exactly one control period as in the headless run and the
        CBF's discrete-time guarantee holds; ``real_time_factor`` is then an upper bound.  False: free-running.
    progress : callable, optional
        ``progress(t, duration, sensing, n, min_distance)`` about once per simulated second.
    extra : sequence of ProcessSpec
        Further nodes to start with the graph, stopped first.
    bag_dir : Path, optional
        Record the run there with the ``recorder`` node (a third process, started before simulated
        time begins and stopped last, so the bag holds the whole run).
    namespace : str
        The team's namespace (every node and topic under it, and its own ``<namespace>/clock``): graphs in
        different namespaces share a domain without hearing each other.
    params_file : str or Path, optional
        The nodes' params file (default: the package's ``config/params.yaml``, as ``ros2 launch``).
    startup_timeout_s, stall_timeout_s, stop_timeout_s : float
        Wall-clock bounds: graph matching, longest gap between samples, each stop signal.
    node_parameters : mapping, optional
        ``{node name: {parameter: value}}`` added to (or overriding) that node's parameters
        (``{"controller": {"state_file": ...}}``).
    during : callable, optional
        ``during(t, control)`` after each spin of the run (``t`` the latest simulated time, 0 before the first
        sample): where a fault campaign or a test crashes and restarts nodes (:class:`GraphControl`).
    discovery_server : str, optional
        ``ADDR[:PORT]``: every process (this one too) is a client of that Fast DDS discovery server, the
        multi-host set-up of :func:`~coverage_controller.interface.dds.graph_env`; default: this host only.
    start_discovery_server : bool
        Also start that server (``fast-discovery-server``, listening on ``ADDR:PORT``) as the first child,
        ``discovery_server``, stopped last.
    prefixes : mapping, optional
        ``{child name: argv prefix}``: run that child under a command (``nsenter ...`` on a test host, as
        ``ros2 launch``'s ``launch-prefix``).
    use_sim_time : bool
        False: no ``/clock``, as with real robots: the simulator stamps with its host's clock and the
        controller runs on its own (free-running, ``real_time_factor`` 1); the run's time 0 is the first
        ground truth after the graph is matched.
    plant : {"kinematic", "mujoco"}, optional
        The simulator's plant (:mod:`sim_agents.plants`; default: the params file's, else kinematic).
    map_file : str or Path, optional
        A map_server YAML: the walls of the controller and the simulator (their ``map`` parameter), instead of
        the scenario's map or obstacles.

    Returns
    -------
    run : RunData
    info : dict
        ``domain_id``, ``wall_time_s``, latency and rate figures, the children's exit codes, and the
        ``events`` of ``during``.

    Raises
    ------
    GraphError
        The graph did not come up, a child exited, or the run stalled; what was measured until then is
        its ``partial``.
    """
    scenario = with_map_file(load_scenario(scenario_name).with_overrides(duration=duration), map_file or "")
    text, _ = scenario_text(scenario_name)
    world = scenario_world(scenario)          # the walls, read once: the ground truth senses in line of sight
    sight = LineOfSight(world) if world is not None else None
    sim_cfg = scenario.simulation
    end_t = sim_cfg.duration
    domain = pick_domain_id() if domain_id is None else int(domain_id)
    env = graph_env(domain, discovery_server=discovery_server)
    env["PYTHONPATH"] = os.pathsep.join([str(_REPO), *[p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]])
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    for key in _DDS_KEYS:  # this process joins the same graph
        if key in env:
            os.environ[key] = env[key]
        else:
            os.environ.pop(key, None)
    if not use_sim_time and real_time_factor != 1.0:
        raise GraphError(f"on the wall clock (use_sim_time false) the real-time factor is 1, got {real_time_factor:g}")
    # the graph ros2 launch starts, with this run's observer waiting on the ground truth too; lockstep needs the
    # simulator and the controller at one rate (one command per simulated step), else they run free
    graph = describe_graph(scenario_name, params_file=params_file, namespace=namespace, sim=True,
                           use_sim_time=use_sim_time, record=bag_dir is not None, bag_dir=bag_dir,
                           robot_model=robot_model, real_time_factor=real_time_factor, lockstep=lockstep, observers=1,
                           plant=plant, map_file=map_file)
    stepped = bool(graph.node("sim_agents").parameters["lockstep"])
    sim_node = graph.node("sim_agents")
    from_file = (params_file_values(sim_node.params_file, qualify(sim_node.name, normalize_namespace(namespace)))
                 if sim_node.params_file else {})
    sim_plant = str(sim_node.parameters.get("plant") or from_file.get("plant", KINEMATIC))
    agents = list(graph.agents)
    # the recorder first in the list: stopped last, after the simulator; the extras after the controller
    more = dict(node_parameters or {})
    nodes = [replace(n, parameters={**n.parameters, **more[n.name]}) if n.name in more else n for n in graph.nodes]
    children_specs = [ProcessSpec.of(n, namespace) for n in nodes]
    children_specs += list(extra)
    server_spec = None
    if start_discovery_server:
        if discovery_server is None:
            raise GraphError("start_discovery_server needs discovery_server (ADDR[:PORT] to listen on)")
        try:
            server_argv, server_env = discovery_server_command(discovery_server, env)
        except FileNotFoundError as exc:
            raise GraphError(str(exc)) from None
        server_spec = CommandSpec(DISCOVERY_SERVER_CHILD, tuple(server_argv))
    prefixes = dict(prefixes or {})
    log_dir.mkdir(parents=True, exist_ok=True)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    children: list[_Child] = []
    observer = None
    control: GraphControl | None = None
    wall0 = time.perf_counter()
    codes: dict[str, int] = {}
    matched_s = math.nan
    failure: GraphError | None = None
    try:
        observer = Observer(context=ctx, agents=agents, robot_model=robot_model, namespace=namespace)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(observer.node)
        if server_spec is not None:     # first: stopped last, after every client
            children.append(_Child(server_spec, env=server_env, log_dir=log_dir,
                                   prefix=prefixes.get(server_spec.name, ())))
        children += [_Child(spec, env=env, log_dir=log_dir, prefix=prefixes.get(spec.name, ()))
                     for spec in children_specs]
        control = GraphControl(children, log_dir)

        def check_children() -> None:
            for c in children:
                if not c.alive():
                    raise GraphError(f"{c.spec.name} exited with status {c.proc.returncode}: {c.last_line()} "
                                     f"(log: {log_dir.name}/{c.log_path.name})")

        deadline = time.monotonic() + startup_timeout_s
        while missing := observer.matched():
            check_children()
            if time.monotonic() > deadline:
                raise GraphError(f"the graph did not come up in {startup_timeout_s:g} s: no {', '.join(missing)} "
                                 f"(domain {domain}, namespace {normalize_namespace(namespace)}, logs in "
                                 f"{log_dir.name}/)")
            executor.spin_once(timeout_sec=0.05)
        matched_s = time.perf_counter() - wall0
        if not use_sim_time:
            observer.restart_clock()
        last_progress, last_count, last_change = -1, 0, time.monotonic()
        truth = shapely.union_all([shapely.Polygon(tg) for tg in scenario.targets])
        while not observer.t or observer.t[-1] < end_t - 1e-9:
            executor.spin_once(timeout_sec=0.05)
            if during is not None:
                during(observer.t[-1] if observer.t else 0.0, control)
            check_children()
            if len(observer.t) != last_count:
                last_count, last_change = len(observer.t), time.monotonic()
            elif time.monotonic() - last_change > stall_timeout_s:
                raise GraphError(f"no ground truth for {stall_timeout_s:g} s at t = "
                                 f"{observer.t[-1] if observer.t else 0:.2f} s (logs in {log_dir.name}/)")
            if progress is not None and observer.t and int(observer.t[-1]) != last_progress:
                last_progress = int(observer.t[-1])
                now = observer.poses[-1][:, :2]
                seen = sensing(now, scenario.agents.sensor_radius, truth, sight=sight)
                progress(observer.t[-1], end_t, int(seen.sum()), len(agents), min_pairwise_distance(now))
    except GraphError as exc:
        failure = exc
    finally:
        for c in reversed(children):  # extras, then the controller (its zero commands reach the sim), then the sim
            codes[c.spec.name] = c.stop(timeout_s=stop_timeout_s)
        if observer is not None:
            observer.destroy()
        rclpy.try_shutdown(context=ctx)
    wall = time.perf_counter() - wall0
    info = {
        "domain_id": domain, "namespace": normalize_namespace(namespace), "real_time_factor": float(real_time_factor),
        "robot_model": robot_model, "plant": sim_plant, "lockstep": stepped, "discovery_server": discovery_server,
        "wall_time_s": round(wall, 3),
        "graph_matched_after_s": round(matched_s, 3) if math.isfinite(matched_s) else None,
        "exit_codes": codes, "events": list(control.events) if control is not None else [],
    }
    if failure is not None:
        # what was measured until the failure is the run's evidence too: the caller writes it beside the logs
        partial = None
        if observer is not None and observer.t:
            partial = (_measured(observer, scenario, text, end_t=observer.t[-1], world=world, sight=sight),
                       {**info, **_rates(observer), "failed": str(failure)})
        raise GraphError(str(failure), partial) from None
    assert observer is not None
    return _measured(observer, scenario, text, end_t=end_t, world=world, sight=sight), {**info, **_rates(observer)}


def foreign_lines(metrics: Mapping[str, Any]) -> list[str]:
    """One line per topic on which messages that were not the controller's own were left out of the metrics."""
    out = []
    for topic, seen in sorted((metrics.get("foreign_publishers") or {}).items()):
        if seen.get("refused"):
            who = ", ".join(seen.get("publishers") or []) or "a publisher the graph no longer lists"
            out.append(f"warning: {seen['refused']} messages on {topic} were not the controller's own (other "
                       f"publishers there: {who}): left out of the metrics")
        if seen.get("unverified"):
            out.append(f"warning: {seen['unverified']} messages on {topic} came without a publication sequence "
                       "number (the RMW gives none): taken as the controller's unchecked")
    return out


def _rates(observer: Observer) -> dict[str, Any]:
    """The controller's step count, its rate in simulated time and the odometry-to-command latency."""
    t = np.asarray(observer.t)
    lat = np.asarray(observer.latency_ms)
    return {
        "controller_steps": observer.status_count,
        "controller_rate_hz_sim": round(observer.status_count / max(float(t[-1] - t[0]), 1e-9), 3) if len(t) > 1
        else None,
        "odom_to_cmd_latency_ms_p50": float(np.percentile(lat, 50)) if len(lat) else None,
        "odom_to_cmd_latency_ms_p99": float(np.percentile(lat, 99)) if len(lat) else None,
        "foreign_publishers": observer.foreign_report(),
        **observer.walls,
    }


def _measured(observer: Observer, scenario: Any, text: str, *, end_t: float, world: WorldMap | None,
              sight: LineOfSight | None) -> RunData:
    """The observer's samples up to ``end_t`` as a :class:`RunData` (sensing from the true positions, in line
    of sight of the scenario's walls ``world``)."""
    sim_cfg = scenario.simulation
    agents = list(scenario.agents.names)
    truth = shapely.union_all([shapely.Polygon(tg) for tg in scenario.targets])
    t = np.asarray(observer.t)
    keep = t <= end_t + 1e-9
    t = t[keep]
    poses = np.asarray(observer.poses)[keep]
    positions = poses[:, :, :2]
    sensed = np.array([sensing(p, scenario.agents.sensor_radius, truth, sight=sight) for p in positions], dtype=bool)
    raster = Raster.over(scenario.workspace, scenario.controller.grid_resolution)
    snapshots = []
    for ts in sim_cfg.snapshot_times:
        k = int(np.searchsorted(t, min(ts, end_t) - 1e-9))
        if k >= len(t):
            continue
        dens = observer.densities.get(k)
        grid, origin, res = dens if dens is not None else (np.zeros(raster.shape), raster.origin, raster.resolution)
        snapshots.append(Snapshot(t=float(t[k]), positions=positions[k].copy(), density=grid.astype(np.float32),
                                  origin=np.asarray(origin), resolution=float(res)))
    dt = float(np.median(np.diff(t))) if len(t) > 1 else sim_cfg.dt
    return RunData(
        scenario=scenario.name, scenario_text=text, workspace=np.asarray(scenario.workspace),
        targets=[np.asarray(tg) for tg in scenario.targets], d_min=scenario.controller.d_min,
        sensor_radius=scenario.agents.sensor_radius, dt=dt, t=t, positions=positions,
        commands=np.asarray(observer.commands)[keep], sensing=sensed.reshape(len(t), len(agents)),
        min_distance=min_distances(positions) if len(positions) else np.zeros(0),
        cost=np.asarray(observer.cost)[keep], qp_ok=np.asarray(observer.qp_ok, dtype=bool)[keep],
        step_ms=np.asarray(observer.step_ms), snapshots=snapshots,
        walls=WallImage.of(world) if world is not None else None,
    )
