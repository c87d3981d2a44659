"""``covctl bench --map-case``: the cases parse; with incremental partitions the step gives the baseline's commands."""

from __future__ import annotations

import argparse

import pytest

from coverage_controller.cli.bench import _map_case
from coverage_controller.tools.bench_maps import bench_map_case


def test_map_case_takes_a_layout() -> None:
    assert _map_case("15,40000") == (15, 40000, "warehouse")
    assert _map_case("15,40000,office") == (15, 40000, "office")
    for bad in ("15,40000,castle", "15", "0,40000,office"):
        with pytest.raises(argparse.ArgumentTypeError):
            _map_case(bad)


@pytest.mark.parametrize("layout", ["office", "warehouse"])
def test_incremental_step_gives_the_full_runs_commands_bit_for_bit(layout: str) -> None:
    r = bench_map_case(12, 40000, steps=40, layout=layout)
    assert r["identical"] is True
    assert r["agents"] == 12 and r["cells"] == 40000
    assert r["step_ms_median"] > 0 and r["baseline_step_ms_median"] > 0
