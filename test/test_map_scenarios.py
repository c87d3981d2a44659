"""The built-in scenarios with walls, headless, end to end (issue 25's table).

In every one: every agent ends sensing a target, no pair comes below d_min, no robot comes nearer a wall
than ``map.obstacle_margin`` and none touches one.  Bad maps and impossible scenarios are refused in one
line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from coverage_controller.core.errors import ScenarioError
from coverage_controller.scenarios import load_scenario, scenario_text
from coverage_controller.tools.headless import run_headless
from coverage_controller.tools.map_scenario import scenario_walls

MAP_SCENARIOS = ["office_rooms", "warehouse_aisles", "maze_corridors", "lab_map"]


@pytest.mark.slow
@pytest.mark.parametrize("name", MAP_SCENARIOS)
def test_map_scenario_every_agent_senses_and_nothing_touches(name: str) -> None:
    sc = load_scenario(name)
    run = run_headless(sc)
    assert run.sensing[-1].all(), (name, run.sensing[-1])
    assert float(np.min(run.min_distance)) >= sc.controller.d_min
    assert run.extra["wall_collisions"] == 0
    assert run.extra["min_wall_clearance"] >= sc.map_settings.obstacle_margin - 1e-6
    assert run.extra["step_errors"] == 0 and run.extra["non_finite_commands"] == 0


def test_the_shipped_map_file_loads_as_map_server_reads_it() -> None:
    sc = load_scenario("lab_map")
    walls = scenario_walls(sc)
    assert walls is not None
    w = walls.world
    assert w.resolution == 0.05 and w.origin.tolist() == [-1.0, -0.5]
    assert (w.occupancy == -1).sum() == 70 and not w.free[w.occupancy == -1].any()


def _scenario(tmp_path: Path, **change: object) -> Path:
    data = yaml.safe_load(scenario_text("office_rooms")[0])
    data.update(change)
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_a_start_inside_a_wall_and_an_unreachable_target_are_refused(tmp_path: Path) -> None:
    data_pos = [[4.0, 1.0], [1.6, 0.8]]
    sc = load_scenario(_scenario(tmp_path, agents={"positions": data_pos}))
    with pytest.raises(ScenarioError, match="agent 0 starts inside a wall"):
        scenario_walls(sc)
    # a wall across the corridor: the rooms right of it cannot be reached from the agents' room
    across = [[5.0, 3.2], [5.2, 3.2], [5.2, 4.8], [5.0, 4.8]]
    walls = [[list(p) for p in o] for o in load_scenario("office_rooms").obstacles] + [across]
    sc = load_scenario(_scenario(tmp_path, obstacles=walls))
    with pytest.raises(ScenarioError, match=r"targets\[0\]: no agent can reach"):
        scenario_walls(sc)


def test_a_bad_map_file_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text("image: absent.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                                     "occupied_thresh: 0.65\nfree_thresh: 0.25\n")
    sc = load_scenario(_scenario(tmp_path, obstacles=[], map={"file": str(tmp_path / "m.yaml")}))
    with pytest.raises(ScenarioError) as e:
        scenario_walls(sc)
    assert "no such file" in str(e.value) and "\n" not in str(e.value)
