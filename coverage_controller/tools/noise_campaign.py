"""Noisy sensors and false claims, headless: the phantom experiment and ``covctl campaign --noise N``.

:class:`MapWatch` follows a headless run's detected map (it folds the reports each step folded, with the
run's own evidence rule, into a map of its own: the same map) and judges it against the ground truth: the
detected cells that lie on no target (phantom cells), and the agents seated on a cluster of phantom
cells only.

:func:`run_phantom` is the experiment of issue 26: a whole-footprint false claim for one agent (a second
publisher on its detection topic, :class:`~.headless.Fault` ``false_claim``) for a while, stamped now or
ahead; it reports when the map held only real targets again, and how the run ended.

:func:`run_noise_campaign` draws random scenarios (:func:`~.scenario_fuzz.random_scenario`) and random
sensor noise (false positives, false negatives, noise on the polygons' vertices and on the origins:
:class:`~sim_agents.sensor_noise.NoisySensor`), runs each headless and judges it: every agent ends on a
real target, ``d_min`` holds, no agent is parked on a phantom at the end.
"""

from __future__ import annotations

import inspect
import json
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any, TextIO

import numpy as np
import shapely

from ..core.config import ScenarioConfig, SensorNoiseConfig, scenario_from_mapping
from ..core.controller import MODES
from ..core.detected import DetectedMap
from ..core.grid import Raster
from ..results import compute_metrics
from .headless import Fault, StepRecord, run_headless
from .scenario_fuzz import random_scenario, scenario_seed

__all__ = ["MapWatch", "noise_run", "random_noise", "run_noise_campaign", "run_phantom"]

#: a run's d_min counts as held down to this much below it (m), as the safety campaign's
VIOLATION_TOL = 1e-3
#: an agent is parked on a phantom at the end when it was seated on a cluster of phantom cells only at every
#: step of this many final seconds (a false blob seats agents the step it appears and goes at the next look)
PARKED_S = 1.0
#: the modes of an agent that is exploring (not seated on any cluster)
EXPLORING = frozenset(MODES.index(m) for m in ("explore", "frontier", "spread"))
#: a noisy run whose agents off the targets are all still exploring at the end, with space left unexplored, while
#: the noise-free twin ends on the targets, is run again this many times as long (once), and judged at its end
RUN_ON = 2.0


def _new_map(scenario: ScenarioConfig) -> DetectedMap:
    cfg = scenario.controller
    fine = Raster.over(cfg.workspace, cfg.grid_resolution)
    coarse = Raster.over(cfg.workspace, cfg.exploration.resolution)
    kwargs: dict[str, Any] = {"min_shift": cfg.report_min_shift}
    if "evidence" in inspect.signature(DetectedMap).parameters:       # (a map without the rule: the latch)
        kwargs["evidence"] = cfg.evidence
    return DetectedMap(fine, coarse, **kwargs)


@dataclass
class MapWatch:
    """An ``on_step`` hook of :func:`~.headless.run_headless`: the run's detected map against the ground truth.

    Parameters
    ----------
    scenario : ScenarioConfig
    tolerance : float
        Metres: a detected cell whose centre lies farther than this from every target is a phantom cell
        (0: outside every target).

    Attributes
    ----------
    t : list of float
        The control steps' times.
    phantom_cells : list of int
        Phantom cells of the map after each step.
    phantom_seated : list of tuple of int
        The agents each step seated on a cluster that holds phantom cells only.
    oldest_phantom : list of int
        Steps the oldest phantom cell of the map after each step has been detected without a break (0: none).
    last_modes : (N,) int or None
        The last step's modes (indices into :data:`~coverage_controller.core.controller.MODES`).
    last_unexplored : float
        The last step's unexplored area (m^2).
    """

    scenario: ScenarioConfig
    tolerance: float = 0.0
    t: list[float] = field(default_factory=list)
    phantom_cells: list[int] = field(default_factory=list)
    phantom_seated: list[tuple[int, ...]] = field(default_factory=list)
    oldest_phantom: list[int] = field(default_factory=list)
    last_modes: np.ndarray | None = None
    last_unexplored: float = 0.0

    def __post_init__(self) -> None:
        self.map = _new_map(self.scenario)
        self._age = np.zeros(self.map.fine.shape, dtype=np.int64)
        fine = self.map.fine
        union = shapely.union_all([shapely.Polygon(t) for t in self.scenario.targets])
        if self.tolerance > 0:
            union = shapely.buffer(union, self.tolerance)
        ny, nx = fine.shape
        centres = fine.centres(np.arange(ny * nx))
        self.real = np.asarray(shapely.contains_xy(union, centres[:, 0], centres[:, 1]), dtype=bool).reshape(ny, nx)

    def __call__(self, record: StepRecord) -> None:
        self.map.update_many(record.reports)
        det = self.map.detected
        phantom = det & ~self.real
        self.t.append(record.t)
        self.phantom_cells.append(int(np.count_nonzero(phantom)))
        self._age = np.where(phantom, self._age + 1, 0)
        self.oldest_phantom.append(int(self._age.max()))
        seated: tuple[int, ...] = ()
        diag = record.diagnostics
        if diag is not None:
            self.last_modes = np.asarray(diag.mode).copy()
            self.last_unexplored = float(diag.unexplored_area)
        if diag is not None and phantom.any():
            labels, k = self.map.clusters(self.scenario.controller.allocation.merge_distance)
            if k:
                real_cells = np.bincount(labels[det & self.real], minlength=k + 1)
                fake = np.flatnonzero(real_cells[1:] == 0)                 # clusters 0..k-1 with no real cell
                seated = tuple(int(i) for i in np.flatnonzero(np.isin(diag.assignment, fake)))
        self.phantom_seated.append(seated)

    def clean_from(self, t0: float) -> float | None:
        """The first step time at or after ``t0`` from which the map holds no phantom cell to the end (None: never)."""
        cells = np.asarray(self.phantom_cells)
        ts = np.asarray(self.t)
        dirty = np.flatnonzero((cells > 0) | (ts < t0))
        if len(dirty) == 0:
            return float(ts[0]) if len(ts) else None
        last = int(dirty[-1])
        return float(ts[last + 1]) if last + 1 < len(ts) else None


def _distance_to_targets(scenario: ScenarioConfig, positions: np.ndarray) -> np.ndarray:
    union = shapely.union_all([shapely.Polygon(t) for t in scenario.targets])
    return np.asarray(shapely.distance(shapely.points(positions), union), dtype=float)


def _parked(scenario: ScenarioConfig, watch: MapWatch) -> list[int]:
    """The agents seated on a cluster of phantom cells only at every step of the last :data:`PARKED_S` s."""
    steps = max(1, int(round(PARKED_S * scenario.controller.rate_hz)))
    tail = watch.phantom_seated[-steps:]
    if len(tail) < steps:
        return []
    return sorted(set(tail[0]).intersection(*tail[1:]))


def _ending(scenario: ScenarioConfig, run: Any, watch: MapWatch) -> dict[str, Any]:
    """How a run ended, from the ground truth and the watched map."""
    m = compute_metrics(run)
    final = run.positions[-1]
    gap = _distance_to_targets(scenario, final) - scenario.agents.sensor_radius
    return {
        "all_on_targets": bool(run.sensing[-1].all()),
        "on_targets": int(np.count_nonzero(run.sensing[-1])),
        "agents": int(run.positions.shape[1]),
        "agents_per_target": m["agents_per_target"],
        "min_pairwise_distance_m": round(float(np.min(run.min_distance)), 4),
        "d_min_held": bool(np.min(run.min_distance) >= run.d_min - VIOLATION_TOL),
        "phantom_cells_at_end": watch.phantom_cells[-1] if watch.phantom_cells else 0,
        # the longest any phantom cell stayed detected, and the oldest one at the end (s)
        "longest_phantom_s": round(max(watch.oldest_phantom, default=0) * scenario.controller.period, 3),
        "oldest_phantom_at_end_s": round((watch.oldest_phantom[-1] if watch.oldest_phantom else 0)
                                         * scenario.controller.period, 3),
        "parked_on_phantom_at_end": _parked(scenario, watch),
        "seated_on_phantom_last_step": list(watch.phantom_seated[-1]) if watch.phantom_seated else [],
        "off_target_m": {str(i): round(float(gap[i]), 3) for i in np.flatnonzero(~run.sensing[-1])},
    }


def run_phantom(scenario: ScenarioConfig, *, agent: int = 3, start: float = 5.0, duration: float = 40.0,
                stamp_ahead: float = 0.0, fixed: bool = False, after: float = 10.0,
                series: bool = False) -> dict[str, Any]:
    """A whole-footprint false claim for ``agent`` from ``start`` for ``duration`` s; how the map and the run fare.

    Parameters
    ----------
    scenario : ScenarioConfig
    agent : int
    start, duration : float
        Seconds.
    stamp_ahead : float
        Seconds the claims' stamps are ahead of the clock.
    fixed : bool
        Claim the footprint where the agent was when the claims started (a phantom that stays put), not
        where it is.
    after : float
        Seconds after the last claim at which the map is judged.
    series : bool
        Also return the run over time (for a figure: :mod:`.phantom_figure`).

    Returns
    -------
    dict
        ``last_claim_s``; ``phantom_cells_max``; ``phantom_cells_after`` (at ``last_claim_s + after``);
        ``clean_after_s`` (seconds from the last claim until the map held only real targets for good; None:
        never); ``agents_sent_to_phantoms`` (agents seated on a phantom-only cluster at some step); and
        :func:`_ending`'s keys.  With ``series``, also ``t`` and ``phantom_cells`` (per step),
        ``final_positions`` ((N, 2) list), ``sensing_at_end`` ((N,) list) and ``phantom_at_end`` (the
        centres of the phantom cells at the end, (P, 2) list).
    """
    origin = None
    if fixed:
        origin = tuple(float(v) for v in _position_at(scenario, agent, start))
    stop = start + duration
    fault = Fault("false_claim", agent, start, stop, stamp_ahead=stamp_ahead, origin=origin)   # type: ignore[arg-type]
    watch = MapWatch(scenario)
    run = run_headless(scenario, faults=(fault,), on_step=watch)
    ts = np.asarray(watch.t)
    claimed = ts[(ts >= start) & (ts < stop)]
    last = float(claimed[-1]) if len(claimed) else start
    k_after = int(np.searchsorted(ts, last + after - 1e-9))
    clean = watch.clean_from(last)
    sent = sorted({i for s in watch.phantom_seated for i in s})
    out = {"last_claim_s": round(last, 3), "phantom_cells_max": int(max(watch.phantom_cells, default=0)),
           "phantom_cells_after": watch.phantom_cells[min(k_after, len(ts) - 1)],
           "clean_after_s": None if clean is None else round(clean - last, 3),
           "agents_sent_to_phantoms": sent, **_ending(scenario, run, watch)}
    if series:
        phantom = np.flatnonzero((watch.map.detected & ~watch.real).ravel())
        out.update(t=[round(float(v), 3) for v in ts], phantom_cells=list(watch.phantom_cells),
                   final_positions=np.asarray(run.positions[-1], dtype=float).round(4).tolist(),
                   sensing_at_end=[bool(v) for v in run.sensing[-1]],
                   phantom_at_end=watch.map.fine.centres(phantom).round(4).tolist())
    return out


def _position_at(scenario: ScenarioConfig, agent: int, t: float) -> np.ndarray:
    """Where ``agent`` is at ``t`` in the run without the fault (the claim of a ``fixed`` phantom is put there)."""
    short = replace(scenario, simulation=replace(scenario.simulation, duration=max(t, scenario.simulation.dt)))
    run = run_headless(short)
    return np.asarray(run.positions[-1, agent], dtype=float)


# ---------------------------------------------------------------------------------------------- the campaign


def random_noise(rng: np.random.Generator, seed: int) -> SensorNoiseConfig:
    """Sensor noise of one campaign run: each kind on or off, at a random level."""
    on = rng.random(4) < 0.6
    if not on.any():
        on[int(rng.integers(0, 4))] = True
    return SensorNoiseConfig(
        false_positive_rate=float(np.round(rng.uniform(0.01, 0.2), 3)) if on[0] else 0.0,
        false_negative_rate=float(np.round(rng.uniform(0.05, 0.3), 3)) if on[1] else 0.0,
        vertex_sigma=float(np.round(rng.uniform(0.005, 0.05), 4)) if on[2] else 0.0,
        origin_sigma=float(np.round(rng.uniform(0.005, 0.05), 4)) if on[3] else 0.0,
        seed=int(seed) % (2**31))


def _still_exploring(run: Any, watch: MapWatch) -> bool:
    """Some agent ends off the targets, and every such agent is exploring, with space left unexplored."""
    off = np.flatnonzero(~np.asarray(run.sensing[-1], dtype=bool))
    if len(off) == 0 or watch.last_modes is None or watch.last_unexplored <= 0.0:
        return False
    return all(int(watch.last_modes[i]) in EXPLORING for i in off)


def noise_run(seed: int) -> dict[str, Any]:
    """One campaign run: the random scenario of ``seed`` (twice its drawn duration, at least 40 s) with random
    sensor noise, headless, judged; the noise-free twin (the same controller and duration) tells whether the
    scenario alone ends on the targets.  When the twin does and the noisy run does not, but its agents off the
    targets are all still exploring at its end, with space left unexplored, the noisy run is run again
    :data:`RUN_ON` times as long and judged at that end (``run_on``): every agent must end on a real target
    within twice the time the noise-free twin ends so.  Exploring is the agents' job while space is
    unexplored, and noise slows it (a false negative hides a target, and the twin, whose agents saw the targets
    sooner, may have stopped exploring with more left).

    The controller is told the detector's false-positive rate and position noise (``evidence.false_positive_rate``
    and ``evidence.position_sigma``: the vertex and origin noise together), as a user declares their detector's
    (docs/design.md, "Evidence"), and nothing else of the noise."""
    rng = np.random.default_rng(seed + 17)
    data, info = random_scenario(seed)
    dur = max(40.0, 2.0 * float(data["simulation"]["duration"]))
    data["simulation"]["duration"] = dur
    data["simulation"]["snapshot_times"] = [0.0]
    noise = random_noise(rng, seed)
    data["simulation"]["sensor_noise"] = {k: getattr(noise, k) for k in
                                          ("false_positive_rate", "false_negative_rate", "vertex_sigma",
                                           "origin_sigma", "seed")}
    data.setdefault("controller", {})["evidence"] = {
        "false_positive_rate": noise.false_positive_rate,
        "position_sigma": round(math.hypot(noise.vertex_sigma, noise.origin_sigma), 4)}
    sc = scenario_from_mapping(data)
    # a phantom cell lies farther than the vertex noise can carry an edge (3 sigma) and one cell from every target
    tol = 3.0 * noise.vertex_sigma + sc.controller.grid_resolution
    watch = MapWatch(sc, tolerance=tol)
    run = run_headless(sc, on_step=watch)
    ending = _ending(sc, run, watch)
    twin_on: bool | None = None
    run_on = False
    if not ending["all_on_targets"]:
        quiet = replace(sc, simulation=replace(sc.simulation, sensor_noise=SensorNoiseConfig()))
        twin_on = bool(run_headless(quiet).sensing[-1].all())
        run_on = twin_on and _still_exploring(run, watch)
    if run_on:
        # the twin made it in time and the noisy run is not done yet, not wrong: its agents off the targets are
        # exploring what is left (false negatives slow the team; one explorer mopping up the corners takes
        # several crossings); judged where twice the time ends
        dur *= RUN_ON
        sc = replace(sc, simulation=replace(sc.simulation, duration=dur))
        watch = MapWatch(sc, tolerance=tol)
        run = run_headless(sc, on_step=watch)
        ending = _ending(sc, run, watch)
    out = {"seed": seed, "workspace": info["workspace"], "n_agents": info["agents"], "duration_s": dur,
           "run_on": run_on, "noise": data["simulation"]["sensor_noise"], **ending}
    if twin_on is not None:
        out["noise_free_all_on_targets"] = twin_on
    why = [text for text, bad in (("d_min broken", not out["d_min_held"]),
                                  ("parked on a phantom", bool(out["parked_on_phantom_at_end"])),
                                  ("not every agent on a target (the noise-free twin is)",
                                   not out["all_on_targets"] and out.get("noise_free_all_on_targets", True)))
           if bad]
    out["ok"] = not why
    out["failed_because"] = "; ".join(why)
    return out


def run_noise_campaign(*, runs: int, seed: int, json_lines: bool = False, jobs: int | None = None,
                       out: TextIO | None = None, seeds: list[int] | None = None) -> dict[str, Any]:
    """``covctl campaign --noise N --seed S``: N random scenarios with random sensor noise, headless.

    ``seeds`` (``covctl campaign --noise-seed SEED``): run these run seeds (as a campaign line names them)
    instead of the N of the campaign seed.

    A run fails when ``d_min`` breaks (by more than 1 mm), when an agent is parked on a phantom at the end
    (seated on a cluster of phantom cells only throughout the last :data:`PARKED_S` s), or when not every
    agent ends on a real target although the noise-free twin does (a run still exploring is run on to
    :data:`RUN_ON` times its length first: :func:`noise_run`).

    Returns
    -------
    dict
        ``runs``, ``failed`` (the failed runs' seeds), ``all_on_targets`` (runs), ``noise_free_short``
        (runs whose noise-free twin does not end on the targets either), ``d_min_broken``,
        ``parked_on_phantom``, ``phantom_cells_at_end`` (summed), ``longest_phantom_s`` and
        ``oldest_phantom_at_end_s`` (the most of any run: how long a phantom cell stayed detected, and the age of
        the oldest at the end; false blobs come every step, each goes with the next look) and
        ``min_pairwise_distance_m``.
    """
    out = sys.stdout if out is None else out
    seeds = [scenario_seed(seed, i) for i in range(runs)] if seeds is None else [int(s) for s in seeds]
    jobs = max(1, min(jobs or os.cpu_count() or 1, max(len(seeds), 1)))
    totals: dict[str, Any] = {"runs": 0, "failed": [], "all_on_targets": 0, "noise_free_short": 0,
                              "d_min_broken": 0, "parked_on_phantom": 0, "phantom_cells_at_end": 0,
                              "longest_phantom_s": 0.0, "oldest_phantom_at_end_s": 0.0,
                              "min_pairwise_distance_m": math.inf}
    pool = ProcessPoolExecutor(max_workers=jobs) if jobs > 1 else None
    results = pool.map(noise_run, seeds, chunksize=1) if pool is not None else map(noise_run, seeds)
    try:
        for i, r in enumerate(results):
            totals["runs"] += 1
            totals["all_on_targets"] += int(r["all_on_targets"])
            totals["noise_free_short"] += int(not r.get("noise_free_all_on_targets", True))
            totals["d_min_broken"] += int(not r["d_min_held"])
            totals["parked_on_phantom"] += int(bool(r["parked_on_phantom_at_end"]))
            totals["phantom_cells_at_end"] += r["phantom_cells_at_end"]
            for key in ("longest_phantom_s", "oldest_phantom_at_end_s"):
                totals[key] = max(totals[key], r[key])
            totals["min_pairwise_distance_m"] = min(totals["min_pairwise_distance_m"], r["min_pairwise_distance_m"])
            if not r["ok"]:
                totals["failed"].append(r["seed"])
            if json_lines:
                print(json.dumps({"run": i, **r}), file=out, flush=True)
            else:
                n = r["noise"]
                verdict = "ok" if r["ok"] else "FAILED: " + r["failed_because"]
                ran_on = f" (run on to {r['duration_s']:g} s: still exploring)" if r.get("run_on") else ""
                print(f"run {i:3d} seed {r['seed']}: {r['n_agents']:2d} agents, fp {n['false_positive_rate']:g} "
                      f"fn {n['false_negative_rate']:g} vertex {n['vertex_sigma']:g} m origin {n['origin_sigma']:g} m"
                      f"  on targets {r['on_targets']}/{r['agents']}  min distance {r['min_pairwise_distance_m']:.3f} "
                      f"m  phantom cells at the end {r['phantom_cells_at_end']} "
                      f"(oldest {r['oldest_phantom_at_end_s']:g} s, "
                      f"longest-lived {r['longest_phantom_s']:g} s)  parked on phantom "
                      f"{r['parked_on_phantom_at_end'] or '-'}{ran_on}  {verdict}",
                      file=out, flush=True)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    print(json.dumps(totals) if json_lines else
          f"total: {totals['runs']} noisy runs, {len(totals['failed'])} failed"
          f"{' (seeds ' + ', '.join(map(str, totals['failed'])) + ')' if totals['failed'] else ''}, "
          f"{totals['all_on_targets']} with every agent on a target ({totals['noise_free_short']} whose noise-free "
          f"twin is short too), {totals['d_min_broken']} d_min broken, {totals['parked_on_phantom']} with an agent "
          f"parked on a phantom, {totals['phantom_cells_at_end']} phantom cells at the end (the oldest "
          f"{totals['oldest_phantom_at_end_s']:g} s old; the longest-lived {totals['longest_phantom_s']:g} s), "
          "smallest distance "
          f"{totals['min_pairwise_distance_m']:.3f} m", file=out, flush=True)
    return totals
