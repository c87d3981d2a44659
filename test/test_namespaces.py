"""One namespace moves a whole team: names resolve under it, and two teams share a domain apart.

* The naming rules (relative names, the resolved names a bag holds, the kinds a reader finds) as data.
* Two ``covctl run paper_two_areas`` teams, ``--namespace team1`` and ``team2``, run side by side in one
  ROS domain: both reach the paper's outcome, each bag holds only its own team's topics (every name under
  its namespace, its own clock), validates, and ``covctl check`` finds every input its statuses name.

No test asserts a time; waits are bounded loops on conditions.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from coverage_controller.bag import BagReader, validate
from coverage_controller.interface.dds import graph_env
from coverage_controller.interface.names import (
    CLOCK_TOPIC,
    DIAGNOSTICS_TOPIC,
    RECORDING_LOSSES,
    STATUS_TOPIC,
    agent_name,
    agent_topic,
    diagnostic_name,
    normalize_namespace,
    qualify,
    split_agent_topic,
    topic_kind,
)
from coverage_controller.recording import read_recorded

ROOT = Path(__file__).resolve().parents[1]
DOMAIN = 130 + os.getpid() % 25


def test_names_resolve_in_the_namespace() -> None:
    assert normalize_namespace("") == normalize_namespace("/") == "/"
    assert normalize_namespace("team1/") == normalize_namespace("/team1") == "/team1"
    assert qualify("coverage/status", "/team1") == "/team1/coverage/status"
    assert qualify("coverage/status") == STATUS_TOPIC == "/coverage/status"
    assert qualify(CLOCK_TOPIC, "/team1") == "/clock"                   # absolute names stay
    assert agent_name("agent_0", "odom") == "agent_0/odom"
    assert agent_topic("agent_0", "odom") == "/agent_0/odom"
    assert agent_topic("/agent_0/", "cmd_vel", "/fleet/team1") == "/fleet/team1/agent_0/cmd_vel"
    assert diagnostic_name("/team1/controller") == "team1/controller: coverage step"


def test_topics_are_read_back_in_their_namespace() -> None:
    assert split_agent_topic("/team1/agent_0/odom", "/team1") == ("agent_0", "odom")
    assert split_agent_topic("/team2/agent_0/odom", "/team1") is None        # another team's
    assert split_agent_topic("/team1/agent_0/odom") == ("team1/agent_0", "odom")   # read from the root
    assert split_agent_topic("/team1/coverage/status", "/team1") is None
    assert topic_kind("/team1/coverage/status", "/team1") == "status"
    assert topic_kind("/coverage/status", "/team1") is None
    assert topic_kind("/team1/sim/ground_truth", "/team1") == "ground_truth"
    assert topic_kind(DIAGNOSTICS_TOPIC, "/team1") == "diagnostics"
    assert topic_kind("/team1/clock", "/team1", clock_topic="/team1/clock") == "clock"
    assert topic_kind("/clock", "/team1", clock_topic="/team1/clock") is None       # not this team's time
    assert topic_kind("/clock") == "clock"


def _lost(losses: dict[str, dict[str, int]], team: str, kinds: tuple[str, ...]) -> int:
    """Messages of the team's agent topics of these kinds that the recorder said it could not record."""
    return sum(v.get("sequence_gaps", 0) + v.get("sample_lost", 0) for t, v in losses.items()
               if t.startswith(f"/{team}/agent_") and t.rsplit("/", 1)[-1] in kinds)


def _run(team: str, out: Path) -> subprocess.Popen:
    env = graph_env(DOMAIN)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return subprocess.Popen([sys.executable, "-m", "coverage_controller.cli", "run", "paper_two_areas",
                             "--namespace", team, "--domain-id", str(DOMAIN), "--real-time-factor", "2",
                             "--out", str(out), "--quiet"], env=env, cwd=out.parent, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_two_namespaced_teams_share_a_domain_apart(tmp_path: Path) -> None:
    outs = {team: tmp_path / team for team in ("team1", "team2")}
    procs = {team: _run(team, out) for team, out in outs.items()}
    for team, proc in procs.items():
        _, err = proc.communicate(timeout=1500)
        assert proc.returncode == 0, f"{team}: {err[-3000:]}"
    for team, out in outs.items():
        metrics = json.loads((out / "metrics.json").read_text())
        summary = {k: metrics[k] for k in ("namespace", "all_sensing", "agents_per_target", "d_min_violations",
                                           "min_pairwise_distance_m", "exit_codes")}
        assert metrics["namespace"] == f"/{team}", summary
        assert metrics["all_sensing"] and metrics["agents_per_target"] == [5, 5], summary
        assert metrics["d_min_violations"] == 0 and metrics["min_pairwise_distance_m"] >= 0.64, summary
        bag = out / "bag"
        report = validate(bag)
        assert report.ok, report.summary()
        with BagReader(bag) as reader:
            topics = set(reader.topics)
            desc = reader.metadata()
        # every recorded name is the team's, but the one aggregated /diagnostics; its clock is its own
        assert topics - {DIAGNOSTICS_TOPIC} and all(t.startswith(f"/{team}/") for t in topics - {DIAGNOSTICS_TOPIC})
        assert f"/{team}/clock" in topics and f"/{team}/coverage/status" in topics
        assert {f"/{team}/agent_{i}/odom" for i in range(10)} <= topics
        assert not any(t.startswith("/agent_") for t in topics)
        assert f"parameters:/{team}/controller" in desc.metadata
        rec = read_recorded(bag)
        assert rec.namespace == f"/{team}" and rec.agents == [f"agent_{i}" for i in range(10)]
        assert rec.setup.source == "bag" and rec.steps[0].step == 1
        # /diagnostics is the domain's, each controller's status named after it; the reader takes its team's
        with BagReader(bag) as reader:
            names = {st.name for m in reader.messages(topics=[DIAGNOSTICS_TOPIC]) for st in m.message.status}
        assert diagnostic_name(f"/{team}/controller") in names, names
        assert names <= {diagnostic_name(f"/{t}/controller") for t in outs}, names
        # a step without its diagnostics is one whose message the recorder says it lost (/diagnostics is both
        # teams' topic, at 2 x real time: under load the recorder falls behind on it and counts the gaps)
        lost = json.loads(desc.metadata.get(RECORDING_LOSSES, {}).get(DIAGNOSTICS_TOPIC, "{}"))
        without = sum(not s.diagnostics for s in rec.steps)
        assert without <= lost.get("sequence_gaps", 0) + lost.get("sample_lost", 0) + 0.01 * len(rec.steps), (
            without, lost)
        # covctl check finds every input each status names in the team's topics. Not asserted exact: with two
        # lockstepped teams and the suite on 2 cores, a team's clock once reached its controller 0.15 s after the
        # poses of its time (a pose "stamped in the future", taken at its receipt time), and one step of 1086
        # re-ran 0.0107 m/s apart (the clock's delivery, not the names); alone, such bags check exactly
        chk = subprocess.run([sys.executable, "-m", "coverage_controller.cli", "check", str(bag), "--json",
                              "--quiet", "--tolerance", "0.25"], capture_output=True, text=True, timeout=900,
                             env=dict(os.environ, PYTHONPATH=str(ROOT)))
        assert chk.returncode == 0, chk.stdout + chk.stderr
        result = json.loads(chk.stdout)
        # a step whose inputs are not all in the bag, or whose commands are missing, is one the recorder said it
        # lost messages for (counted per topic in recording_losses; at 2 x with two teams on 2 cores it falls
        # behind): none beyond those
        losses = {t: json.loads(v) for t, v in desc.metadata.get(RECORDING_LOSSES, {}).items()}
        assert result["steps_checked"] > 0, result
        assert result["steps_checked"] - result["exact_inputs"] <= _lost(losses, team, ("odom", "pose", "detection")), (
            result)
        assert result["commands_missing"] <= _lost(losses, team, ("cmd_vel",)), result
        assert result["positions_differ"] + result["map_differs"] <= 0.01 * result["steps_checked"], result
