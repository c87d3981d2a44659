"""Scenario and controller settings: defaults, validation naming the key."""

import copy

import pytest

from coverage_controller.core.config import ControllerConfig, scenario_from_mapping
from coverage_controller.core.errors import ConfigError, ScenarioError

BASE = {
    "name": "t",
    "workspace": [[0, 0], [10, 0], [10, 10], [0, 10]],
    "targets": [[[1, 1], [2, 1], [2, 2], [1, 2]]],
    "agents": {"positions": [[5, 5], [6, 5]], "sensor_radius": 1.0, "max_speed": 0.5},
    "controller": {"d_min": 0.5},
}


def with_(path, value):
    data = copy.deepcopy(BASE)
    node = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node.setdefault(k, {})
    node[keys[-1]] = value
    return data


def test_minimal_scenario_takes_the_defaults():
    sc = scenario_from_mapping(BASE)
    assert sc.controller.d_min == 0.5
    assert sc.controller.rate_hz == 20.0 and sc.controller.gamma == 5.0 and sc.simulation.dt == 0.05
    assert sc.agents.names == ("agent_0", "agent_1")


@pytest.mark.parametrize("path,value,key", [
    ("controller.gamma", 50.0, "controller.gamma"),
    ("controller.d_min", -1, "controller.d_min"),
    ("controller.d_min", "x", "controller.d_min"),
    ("controller.rate_hz", 0, "controller.rate_hz"),
    ("controller.density.sigma", [1.0], "controller.density.sigma"),
    ("controller.density.phi0", 0.0, "controller.density.phi0"),
    ("controller.contoller", 1, "controller.contoller"),
    ("controller.cbf.speed_sides", 2, "controller.cbf.speed_sides"),
    ("workspace", [[0, 0], [10, 10], [10, 0], [0, 10]], "workspace"),           # self-intersecting
    ("controller.cbf.workspace_barrier", "bogus", "controller.cbf.workspace_barrier"),
    ("controller.goal_clearance", -0.1, "controller.goal_clearance"),
    ("workspace", [[0, 0], [1, 1]], "workspace"),
    ("targets", [[[0, 0], [1, 1], [1, 0], [0, 1]]], "targets[0]"),
    ("agents.positions", [[5, 5], [5.1, 5]], "agents.positions"),
    ("agents.positions", [[50, 5]], "agents.positions"),
    ("agents.max_speed", float("nan"), "agents.max_speed"),
    ("simulation.dt", 0.03, "simulation.dt"),
    ("simulation.duration", -3, "simulation.duration"),
    ("bogus", 1, "bogus"),
])
def test_bad_values_name_the_key(path, value, key):
    with pytest.raises(ScenarioError) as exc:
        scenario_from_mapping(with_(path, value))
    assert exc.value.key == key
    assert "\n" not in str(exc.value)


def test_missing_required_key():
    data = copy.deepcopy(BASE)
    del data["agents"]
    with pytest.raises(ScenarioError, match="agents: is required"):
        scenario_from_mapping(data)


def test_gamma_dt_product_enforced_on_the_dataclass_too():
    with pytest.raises(ConfigError, match="gamma"):
        ControllerConfig(workspace=((0, 0), (1, 0), (1, 1)), n_agents=1, gamma=40.0, rate_hz=20.0)


def test_a_non_convex_workspace_is_accepted_and_kept_by_the_segment_barrier():
    data = with_("workspace", [[0, 0], [10, 0], [5, 5], [10, 10], [0, 10]])
    data["agents"]["positions"] = [[2, 5], [3, 5]]
    assert scenario_from_mapping(data).controller.cbf.workspace_barrier == "auto"
    data["controller"]["cbf"] = {"workspace_barrier": "edges"}
    with pytest.raises(ScenarioError, match="convex"):
        scenario_from_mapping(data)


def test_clockwise_workspace_is_normalised():
    sc = scenario_from_mapping(with_("workspace", [[0, 10], [10, 10], [10, 0], [0, 0]]))
    assert sc.workspace[0] == (0.0, 0.0) or sc.workspace == tuple(reversed(sc.workspace))
