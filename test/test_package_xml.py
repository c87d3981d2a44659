"""package.xml declares every package the code imports, so that ``rosdep install --from-paths`` gives nodes that start.

The imports are read with ast from the package's modules (runtime: ``exec_depend``) and from the tests
(``test_depend``), the standard library left out; each maps to its rosdep key (a ROS package is its own key).
A Python package without a rosdep key is named in package.xml's ``no-rosdep-key:`` comment instead (a key
that does not resolve would make ``rosdep install`` fail), pinned in requirements.txt and named in docs/ros.md.
The reverse holds too: nothing is declared that nothing uses.
"""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from coverage_controller.interface.names import MSGTYPES, TWIST_STAMPED

ROOT = Path(__file__).resolve().parents[1]
OWN = {"coverage_controller", "sim_agents", "ros_support", "test_bags"}   # this repo's packages and test helpers
#: rosdep keys of the Python imports (ros/rosdistro rosdep/python.yaml); a ROS package's key is its name
PYTHON_KEYS = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "shapely": "python3-shapely", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "rosbags": "python3-rosbags-pip", "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis", "PIL": "python3-pil", "mcap_ros2": "mcap-ros2-support",
}
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "geometry_msgs", "nav_msgs",
                "diagnostic_msgs", "visualization_msgs", "rosgraph_msgs", "ament_index_python", "coverage_interfaces",
                "tf2_msgs",
                "launch", "launch_ros"}
#: the pip distribution of an import whose name differs (requirements.txt pins the distribution)
DISTRIBUTIONS = {"mujoco": "mujoco-core"}
#: needed by files, not imports: the XML launch file (launch_xml) and the `ros2 launch` verb (ros2launch)
NOT_IMPORTED = {"launch_xml": "launch/coverage.launch.xml", "ros2launch": "launch/coverage.launch.py"}


def imports(paths: list[Path]) -> set[str]:
    """Top-level names of the absolute imports in ``paths`` (relative imports are the package's own)."""
    out: set[str] = set()
    for path in paths:
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.Import):
                found |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split(".")[0])
        out |= found - {p.stem for p in path.parent.glob("*.py")}   # a module beside it (test/hosts.py)
    return {m for m in out if m not in sys.stdlib_module_names and m != "__future__" and m not in OWN}


def message_packages() -> set[str]:
    """The packages of the message types ``names.message_class`` imports by name."""
    return {t.split("/")[0] for t in [*MSGTYPES.values(), TWIST_STAMPED]}


def manifest() -> tuple[dict[str, set[str]], set[str]]:
    root = ET.parse(ROOT / "package.xml").getroot()
    deps: dict[str, set[str]] = {}
    for tag in ("depend", "exec_depend", "build_depend", "test_depend", "buildtool_depend"):
        deps[tag] = {e.text.strip() for e in root.iter(tag) if e.text}
    text = (ROOT / "package.xml").read_text(encoding="utf-8")
    (line,) = re.findall(r"no-rosdep-key:([^\n<]*)", text)
    return deps, set(line.replace("-->", "").split())


def key_of(module: str) -> str:
    if module in ROS_PACKAGES:
        return module
    assert module in PYTHON_KEYS or module in manifest()[1], (
        f"{module} is imported but has no rosdep key here: add it to PYTHON_KEYS and package.xml (check "
        "ros/rosdistro rosdep/python.yaml), or to package.xml's no-rosdep-key comment")
    return PYTHON_KEYS.get(module, module)


def runtime_files() -> list[Path]:
    return [*ROOT.glob("coverage_controller/**/*.py"), *ROOT.glob("sim_agents/**/*.py"), *ROOT.glob("launch/*.py")]


def test_every_runtime_import_is_an_exec_depend() -> None:
    deps, no_key = manifest()
    runtime = imports(runtime_files()) | message_packages()
    missing = sorted(m for m in runtime if m not in no_key and key_of(m) not in deps["exec_depend"] | deps["depend"])
    assert not missing, f"package.xml lacks exec_depend for {missing}"


def test_every_test_import_is_declared() -> None:
    deps, no_key = manifest()
    declared = deps["exec_depend"] | deps["depend"] | deps["test_depend"]
    tests = imports([*ROOT.glob("test/**/*.py")])
    missing = sorted(m for m in tests if m not in no_key and key_of(m) not in declared)
    assert not missing, f"package.xml lacks test_depend for {missing}"


def test_nothing_is_declared_that_nothing_uses() -> None:
    deps, no_key = manifest()
    used = {key_of(m) for m in imports(runtime_files()) | message_packages() if m not in no_key}
    used |= {key_of(m) for m in imports([*ROOT.glob("test/**/*.py")]) if m not in no_key}
    for key, path in NOT_IMPORTED.items():
        assert (ROOT / path).is_file(), f"{key} is declared for {path}, which is gone"
        used.add(key)
    stale = sorted((deps["exec_depend"] | deps["test_depend"] | deps["depend"]) - used)
    assert not stale, f"package.xml declares {stale}, which nothing imports"


def test_packages_without_a_key_are_pinned_and_documented() -> None:
    _, no_key = manifest()
    assert no_key == {"osqp", "mcap", "lz4", "zstandard", "numba", "mujoco"}
    pinned = {re.split(r"[=<>\[ ]", ln.strip())[0].lower() for ln in
              (ROOT / "requirements.txt").read_text(encoding="utf-8").splitlines() if ln.strip()
              and not ln.startswith("#")}
    docs = (ROOT / "docs" / "ros.md").read_text(encoding="utf-8")
    for name in no_key:
        assert DISTRIBUTIONS.get(name, name) in pinned, f"{name} has no rosdep key and is not pinned in " \
                                                        "requirements.txt"
        assert f"`{name}`" in docs, f"docs/ros.md does not say that {name} has no rosdep key"
        assert name in imports(runtime_files()), f"{name} is listed without a key but nothing imports it"
