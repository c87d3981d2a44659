"""``covctl campaign --maps M``: random map scenarios (rooms, doors, scattered obstacles) from their seeds, and the
campaign's verdict on them (every agent sensing at the end, the obstacle margin, no wall collision)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
import yaml

from coverage_controller.cli import scenario_campaign
from coverage_controller.cli.main import main
from coverage_controller.core.config import scenario_from_mapping
from coverage_controller.tools.map_fuzz import WALL, judge_map_run, random_map_scenario
from coverage_controller.tools.map_scenario import scenario_walls
from coverage_controller.tools.scenario_fuzz import scenario_seed


def test_every_seed_gives_one_valid_building_with_wide_doors_agents_in_one_room_targets_in_others() -> None:
    kinds = set()
    for i in range(6):
        seed = scenario_seed(4, i)
        data, info = random_map_scenario(seed)
        assert random_map_scenario(seed) == (data, info)                 # a run replays from its seed alone
        sc = scenario_from_mapping(data)
        walls = scenario_walls(sc)                                       # starts clear, every target reachable
        assert walls is not None
        kinds.add(info["workspace"])
        d_min = sc.controller.d_min
        solid = shapely.union_all([shapely.Polygon(o) for o in data["obstacles"]])
        # every door at least 2 d_min wide, open across its width, wall on both sides of it
        assert info["door_list"] and len(info["door_list"]) == info["doors"]
        for x, y, width, vertical in info["door_list"]:
            assert width >= 2 * d_min
            along = np.array([0.0, 1.0]) if vertical else np.array([1.0, 0.0])
            c = np.array([x, y])
            inside = shapely.points(c + np.outer(np.linspace(-0.5, 0.5, 11) * (width - 0.02), along))
            assert not shapely.intersects(solid, inside).any()
            for side in (-1, 1):
                assert shapely.intersects(solid, shapely.Point(*(c + side * (width / 2 + 0.03) * along)))
        rooms = [shapely.Polygon(r).buffer(-WALL / 2) for r in info["rooms"]]
        start = rooms[info["start_room"]]
        assert shapely.contains(start, shapely.points(np.array(sc.agents.positions))).all()
        assert info["start_room"] not in info["target_rooms"]
        assert len(set(info["target_rooms"])) == len(info["target_rooms"]) == len(sc.targets)
        for room, target in zip(info["target_rooms"], sc.targets):
            assert rooms[room].contains(shapely.Polygon(target))
    assert len(kinds) >= 2                                               # buildings of several shapes


def test_judge_map_run_counts_wall_collisions_and_the_margin_on_the_scenarios_map(tmp_path) -> None:
    data, _ = random_map_scenario(scenario_seed(4, 0))
    (tmp_path / "scenario.yaml").write_text(yaml.safe_dump(data))
    world = scenario_walls(scenario_from_mapping(data)).world
    mid = np.array(data["obstacles"][0], dtype=float).mean(axis=0)       # inside a wall
    start = np.array(data["agents"]["positions"][0])
    # agent 0 stays at its start; agent 1 comes 0.12 m from a wall (within the margin, clear of its body), then
    # into it
    cand = mid + np.column_stack([np.linspace(-2, 2, 801), np.zeros(801)])
    clear = world.clearance_at(cand)
    near = cand[np.flatnonzero((clear > 0.115) & (clear < 0.125))[0]]
    pos = np.array([[start, near], [start, mid]])
    np.savez(tmp_path / "run.npz", positions=pos)
    got = judge_map_run(tmp_path, tmp_path / "scenario.yaml")
    assert got["wall_clearance_violations"] == 2 and got["wall_collisions"] == 1
    assert got["min_wall_clearance_m"] == 0.0
    assert judge_map_run(tmp_path / "absent", tmp_path / "scenario.yaml")["wall_collisions"] is None


def test_a_map_run_not_all_sensing_is_a_failure_and_its_replay_names_the_map_seed() -> None:
    r = scenario_campaign._harness_failure(7, None, RuntimeError("no valid map scenario"), scenario_campaign.MAP)
    assert r["replay"] == "./covctl campaign --map-seed 7"
    assert scenario_campaign.replay_command(7, None) == "./covctl campaign --scenario-seed 7"


@pytest.mark.slow
def test_a_campaign_of_two_random_maps(tmp_path, capsys) -> None:
    """Two map runs of the whole length through simulate, validate and check: every agent ends sensing a target,
    d_min holds, no agent comes nearer a wall than the margin, none touches one."""
    out = tmp_path / "camp"
    assert main(["campaign", "--maps", "2", "--seed", "25", "--jobs", "2", "--out", str(out), "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    runs, totals = lines[:-1], lines[-1]
    assert [(r["seed"], r["kind"]) for r in runs] == [(scenario_seed(25, i), "map") for i in range(2)]
    for r in runs:
        assert r["failed"] == [] and r["sensing_at_end"] == r["agents"] and r["d_min_violations"] == 0
        assert r["wall_collisions"] == 0 and r["wall_clearance_violations"] == 0
        assert r["min_wall_clearance_m"] >= 0.15 - 1e-6 and r["bag_valid"]
    assert totals["map_runs"] == 2 and totals["failed_seeds"] == [] and totals["wall_collisions"] == 0
