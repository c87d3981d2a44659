"""Safety parameters are guarded at run time: a loosening is refused with its reason, a tightening applies.

The rules (:class:`~coverage_controller.interface.params.Guard`) are checked as data, then on live
nodes: through ``set_parameters`` / ``set_parameters_atomically`` (what the parameter services call) and
through the services themselves from another node, as ``ros2 param set`` and ``SetParametersAtomically``
reach them.  Each test has its own rclpy context and domain; waits are bounded loops on conditions.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from ros_support import controller, next_domain, spin_until

from coverage_controller.interface.params import CONTROLLER_TABLE, Guard, hold_problem, loosening
from coverage_controller.nodes import controller_node
from coverage_controller.nodes.controller_node import ControllerNode, parameter_specs
from sim_agents import sim_node
from sim_agents.sim_node import SimAgentsNode

ROOT = Path(__file__).resolve().parents[1]


def make_controller(context: Context, **overrides) -> ControllerNode:
    return controller(context, **overrides)


# --------------------------------------------------------------------------- the rules as data


@pytest.mark.parametrize("name, old, new, looser", [
    ("d_min", 0.64, 0.1, True), ("d_min", 0.64, 0.8, False), ("gamma", 5.0, 1000.0, True), ("gamma", 5.0, 2.0, False),
    ("stale_timeout", 0.5, 5.0, True), ("stale_timeout", 0.5, 0.3, False),
    ("dropout_timeout", 2.0, 0.6, True), ("dropout_timeout", 2.0, 4.0, False),
    ("cbf.margin", 1e-3, 0.0, True), ("cbf.max_violation", 1e-5, 1e-2, True),
    ("cbf.boundary", True, False, True), ("cbf.boundary", False, True, False),
    ("cbf.sharing", "split", "joint", True), ("cbf.sharing", "joint", "split", False),
    ("cbf.fallback", "all", "agents", True), ("cbf.fallback", "agents", "all", False),
    ("cbf.clip_widening", False, True, True), ("cbf.clip_widening", True, False, False),
    ("max_angular_speed", 2.0, 6.0, True), ("future_stamp_tolerance", 0.1, 5.0, True),
    ("gain", 1.0, 50.0, False), ("rate_hz", 20.0, 1000.0, False), ("density.phi0", 0.1, 0.5, False),
])
def test_which_changes_loosen(name: str, old, new, looser: bool) -> None:
    specs = parameter_specs()
    reason = loosening({name: old}, {name: new}, specs)
    assert bool(reason) == looser, reason
    if looser:
        assert reason.startswith(f"{name}: refused at run time") and "\n" not in reason
    assert loosening({name: old}, {name: old}, specs) == ""          # the same value never loosens


def test_unknown_value_of_an_ordered_guard_counts_as_looser() -> None:
    assert Guard("order", "x", ("a", "b")).loosens("a", "c")


def test_guards_are_on_the_safety_settings_and_described() -> None:
    guarded = {s.name for s in parameter_specs().values() if s.guard is not None}
    assert {"d_min", "gamma", "stale_timeout", "dropout_timeout", "max_angular_speed", "future_stamp_tolerance",
            "actuation_delay", "cbf.margin", "cbf.boundary", "cbf.sharing", "cbf.fallback"} <= guarded
    assert not guarded & {s.name for s in parameter_specs().values() if s.read_only}
    table = {s.name: s for s in CONTROLLER_TABLE}
    assert table["d_min"].descriptor().additional_constraints == "guarded: at run time it may only increase"
    assert sim_node.parameter_specs()["cmd_timeout"].guard is not None


def test_docs_list_every_read_only_and_guarded_parameter() -> None:
    """docs/ros.md names each read-only and each guarded parameter of the nodes, so the list cannot drift."""
    text = (ROOT / "docs" / "ros.md").read_text(encoding="utf-8")
    named = set(re.findall(r"`([a-z_]+(?:\.[a-z_]+)?)`", text))
    for module in (controller_node, sim_node):
        for spec in module.parameter_specs().values():
            if spec.read_only or spec.guard is not None:
                assert spec.name in named, f"docs/ros.md does not name {module.__name__}'s {spec.name}"


def test_gamma_is_checked_against_the_command_hold() -> None:
    assert hold_problem(5.0, 0.05, 0.05) == ""
    # SetParametersAtomically rate_hz=1000, gamma=1000: 1000 x 0.001 s fits the new period, not the robots' hold
    assert hold_problem(1000.0, 0.001, 0.05).startswith("gamma: gamma x command hold must be <= 1")
    assert hold_problem(20.0, 0.001, 0.05) == ""
    # a slower rate is checked on its own, longer period
    assert hold_problem(10.0, 0.1, 0.05) == ""
    assert hold_problem(11.0, 0.1, 0.05) != ""


# --------------------------------------------------------------------------- on the node


def test_loosening_is_refused_and_tightening_reaches_the_core(ctx) -> None:
    node = make_controller(ctx)
    try:
        cfg = node.core.config
        (r,) = node.set_parameters([Parameter("d_min", value=0.1)])
        assert not r.successful and r.reason.startswith("d_min: refused at run time: 0.64 -> 0.1 loosens")
        assert node.get_parameter("d_min").value == 0.64 and node.core.config is cfg
        for name, value in (("gamma", 6.0), ("stale_timeout", 2.0), ("dropout_timeout", 1.0),
                            ("cbf.boundary", False), ("cbf.sharing", "joint"), ("cbf.margin", 0.0),
                            ("max_angular_speed", 4.0), ("future_stamp_tolerance", 1.0)):
            (r,) = node.set_parameters([Parameter(name, value=value)])
            assert not r.successful and r.reason.startswith(f"{name}: refused at run time"), (name, r.reason)
        assert node.core.config is cfg
        (r,) = node.set_parameters([Parameter("d_min", value=0.8)])
        assert r.successful and node.core.config.d_min == 0.8 and node.core.cbf.d_min == 0.8
        (r,) = node.set_parameters([Parameter("gamma", value=2.0)])
        assert r.successful and node.core.config.gamma == 2.0
        (r,) = node.set_parameters([Parameter("d_min", value=0.64)])     # back down: a loosening again
        assert not r.successful and node.core.config.d_min == 0.8
    finally:
        node.destroy_node()


def test_a_tightening_no_team_can_follow_is_refused_and_a_change_logged_with_its_values(ctx, capfd) -> None:
    node = make_controller(ctx)
    try:
        cfg = node.core.config
        for name, value, words in (("d_min", 1e9, "the team could not move"), ("gain", 1e6, "no robot follows"),
                                   ("stale_timeout", 0.01, "stale between two of its poses")):
            (r,) = node.set_parameters([Parameter(name, value=value)])
            assert not r.successful and r.reason.startswith(f"{name}: ") and words in r.reason, r.reason
        assert node.core.config is cfg and node.get_parameter("d_min").value == 0.64
        (r,) = node.set_parameters([Parameter("d_min", value=0.7)])
        assert r.successful and node.core.config.d_min == 0.7
        err = capfd.readouterr().err
        assert "parameters changed: d_min 0.64 -> 0.7 (by a caller rclpy does not name" in err
    finally:
        node.destroy_node()


def test_atomic_set_is_checked_against_the_command_hold(ctx) -> None:
    node = make_controller(ctx)
    try:
        r = node.set_parameters_atomically([Parameter("rate_hz", value=1000.0), Parameter("gamma", value=1000.0)])
        assert not r.successful and r.reason.startswith("gamma: gamma x command hold must be <= 1")
        # a faster rate with gamma tightened: 3 x the robots' 0.05 s hold fits
        r = node.set_parameters_atomically([Parameter("rate_hz", value=1000.0), Parameter("gamma", value=3.0)])
        assert r.successful and node.core.config.rate_hz == 1000.0
        assert node.core.config.gamma == 3.0
    finally:
        node.destroy_node()


def test_the_hold_check_stands_even_when_loosening_is_allowed(ctx) -> None:
    node = make_controller(ctx, allow_loosening=True, rate_hz=10.0)
    try:
        assert node.command_hold == pytest.approx(0.1)
        # gamma 5 -> 20 loosens (allowed here), and 20 x 0.01 s fits the new rate, but not the robots' 0.1 s
        r = node.set_parameters_atomically([Parameter("rate_hz", value=100.0), Parameter("gamma", value=20.0)])
        assert not r.successful and "command hold" in r.reason
    finally:
        node.destroy_node()


def test_allow_loosening_takes_a_loosening_and_says_so(ctx, capfd) -> None:
    node = make_controller(ctx, allow_loosening=True)
    try:
        (r,) = node.set_parameters([Parameter("d_min", value=0.3)])
        assert r.successful and node.core.config.d_min == 0.3
        assert "allow_loosening is true, so this change was taken: d_min" in capfd.readouterr().err
        (r,) = node.set_parameters([Parameter("allow_loosening", value=False)])
        assert not r.successful and "read-only" in r.reason
    finally:
        node.destroy_node()


def test_non_atomic_set_takes_each_change_on_its_own(ctx) -> None:
    """``ros2 param load`` sets one parameter after the other: the loosening ones fail, the rest apply."""
    node = make_controller(ctx)
    try:
        results = node.set_parameters([Parameter("d_min", value=0.1), Parameter("gain", value=2.0),
                                       Parameter("cbf.fallback", value="all")])
        assert [r.successful for r in results] == [False, True, True]
        assert node.core.config.gain == 2.0 and node.core.config.cbf.fallback == "all"
        (r,) = node.set_parameters([Parameter("cbf.fallback", value="agents")])
        assert not r.successful
    finally:
        node.destroy_node()


def test_actuation_delay_compares_the_delay_in_effect(ctx) -> None:
    node = make_controller(ctx)
    try:
        (r,) = node.set_parameters([Parameter("actuation_delay", value=0.0)])   # automatic (>= one period) -> 0
        assert not r.successful and r.reason.startswith("actuation_delay: refused at run time")
        (r,) = node.set_parameters([Parameter("actuation_delay", value=0.5)])
        assert r.successful and node.actuation_delay == 0.5
        (r,) = node.set_parameters([Parameter("actuation_delay", value=-1.0)])  # back to automatic: 0.05 s < 0.5
        assert not r.successful
    finally:
        node.destroy_node()


def test_use_sim_time_cannot_change_while_running(ctx) -> None:
    node = make_controller(ctx)
    try:
        (r,) = node.set_parameters([Parameter("use_sim_time", value=True)])
        assert not r.successful and r.reason.startswith("use_sim_time: read-only once the controller runs")
        assert node.set_parameters([Parameter("use_sim_time", value=False)])[0].successful   # the same value
    finally:
        node.destroy_node()


def test_the_parameter_services_refuse_with_the_reason(ctx) -> None:
    """From another node, as ``ros2 param set`` and a SetParametersAtomically client reach the controller."""
    node = make_controller(ctx)
    peer = Node("param_peer", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(peer)
    try:
        client = AsyncParameterClient(peer, node.get_fully_qualified_name())
        assert spin_until([ex], lambda: client.services_are_ready())
        future = client.set_parameters([Parameter("d_min", value=0.1)])
        assert spin_until([ex], future.done)
        (result,) = future.result().results
        assert not result.successful and result.reason.startswith("d_min: refused at run time")
        atomic = peer.create_client(SetParametersAtomically, f"{node.get_fully_qualified_name()}"
                                                             "/set_parameters_atomically")
        request = SetParametersAtomically.Request(parameters=[
            Parameter("rate_hz", value=1000.0).to_parameter_msg(), Parameter("gamma", value=1000.0).to_parameter_msg()])
        assert isinstance(request.parameters[0], ParameterMsg)
        future = atomic.call_async(request)
        assert spin_until([ex], future.done)
        assert not future.result().result.successful
        assert node.core.config.rate_hz == 20.0 and node.core.config.gamma == 5.0 and node.core.config.d_min == 0.64
    finally:
        ex.shutdown()
        peer.destroy_node()
        node.destroy_node()


def test_sim_refuses_a_longer_command_timeout(ctx) -> None:
    node = SimAgentsNode(context=ctx, parameter_overrides=[Parameter("scenario", value="paper_two_areas")])
    try:
        (r,) = node.set_parameters([Parameter("cmd_timeout", value=5.0)])
        assert not r.successful and r.reason.startswith("cmd_timeout: refused at run time")
        (r,) = node.set_parameters([Parameter("cmd_timeout", value=0.2)])
        assert r.successful and node.cmd_timeout == 0.2
    finally:
        node.destroy_node()


def test_setting_the_current_values_again_rebuilds_nothing(ctx) -> None:
    """``ros2 param load`` of a dump sets every parameter to its value: the core is not rebuilt for that."""
    node = make_controller(ctx)
    try:
        cfg, cbf = node.core.config, node.core.cbf
        names = [s.name for s in CONTROLLER_TABLE if not s.read_only]
        results = node.set_parameters([Parameter(n, value=node.get_parameter(n).value) for n in names])
        assert all(r.successful for r in results)
        assert node.core.config is cfg and node.core.cbf is cbf
    finally:
        node.destroy_node()


@pytest.mark.parametrize("module", ["coverage_controller.nodes.controller_node", "sim_agents.sim_node"])
def test_an_empty_agents_list_on_the_command_line_is_a_one_line_error(module: str) -> None:
    """``-p agents:=[]`` reaches the node without a value (rcl cannot type an empty list): refused, not a crash."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), ROS_DOMAIN_ID=str(next_domain()))
    proc = subprocess.run([sys.executable, "-m", module, "--ros-args", "-p", "agents:=[]"], capture_output=True,
                          text=True, timeout=120, env=env)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert ": error: agents: must be" in lines[0], lines[0]
