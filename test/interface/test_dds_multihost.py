"""The multi-host DDS environment: graph_env(discovery_server=...), the server's command, bad input in one line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from coverage_controller.interface.dds import (
    MULTIHOST_PROFILE_NAME,
    discovery_server_command,
    graph_env,
    server_locator,
)

ROOT = Path(__file__).resolve().parents[2]


def test_a_discovery_server_makes_every_process_its_client_with_the_multihost_profile() -> None:
    env = graph_env(12, base={"ROS_STATIC_PEERS": "10.0.0.9", "ROS_LOCALHOST_ONLY": "1"},
                    discovery_server="192.168.1.10")
    assert env["ROS_DISCOVERY_SERVER"] == "192.168.1.10:11811"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).name == MULTIHOST_PROFILE_NAME
    assert Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).is_file()
    assert "ROS_STATIC_PEERS" not in env and "ROS_LOCALHOST_ONLY" not in env
    local = graph_env(12, base={"ROS_DISCOVERY_SERVER": "10.0.0.1:11811"})
    assert "ROS_DISCOVERY_SERVER" not in local and local["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


@pytest.mark.parametrize("text, expected", [("10.0.0.1", ("10.0.0.1", 11811)), ("base:1234", ("base", 1234)),
                                            (" 10.0.0.1:11888 ", ("10.0.0.1", 11888))])
def test_server_locators(text: str, expected: tuple[str, int]) -> None:
    assert server_locator(text) == expected


@pytest.mark.parametrize("text", ["", "10.0.0.1:0", "10.0.0.1:70000", "10.0.0.1:x", "a;b", "a b", "::1"])
def test_bad_server_locators_are_one_line_errors(text: str) -> None:
    with pytest.raises(ValueError, match="discovery server") as err:
        server_locator(text)
    assert "\n" not in str(err.value)


def test_the_wheels_discovery_server_starts_with_its_library_path(tmp_path: Path) -> None:
    argv, env = discovery_server_command("127.0.0.1:11877")
    assert argv[1:] == ["-i", "0", "-l", "127.0.0.1", "-p", "11877"]
    assert any(p.endswith(".libs") for p in env["LD_LIBRARY_PATH"].split(os.pathsep))
    log = tmp_path / "server.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(argv, env=env, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 30
        while "Server is running" not in log.read_text() and proc.poll() is None and time.monotonic() < end:
            time.sleep(0.05)
        assert "Server is running" in log.read_text(), log.read_text()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.parametrize("args, words", [
    (["--discovery-server", "10.0.0.1:99999"], "the port must be 1..65535"),
    (["--start-discovery-server"], "--start-discovery-server needs --discovery-server"),
])
def test_covctl_run_refuses_a_bad_server_in_one_line(args: list[str], words: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "coverage_controller.cli", "run", "paper_two_areas", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert proc.returncode == 2 and words in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_covctl_run_with_its_own_discovery_server_runs_and_records(tmp_path: Path) -> None:
    port = 12000 + os.getpid() % 2000
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "coverage_controller.cli", "run", "paper_two_areas",
                           "--duration", "4", "--real-time-factor", "2", "--quiet", "--out", str(out),
                           "--discovery-server", f"127.0.0.1:{port}", "--start-discovery-server"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["discovery_server"] == f"127.0.0.1:{port}"
    assert metrics["exit_codes"] == {"discovery_server": 0, "recorder": 0, "sim_agents": 0, "controller": 0}
    assert metrics["controller_steps"] > 0
    assert "Server is running" in (out / "logs" / "discovery_server.log").read_text()
    assert (out / "bag" / "metadata.yaml").is_file()
