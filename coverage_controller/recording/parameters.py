"""The controller's settings as a recording states them: its node's parameters, rebuilt as the node builds them.

A bag holds the ``/controller`` node's parameters (a live run's recorder
fetches them; a headless run writes the values that compute what it
computed).  :func:`controller_parameters` turns them back into the
:class:`ControllerSetup` a re-run needs: the core's configuration, the robot
model and the stamp policy.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from ..core.config import ControllerConfig, ScenarioConfig
from ..core.dynamics import Dynamics
from ..core.errors import ConfigError
from ..core.health import PeerChecks, follow_envelope
from ..core.robot_model import HOLONOMIC, RobotModel
from ..core.world_map import MapSettings
from ..interface.map_source import MAP_PARAMETERS, map_defaults, map_settings_of
from ..interface.params import (
    CONTROLLER_TABLE,
    DYNAMICS_PARAMETERS,
    config_from_values,
    controller_values,
    dynamics_from_values,
)
from ..interface.tf import TfNaming

__all__ = ["ControllerSetup", "PEER_CHECK_NAMES", "controller_parameters", "headless_controller_parameters",
           "json_values"]

#: the controller node's parameters that are :class:`PeerChecks` fields (same names)
PEER_CHECK_NAMES = tuple(f.name for f in fields(PeerChecks))


def json_values(values: Mapping[str, Any]) -> dict[str, str]:
    """Parameter values as the JSON strings a bag's ``parameters:/<node>`` record holds."""
    def plain(v: Any) -> Any:
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, np.generic):
            return v.item()
        return v
    return {str(k): json.dumps(plain(v)) for k, v in values.items()}


def headless_controller_parameters(scenario: ScenarioConfig) -> dict[str, Any]:
    """The ``/controller`` node parameters that compute exactly what a headless run computes.

    The scenario's robot model and declared dynamics, plain Twist commands,
    poses from odometry in ``world``, the peer checks' defaults (the single
    integrator's follow check), and the scenario's controller settings as
    the headless runner uses them (no wall-clock time limit on the QP: a
    headless run is deterministic).
    """
    ctl = replace(scenario.controller, cbf=replace(scenario.controller.cbf, time_limit_fraction=0.0))
    robot = scenario.robot
    dynamics = scenario.declared_dynamics
    checks = PeerChecks()
    return {"scenario": scenario.name, "agents": list(scenario.agents.names), "world_frame": "world",
            "cmd_vel_stamped": False, "robot_model": robot.kind, "lookahead": robot.lookahead,
            "max_angular_speed": robot.max_angular_speed, "max_reverse_speed": robot.max_reverse_speed,
            "goal_deadband": robot.goal_deadband, "pose_source": "odom", "use_sim_time": True,
            "actuation_delay": 0.0, "future_stamp_tolerance": 0.1,
            **{k: getattr(checks, k) for k in PEER_CHECK_NAMES},
            "follow_assumed_accel": checks.assumed_accel, "follow_assumed_latency": checks.assumed_latency,
            **{spec.name: getattr(dynamics, spec.name) for spec in DYNAMICS_PARAMETERS}, **controller_values(ctl),
            "map": scenario.map_file, **map_defaults(scenario)}


@dataclass(frozen=True)
class ControllerSetup:
    """What a re-run of the controller on recorded inputs needs to know of the live node.

    Attributes
    ----------
    config : ControllerConfig
        The core's configuration (parameter overrides and the robot model's
        ``d_min`` inflation applied, as the node does), with no wall-clock
        time limit on the QP: a re-run is a computation, not a real-time loop.
    robot : RobotModel
    world_frame : str
    pose_source : {"odom", "pose"}
    cmd_vel_stamped : bool
    use_sim_time : bool
    future_stamp_tolerance : float
        A pose stamped further ahead of the controller's clock is taken at its receipt.
    actuation_delay : float
        The node's ``actuation_delay``: >= 0 a fixed value, < 0 measured (the
        control period plus the longest of its recent step times).
    source : str
        Where the parameters came from (``bag`` or ``scenario defaults``).
    checks : PeerChecks
        The node's peer checks (its defaults for a bag of a controller without them).
    tf_naming : TfNaming or None
        ``pose_source: tf``: the TF convention and frames the node looked its poses up with.
    dynamics : Dynamics
        The robots' declared dynamics (the braking margin, the rate limit, the follow check's window).
    map_settings : MapSettings
        How the node read a map and built its walls (its ``map_*`` parameters; the scenario's without them).
    """

    config: ControllerConfig
    robot: RobotModel
    world_frame: str
    pose_source: str
    cmd_vel_stamped: bool
    use_sim_time: bool
    future_stamp_tolerance: float
    actuation_delay: float
    source: str
    checks: PeerChecks = PeerChecks()
    tf_naming: TfNaming | None = None
    dynamics: Dynamics = Dynamics()
    map_settings: MapSettings = MapSettings()


def controller_parameters(scenario: ScenarioConfig, values: Mapping[str, Any] | None, *, n_agents: int
                          ) -> ControllerSetup:
    """Build the controller's setup from its recorded parameters, as the node builds it.

    Parameters
    ----------
    scenario : ScenarioConfig
        The scenario inside the bag (its controller settings are the defaults).
    values : mapping or None
        The ``/controller`` node's parameters (decoded); None: the defaults.
    n_agents : int

    Raises
    ------
    ConfigError
        A recorded value is not valid for the core (one line).
    """
    v = dict(values or {})
    # a controller older than the setting had none of it (no reverse row, no deadband, no dynamics, the
    # single integrator's follow check): so an absent value is that, not today's default
    robot = RobotModel(kind=str(v.get("robot_model", HOLONOMIC)), lookahead=float(v.get("lookahead", 0.1)),
                       max_angular_speed=float(v.get("max_angular_speed", 2.0)),
                       max_reverse_speed=float(v.get("max_reverse_speed", math.inf)),
                       goal_deadband=float(v.get("goal_deadband", 0.0)))
    dynamics = (dynamics_from_values(v) if all(spec.name in v for spec in DYNAMICS_PARAMETERS) else Dynamics())
    checks = PeerChecks(**{k: float(v[k]) for k in PEER_CHECK_NAMES if k in v})
    if "follow_assumed_accel" in v and "follow_assumed_latency" in v:
        accel, latency = follow_envelope(float(v["follow_assumed_accel"]), float(v["follow_assumed_latency"]))
        checks = replace(checks, assumed_accel=accel, assumed_latency=latency)
    names = {s.name for s in CONTROLLER_TABLE}
    base = replace(scenario.controller, n_agents=n_agents)
    config = config_from_values({k: val for k, val in v.items() if k in names}, base=base,
                                d_min_inflation=robot.d_min_inflation)
    config = replace(config, cbf=replace(config.cbf, time_limit_fraction=0.0))
    naming = None
    if str(v.get("pose_source", "odom")) == "tf":
        try:
            naming = TfNaming(convention=str(v.get("tf_convention", "namespaced")),
                              global_frame=str(v.get("global_frame", "map")),
                              odom_frame=str(v.get("odom_frame", "odom")),
                              base_frame=str(v.get("robot_base_frame", "base_link")))
        except ValueError as exc:
            raise ConfigError("tf_convention", str(exc)) from None
    maps = scenario.map_settings
    if all(spec.name in v for spec in MAP_PARAMETERS[1:]):
        maps = map_settings_of(v, maps)
    return ControllerSetup(config=config, robot=robot, world_frame=str(v.get("world_frame", "world")),
                           pose_source=str(v.get("pose_source", "odom")),
                           cmd_vel_stamped=bool(v.get("cmd_vel_stamped", False)),
                           use_sim_time=bool(v.get("use_sim_time", True)),
                           future_stamp_tolerance=float(v.get("future_stamp_tolerance", 0.1)),
                           actuation_delay=float(v.get("actuation_delay", 0.0 if not values else -1.0)),
                           source="bag" if values else "scenario defaults",
                           checks=checks, tf_naming=naming, dynamics=dynamics, map_settings=maps)
