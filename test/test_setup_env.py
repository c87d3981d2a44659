"""scripts/setup_env.sh installs only the interfaces into .venv: the package itself runs from the source tree.

A copy of coverage_controller or sim_agents in the venv (an earlier set-up's colcon call read
``--packages-select coverage_interfaces`` as two more base paths, and installed them) would run the code as
it was at set-up time.  Checked on the venv these tests run in (./run_tests set it up), and on the colcon
command line of the script: every option it gives ``colcon build`` is one this colcon knows, and its base
path holds the interfaces alone.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
SCRIPT = ROOT / "scripts" / "setup_env.sh"


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH")}


def test_the_venv_holds_no_copy_of_the_package() -> None:
    site = Path(sysconfig.get_paths()["purelib"])
    for path in (VENV / "lib" / "coverage_controller", site / "coverage_controller", site / "sim_agents",
                 VENV / "share" / "coverage_controller",
                 VENV / "share" / "ament_index" / "resource_index" / "packages" / "coverage_controller"):
        assert not path.exists(), f"{path} is a copy of the package in the venv"
    assert not list(site.glob("coverage_controller-*")), list(site.glob("coverage_controller-*"))


def test_outside_the_source_tree_only_the_interfaces_import() -> None:
    code = ("import importlib.util as u, json; print(json.dumps([bool(u.find_spec(m)) for m in "
            "('coverage_controller', 'sim_agents', 'coverage_interfaces')]))")
    proc = subprocess.run([sys.executable, "-c", code], cwd="/", env=_clean_env(), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[false, false, true]"


def test_the_colcon_command_line_is_what_colcon_reads() -> None:
    text = SCRIPT.read_text(encoding="utf-8")
    (call,) = re.findall(r'"\$VENV/bin/colcon" (.*?)>"\$STATE/colcon\.log"', text, flags=re.S)
    options = set(re.findall(r"(?<![\w-])(--[a-z][a-z-]+)", call.split(" build ", 1)[1]))
    assert "--base-paths" in options
    help_text = subprocess.run([str(VENV / "bin" / "colcon"), "build", "--help"], capture_output=True, text=True,
                               timeout=120, env=_clean_env()).stdout
    known = set(re.findall(r"(?<![\w-])(--[a-z][a-z-]+)", help_text))
    unknown = sorted(options - known)
    assert not unknown, f"colcon build does not know {unknown}: it would read them as base paths"
    (base,) = re.findall(r'--base-paths ("[^"]*"(?: "[^"]*")*)', call)
    assert base == '"${BASE_PATHS[@]}"', base
    # msg_defs/, and the fallback tf2_msgs where no other tf2_msgs is installed (docs/setup.md)
    assert re.findall(r'BASE_PATHS(\+?=)\(("[^"]*")\)', text) == [("=", '"$ROOT/msg_defs"'),
                                                                   ("+=", '"$ROOT/fallback_interfaces/tf2_msgs"')]
    listed = subprocess.run([str(VENV / "bin" / "colcon"), "--log-base", os.devnull, "list", "--names-only",
                             "--base-paths", str(ROOT / "msg_defs"), str(ROOT / "fallback_interfaces" / "tf2_msgs")],
                            capture_output=True, text=True, timeout=120, env=_clean_env())
    assert listed.returncode == 0 and listed.stdout.split() == ["coverage_interfaces", "tf2_msgs"], (
        listed.stdout + listed.stderr)
