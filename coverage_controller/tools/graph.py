"""``covctl run``: the live ROS 2 graph as separate processes, measured from outside.

:func:`run_graph` starts ``sim_agents`` and ``controller`` as OS processes
(``python -m ...`` of this interpreter, parameters as ``--ros-args -p``, the
environment of :func:`~coverage_controller.interface.dds.graph_env` with a domain of
their own), waits until the graph is matched, lets it run until the
scenario's duration in simulated time, stops the children (SIGINT, then
SIGTERM, then SIGKILL on time-outs) and returns a :class:`~.results.RunData`
of what the graph actually did.

How it is measured
------------------
This process runs a small rclpy observer node (:class:`Observer`) in the same
domain.  The simulator publishes ``/sim/ground_truth`` (the *true* poses,
stamped with simulated time, every integration step); the observer takes one
sample per ground-truth message and adds the latest commands it heard on
every ``/<ns>/cmd_vel``, the latest ``/coverage/status`` (cost, QP status),
the controller's ``/diagnostics`` (step time, odometry-to-command latency)
and, at the snapshot times, the latest ``/coverage/density``.  Sensing,
agents per target and minimum distances are computed here from the true
positions and the scenario's targets with the simulator's own
:class:`~sim_agents.world.World`, exactly as the headless runner does: the
orchestrator is the experimenter and may know the targets; the controller
process never does.  The simulator holds time at 0 until the controller's
command publishers and this observer are matched, so the run starts from the
scenario's initial state.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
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

from ..core.errors import CoverageError
from ..core.geometry import min_distances, min_pairwise_distance, sensing
from ..core.grid import Raster
from ..core.robot_model import RobotModel
from ..interface.dds import discovery_server_command, graph_env
from ..interface.frames import stamp_to_seconds
from ..interface.names import (
    COMMAND_QOS,
    DENSITY_TOPIC,
    DIAGNOSTICS_TOPIC,
    GROUND_TRUTH_TOPIC,
    STATUS_QOS_DEPTH,
    STATUS_TOPIC,
    TRUTH_QOS,
    agent_topic,
)
from ..interface.pose import pose_array_to_poses
from ..interface.runtime import stream_events
from ..interface.status import diagnostics_values
from ..interface.twist import twist_to_velocity
from ..interface.viz import grid_to_density
from ..nodes.recorder_node import recorder_parameters
from ..results import RunData, Snapshot
from ..scenarios import load_scenario, scenario_text

__all__ = ["CommandSpec", "GraphError", "ProcessSpec", "pick_domain_id", "run_graph"]

_REPO = Path(__file__).resolve().parents[2]
_DDS_KEYS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE",
             "FASTDDS_DEFAULT_PROFILES_FILE", "AMENT_PREFIX_PATH", "ROS_DISCOVERY_SERVER")
DISCOVERY_SERVER_CHILD = "discovery_server"


class GraphError(CoverageError):
    """The live graph did not come up, a node died, or it stalled (one line)."""


@dataclass(frozen=True)
class ProcessSpec:
    """One child process of the graph: ``python -m module --ros-args -p k:=v ...``.

    The hook for further nodes (the recorder): pass them as ``extra`` to :func:`run_graph`.
    """

    name: str
    module: str
    parameters: dict[str, Any] = field(default_factory=dict)

    def argv(self) -> list[str]:
        out = [sys.executable, "-m", self.module, "--ros-args", "-r", f"__node:={self.name}"]
        for key, value in self.parameters.items():
            out += ["-p", f"{key}:={_ros_literal(value)}"]
        return out


@dataclass(frozen=True)
class CommandSpec:
    """A child process that is not a node of this package: its whole argv (the discovery server)."""

    name: str
    command: tuple[str, ...]

    def argv(self) -> list[str]:
        return list(self.command)


def _ros_literal(value: Any) -> str:
    """A ``-p name:=value`` literal that rclpy parses back to the same type (floats keep a dot)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(float(value))
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_ros_literal(v) for v in value) + "]"
    return str(value)


def pick_domain_id(seed: int | None = None) -> int:
    """A ROS domain id for a graph of its own, from the process id (1..200)."""
    return 1 + (os.getpid() if seed is None else seed) % 200


class _Child:
    def __init__(self, spec: ProcessSpec | CommandSpec, *, env: dict[str, str], log_dir: Path,
                 prefix: Sequence[str] = ()) -> None:
        self.spec = spec
        self.log_path = log_dir / f"{spec.name}.log"
        self._log = self.log_path.open("wb")
        self._argv = [*prefix, *spec.argv()]
        self._env = env
        self.proc = self._start()

    def _start(self) -> subprocess.Popen[bytes]:
        return subprocess.Popen(self._argv, env=self._env, stdin=subprocess.DEVNULL, stdout=self._log,
                                stderr=subprocess.STDOUT, start_new_session=True)

    def restart(self) -> None:
        """Start the same command again (its log goes on), once the old process has exited."""
        if self.proc.poll() is None:
            raise GraphError(f"{self.spec.name} is still running (pid {self.proc.pid}): stop it first")
        self._log.write(f"--- restarted (the last one exited with {self.proc.returncode}) ---\n".encode())
        self._log.flush()
        self.proc = self._start()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def last_line(self) -> str:
        self._log.flush()
        lines = [ln for ln in self.log_path.read_text(encoding="utf-8", errors="replace").splitlines() if ln.strip()]
        return lines[-1].strip() if lines else "(no output)"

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


class Observer:
    """An rclpy node in the orchestrating process that samples what the graph does.

    Parameters
    ----------
    context : rclpy.context.Context
    agents : sequence of str
    robot_model : str
    """

    def __init__(self, *, context: Any, agents: Sequence[str], robot_model: str) -> None:
        self.node = Node("coverage_run_observer", context=context, start_parameter_services=False)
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
        n_sub = self.node.create_subscription
        self.truth_sub = n_sub(PoseArray, GROUND_TRUTH_TOPIC, self._on_truth, TRUTH_QOS)
        # rclpy's default QoS event handlers on the first agent's topic only, as in the nodes
        self.cmd_subs = [n_sub(Twist, agent_topic(ns, "cmd_vel"), self._cmd_callback(i), COMMAND_QOS,
                               event_callbacks=stream_events(i, publisher=False))
                         for i, ns in enumerate(self.agents)]
        self.status_sub = n_sub(CoverageStatus, STATUS_TOPIC, self._on_status, STATUS_QOS_DEPTH)
        n_sub(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 50)
        n_sub(OccupancyGrid, DENSITY_TOPIC, self._on_density, 2)

    def _cmd_callback(self, i: int) -> Callable[[Any], None]:
        def store(msg: Any) -> None:
            vel, _ = twist_to_velocity(msg)
            if vel is not None:
                self.cmd[i] = vel
        return store

    def _on_status(self, msg: Any) -> None:
        self.status = msg
        self.status_count += 1

    def _on_diagnostics(self, msg: Any) -> None:
        values = diagnostics_values(msg)
        if "step_time_ms" in values:
            self.step_ms.append(float(values["step_time_ms"]))
            self.latency_ms.append(float(values["odom_to_cmd_latency_ms"]))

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
            missing.append(GROUND_TRUTH_TOPIC)
        if self.status_sub.get_publisher_count() == 0:
            missing.append(STATUS_TOPIC)
        unmatched = [ns for ns, s in zip(self.agents, self.cmd_subs) if s.get_publisher_count() == 0]
        if unmatched:
            missing.append(f"cmd_vel of {len(unmatched)} agents")
        return missing

    def destroy(self) -> None:
        self.node.destroy_node()


def run_graph(scenario_name: str, *, log_dir: Path, duration: float | None = None, real_time_factor: float = 1.0,
              domain_id: int | None = None, robot_model: str = "holonomic", lockstep: bool = True,
              progress: Callable[[float, float, int, int, float], None] | None = None,
              extra: Sequence[ProcessSpec] = (), bag_dir: Path | None = None,
              startup_timeout_s: float = 60.0, stall_timeout_s: float = 30.0,
              stop_timeout_s: float = 10.0, discovery_server: str | None = None,
              start_discovery_server: bool = False, prefixes: Mapping[str, Sequence[str]] | None = None,
              on_tick: Callable[[float, Mapping[str, _Child]], None] | None = None,
              node_parameters: Mapping[str, Mapping[str, Any]] | None = None, use_sim_time: bool = True,
              ) -> tuple[RunData, dict[str, Any]]:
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
    startup_timeout_s, stall_timeout_s, stop_timeout_s : float
        Wall-clock bounds: graph matching, longest gap between samples, each stop signal.
    discovery_server : str, optional
        ``ADDR[:PORT]``: every process (this one too) is a client of that Fast DDS discovery server, the
        multi-host set-up of :func:`~coverage_controller.interface.dds.graph_env`; default: this host only.
    start_discovery_server : bool
        Also start that server (``fast-discovery-server``, listening on ``ADDR:PORT``) as the first child,
        ``discovery_server``, stopped last.
    prefixes : mapping, optional
        ``{child name: argv prefix}``: run that child under a command (``nsenter ...`` on a test host, as
        ``ros2 launch``'s ``launch-prefix``).
    on_tick : callable, optional
        ``on_tick(t, children)`` after each spin of the run (``t`` the latest simulated time, ``children``
        by name, each with ``proc`` and ``restart()``): where a test makes its faults.
    node_parameters : mapping, optional
        ``{child name: {parameter: value}}`` added to (or overriding) that node's parameters.
    use_sim_time : bool
        False: no ``/clock``, as with real robots: the simulator stamps with its host's clock and the
        controller runs on its own (free-running, ``real_time_factor`` 1); the run's time 0 is the first
        ground truth after the graph is matched.

    Returns
    -------
    run : RunData
    info : dict
        ``domain_id``, ``wall_time_s``, latency and rate figures, the children's exit codes.

    Raises
    ------
    GraphError
        The graph did not come up, a child exited, or the run stalled.
    """
    scenario = load_scenario(scenario_name).with_overrides(duration=duration)
    text, _ = scenario_text(scenario_name)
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
    name_arg = str(Path(scenario_name).resolve()) if Path(scenario_name).is_file() else scenario_name
    agents = list(scenario.agents.names)
    # lockstep needs the simulator and the controller at one rate (one command per simulated step)
    stepped = bool(lockstep) and use_sim_time and abs(scenario.controller.rate_hz * sim_cfg.dt - 1.0) < 1e-9
    if not use_sim_time and real_time_factor != 1.0:
        raise GraphError(f"on the wall clock (use_sim_time false) the real-time factor is 1, got {real_time_factor:g}")
    children_specs = [
        ProcessSpec("sim_agents", "sim_agents.sim_node", {
            "scenario": name_arg, "real_time_factor": float(real_time_factor),
            "wait_for_observers": 2 if bag_dir is not None else 1,     # this run's observer, and the recorder
            "robot_model": robot_model, "lockstep": stepped, "publish_clock": bool(use_sim_time)}),
        # in lockstep a command acts from the very time of the poses it was computed from (the simulator
        # waits for it), so no actuation delay is added, as in headless runs; free-running, the automatic one
        # with a recorder, the first step waits until the controller's own publishers see it (its readers can
        # match first, and what is published before the writer matches is lost: a CI run's bag began at step 4)
        ProcessSpec("controller", "coverage_controller.nodes.controller_node", {
            "scenario": name_arg, "use_sim_time": bool(use_sim_time), "robot_model": robot_model,
            "actuation_delay": 0.0 if stepped else -1.0,
            "wait_for_status_readers": 1 if bag_dir is not None else 0,
            "wait_for_cmd_readers": 2 if bag_dir is not None else 1}),
        *extra,
    ]
    if bag_dir is not None:      # first in the list: stopped last, after the simulator
        children_specs.insert(0, ProcessSpec("recorder", "coverage_controller.nodes.recorder_node",
                                             recorder_parameters(bag_dir, agents=agents, scenario=name_arg,
                                                                 cmd_vel_stamped=False)))
    extra_params = dict(node_parameters or {})
    children_specs = [ProcessSpec(c.name, c.module, {**c.parameters, **extra_params[c.name]})
                      if c.name in extra_params else c for c in children_specs]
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
    wall0 = time.perf_counter()
    codes: dict[str, int] = {}
    try:
        observer = Observer(context=ctx, agents=agents, robot_model=robot_model)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(observer.node)
        if server_spec is not None:     # first: stopped last, after every client
            children.append(_Child(server_spec, env=server_env, log_dir=log_dir,
                                   prefix=prefixes.get(server_spec.name, ())))
        children += [_Child(spec, env=env, log_dir=log_dir, prefix=prefixes.get(spec.name, ()))
                     for spec in children_specs]
        by_name = {c.spec.name: c for c in children}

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
                                 f"(domain {domain}, logs in {log_dir.name}/)")
            executor.spin_once(timeout_sec=0.05)
        matched_s = time.perf_counter() - wall0
        if not use_sim_time:
            observer.restart_clock()
        last_progress, last_count, last_change = -1, 0, time.monotonic()
        truth = shapely.union_all([shapely.Polygon(tg) for tg in scenario.targets])
        while not observer.t or observer.t[-1] < end_t - 1e-9:
            executor.spin_once(timeout_sec=0.05)
            if on_tick is not None:
                on_tick(observer.t[-1] if observer.t else 0.0, by_name)
            check_children()
            if len(observer.t) != last_count:
                last_count, last_change = len(observer.t), time.monotonic()
            elif time.monotonic() - last_change > stall_timeout_s:
                raise GraphError(f"no ground truth for {stall_timeout_s:g} s at t = "
                                 f"{observer.t[-1] if observer.t else 0:.2f} s (logs in {log_dir.name}/)")
            if progress is not None and observer.t and int(observer.t[-1]) != last_progress:
                last_progress = int(observer.t[-1])
                now = observer.poses[-1][:, :2]
                progress(observer.t[-1], end_t, int(sensing(now, scenario.agents.sensor_radius, truth).sum()),
                         len(agents), min_pairwise_distance(now))
    finally:
        for c in reversed(children):  # extras, then the controller (its zero commands reach the sim), then the sim
            codes[c.spec.name] = c.stop(timeout_s=stop_timeout_s)
        if observer is not None:
            observer.destroy()
        rclpy.try_shutdown(context=ctx)
    wall = time.perf_counter() - wall0

    t = np.asarray(observer.t)
    keep = t <= end_t + 1e-9
    t = t[keep]
    poses = np.asarray(observer.poses)[keep]
    positions = poses[:, :, :2]
    sensed = np.array([sensing(p, scenario.agents.sensor_radius, truth) for p in positions], dtype=bool)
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
    run = RunData(
        scenario=scenario.name, scenario_text=text, workspace=np.asarray(scenario.workspace),
        targets=[np.asarray(tg) for tg in scenario.targets], d_min=scenario.controller.d_min,
        sensor_radius=scenario.agents.sensor_radius, dt=dt, t=t, positions=positions,
        commands=np.asarray(observer.commands)[keep], sensing=sensed.reshape(len(t), len(agents)),
        min_distance=min_distances(positions) if len(positions) else np.zeros(0),
        cost=np.asarray(observer.cost)[keep], qp_ok=np.asarray(observer.qp_ok, dtype=bool)[keep],
        step_ms=np.asarray(observer.step_ms), snapshots=snapshots,
    )
    lat = np.asarray(observer.latency_ms)
    info = {
        "domain_id": domain, "real_time_factor": float(real_time_factor), "robot_model": robot_model,
        "lockstep": stepped, "discovery_server": discovery_server,
        "wall_time_s": round(wall, 3), "graph_matched_after_s": round(matched_s, 3),
        "controller_steps": observer.status_count,
        "controller_rate_hz_sim": round(observer.status_count / max(float(t[-1] - t[0]), 1e-9), 3) if len(t) > 1
        else None,
        "odom_to_cmd_latency_ms_p50": float(np.percentile(lat, 50)) if len(lat) else None,
        "odom_to_cmd_latency_ms_p99": float(np.percentile(lat, 99)) if len(lat) else None,
        "exit_codes": codes,
    }
    return run, info
