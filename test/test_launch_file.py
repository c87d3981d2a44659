"""The graph description, the launch files built from it, and config/params.yaml against what the nodes declare.

CI has no ROS launch, so the graph description (``coverage_controller/tools/description.py``, plain data
that ``coverage.launch.py`` and ``covctl run`` both start from) is checked directly: every node is a console
script of setup.py, every parameter it is given (by the params file or by the description) is declared by
that node with that type, and the launch arguments do what docs/ros.md says.  The launch files are checked
as text: the XML one only includes the Python one, and the Python one declares the description's arguments
and takes its nodes from it, never a parameter of its own.  Where ``launch`` and ``launch_ros`` are installed
(a ROS machine), the Python launch description is also built and run into its Node actions.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest
import yaml

from coverage_controller.nodes import recorder_node
from coverage_controller.tools.description import (
    LAUNCH_ARGUMENTS,
    DescriptionError,
    describe_from_launch,
    describe_graph,
    params_file_values,
    ros_match,
)
from coverage_controller.tools.graph import ProcessSpec

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_PY = ROOT / "launch" / "coverage.launch.py"
LAUNCH_XML = ROOT / "launch" / "coverage.launch.xml"
PARAMS = ROOT / "config" / "params.yaml"
BUILTIN = {"use_sim_time"}  # declared by every rclpy node
GRAPHS = {
    "default": {},
    "record": {"record": "true", "bag_dir": "/tmp/never_written"},
    "team": {"namespace": "team1", "record": "true", "bag_dir": "/tmp/never_written"},
    "robots": {"sim": "false", "record": "true", "bag_dir": "/tmp/never_written"},
    "wall_clock_sim": {"use_sim_time": "false"},
    "map": {"scenario": "lab_map", "map": str(ROOT / "coverage_controller" / "scenarios" / "maps" / "lab.yaml")},
}


def console_scripts() -> dict[str, str]:
    """``{script: module}`` from setup.py's entry_points, read with ast (setup() is not run)."""
    tree = ast.parse((ROOT / "setup.py").read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            out = {}
            for line in ast.literal_eval(node.value)["console_scripts"]:
                name, target = (part.strip() for part in line.split("=", 1))
                out[name] = target.split(":")[0]
            return out
    raise AssertionError("setup.py has no entry_points")


def node_specs(module: str) -> dict[str, Any]:
    """What the node module declares: ``{name: ParamSpec}`` (the recorder's string arrays as list specs)."""
    mod = importlib.import_module(module)
    if hasattr(mod, "parameter_specs"):
        return mod.parameter_specs()
    assert mod is recorder_node
    specs: dict[str, Any] = {s.name: s for s in recorder_node.NODE_PARAMETERS}
    for name in recorder_node._STRING_ARRAYS:
        specs[name] = recorder_node.ParamSpec(name, list, [], "")
    return specs


def _type_ok(spec: Any, value: Any) -> bool:
    if spec.type is float:
        return isinstance(value, float)
    if spec.type is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if spec.type is tuple:
        return isinstance(value, list) and all(isinstance(v, float) for v in value)
    if spec.type is list:
        return isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value)
    return isinstance(value, spec.type)


def test_wildcards() -> None:
    assert ros_match("/**", "/controller") and ros_match("/**/controller", "/controller")
    assert ros_match("/**/controller", "/robots/controller") and ros_match("controller", "/controller")
    assert not ros_match("/**/controller", "/sim_agents") and ros_match("/*", "/sim_agents")
    assert not ros_match("/*", "/team1/sim_agents") and ros_match("/team1/*", "/team1/sim_agents")


@pytest.mark.parametrize("args", GRAPHS.values(), ids=GRAPHS.keys())
def test_every_node_is_a_console_script_and_every_parameter_declared(args: dict[str, str]) -> None:
    graph = describe_from_launch(args)
    scripts = console_scripts()
    data = yaml.safe_load(PARAMS.read_text(encoding="utf-8"))
    fqns = {n.name: f"/{graph.namespace.strip('/')}/{n.name}".replace("//", "/") for n in graph.nodes}
    all_specs = {n.name: node_specs(n.module) for n in graph.nodes}
    for node in graph.nodes:
        assert scripts.get(node.executable) == node.module, f"{node.executable} is not {node.module} in setup.py"
        specs = all_specs[node.name]
        assert node.params_file == str(PARAMS)
        for section, body in data.items():
            if not ros_match(section, fqns[node.name]):
                continue
            for key, value in body["ros__parameters"].items():
                if key in BUILTIN:
                    assert isinstance(value, bool)
                elif key in specs:
                    assert _type_ok(specs[key], value), f"{section} {key}: {value!r} is not a {specs[key].type}"
                else:
                    # rcl gives a node every matching section; a key of a section shared by the whole graph may
                    # be another node's (rclpy ignores an override it does not declare)
                    assert all(ros_match(section, f) for f in fqns.values()), f"{node.name} declares no {key}"
                    assert any(key in s for s in all_specs.values()), f"no node declares {section} {key}"
        for key, value in node.parameters.items():
            if key in BUILTIN:
                assert isinstance(value, bool)
                continue
            assert key in specs, f"node {node.name} ({node.module}) declares no parameter {key!r}"
            assert _type_ok(specs[key], value), f"{node.name}.{key}: {value!r} is not a {specs[key].type}"


def test_every_params_file_section_reaches_a_node() -> None:
    data = yaml.safe_load(PARAMS.read_text(encoding="utf-8"))
    names = [n.name for n in describe_from_launch(GRAPHS["record"]).nodes]
    for key, section in data.items():
        assert set(section) == {"ros__parameters"}, key
        assert any(ros_match(key, f"/{n}") for n in names), f"section {key} applies to no node"


def test_sim_does_not_use_the_clock_it_publishes() -> None:
    graph = describe_from_launch({})
    sim = {**params_file_values(PARAMS, "/sim_agents"), **graph.node("sim_agents").parameters}
    ctl = {**params_file_values(PARAMS, "/controller"), **graph.node("controller").parameters}
    assert sim["publish_clock"] and not sim.get("use_sim_time", False) and ctl["use_sim_time"]


def test_launch_arguments() -> None:
    assert [a.name for a in LAUNCH_ARGUMENTS] == ["scenario", "params_file", "namespace", "sim", "use_sim_time",
                                                  "record", "bag_dir", "team_clock", "pose_source", "tf_convention",
                                                  "map"]
    graph = describe_from_launch({})
    assert [n.name for n in graph.nodes] == ["sim_agents", "controller"] and graph.bag_dir is None
    assert graph.use_sim_time and not graph.team_clock and graph.namespace == ""
    assert graph.agents == tuple(f"agent_{i}" for i in range(10))


@pytest.mark.parametrize("args, words", [
    ({"record": "maybe"}, "record: must be true, false"),
    ({"sim": ""}, "sim: must be true, false"),
    ({"use_sim_time": "yes please"}, "use_sim_time: must be true, false or auto"),
    ({"namespace": "1team"}, "namespace: '1team' is not a ROS namespace"),
    ({"namespace": "team 1"}, "namespace: 'team 1' is not a ROS namespace"),
    ({"bag_dir": "/tmp/b"}, "bag_dir: given without record:=true"),
    ({"params_file": "/nonexistent/p.yaml"}, "params_file: no file /nonexistent/p.yaml"),
    ({"scenario": "no_such_scenario"}, "no_such_scenario"),
    ({"speed": "1"}, "speed: not an argument of coverage.launch.py"),
    ({"map": "/nonexistent/map.yaml"}, "map: no file /nonexistent/map.yaml"),
])
def test_bad_arguments_give_one_line_errors(args: dict[str, str], words: str) -> None:
    with pytest.raises(ValueError) as info:
        describe_from_launch(args)
    assert words in str(info.value) and "\n" not in str(info.value)


def test_bad_params_file_gives_one_line_errors(tmp_path: Path) -> None:
    for text, words in (("a: [1", "is not valid YAML"), ("- 1\n", "must map node names"),
                        ("/**:\n  x: 1\n", "has no ros__parameters mapping")):
        path = tmp_path / "p.yaml"
        path.write_text(text)
        with pytest.raises(DescriptionError, match=words):
            describe_from_launch({"params_file": str(path)})


def test_record_defaults_to_a_new_bag_directory_and_waits_for_the_recorder(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    graph = describe_from_launch({"record": "true"})
    assert graph.bag_dir and re.fullmatch(re.escape(str(tmp_path)) + r"/bags/run_paper_two_areas_\d{8}-\d{6}",
                                          graph.bag_dir), graph.bag_dir
    rec, sim, ctl = graph.nodes
    assert rec.name == "recorder" and rec.parameters["bag_dir"] == graph.bag_dir
    assert rec.parameters["agents"] == list(graph.agents) and rec.parameters["record_ground_truth"]
    # the bag holds the whole run from the first step: time starts once the recorder hears the graph, and the
    # controller's first step waits until its own publishers see the recorder (and the simulator)
    assert sim.parameters["wait_for_observers"] == 1
    # and until the recorder reads every pose topic: it subscribes a TF topic only once it discovers it
    assert sim.parameters["wait_for_pose_readers"] == 2
    alone = describe_from_launch({}).nodes[0]
    assert alone.name == "sim_agents" and "wait_for_pose_readers" not in alone.parameters
    assert ctl.parameters["wait_for_status_readers"] == 1 and ctl.parameters["wait_for_cmd_readers"] == 2
    given = describe_from_launch({"record": "true", "bag_dir": "mine"})
    assert given.bag_dir == str(tmp_path / "mine")


def test_real_robots_get_the_controller_alone_on_the_wall_clock(tmp_path: Path) -> None:
    params = tmp_path / "robots.yaml"
    params.write_text("/**/controller:\n  ros__parameters:\n    agents: [robot_a, robot_b, robot_c]\n")
    graph = describe_from_launch({"sim": "false", "params_file": str(params)})
    assert [n.name for n in graph.nodes] == ["controller"] and not graph.use_sim_time
    assert graph.node("controller").parameters["use_sim_time"] is False
    assert graph.agents == ("robot_a", "robot_b", "robot_c")
    rec = describe_from_launch({"sim": "false", "record": "true", "bag_dir": str(tmp_path / "b"),
                                "params_file": str(params)})
    assert [n.name for n in rec.nodes] == ["recorder", "controller"]
    assert rec.node("recorder").parameters["agents"] == ["robot_a", "robot_b", "robot_c"]
    assert rec.node("recorder").parameters["record_ground_truth"] is False
    assert rec.node("controller").parameters["wait_for_cmd_readers"] == 1
    assert describe_from_launch({"sim": "false", "use_sim_time": "true"}).node("controller").parameters[
        "use_sim_time"] is True                                       # robots in a simulator that owns /clock


def test_a_namespaced_simulated_team_keeps_its_own_clock() -> None:
    team = describe_from_launch({"namespace": "team1"})
    assert team.namespace == "team1" and team.team_clock
    assert all(n.remappings == (("/clock", "clock"),) for n in team.nodes)
    assert "-r" in team.nodes[0].ros_arguments(team.namespace)
    assert team.nodes[0].ros_arguments(team.namespace)[3:5] == ["-r", "__ns:=/team1"]
    assert not describe_from_launch({"namespace": "team1", "team_clock": "false"}).team_clock
    assert not describe_from_launch({"namespace": "team1", "sim": "false"}).team_clock
    assert describe_from_launch({}, enclosing_namespace="/fleet").team_clock        # pushed by a larger launch
    assert not describe_from_launch({"namespace": "/", "team_clock": "auto"}).team_clock


def test_wall_clock_simulation() -> None:
    graph = describe_from_launch({"use_sim_time": "false"})
    assert graph.node("sim_agents").parameters["publish_clock"] is False
    assert graph.node("controller").parameters["use_sim_time"] is False


def test_covctl_run_starts_the_described_processes() -> None:
    graph = describe_graph("paper_two_areas", namespace="team1", record=True, bag_dir="/tmp/never_written",
                           robot_model="holonomic", real_time_factor=2.0, lockstep=True, observers=1)
    rec, sim, ctl = (ProcessSpec.of(n, graph.namespace) for n in graph.nodes)
    argv = sim.argv()
    assert argv[1:3] == ["-m", "sim_agents.sim_node"] and argv[3:9] == [
        "--ros-args", "-r", "__node:=sim_agents", "-r", "__ns:=/team1", "--params-file"]
    assert "wait_for_observers:=2" in argv and "lockstep:=true" in argv and argv[-2:] == ["-r", "/clock:=clock"]
    assert "actuation_delay:=0.0" in ctl.argv()                 # lockstep at equal rates: no added delay
    assert 'bag_dir:="/tmp/never_written"' in rec.argv()


def test_the_described_parameters_win_over_the_params_file_in_the_started_node(tmp_path: Path) -> None:
    """config/params.yaml sets ``/**/controller: use_sim_time: true``; a ``-p`` rule (a ``/**`` rule) loses to
    that section, so covctl run gives a node its parameters as a second params file keyed by its fully
    qualified name, as launch_ros does for a dict.  Started for real: the node's first line says its clock."""
    graph = describe_graph("paper_two_areas", namespace="team1", sim=True, use_sim_time=False)
    ctl = ProcessSpec.of(graph.node("controller"), graph.namespace)
    argv = ctl.argv(tmp_path)
    written = yaml.safe_load((tmp_path / "controller.parameters.yaml").read_text())
    assert written == {"/team1/controller": {"ros__parameters": {"scenario": "paper_two_areas",
                                                                 "use_sim_time": False}}}
    assert argv[argv.index(str(tmp_path / "controller.parameters.yaml")) - 2] == str(PARAMS)
    proc = subprocess.Popen([sys.executable, *argv[1:]], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=ROOT, env={**os.environ, "ROS_DOMAIN_ID": "231"})
    try:
        first = proc.stdout.readline() if proc.stdout else ""
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert "[team1.controller]: 10 agents" in first and "sim time" not in first, first


def test_the_launch_files_build_from_the_description() -> None:
    root = ET.parse(LAUNCH_XML).getroot()
    (include,) = list(root)
    assert include.tag == "include" and include.get("file", "").endswith("/launch/coverage.launch.py")
    tree = ast.parse(LAUNCH_PY.read_text(encoding="utf-8"))
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                and n.module == "coverage_controller.tools.description" for a in n.names}
    assert {"LAUNCH_ARGUMENTS", "describe_from_launch"} <= imported
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    # no parameter, node or topic of its own: every string literal is a launch_ros keyword's value or a docstring
    declared = {k for n in describe_from_launch(GRAPHS["record"]).nodes for k in node_specs(n.module)}
    literals = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert not literals & (declared | {"controller", "sim_agents", "recorder"}), literals & declared
    # every Node gets a namespace (the root one is ""), never None: launch_ros keys a node's dict parameters by
    # its fully qualified name only when its namespace is given, else by /**, and a /** rule loses to
    # config/params.yaml's /**/controller section (found with the real ros2 launch: sim:=false ran on sim time)
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "Node"]
    namespaces = [k.value for n in nodes for k in n.keywords if k.arg == "namespace"]
    assert len(nodes) == 1 and len(namespaces) == 1 and ast.unparse(namespaces[0]) == "graph.namespace"
    assert describe_from_launch({}).namespace == ""


def test_the_launch_description_runs_into_the_described_nodes(tmp_path: Path) -> None:
    """Only where launch and launch_ros are installed (a ROS machine; the CI venv has neither)."""
    pytest.importorskip("launch_ros")
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    spec = importlib.util.spec_from_file_location("coverage_launch", LAUNCH_PY)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    ld = module.generate_launch_description()
    declared = [e for e in ld.entities if isinstance(e, DeclareLaunchArgument)]
    assert [(d.name, d.default_value[0].text) for d in declared] == [(a.name, a.default) for a in LAUNCH_ARGUMENTS]
    context = LaunchContext()
    args = {"namespace": "team1", "record": "true", "bag_dir": str(tmp_path / "bag")}
    for d in declared:
        context.launch_configurations[d.name] = args.get(d.name, d.default_value[0].text)
    (opaque,) = [e for e in ld.entities if isinstance(e, OpaqueFunction)]
    nodes = opaque.execute(context)
    expected = describe_from_launch(args)
    assert [(n.node_package, n.node_executable) for n in nodes] == [("coverage_controller", e.executable)
                                                                    for e in expected.nodes]


def test_sim_mujoco_starts_the_simulator_with_the_mujoco_plant() -> None:
    graph = describe_from_launch({"sim": "mujoco"})
    assert [n.name for n in graph.nodes] == ["sim_agents", "controller"] and graph.sim and graph.use_sim_time
    assert graph.node("sim_agents").parameters["plant"] == "mujoco"
    assert describe_from_launch({"sim": "kinematic"}).node("sim_agents").parameters["plant"] == "kinematic"
    assert "plant" not in describe_from_launch({}).node("sim_agents").parameters   # the params file's, or kinematic
    assert describe_graph("paper_two_areas", plant="mujoco").node("sim_agents").parameters["plant"] == "mujoco"
    for bad, words in (({"sim": "bullet"}, "sim: must be true, false, kinematic, mujoco"),):
        with pytest.raises(ValueError, match=words):
            describe_from_launch(bad)
    with pytest.raises(ValueError, match="sim: a plant is only for simulated agents"):
        describe_graph("paper_two_areas", sim=False, plant="mujoco")
    specs = node_specs("sim_agents.sim_node")
    assert specs["plant"].default == "kinematic" and specs["plant"].read_only
    assert {"mujoco.mass", "mujoco.max_accel", "mujoco.wheel_torque"} <= set(specs)


def test_pose_source_tf_sets_both_nodes_in_either_convention() -> None:
    for convention in ("namespaced", "prefixed"):
        graph = describe_from_launch({"pose_source": "tf", "tf_convention": convention})
        ctl, sim = graph.node("controller").parameters, graph.node("sim_agents").parameters
        assert (ctl["pose_source"], ctl["tf_convention"], ctl["world_frame"]) == ("tf", convention, "map")
        assert (sim["publish_tf"], sim["world_frame"]) == (convention, "map")
    real = describe_from_launch({"pose_source": "tf", "sim": "false"})
    assert real.node("controller").parameters["pose_source"] == "tf"
    assert "pose_source" not in describe_from_launch({}).node("controller").parameters
    with pytest.raises(DescriptionError, match="tf_convention"):
        describe_from_launch({"pose_source": "tf", "tf_convention": "global"})


def test_map_gives_both_nodes_the_same_map_file(tmp_path: Path) -> None:
    """``map:=FILE`` (nav2_bringup's way to give map_server its yaml_filename): the controller and the simulator
    both get it as their ``map`` parameter, made absolute; without it neither gets one (the scenario's walls)."""
    lab = ROOT / "coverage_controller" / "scenarios" / "maps" / "lab.yaml"
    rel = os.path.relpath(lab, Path.cwd())
    graph = describe_from_launch({"scenario": "lab_map", "map": rel, "record": "true", "bag_dir": str(tmp_path / "b")})
    assert graph.node("controller").parameters["map"] == str(lab)
    assert graph.node("sim_agents").parameters["map"] == str(lab)
    assert "map" not in graph.node("recorder").parameters
    plain = describe_from_launch({"scenario": "lab_map"})
    assert all("map" not in n.parameters for n in plain.nodes)
    assert describe_graph("lab_map", map_file=lab).node("controller").parameters["map"] == str(lab)
