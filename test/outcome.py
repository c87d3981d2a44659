"""Why an agent is short of sensing at a run's end: one the allocation holds, or one a fault lost.

A fault mid-allocation, or a wall-clock timeline a busy machine moves, can end a run with agents not yet
sensing that the controller still has in hand: sent exploring (the exploration bucket keeps seats while
the unexplored area earns them, ``explore_weight``) or seated on a target and on their way to it. Those are
the allocation at work. An agent the controller's last step has stale, missing, uncontrolled or
inconsistent (they too carry assignment -1: they are out of the allocation), or one seated that is not
getting closer to a target, is one a fault lost. docs/multihost.md, "A fault mid-allocation".
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import shapely

from coverage_controller.bag.reader import BagReader
from coverage_controller.core.geometry import sensing
from coverage_controller.interface.frames import stamp_to_seconds

#: a seated agent not sensing is on its way if it came at least this much closer to a target (m) ...
APPROACH_M = 0.5
#: ... over the run's last this many seconds
APPROACH_WINDOW_S = 5.0


def statuses(bag: Path) -> list[Any]:
    """Every /coverage/status the bag holds, in order."""
    with BagReader(bag) as reader:
        return [m.message for m in reader.messages(topics=["/coverage/status"])]


def explorers_before(bag: Path, t: float) -> int:
    """Agents the last status stamped before ``t`` sent exploring (assignment -1 and in hand)."""
    last = None
    for s in statuses(bag):
        if stamp_to_seconds(s.header.stamp) >= t:
            break
        last = s
    assert last is not None, f"no /coverage/status before t = {t:g} s"
    return len(_exploring(last))


def _out_of_hand(status: Any) -> dict[str, str]:
    out = {}
    for kind in ("stale", "missing", "uncontrolled", "inconsistent"):
        out.update(dict.fromkeys(getattr(status, f"{kind}_agents"), kind))
    return out


def _exploring(status: Any) -> list[str]:
    gone = _out_of_hand(status)
    return [a for a, seat in zip(status.agents, status.assignment) if seat < 0 and a not in gone]


def short_of_sensing(bag: Path, *, agents: list[str], t: np.ndarray, positions: np.ndarray,
                     targets: list[Any], sensor_radius: float) -> dict[str, str]:
    """Each agent the ground truth has not sensing at the end, with why the controller still holds it.

    Parameters
    ----------
    bag : Path
        The run's bag (its last /coverage/status is the controller's last word).
    agents : list of str
        The names of ``positions``' columns.
    t : (T,) float
    positions : (T, N, 2) float
        Ground truth.
    targets : list of (M, 2) array-like
    sensor_radius : float

    Raises
    ------
    AssertionError
        Naming an agent not sensing that the last status has out of the allocation, or that holds a seat
        but did not come :data:`APPROACH_M` closer to a target over the last :data:`APPROACH_WINDOW_S`.
    """
    truth = shapely.union_all([shapely.Polygon(tg) for tg in targets])
    now = sensing(positions[-1], sensor_radius, truth)
    last = statuses(bag)[-1]
    gone = _out_of_hand(last)
    before = positions[int(np.searchsorted(t, t[-1] - APPROACH_WINDOW_S))]
    why = {}
    for i in np.flatnonzero(~now):
        agent = agents[i]
        assert agent not in gone, f"{agent} is not sensing and the controller's last step had it {gone[agent]}"
        seat = int(last.assignment[list(last.agents).index(agent)])
        if seat < 0:
            why[agent] = "exploring"
            continue
        d_now, d_before = (float(shapely.distance(shapely.Point(*p), truth)) for p in (positions[-1, i], before[i]))
        assert d_before - d_now >= APPROACH_M, (
            f"{agent} holds a seat on cluster {seat} but is not sensing and came {d_before - d_now:.2f} m closer "
            f"to a target in the last {APPROACH_WINDOW_S:g} s ({d_now:.2f} m away)")
        why[agent] = f"on its way to cluster {seat} ({d_now:.2f} m from a target)"
    return why
