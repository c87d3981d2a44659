"""The coverage graph, defined once: its nodes, their parameters, remappings and namespace, and the recorder's settings.

``ros2 launch coverage_controller coverage.launch.py`` (``launch/coverage.launch.py``, and the XML file
that includes it) and ``covctl run`` (:mod:`.graph`) both start what :func:`describe_graph` returns.  It is
plain data, built without launch or rclpy, so CI checks it where no ROS launch is installed, and the two
ways of starting the graph cannot drift apart.

Launch arguments (:data:`LAUNCH_ARGUMENTS`): ``scenario``, ``params_file`` (default the package's
``config/params.yaml``), ``namespace`` (one namespace moves the whole team: every node and topic under it),
``sim`` (true: simulated agents and the controller; false: the controller alone, for real robots named by its
``agents`` parameter or the scenario; ``mujoco`` or ``kinematic``: simulated agents with that plant, see
:mod:`sim_agents.plants`), ``use_sim_time`` (auto: with ``sim``), ``record`` with ``bag_dir``
(default a new ``bags/run_<scenario>_<time>/``, as ``covctl run`` names its output) and ``team_clock``.

The clock: every ROS node's time source listens on ``/clock``, so the code keeps it absolute.  A simulated
team in a namespace runs its own simulator, whose time is its own (lockstep advances it with that team's
controller); with ``team_clock`` (auto: a simulated team that is not in the root namespace) ``/clock`` is
remapped to ``<namespace>/clock`` for all of the team's nodes, so two simulated teams share a domain without
hearing each other's time.  Real robots (``sim:=false``) keep the domain's ``/clock`` unless asked.
"""

from __future__ import annotations

import re
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sim_agents.plants import PLANTS

from ..core.errors import ConfigError
from ..interface.dds import package_file
from ..interface.names import CLOCK_TOPIC, CONTROLLER_NODE_NAME, normalize_namespace, qualify
from ..interface.params import ros_literal
from ..interface.tf import TF_CONVENTIONS
from ..nodes.recorder_node import recorder_parameters
from ..scenarios import load_scenario

__all__ = ["LAUNCH_ARGUMENTS", "DescriptionError", "GraphDescription", "LaunchArgument", "NodeDescription",
           "check_namespace", "default_bag_dir", "describe_from_launch", "describe_graph", "params_file_values",
           "ros_match", "tf_parameters"]

PACKAGE = "coverage_controller"
DEFAULT_PARAMS = "config/params.yaml"
SIM_NODE, RECORDER_NODE = "sim_agents", "recorder"


class DescriptionError(ConfigError):
    """A launch argument or a combination of them is invalid (one line naming it)."""


@dataclass(frozen=True)
class LaunchArgument:
    """One argument of ``coverage.launch.py`` (``name:=value`` on the ``ros2 launch`` line)."""

    name: str
    default: str
    description: str


LAUNCH_ARGUMENTS: tuple[LaunchArgument, ...] = (
    LaunchArgument("scenario", "paper_two_areas", "built-in scenario name or scenario YAML path"),
    LaunchArgument("params_file", "", "parameters of the nodes (default: the package's config/params.yaml)"),
    LaunchArgument("namespace", "", "namespace of the whole team: every node and every topic (but /diagnostics) "
                   "under it; relative names go under an enclosing launch's namespace"),
    LaunchArgument("sim", "true", "true: simulated agents and the controller; false: the controller (and the "
                   "recorder) for real robots named by the controller's agents parameter or the scenario; mujoco "
                   "(or kinematic): simulated agents moved by that plant (true: the params file's, else kinematic)"),
    LaunchArgument("use_sim_time", "auto", "auto: true with sim (the simulator owns the clock), false without; "
                   "false with sim: the simulator runs on the wall clock too"),
    LaunchArgument("record", "false", "also start the recorder"),
    LaunchArgument("bag_dir", "", "with record: the bag directory to create (default: a new "
                   "bags/run_<scenario>_<time>/ under the working directory)"),
    LaunchArgument("team_clock", "auto", "remap /clock to <namespace>/clock for the team's nodes; auto: for a "
                   "simulated team outside the root namespace (its simulator's time is its own)"),
    LaunchArgument("pose_source", "", "the controller's poses: odom, pose or tf (each robot's TF, as nav2 publishes "
                   "it; with sim the simulator publishes it, and the frames are map/odom/base_link); empty: the "
                   "params file's"),
    LaunchArgument("tf_convention", "namespaced", "with pose_source:=tf: namespaced (<ns>/tf, <ns>/tf_static) or "
                   "prefixed (the team's tf and tf_static, frames <ns>/odom, <ns>/base_link)"),
    LaunchArgument("map", "", "a map_server YAML (+ its PGM/PNG): the walls, for the controller and the simulator "
                   "(their map parameter, as nav2_bringup's map:= gives map_server's yaml_filename); empty: the "
                   "scenario's map or obstacles, if any"),
)


def tf_parameters(pose_source: str | None, convention: str, *, sim: bool = True) -> dict[str, dict[str, Any]]:
    """``{node: {parameter: value}}`` of a pose source (none for an empty one): for ``tf``, the controller's
    lookups in ``map`` in that convention and, with ``sim``, the simulator's TF the same way."""
    if not pose_source:
        return {}
    if pose_source not in ("odom", "pose", "tf"):
        raise DescriptionError("pose_source", f"must be odom, pose or tf, got {pose_source!r}")
    if convention not in TF_CONVENTIONS:
        raise DescriptionError("tf_convention", f"must be one of {', '.join(TF_CONVENTIONS)}, got {convention!r}")
    if pose_source != "tf":
        return {CONTROLLER_NODE_NAME: {"pose_source": pose_source}}
    out: dict[str, dict[str, Any]] = {CONTROLLER_NODE_NAME: {"pose_source": "tf", "tf_convention": convention,
                                                             "world_frame": "map", "global_frame": "map"}}
    if sim:
        out[SIM_NODE] = {"publish_tf": convention, "world_frame": "map"}
    return out


@dataclass(frozen=True)
class NodeDescription:
    """One node of the graph.

    Attributes
    ----------
    name : str
        Node name.
    executable : str
        Console script (``ros2 run coverage_controller <executable>``).
    module : str
        The module ``covctl run`` starts from the source tree (``python -m <module>``).
    parameters : dict
        Given after the params file, so they win over it: as a second params file keyed by the node's
        fully qualified name (what launch_ros writes for a dict), since a ``-p`` rule is a ``/**`` rule and
        loses to the params file's ``/**/<node>`` section.
    params_file : str or None
    remappings : tuple of (from, to)
    """

    name: str
    executable: str
    module: str
    parameters: dict[str, Any] = field(default_factory=dict)
    params_file: str | None = None
    remappings: tuple[tuple[str, str], ...] = ()

    def parameters_yaml(self, namespace: str = "") -> str:
        """:attr:`parameters` as a params file for this node alone (``/<ns>/<name>: {ros__parameters: ...}``)."""
        return yaml.safe_dump({qualify(self.name, normalize_namespace(namespace)): {
            "ros__parameters": {k: list(v) if isinstance(v, tuple) else v for k, v in self.parameters.items()}}},
            default_flow_style=False, sort_keys=False)

    def ros_arguments(self, namespace: str = "", parameters_file: str | Path | None = None) -> list[str]:
        """``--ros-args ...`` of this node: name, namespace, params file, overrides, remappings.

        The overrides are ``parameters_file`` (:meth:`parameters_yaml` written there), else ``-p`` rules,
        which a ``/**/<node>`` section of the params file overrides.
        """
        out = ["--ros-args", "-r", f"__node:={self.name}"]
        if namespace.strip("/"):
            out += ["-r", f"__ns:={normalize_namespace(namespace)}"]
        if self.params_file:
            out += ["--params-file", self.params_file]
        if parameters_file is not None:
            out += ["--params-file", str(parameters_file)]
        else:
            for key, value in self.parameters.items():
                out += ["-p", f"{key}:={ros_literal(value)}"]
        for src, dst in self.remappings:
            out += ["-r", f"{src}:={dst}"]
        return out


@dataclass(frozen=True)
class GraphDescription:
    """The graph to start.

    Attributes
    ----------
    namespace : str
        As given (``""``: none; relative names go under an enclosing launch's namespace).
    nodes : tuple of NodeDescription
        In start order (the recorder first, so it hears everything; ``covctl run`` stops them in reverse).
    agents : tuple of str
        Agent namespaces, relative to the team's.
    sim, use_sim_time : bool
    bag_dir : str or None
        Where the recorder writes, when there is one.
    team_clock : bool
        ``/clock`` is remapped to ``<namespace>/clock`` for every node.
    """

    namespace: str
    nodes: tuple[NodeDescription, ...]
    agents: tuple[str, ...]
    sim: bool
    use_sim_time: bool
    bag_dir: str | None
    team_clock: bool

    def node(self, name: str) -> NodeDescription:
        """The node named ``name`` (KeyError when the graph has none)."""
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(name)


# --------------------------------------------------------------------------- params files


def ros_match(pattern: str, fqn: str) -> bool:
    """rcl's node-name wildcards of a params file section: ``/**`` any number of namespace tokens (none too),
    ``*`` one token; a pattern without a leading slash is absolute too."""
    pattern = pattern if pattern.startswith("/") else f"/{pattern}"
    regex = "".join("(/[^/]+)*" if tok == "/**" else "/" + re.escape(tok[1:]).replace(r"\*", "[^/]*")
                    for tok in re.findall(r"/\*\*|/[^/]*", pattern))
    return re.fullmatch(regex, fqn) is not None


def params_file_values(path: str | Path, node_fqn: str) -> dict[str, Any]:
    """What a params file gives the node ``node_fqn`` (every matching section, later sections win, as rcl).

    Raises
    ------
    DescriptionError
        Unreadable, not YAML, or not a ``<node>: {ros__parameters: {...}}`` mapping (one line).
    """
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise DescriptionError("params_file", f"cannot read {path} ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        raise DescriptionError("params_file", f"{path} is not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if not isinstance(data, dict):
        raise DescriptionError("params_file", f"{path} must map node names to {{ros__parameters: ...}}")
    out: dict[str, Any] = {}
    for key, section in data.items():
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise DescriptionError("params_file", f"section {key!r} of {path} has no ros__parameters mapping")
        if ros_match(str(key), node_fqn):
            out.update(section["ros__parameters"])
    return out


# --------------------------------------------------------------------------- the graph


def default_bag_dir(scenario: str, *, cwd: Path | None = None) -> Path:
    """``bags/run_<scenario>_<time>`` under the working directory: the name ``covctl run`` gives its output."""
    return (cwd or Path.cwd()) / "bags" / f"run_{Path(scenario).stem}_{time.strftime('%Y%m%d-%H%M%S')}"


def _effective_namespace(namespace: str, enclosing: str) -> str:
    return normalize_namespace(namespace if namespace.startswith("/") else f"{enclosing}/{namespace}")


def describe_graph(scenario: str = "paper_two_areas", *, params_file: str | Path | None = None, namespace: str = "",
                   enclosing_namespace: str = "", sim: bool = True, use_sim_time: bool | None = None,
                   record: bool = False, bag_dir: str | Path | None = None, team_clock: bool | None = None,
                   robot_model: str | None = None, real_time_factor: float | None = None,
                   lockstep: bool | None = None, observers: int = 0, plant: str | None = None,
                   pose_source: str | None = None, tf_convention: str = "namespaced",
                   map_file: str | Path | None = None) -> GraphDescription:
    """The nodes of a coverage graph.

    Parameters
    ----------
    scenario : str
        Built-in name or YAML path (a path is made absolute: the nodes may start elsewhere).
    params_file : str or Path, optional
        Default: the package's ``config/params.yaml``.
    namespace : str
        The team's namespace (``""``: none).
    enclosing_namespace : str
        The namespace an enclosing launch pushed (only decides ``team_clock``'s automatic value).
    sim : bool
        Simulated agents (true) or real robots (false: no simulator).
    use_sim_time : bool, optional
        Default: ``sim``.  False with ``sim``: the simulator does not publish a clock and runs on the wall clock.
    record : bool
        Start the recorder.  The simulator then holds time, and the controller its first step, until the
        recorder hears them, so the bag holds the whole run from the first step (``covctl check`` re-runs it).
    bag_dir : str or Path, optional
        With ``record``; default :func:`default_bag_dir`.
    team_clock : bool, optional
        Remap ``/clock`` into the namespace; default: ``sim`` and the team is not in the root namespace.
    robot_model, real_time_factor, lockstep : optional
        Given to the nodes when set (else the params file or the nodes' defaults decide).  With ``lockstep``
        and equal rates a command acts from the time of the poses it was computed from, so the controller
        adds no actuation delay (as in headless runs).
    observers : int
        Further subscribers of the ground truth the simulator waits for before time starts (``covctl run``'s
        observer: 1).
    plant : {"kinematic", "mujoco"}, optional
        The simulator's plant (its ``plant`` parameter), given when set; with ``sim`` only.
    pose_source, tf_convention : str, optional
        The controller's pose source (:func:`tf_parameters`; None: the params file's).
    map_file : str or Path, optional
        A map_server YAML: the ``map`` parameter of the controller and the simulator (made absolute).

    Raises
    ------
    DescriptionError, ScenarioError
        One line naming the argument.
    """
    namespace = check_namespace(namespace)
    if use_sim_time is None:
        use_sim_time = sim
    if observers and not sim:
        raise DescriptionError("observers", "only a simulated graph has a ground truth to observe")
    if plant is not None and plant not in PLANTS:
        raise DescriptionError("sim", f"the plant must be one of {', '.join(PLANTS)}, got {plant!r}")
    if plant is not None and not sim:
        raise DescriptionError("sim", "a plant is only for simulated agents")
    sc = load_scenario(scenario)
    maps: dict[str, Any] = {}
    if map_file:
        if not Path(map_file).is_file():
            raise DescriptionError("map", f"no file {map_file}")
        maps["map"] = str(Path(map_file).resolve())
    scenario_arg = str(Path(scenario).resolve()) if Path(scenario).is_file() else str(scenario)
    params = str(Path(params_file).resolve()) if params_file else str(package_file(DEFAULT_PARAMS))
    if not Path(params).is_file():
        raise DescriptionError("params_file", f"no file {params}")
    effective = _effective_namespace(namespace, enclosing_namespace)
    if team_clock is None:
        team_clock = sim and effective != "/"
    remaps: tuple[tuple[str, str], ...] = ((CLOCK_TOPIC, "clock"),) if team_clock else ()
    # the controller's agents, as the params file gives them (real robots), else the scenario's names
    ctl_fqn = qualify(CONTROLLER_NODE_NAME, effective)
    given = params_file_values(params, ctl_fqn).get("agents")
    agents = tuple(str(a).strip("/") for a in given) if given else tuple(sc.agents.names)
    stepped = (bool(lockstep) and sim and bool(use_sim_time)
               and abs(sc.controller.rate_hz * sc.simulation.dt - 1.0) < 1e-9)
    poses = tf_parameters(pose_source, tf_convention, sim=sim)

    nodes: list[NodeDescription] = []
    if record:
        bag = Path(bag_dir) if bag_dir else default_bag_dir(scenario)
        # the recorder's own clock is never read (a message's log time is its receive time), so it takes no
        # use_sim_time; without a simulator there is no ground truth to wait for
        rec = recorder_parameters(bag.resolve(), agents=agents, scenario=scenario_arg,
                                  parameters={"record_ground_truth": sim})
        nodes.append(NodeDescription(RECORDER_NODE, "recorder", "coverage_controller.nodes.recorder_node", rec,
                                     params, remaps))
    if sim:
        sim_params: dict[str, Any] = {"scenario": scenario_arg, "publish_clock": use_sim_time, **maps}
        if robot_model is not None:
            sim_params["robot_model"] = robot_model
        if plant is not None:
            sim_params["plant"] = plant
        if real_time_factor is not None:
            sim_params["real_time_factor"] = float(real_time_factor)
        if lockstep is not None:
            sim_params["lockstep"] = stepped
        # the recorder subscribes the ground truth once it hears the whole graph: time starts with the recording
        if observers or record:
            sim_params["wait_for_observers"] = int(observers) + int(record)
        if record:                      # and the recorder reads every pose topic, the TF it discovers late included
            sim_params["wait_for_pose_readers"] = 2
        sim_params.update(poses.get(SIM_NODE, {}))
        nodes.append(NodeDescription(SIM_NODE, "sim_agents", "sim_agents.sim_node", sim_params, params, remaps))
    ctl: dict[str, Any] = {"scenario": scenario_arg, "use_sim_time": use_sim_time, **maps}
    if robot_model is not None:
        ctl["robot_model"] = robot_model
    if lockstep is not None:
        ctl["actuation_delay"] = 0.0 if stepped else -1.0
    # with a recorder, the first step waits until the controller's own publishers see it (its readers can match
    # first, and what is published before the writer matches is lost: a CI run's bag began at step 4)
    readers = int(sim) + int(record)
    if record or observers:
        ctl["wait_for_status_readers"] = int(record)
        ctl["wait_for_cmd_readers"] = readers
    ctl.update(poses.get(CONTROLLER_NODE_NAME, {}))
    nodes.append(NodeDescription(CONTROLLER_NODE_NAME, "controller", "coverage_controller.nodes.controller_node",
                                 ctl, params, remaps))
    bag_path = nodes[0].parameters["bag_dir"] if record else None
    return GraphDescription(namespace=namespace.rstrip("/") if namespace != "/" else "/", nodes=tuple(nodes),
                            agents=agents, sim=sim, use_sim_time=bool(use_sim_time), bag_dir=bag_path,
                            team_clock=bool(team_clock))


# --------------------------------------------------------------------------- launch arguments

_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def _bool(name: str, text: str, *, auto: bool = False, plants: bool = False) -> bool | None:
    value = text.strip().lower()
    if auto and value in ("auto", ""):
        return None
    if value in _TRUE:
        return True
    if value in _FALSE:
        return False
    choices = "true, false" + (" or auto" if auto else "") + (f", {', '.join(PLANTS)}" if plants else "")
    raise DescriptionError(name, f"must be {choices}, got {text!r}")


def check_namespace(text: str) -> str:
    """``text`` (stripped) when it is a ROS namespace (``""``, ``team1``, ``/fleet/team1``), else DescriptionError."""
    namespace = text.strip()
    if namespace and not re.fullmatch(r"/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*/?|/", namespace):
        raise DescriptionError("namespace", f"{namespace!r} is not a ROS namespace (tokens of letters, digits and "
                               "_, not starting with a digit, separated by /)")
    return namespace


def describe_from_launch(values: Mapping[str, str], *, enclosing_namespace: str = "") -> GraphDescription:
    """:func:`describe_graph` from the launch arguments' strings (missing ones take their defaults).

    Raises
    ------
    DescriptionError, ScenarioError
        One line naming the argument.
    """
    unknown = sorted(set(values) - {a.name for a in LAUNCH_ARGUMENTS})
    if unknown:
        raise DescriptionError(unknown[0], "not an argument of coverage.launch.py")
    v = {a.name: str(values.get(a.name, a.default)) for a in LAUNCH_ARGUMENTS}
    namespace = check_namespace(v["namespace"])
    record = bool(_bool("record", v["record"]))
    if v["bag_dir"] and not record:
        raise DescriptionError("bag_dir", "given without record:=true (no recorder would write it)")
    plant = v["sim"].strip().lower() if v["sim"].strip().lower() in PLANTS else None
    return describe_graph(
        v["scenario"], params_file=v["params_file"] or None, namespace=namespace,
        enclosing_namespace=enclosing_namespace, sim=plant is not None or bool(_bool("sim", v["sim"], plants=True)),
        plant=plant,
        use_sim_time=_bool("use_sim_time", v["use_sim_time"], auto=True), record=record,
        bag_dir=v["bag_dir"] or None, team_clock=_bool("team_clock", v["team_clock"], auto=True),
        pose_source=v["pose_source"].strip() or None, tf_convention=v["tf_convention"].strip(),
        map_file=v["map"].strip() or None)

