"""The simulator's plants by name (sim_agents/plants.py): the kinematic World by default, MuJoCo when asked."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from coverage_controller.core.errors import ConfigError
from sim_agents.plants import MUJOCO_REQUIREMENT, bodies_of, make_world, mujoco_missing
from sim_agents.world import World

KW = dict(targets=[[[0, 0], [1, 0], [1, 1]]], positions=np.zeros((1, 2)), sensor_radius=1.0, max_speed=0.5)


def test_the_kinematic_plant_is_world_itself() -> None:
    assert type(make_world("kinematic", **KW, bodies={"mass": -1.0})) is World   # bodies are MuJoCo's only


def test_an_unknown_plant_is_refused() -> None:
    with pytest.raises(ConfigError, match="plant: must be one of kinematic, mujoco, got 'bullet'"):
        make_world("bullet", **KW)


def test_without_mujoco_the_mujoco_plant_is_refused_with_the_reason(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "mujoco", None)        # `import mujoco` raises ImportError
    why = mujoco_missing()
    assert why is not None and MUJOCO_REQUIREMENT in why and "\n" not in why
    with pytest.raises(ConfigError) as info:
        make_world("mujoco", **KW)
    assert str(info.value) == f"plant: {why}"
    assert type(make_world("kinematic", **KW)) is World


def test_body_parameters_are_the_mujoco_prefixed_values() -> None:
    assert bodies_of({"mujoco.mass": 3, "mujoco.max_accel": 0.5, "rate_hz": 20.0, "plant": "mujoco"}) == {
        "mass": 3.0, "max_accel": 0.5}
