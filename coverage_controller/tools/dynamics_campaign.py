"""Robots with inertia (``covctl campaign --dynamics N``): random scenarios crossed with random dynamics, headless.

Each run draws a scenario from its seed (:func:`~.scenario_fuzz.random_scenario`) and, from the same
seed, the bases' dynamics: acceleration (= deceleration) 0.3 to 3 m/s^2, latency 0 to 150 ms, speed
factor 0.5 to 1.0, holonomic or unicycle, declared to the controller or not (then the peer checks
allow the response a live node assumes on the wall clock: :data:`UNDECLARED_CHECKS`).  The simulator's
plant integrates them (:class:`~coverage_controller.core.dynamics.Plant`); the controller runs the
same :class:`~coverage_controller.core.loop.ControlLoop` as live.

A run reports, on the simulator's ground truth: ``d_min`` violations (must be 0), the agent-steps held
by the peer checks (``uncontrolled``, ``inconsistent``) and by the QP (``qp_held``), the agents not
sensing at the end with their goal kind and whether they were held; and, for unicycles, the share of
moving commands that reverse (and that reverse while turning fast) and the sign flips of the turn
command per minute of agents at rest at their goal.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from typing import Any, TextIO

import numpy as np

from ..core.config import scenario_from_mapping
from ..core.controller import MODES
from .headless import UNDECLARED_CHECKS, StepRecord, run_headless
from .scenario_fuzz import random_scenario, scenario_seed

__all__ = ["UNDECLARED_CHECKS", "UnicycleStats", "draw_dynamics", "run_dynamics_campaign", "run_one"]

#: the unicycle settings of the campaign's robots (the controller node's defaults for a unicycle)
UNICYCLE = {"model": "unicycle", "lookahead": 0.1, "max_angular_speed": 2.0, "max_reverse_speed": 0.1,
            "goal_deadband": 0.03}
#: a point this close (m) to its goal is "at rest" for the sign-flip count
REST_RADIUS = 0.05


def draw_dynamics(seed: int) -> dict[str, Any]:
    """The robot and dynamics of run ``seed``: ``{"robot": {...}, "dynamics": {...}}`` (scenario YAML sections)."""
    rng = np.random.default_rng([int(seed), 23])
    accel = float(np.round(rng.uniform(0.3, 3.0), 3))
    unicycle = bool(rng.integers(2))
    dynamics: dict[str, Any] = {
        "max_accel": accel, "max_decel": accel,
        "latency": float(np.round(rng.uniform(0.0, 0.15), 3)),
        "speed_factor": float(np.round(rng.uniform(0.5, 1.0), 3)),
        "declared": bool(rng.integers(2)),
    }
    out: dict[str, Any] = {"dynamics": dynamics}
    if unicycle:
        dynamics["max_angular_accel"] = dynamics["max_angular_decel"] = float(np.round(rng.uniform(1.5, 6.0), 3))
        out["robot"] = dict(UNICYCLE)
    return out


class UnicycleStats:
    """Counts, from the steps of a unicycle run, reverse commands and turn-sign flips at rest.

    Parameters
    ----------
    max_speed, max_angular_speed : float
    """

    def __init__(self, *, max_speed: float, max_angular_speed: float) -> None:
        self.max_speed, self.max_w = float(max_speed), float(max_angular_speed)
        self.moving = self.reverse = self.reverse_turn = self.flips = 0
        self.rest_steps = 0
        self._last_w: np.ndarray | None = None
        self.period = math.nan

    def __call__(self, rec: StepRecord) -> None:
        """Take one step (an ``on_step`` hook of :func:`~.headless.run_headless`)."""
        vel, diag = rec.step.velocities, rec.step.diagnostics
        v, w = vel[:, 0], vel[:, 2]
        moving = np.abs(v) > 0.05 * self.max_speed
        self.moving += int(moving.sum())
        self.reverse += int(np.count_nonzero(moving & (v < 0)))
        self.reverse_turn += int(np.count_nonzero((v < -0.5 * self.max_speed) & (np.abs(w) > 0.5 * self.max_w)))
        if diag is None or self._last_w is None:
            self._last_w = w.copy()
            return
        pos = rec.step.state.positions
        rest = np.hypot(*(pos - diag.goal).T) < REST_RADIUS
        sign, last = np.sign(np.where(np.abs(w) > 1e-6, w, 0.0)), np.sign(np.where(np.abs(self._last_w) > 1e-6,
                                                                                    self._last_w, 0.0))
        self.flips += int(np.count_nonzero(rest & (sign * last < 0)))
        self.rest_steps += int(rest.sum())
        self._last_w = w.copy()

    def summary(self, period: float) -> dict[str, float | None]:
        minutes = self.rest_steps * period / 60.0
        return {"reverse_share": self.reverse / self.moving if self.moving else None,
                "reverse_turn_share": self.reverse_turn / self.moving if self.moving else None,
                "flips_per_rest_minute": self.flips / minutes if minutes > 0 else None}


def run_one(seed: int, *, duration: float | None = None, robot: dict[str, Any] | None = None,
            braking_margin: bool = True) -> dict[str, Any]:
    """One run of the campaign: the scenario and dynamics of ``seed``, headless; its verdict.

    Parameters
    ----------
    seed : int
    duration : float, optional
        Simulated seconds (default: the scenario's own).
    robot : dict, optional
        Overrides of the unicycle's ``robot`` section (before/after comparisons).
    braking_margin : bool
    """
    data, info = random_scenario(seed, duration=duration)
    drawn = draw_dynamics(seed)
    data.update(drawn)
    if robot is not None and "robot" in data:
        data["robot"] = {**data["robot"], **robot}
    if "robot" in data:
        # the layouts start the bodies d_min apart; a unicycle's look-ahead points keep d_min + 2 l, so the bodies'
        # d_min is the drawn one less 2 l (else a tight start is closer than the points may be, and the QP holds)
        ctl = data["controller"]
        ctl["d_min"] = round(float(ctl["d_min"]) - 2.0 * float(data["robot"]["lookahead"]), 4)
    sc = scenario_from_mapping(data)
    n = sc.agents.n
    held: dict[str, np.ndarray] = {k: np.zeros(n, dtype=np.int64) for k in ("uncontrolled", "inconsistent",
                                                                            "qp_held")}
    stats = (UnicycleStats(max_speed=sc.agents.max_speed, max_angular_speed=sc.robot.max_angular_speed)
             if sc.robot.unicycle else None)
    last: list[StepRecord] = []

    def on_step(rec: StepRecord) -> None:
        for i in rec.step.state.uncontrolled:
            held["uncontrolled"][i] += 1
        for i in rec.step.state.inconsistent:
            held["inconsistent"][i] += 1
        d = rec.step.diagnostics
        if d is not None and d.held is not None:
            held["qp_held"] += d.held.astype(np.int64)
        if stats is not None:
            stats(rec)
        last[:] = [rec]

    checks = None if sc.dynamics_declared else UNDECLARED_CHECKS
    run = run_headless(sc, on_step=on_step, checks=checks, braking_margin=braking_margin)
    d_min = sc.controller.d_min
    violations = int(np.count_nonzero(run.min_distance < d_min - 1e-9))
    sensing = run.sensing[-1]
    not_sensing = []
    end = last[0] if last else None
    for i in np.flatnonzero(~sensing):
        mode = "unknown"
        if end is not None and end.step.diagnostics is not None:
            code = int(end.step.diagnostics.mode[i])
            mode = MODES[code] if 0 <= code < len(MODES) else str(code)
        reason = [k for k in held if held[k][i]]
        not_sensing.append({"agent": int(i), "goal": mode,
                            "held_at_end": bool(end is not None and (i in end.step.state.uncontrolled
                                                                     or i in end.step.state.inconsistent)),
                            "ever_held": reason})
    steps = len(run.step_ms)
    out: dict[str, Any] = {
        "seed": int(seed), "workspace": info["workspace"], "agents": n, "robot": sc.robot.kind,
        "dynamics": drawn["dynamics"], "duration_s": float(run.t[-1]),
        "d_min_m": d_min, "min_distance_m": float(np.min(run.min_distance)),
        "d_min_violations": violations,
        "agent_steps": steps * n,
        "held_agent_steps": {k: int(v.sum()) for k, v in held.items()},
        "held_share": {k: float(v.sum()) / max(steps * n, 1) for k, v in held.items()},
        "agents_held": {k: np.flatnonzero(v).tolist() for k, v in held.items() if v.any()},
        "sensing_at_end": int(sensing.sum()), "not_sensing": not_sensing,
    }
    if stats is not None:
        out["unicycle"] = stats.summary(sc.controller.period)
    return out


def run_dynamics_campaign(*, runs: int, seed: int, duration: float | None = None, json_lines: bool = False,
                          stream: TextIO | None = None,
                          progress: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """``runs`` runs of :func:`run_one` from campaign ``seed``, one after the other; the totals.

    Returns
    -------
    dict
        ``runs``, ``d_min_violations`` (steps, over all runs), ``violating_seeds``, ``held_agent_steps`` and
        ``held_share`` by reason, ``agents_held`` (count of agents ever held, by reason), ``not_sensing``
        (agents not sensing at the end, over all runs), ``not_sensing_by_goal``, ``min_margin_m`` (smallest
        true distance less ``d_min``), ``agent_steps``.
    """
    out = stream if stream is not None else sys.stdout
    totals: dict[str, Any] = {"runs": 0, "d_min_violations": 0, "violating_seeds": [], "agent_steps": 0,
                              "held_agent_steps": {"uncontrolled": 0, "inconsistent": 0, "qp_held": 0},
                              "agents_held": {"uncontrolled": 0, "inconsistent": 0, "qp_held": 0},
                              "not_sensing": 0, "not_sensing_by_goal": {}, "min_margin_m": math.inf}
    for k in range(runs):
        res = run_one(scenario_seed(seed, k), duration=duration)
        totals["runs"] += 1
        totals["d_min_violations"] += res["d_min_violations"]
        if res["d_min_violations"]:
            totals["violating_seeds"].append(res["seed"])
        held = res["held_agent_steps"]
        for key in held:
            totals["held_agent_steps"][key] += held[key]
            totals["agents_held"][key] += len(res["agents_held"].get(key, ()))
        totals["agent_steps"] += res["agent_steps"]
        totals["not_sensing"] += len(res["not_sensing"])
        for a in res["not_sensing"]:
            why = a["goal"] + (" (held)" if a["held_at_end"] else "")
            totals["not_sensing_by_goal"][why] = totals["not_sensing_by_goal"].get(why, 0) + 1
        totals["min_margin_m"] = min(totals["min_margin_m"], res["min_distance_m"] - res["d_min_m"])
        if json_lines:
            print(json.dumps(res), file=out, flush=True)
        else:
            d = res["dynamics"]
            print(f"seed {res['seed']}: {res['robot']:9s} {res['agents']:3d} agents, accel {d['max_accel']:.2f} "
                  f"latency {d['latency'] * 1e3:3.0f} ms speed x{d['speed_factor']:.2f} "
                  f"{'declared' if d['declared'] else 'undeclared'}: min {res['min_distance_m']:.3f} m "
                  f"(d_min {res['d_min_m']:.3f}), {res['d_min_violations']} violations, held "
                  f"{held['uncontrolled']}/{held['inconsistent']}/{held['qp_held']} (uncontrolled/inconsistent/qp), "
                  f"{res['sensing_at_end']}/{res['agents']} sensing", file=out, flush=True)
        if progress is not None:
            progress(res)
    steps = max(totals["agent_steps"], 1)
    totals["held_share"] = {k: v / steps for k, v in totals["held_agent_steps"].items()}
    if json_lines:
        print(json.dumps(totals), file=out, flush=True)
    else:
        print(f"{totals['runs']} runs: {totals['d_min_violations']} d_min violations "
              f"(smallest margin {totals['min_margin_m']:.3f} m); held agent-steps "
              + ", ".join(f"{k} {v} ({100 * totals['held_share'][k]:.2f} %)"
                          for k, v in totals["held_agent_steps"].items())
              + f"; {totals['not_sensing']} agents not sensing at the end {totals['not_sensing_by_goal']}",
              file=out, flush=True)
    return totals

