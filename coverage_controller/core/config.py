"""Frozen settings of the coverage controller, the CBF filter and the simulation.

Every setting has one default (the defaults *are* the project's single
parameter set); a scenario gives its geometry, its agents and ``d_min``, and
may override any other key.  :func:`scenario_from_mapping` validates a plain
mapping (as loaded from YAML) and raises :class:`~.errors.ScenarioError`
naming the dotted key and the problem.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
import shapely

from .checks import finite_positive as _finite_positive
from .checks import require as _check
from .deadlock import DeadlockConfig
from .dynamics import DYNAMICS_KEYS, Dynamics
from .errors import ConfigError, ScenarioError
from .robot_model import RobotModel
from .workspace import Workspace, is_convex
from .world_map import MapSettings

__all__ = [
    "AgentsConfig",
    "AllocationConfig",
    "CBFConfig",
    "ControllerConfig",
    "DensityConfig",
    "EvidenceConfig",
    "ExplorationConfig",
    "ScenarioConfig",
    "SensorNoiseConfig",
    "SimulationConfig",
    "WORKSPACE_BARRIERS",
    "controller_from_mapping",
    "scenario_from_mapping",
    "workspace_barrier",
]


# --------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class DensityConfig:
    """Eq. (4): ``phi0 + sum_i rho_i w / (2 pi sx sy) exp(...)`` on the detected region.

    Attributes
    ----------
    phi0 : float
        Base density on the detected region (> 0, eq. 4).
    weight : float
        Weight ``w_i`` of every agent's Gaussian component.
    sigma : (2,) float
        Standard deviations ``(sigma_x, sigma_y)`` in metres.
    cutoff : float
        A component is evaluated only where it exceeds ``cutoff`` times its
        peak (a ``sqrt(-2 ln cutoff)``-sigma ellipse); 0 evaluates it everywhere.
    center : str
        ``"agent"``: each peak at the sensing agent's position (the paper's
        eq. 4); ``"detection"``: at the centroid of what it sensed.
    """

    phi0: float = 0.1
    weight: float = 1.0
    sigma: tuple[float, float] = (1.0, 1.0)
    cutoff: float = 1e-4
    center: str = "agent"


@dataclass(frozen=True)
class ExplorationConfig:
    """The exploration layer the paper leaves unsaid (README: "Exploration").

    Space never inside a sensor footprint has density ``phi_unexplored``;
    space seen and found empty keeps a small residual ``phi_explored`` so that
    agents with nothing left to explore still spread out (CVT) instead of
    freezing.  The layer lives on a coarser raster (``resolution``).
    """

    phi_unexplored: float = 1.0
    phi_explored: float = 1e-3
    resolution: float = 0.2
    min_frontier_area: float = 0.08


@dataclass(frozen=True)
class AllocationConfig:
    """How agents are recruited to detected clusters and split among them.

    Agents are apportioned (largest remainder) to the detected clusters in
    proportion to their discovered area, and to exploration in proportion to
    ``explore_weight`` times the unexplored area; an optimal assignment picks
    which agent goes where (README: "Recruitment and allocation").

    ``keep_seats``: an agent that senses the cluster it holds (an explorer
    that senses none) keeps its seat while that cluster still has a seat for
    every holder, and only the others are re-assigned (optimally, on the
    seats left).  The paper has no
    allocation; this is hysteresis of the strongest kind, chosen because the
    all-agents assignment moved agents between clusters long after every
    target was found (swarm_200), and because it is O(N^3): 50 ms at N =
    1000.  False: everyone is re-assigned every step.

    ``settled_band`` (seats): once every agent senses the cluster of its
    seat, the seats stay where they are until a cluster is short of its
    proportional share by more than this (then one seat moves, from the
    largest surplus).  The paper has no allocation; 1.5 rather than the
    quota rule's 1.0 because at 1.0 a share crossing an integer on a few
    cells of area noise still moves an agent, and a settled team loses more
    to a cross-map transfer than to being 1.5 seats off proportion
    (README: "Recruitment and allocation").  0: largest remainder throughout.
    """

    explore_weight: float = 0.15
    merge_distance: float = 0.25
    switch_penalty: float = 3.0
    stick_bonus: float = 1.0
    hysteresis: float = 0.3
    keep_seats: bool = True
    settled_band: float = 1.5


@dataclass(frozen=True)
class EvidenceConfig:
    """How sensor reports become the detected map: evidence per cell, not a latch (docs/design.md, "Evidence").

    Every fine cell holds an integer evidence ``e`` in ``[floor, cap]`` and is
    detected while ``e >= threshold``.  A report adds ``hit`` to each cell
    it claims as target and takes ``miss`` from each cell of its footprint
    it does not claim, misses before hits.  A cell on the footprint's rim
    (within one fine cell of its edge) within ``rim_guard`` cells of a cell
    the same report claims is left as it is (a polygonised disk edge cuts
    off a sliver of what is seen); any other rim cell counts as a miss, so
    a footprint's edge clears as well as it sets.  The defaults give the
    map of the old latch in a noise-free run: a hit detects at once
    (``floor`` 0), and a miss reaches a detected cell only where a report
    contradicts an earlier one (a false claim, a noisy sensor).

    Attributes
    ----------
    hit : int
        Evidence a report adds to a cell it claims as target (>= 1).
    miss : int
        Evidence a report takes from a cell of its footprint that it does not claim (>= 1).
    cap : int
        Most evidence a cell holds: a cell claimed often is cleared by ``cap / miss`` reports that see it empty.
    floor : int
        Least evidence a cell holds (<= 0); below 0 a place seen empty needs more than one hit to be believed.
    threshold : int
        A cell is detected while its evidence is at least this (>= 1).
    rim_guard : int
        Fine cells: rim cells this close to a cell the same report claims are not cleared by it (0: none).
    reexamine_after : float
        Seconds an agent covering a cluster may sit near its goal sensing nothing before it heads for the
        cluster's nearest cell to look at it again (0: never).
    false_positive_rate : float
        The detector's declared false-positive rate: the chance that a report claims a target where there is
        none (0, the default: a detector that never does; the paper's).  A place is believed only once the
        chance that every claim of it was false is at most ``false_alarm``: see :attr:`detect_at`.
    false_alarm : float
        The chance (0..1) that a place believed is only false claims, given ``false_positive_rate``.
    position_sigma : float
        The detector's declared position noise (m, one standard deviation of where a claimed edge lies; 0: exact).
        Where a place needs more than one claim, a claim of a cell within ``2 position_sigma`` of cells already
        claimed counts as a claim of that place: the cell starts from their evidence (a target's edge claimed
        on slightly different cells at each report is still confirmed).
    """

    hit: int = 1
    miss: int = 1
    cap: int = 8
    floor: int = 0
    threshold: int = 1
    rim_guard: int = 1
    reexamine_after: float = 2.0
    false_positive_rate: float = 0.0
    false_alarm: float = 0.05
    position_sigma: float = 0.0

    @property
    def claims_needed(self) -> int:
        """Claims of a place needed before it is believed: the least ``n >= 1`` with
        ``false_positive_rate ** n <= false_alarm`` (1 for a detector that declares no false positives)."""
        fp, fa = float(self.false_positive_rate), float(self.false_alarm)
        if fp <= fa:
            return 1
        return max(1, math.ceil(math.log(fa) / math.log(fp) - 1e-9))

    @property
    def detect_at(self) -> int:
        """Evidence at which a cell is detected: ``threshold``, or more when :attr:`claims_needed` claims (each
        adding ``hit``) are needed: ``(claims_needed - 1) * hit + 1``."""
        return max(int(self.threshold), (self.claims_needed - 1) * int(self.hit) + 1)


@dataclass(frozen=True)
class CBFConfig:
    """Settings of the CBF-QP safety filter (gamma lives in ControllerConfig).

    Attributes
    ----------
    margin : float
        Metres added to ``d_min`` inside the QP, a guard against solver
        tolerance; the reported minimum distance is against ``d_min`` itself.
    speed_sides : int
        Sides of the regular polygon inscribed in the speed disk that
        linearises ``||u_i|| <= max_speed`` inside the QP (8: at least
        cos(pi/8) = 92.4 % of the speed limit in every direction; 16 sides
        made OSQP need about 3 times the iterations at N = 200).
    boundary : bool
        Keep agents inside the workspace with a barrier per edge or
        boundary segment (``workspace_barrier``).
    workspace_barrier : str
        ``auto``: ``edges`` for a convex workspace, ``segments`` otherwise.
        ``edges``: one half-plane row per edge (needs a convex workspace).
        ``segments``: one row per boundary segment within reach, the
        barrier ``dist(p, segment) - boundary_margin`` linearised at the
        agent (a supporting half-plane: the distance to a segment is
        convex), which keeps agents inside any simple polygon
        (``docs/safety.md``, "The workspace barrier").
    boundary_margin : float
        Metres the ``segments`` barrier keeps every agent from the
        boundary: a guard for solver tolerance, and it keeps agents off the
        boundary, where the inside test and the distance's gradient are
        undefined.  The ``edges`` barrier has none (its rows are exact).
    eps_abs, eps_rel, max_iter : OSQP tolerances and iteration cap.
    time_limit_fraction : float
        OSQP's time limit as a fraction of the control period (0 = none).
    max_violation : float
        A solution violating a constraint by more than this (m/s) is rejected.
    sharing : str
        ``split``: each agent of a pair guarantees half of the barrier, so a
        partner that stops unexpectedly is never hit (see :mod:`.cbf`);
        ``joint``: the paper's row over both agents' commands.
    polishing : str
        ``on_demand``: when ADMM's point misses ``max_violation``, re-solve
        once with OSQP's polishing (an exact solve on the active set ADMM
        found); ``always``: polish every solve; ``never``.  ``always`` with
        looser tolerances (1e-4) was tried: its polish failed at every step
        of the N = 200 benchmark (violations 1.3e-5 > ``max_violation``).
    adaptive_rho_interval : int
        ADMM iterations between OSQP's step-size (rho) adaptations.  OSQP's
        automatic choice (0) derives it from the measured set-up time, so
        two runs of the same steps on a loaded machine could stop ADMM at
        different iterates (1e-6 m/s apart in one CI run of ``coverage
        check`` on a live bag); a fixed interval makes the solver a function
        of its data.  25 took 125 iterations per step at N = 200 (as the
        automatic one), and fewer with many pairs.
    restart_rho_interval : int
        When ADMM stops at ``max_iter`` (a stall: its step size cycling),
        solve once more from a fresh set-up with this adaptation interval,
        in what is left of the time limit, before everyone is stopped (0: no
        restart).  On ``swarm_200`` a crowd of 32 agents with radii grown by
        0.175 m kept a dual residual of 0.02 for 50000 iterations at the
        interval of 25 and converged in 3475 at 50; an interval of 50 for
        every solve made 123 of 300 such steps fail instead of 0, so it is
        only the second try.
    warm_start : bool
        Start ADMM from last step's commands of the same agents (the primal
        point only: the rows differ from step to step).  Off by default:
        measured when one OSQP problem was kept across steps, at N = 200 the
        warm-started ADMM took 430 iterations per step (the previous active
        set is a poor start once the agents have moved) and hit the time
        limit at 2 of 20 steps, against 125 iterations from cold; and it
        changes the paper runs' trajectories.
    decompose : bool
        Solve the agents that no row links to another in closed form, and
        only the others with OSQP.  The QP is block-diagonal over them, so
        the solution is the same (such an agent's part is the exact
        projection of its ``u_nom`` onto its own rows' polygon,
        :func:`~.cbf.project_polygons`).  With ``sharing: split`` no row has
        two agents, so every agent is solved so, its halves of its pairs
        among its rows, and no OSQP problem is set up; with ``joint`` the
        agents of some pair go to OSQP.  False: every agent in one OSQP
        problem.  Measured on 15 QPs saved from free-running ``swarm_200``
        fallbacks: OSQP needed 2000-13000 iterations (47-184 ms, past the
        50 ms limit) where the projections took 3-5 ms.
    clip_widening : bool
        When the QP with every pair's safety distance grown by both agents'
        ``extra_radius`` (pose age and actuation delay times the speed
        limit) has no solution, solve it once more with the growth of each
        pair of free agents cut to the room the pair has now (so it may not
        close further, but is not pushed apart) before stopping everyone.
        A pair with a fixed partner (a stale agent, which may have moved
        unseen for as long as its pose is old) keeps the full growth.  The
        full growth made crowded clusters infeasible whenever the pose ages
        jittered: free-running at 10 Hz, 20 of 400 steps of 15 agents fell
        back to stopping everyone.  Split and decomposed, only the agents
        whose own rows have no common point are retried with the cut (each
        agent's rows are its own problem), the others keep the full growth.
        Cutting it on every step instead (not
        only on an infeasible one) broke d_min by 3 mm in the safety
        campaign (an agent gone silent, not yet stale, drifted into a
        partner that was no longer pushed away).  False: stop everyone.
    fallback : str
        What the controller does when the QP has no solution.  ``agents``:
        when it separates per agent (split sharing, decomposed) and only
        some agents' own rows have no common point, hold those agents still
        and give the others their solved commands (safe as an agent that
        stops without warning is: every partner's half guards against it);
        any other failure stops everyone.  ``all``: every failure stops
        everyone.  In the safety campaign (200 runs, seed 7) a killed agent
        whose growing obstacle disk squeezed a neighbour stopped all 23
        agents of one run for 311 of its 381 steps.
    """

    margin: float = 1e-3
    speed_sides: int = 8
    boundary: bool = True
    workspace_barrier: str = "auto"
    boundary_margin: float = 1e-3
    eps_abs: float = 1e-6
    eps_rel: float = 1e-6
    max_iter: int = 20000
    time_limit_fraction: float = 0.5
    max_violation: float = 1e-5
    decompose: bool = True
    polishing: str = "on_demand"
    adaptive_rho_interval: int = 25
    restart_rho_interval: int = 50
    warm_start: bool = False
    sharing: str = "split"
    clip_widening: bool = True
    fallback: str = "agents"


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the central controller needs; none of it names the targets.

    Attributes
    ----------
    workspace : ((V, 2) float)
        Workspace polygon (simple, convex or not), counter-clockwise, metres.
    n_agents : int
    sensor_radius, max_speed : float
        The agents' disk-sensor radius (m) and speed limit (m/s).
    d_min : float
        Minimum pairwise distance the CBF guarantees (m).
    gain : float
        ``k`` of ``u_nom = -k (p_i - c_i)``.
    gamma : float
        CBF class-K gain; ``gamma / rate_hz <= 1`` is enforced (discrete-time
        safety of single integrators under a zero-order hold).  5 /s: a pair
        closing at full speed starts braking about 0.2 m before ``d``, and
        the guarantee still holds if a command is held for 0.2 s (four
        control periods at 20 Hz).  With 1 /s agents braked from 1 m away
        and the QP had 7 times the active pairs at N = 200 (median 27 ms
        against 3.6 ms).
    rate_hz : float
        Control rate; the command is held for ``1 / rate_hz`` s.
    grid_resolution : float
        Cell side (m) of the raster on which the detected region, density,
        partition and centroids are computed.
    partition_block : int
        The Voronoi labels of the detected cells are exact (the nearest
        agent of every cell centre); they are computed block by block
        (:func:`~.partition.labels_at`): a block of ``partition_block`` x
        ``partition_block`` cells whose corners have the same nearest agent is
        inside that agent's convex cell, and only blocks a Voronoi edge
        crosses are looked up cell by cell.  4 (0.2 m blocks on the 0.05 m
        grid) balances the corner look-ups against the cell look-ups along
        the edges: on a million cells, 4.5 ms at N = 200 and 18 ms at
        N = 1000, against 4.5 / 26 ms with 8 and 7.8 / 38 ms with 16; it
        changes the time, never the labels.
    report_min_shift : float
        A sensor report from an agent that has moved less than this (m)
        since its last folded report, with the same rho, is not folded in
        again (the targets are static; this only skips repeated work).
    stale_timeout, dropout_timeout : float
        Seconds after which an agent's pose is stale (zero command, fixed
        obstacle with a growing radius) and the agent is lost for good
        (the radius stops growing); see :mod:`.health`.
    goal_clearance : float
        In a non-convex workspace a goal (the centroid of a non-convex
        part of a cell) may lie outside; it is moved to the nearest point
        at least this far (m) inside.  0.05: one cell of the default fine
        raster, the resolution the goals are computed at.  The corners
        ``route_goals`` steers round are kept this far off too.  A convex
        workspace holds every centroid of its points, so nothing moves.
    route_goals : bool
        In a non-convex workspace, an agent whose straight way to its goal
        leaves the workspace heads for the first corner of the shortest
        path inside it instead (the Voronoi cells are Euclidean, so a cell
        may reach behind a wall); without it such agents stop against the
        wall, their goal straight behind it.  A convex workspace sees every
        goal, so nothing changes.
    """

    workspace: tuple[tuple[float, float], ...]
    n_agents: int
    sensor_radius: float = 1.0
    max_speed: float = 0.5
    d_min: float = 0.5
    gain: float = 1.0
    gamma: float = 5.0
    rate_hz: float = 20.0
    grid_resolution: float = 0.05
    partition_block: int = 4
    report_min_shift: float = 0.005
    stale_timeout: float = 0.5
    dropout_timeout: float = 2.0
    goal_clearance: float = 0.05
    route_goals: bool = True
    density: DensityConfig = field(default_factory=DensityConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    allocation: AllocationConfig = field(default_factory=AllocationConfig)
    cbf: CBFConfig = field(default_factory=CBFConfig)
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)

    @property
    def period(self) -> float:
        """Control period in seconds."""
        return 1.0 / self.rate_hz

    def __post_init__(self) -> None:
        validate_controller(self)


@dataclass(frozen=True)
class AgentsConfig:
    """Initial agent layout and the agents' physical limits."""

    positions: tuple[tuple[float, float], ...]
    sensor_radius: float = 1.0
    max_speed: float = 0.5
    names: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        return len(self.positions)


@dataclass(frozen=True)
class SensorNoiseConfig:
    """The simulated sensor's errors (simulator only; :mod:`sim_agents.sensor_noise`).  All off by default.

    Attributes
    ----------
    false_positive_rate : float
        Probability that a report carries a false blob: a disk of ``blob_radius`` at a random point of the
        footprint, less the targets (a claim where no target is).
    false_negative_rate : float
        Probability that a report of an agent that senses a target says it senses nothing.
    vertex_sigma : float
        Standard deviation (m) of the noise on every vertex of the reported polygons.
    origin_sigma : float
        Standard deviation (m) of the noise on the reported footprint centre.
    blob_radius : float
        Radius (m) of a false blob.
    seed : int
        Seeds the noise (its own generator: the odometry noise is the same with and without it).
    """

    false_positive_rate: float = 0.0
    false_negative_rate: float = 0.0
    vertex_sigma: float = 0.0
    origin_sigma: float = 0.0
    blob_radius: float = 0.2
    seed: int = 0

    @property
    def active(self) -> bool:
        """Whether any error is on."""
        return bool(self.false_positive_rate or self.false_negative_rate or self.vertex_sigma or self.origin_sigma)

    def __post_init__(self) -> None:
        for name in ("false_positive_rate", "false_negative_rate"):
            value = getattr(self, name)
            _check(isinstance(value, (int, float)) and 0.0 <= value <= 1.0, name,
                   f"must be a probability from 0 to 1, got {value!r}")
        for name in ("vertex_sigma", "origin_sigma"):
            _finite_positive(getattr(self, name), name, allow_zero=True)
        _finite_positive(self.blob_radius, "blob_radius")
        _check(isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0, "seed",
               f"must be an integer >= 0, got {self.seed!r}")


@dataclass(frozen=True)
class SimulationConfig:
    """Headless-run settings: integration step, duration, figure snapshots, seed, the sensor's noise."""

    dt: float = 0.05
    duration: float = 64.0
    snapshot_times: tuple[float, ...] = (0.0, 15.0, 30.0, 64.0)
    seed: int = 0
    position_noise: float = 0.0
    stop_when_all_sensing: bool = False
    sensor_noise: SensorNoiseConfig = field(default_factory=SensorNoiseConfig)


@dataclass(frozen=True)
class ScenarioConfig:
    """A whole scenario: geometry, targets (simulator only), agents, settings."""

    name: str
    workspace: tuple[tuple[float, float], ...]
    targets: tuple[tuple[tuple[float, float], ...], ...]
    agents: AgentsConfig
    controller: ControllerConfig
    simulation: SimulationConfig
    #: the robot model of the agents (``robot:``; default holonomic, the paper's)
    robot: RobotModel = field(default_factory=RobotModel)
    #: the bases' dynamics, integrated by the simulator (``dynamics:``; default the single integrator)
    dynamics: Dynamics = field(default_factory=Dynamics)
    #: whether the controller is told :attr:`dynamics` (``dynamics.declared``; false: it knows nothing of them)
    dynamics_declared: bool = True

    @property
    def declared_dynamics(self) -> Dynamics:
        """What the controller is told: :attr:`dynamics` without the plant-only ``speed_factor``, or nothing."""
        return replace(self.dynamics, speed_factor=1.0) if self.dynamics_declared else Dynamics()
    #: ``map``: a map_server YAML (as written, relative to the scenario's folder); "" for none
    map_file: str = ""
    #: ``obstacles``: polygons inside the workspace (holes), counter-clockwise
    obstacles: tuple[tuple[tuple[float, float], ...], ...] = ()
    #: the ``map`` section's settings (:class:`~.world_map.MapSettings`)
    map_settings: MapSettings = field(default_factory=MapSettings)

    @property
    def has_walls(self) -> bool:
        """Whether the scenario has a map or obstacles."""
        return bool(self.map_file or self.obstacles)

    def with_overrides(self, *, duration: float | None = None, seed: int | None = None) -> ScenarioConfig:
        """Copy with the command-line overrides applied (validated)."""
        sim = self.simulation
        if duration is not None:
            if not (math.isfinite(duration) and duration > 0):
                raise ScenarioError("simulation.duration", f"must be a positive number, got {duration!r}")
            sim = replace(sim, duration=float(duration))
        if seed is not None:
            sim = replace(sim, seed=int(seed))
        return replace(self, simulation=sim)


# --------------------------------------------------------------------------- validation helpers


def validate_controller(cfg: ControllerConfig) -> None:
    """Raise :class:`ConfigError` (naming the key) when a controller setting is invalid."""
    for name in ("sensor_radius", "max_speed", "d_min", "gain", "gamma", "rate_hz", "grid_resolution"):
        _finite_positive(getattr(cfg, name), name)
    _check(
        cfg.gamma / cfg.rate_hz <= 1.0 + 1e-12,
        "gamma",
        f"gamma * control period must be <= 1 for discrete-time safety, got {cfg.gamma} * {1 / cfg.rate_hz:g} s "
        f"= {cfg.gamma / cfg.rate_hz:g}",
    )
    _check(isinstance(cfg.partition_block, int) and not isinstance(cfg.partition_block, bool)
           and 1 <= cfg.partition_block <= 256, "partition_block",
           f"must be an integer from 1 to 256, got {cfg.partition_block!r}")
    _finite_positive(cfg.report_min_shift, "report_min_shift", allow_zero=True)
    _finite_positive(cfg.stale_timeout, "stale_timeout")
    _finite_positive(cfg.dropout_timeout, "dropout_timeout")
    _check(cfg.dropout_timeout >= cfg.stale_timeout, "dropout_timeout", "must be >= stale_timeout")
    _finite_positive(cfg.goal_clearance, "goal_clearance", allow_zero=True)
    _check(isinstance(cfg.n_agents, int) and cfg.n_agents >= 1, "n_agents", f"must be >= 1, got {cfg.n_agents!r}")
    d = cfg.density
    _finite_positive(d.phi0, "density.phi0")
    _finite_positive(d.weight, "density.weight")
    _check(len(d.sigma) == 2, "density.sigma", "must be [sigma_x, sigma_y]")
    for s in d.sigma:
        _finite_positive(s, "density.sigma")
    _check(0.0 <= d.cutoff < 1.0, "density.cutoff", f"must be in [0, 1), got {d.cutoff!r}")
    _check(d.center in ("agent", "detection"), "density.center", f"must be 'agent' or 'detection', got {d.center!r}")
    e = cfg.exploration
    _finite_positive(e.phi_unexplored, "exploration.phi_unexplored")
    _finite_positive(e.phi_explored, "exploration.phi_explored")
    _finite_positive(e.resolution, "exploration.resolution")
    _check(e.resolution >= cfg.grid_resolution, "exploration.resolution", "must be >= grid_resolution")
    _finite_positive(e.min_frontier_area, "exploration.min_frontier_area", allow_zero=True)
    a = cfg.allocation
    for name in ("explore_weight", "merge_distance", "switch_penalty", "stick_bonus", "hysteresis", "settled_band"):
        _finite_positive(getattr(a, name), f"allocation.{name}", allow_zero=True)
    _check(a.hysteresis < 1.0, "allocation.hysteresis", "must be < 1")
    ev = cfg.evidence
    for name, low in (("hit", 1), ("miss", 1), ("threshold", 1), ("rim_guard", 0)):
        value = getattr(ev, name)
        _check(isinstance(value, int) and not isinstance(value, bool) and low <= value <= 1000, f"evidence.{name}",
               f"must be an integer from {low} to 1000, got {value!r}")
    for name in ("cap", "floor"):
        value = getattr(ev, name)
        _check(isinstance(value, int) and not isinstance(value, bool) and abs(value) <= 30000, f"evidence.{name}",
               f"must be an integer from -30000 to 30000, got {value!r}")
    _check(ev.floor <= 0, "evidence.floor", f"must be <= 0, got {ev.floor!r}")
    for name in ("false_positive_rate", "false_alarm"):
        value = getattr(ev, name)
        _check(isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
               and 0.0 <= value < 1.0, f"evidence.{name}", f"must be a number from 0 to below 1, got {value!r}")
    _check(ev.false_alarm > 0.0, "evidence.false_alarm", f"must be > 0, got {ev.false_alarm!r}")
    _finite_positive(ev.position_sigma, "evidence.position_sigma", allow_zero=True)
    _check(ev.cap >= ev.threshold, "evidence.cap", f"must be >= evidence.threshold {ev.threshold}, got {ev.cap!r}")
    _check(ev.cap >= ev.detect_at, "evidence.cap",
           f"must be >= the evidence a claim needs ({ev.detect_at}, from evidence.false_positive_rate "
           f"{ev.false_positive_rate!r}), got {ev.cap!r}")
    _check(ev.rim_guard <= 8, "evidence.rim_guard", f"must be at most 8 cells, got {ev.rim_guard!r}")
    _finite_positive(ev.reexamine_after, "evidence.reexamine_after", allow_zero=True)
    c = cfg.cbf
    _finite_positive(c.margin, "cbf.margin", allow_zero=True)
    _check(isinstance(c.speed_sides, int) and c.speed_sides >= 4, "cbf.speed_sides", "must be an integer >= 4")
    _check(c.sharing in ("split", "joint"), "cbf.sharing", f"must be 'split' or 'joint', got {c.sharing!r}")
    _check(c.fallback in ("agents", "all"), "cbf.fallback", f"must be 'agents' or 'all', got {c.fallback!r}")
    _check(isinstance(c.adaptive_rho_interval, int) and c.adaptive_rho_interval >= 1, "cbf.adaptive_rho_interval",
           f"must be an integer >= 1, got {c.adaptive_rho_interval!r}")
    _check(isinstance(c.restart_rho_interval, int) and c.restart_rho_interval >= 0, "cbf.restart_rho_interval",
           f"must be an integer >= 0, got {c.restart_rho_interval!r}")
    _check(c.polishing in ("always", "on_demand", "never"), "cbf.polishing",
           f"must be 'always', 'on_demand' or 'never', got {c.polishing!r}")
    for name in ("eps_abs", "eps_rel", "max_violation"):
        _finite_positive(getattr(c, name), f"cbf.{name}")
    _check(isinstance(c.max_iter, int) and c.max_iter >= 1, "cbf.max_iter", "must be an integer >= 1")
    _check(0.0 <= c.time_limit_fraction <= 1.0, "cbf.time_limit_fraction", "must be in [0, 1]")
    _check(c.workspace_barrier in WORKSPACE_BARRIERS, "cbf.workspace_barrier",
           f"must be one of {', '.join(WORKSPACE_BARRIERS)}, got {c.workspace_barrier!r}")
    _finite_positive(c.boundary_margin, "cbf.boundary_margin", allow_zero=True)
    poly = _validate_workspace(cfg.workspace, "workspace", ConfigError)
    _check(c.workspace_barrier != "edges" or is_convex(poly), "cbf.workspace_barrier",
           "'edges' needs a convex workspace (its edges are half-planes); use 'segments' or 'auto'")


#: the values of ``cbf.workspace_barrier``
WORKSPACE_BARRIERS = ("auto", "edges", "segments")


def workspace_barrier(settings: CBFConfig, workspace: Workspace) -> str:
    """The barrier that keeps agents in ``workspace``: ``edges`` or ``segments`` (``auto`` resolved)."""
    if settings.workspace_barrier == "auto":
        return "edges" if workspace.convex else "segments"
    return settings.workspace_barrier


def _validate_workspace(ws: Sequence[Sequence[float]], key: str, err: type[ConfigError]) -> shapely.Polygon:
    """The workspace as a valid simple polygon (convex or not), or ``err`` naming ``key``."""
    return _polygon(ws, key, err)


def _polygon(points: Any, key: str, err: type[ConfigError]) -> shapely.Polygon:
    try:
        arr = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise err(key, f"must be a list of [x, y] points ({exc})") from exc
    _check(arr.ndim == 2 and arr.shape[1] == 2, key, "must be a list of [x, y] points", err)
    _check(arr.shape[0] >= 3, key, f"a polygon needs at least 3 points, got {arr.shape[0]}", err)
    _check(bool(np.all(np.isfinite(arr))), key, "coordinates must be finite", err)
    poly = shapely.Polygon(arr)
    _check(poly.is_valid and poly.area > 0, key, f"is not a valid simple polygon ({shapely.is_valid_reason(poly)})",
           err)
    return poly


def ccw(points: Sequence[Sequence[float]]) -> tuple[tuple[float, float], ...]:
    """Return the polygon's vertices counter-clockwise, without a repeated closing vertex."""
    arr = np.asarray(points, dtype=float)
    if len(arr) > 3 and np.allclose(arr[0], arr[-1]):
        arr = arr[:-1]
    x, y = arr[:, 0], arr[:, 1]
    signed = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    if signed < 0:
        arr = arr[::-1]
    return tuple((float(a), float(b)) for a, b in arr)


# --------------------------------------------------------------------------- from mappings


def _section(data: Any, key: str) -> Mapping[str, Any]:
    if data is None:
        return {}
    _check(isinstance(data, Mapping), key, f"must be a mapping, got {type(data).__name__}", ScenarioError)
    return data


def _build(cls: type, data: Mapping[str, Any], prefix: str, **extra: Any) -> Any:
    """Build dataclass ``cls`` from ``data``; unknown keys and wrong types are named."""
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = dict(extra)
    for key, value in data.items():
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if key not in known or key in extra:
            raise ScenarioError(dotted, f"unknown key (known: {', '.join(sorted(k for k in known if k not in extra))})")
        default = known[key].default
        kwargs[key] = _coerce(value, default, dotted)
    try:
        return cls(**kwargs)
    except ScenarioError:
        raise
    except ConfigError as exc:
        key = f"{prefix}.{exc.key}" if prefix and exc.key else (exc.key or prefix)
        raise ScenarioError(key, exc.problem) from exc


def _coerce(value: Any, default: Any, key: str) -> Any:
    if isinstance(default, bool):
        _check(isinstance(value, bool), key, f"must be true or false, got {value!r}", ScenarioError)
        return value
    if isinstance(default, int) and not isinstance(default, bool):
        _check(isinstance(value, int) and not isinstance(value, bool), key, f"must be an integer, got {value!r}",
               ScenarioError)
        return value
    if isinstance(default, float):
        _check(isinstance(value, (int, float)) and not isinstance(value, bool), key,
               f"must be a number, got {value!r}", ScenarioError)
        _check(math.isfinite(value), key, f"must be finite, got {value!r}", ScenarioError)
        return float(value)
    if isinstance(default, str):
        _check(isinstance(value, str), key, f"must be a string, got {value!r}", ScenarioError)
        return value
    if isinstance(default, tuple):
        _check(isinstance(value, (list, tuple)), key, f"must be a list, got {value!r}", ScenarioError)
        out = []
        for i, v in enumerate(value):
            _check(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
                   f"{key}[{i}]", f"must be a finite number, got {v!r}", ScenarioError)
            out.append(float(v))
        return tuple(out)
    return value


def controller_from_mapping(
    data: Mapping[str, Any] | None,
    *,
    workspace: Sequence[Sequence[float]],
    n_agents: int,
    sensor_radius: float,
    max_speed: float,
    prefix: str = "controller",
) -> ControllerConfig:
    """Build a :class:`ControllerConfig` from the ``controller`` mapping of a scenario."""
    data = dict(_section(data, prefix))
    sub = {}
    for name, cls in (("density", DensityConfig), ("exploration", ExplorationConfig),
                      ("allocation", AllocationConfig), ("cbf", CBFConfig), ("evidence", EvidenceConfig)):
        sub[name] = _build(cls, _section(data.pop(name, None), f"{prefix}.{name}"), f"{prefix}.{name}")
    return _build(
        ControllerConfig, data, prefix,
        workspace=ccw(workspace), n_agents=n_agents, sensor_radius=sensor_radius, max_speed=max_speed, **sub,
    )


_TOP_KEYS = ("name", "workspace", "targets", "agents", "controller", "simulation", "description", "robot",
             "dynamics", "map", "obstacles")
_ROBOT_KEYS = {"model": "kind", "lookahead": "lookahead", "max_angular_speed": "max_angular_speed",
               "max_reverse_speed": "max_reverse_speed", "goal_deadband": "goal_deadband"}


def _robot(data: Any) -> RobotModel:
    raw = _section(data, "robot")
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        _check(key in _ROBOT_KEYS, f"robot.{key}", f"unknown key (known: {', '.join(_ROBOT_KEYS)})", ScenarioError)
        name = _ROBOT_KEYS[key]
        kwargs[name] = _coerce(value, getattr(RobotModel, name), f"robot.{key}")
    try:
        return RobotModel(**kwargs)
    except ConfigError as exc:
        key = next((k for k, v in _ROBOT_KEYS.items() if v == exc.key), exc.key)
        raise ScenarioError(f"robot.{key}", exc.problem) from exc


def _dynamics(data: Any) -> tuple[Dynamics, bool]:
    raw = dict(_section(data, "dynamics"))
    declared = raw.pop("declared", True)
    _check(isinstance(declared, bool), "dynamics.declared", f"must be true or false, got {declared!r}", ScenarioError)
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        _check(key in DYNAMICS_KEYS, f"dynamics.{key}",
               f"unknown key (known: declared, {', '.join(DYNAMICS_KEYS)})", ScenarioError)
        if isinstance(value, str) and value.strip().lower() in ("inf", ".inf"):
            value = math.inf
        _check(isinstance(value, (int, float)) and not isinstance(value, bool), f"dynamics.{key}",
               f"must be a number, got {value!r}", ScenarioError)
        kwargs[key] = float(value)
    try:
        return Dynamics(**kwargs), declared
    except ConfigError as exc:
        raise ScenarioError(f"dynamics.{exc.key}", exc.problem) from exc


def scenario_from_mapping(data: Any, *, default_name: str = "scenario") -> ScenarioConfig:
    """Validate a scenario mapping (as loaded from YAML) and build a :class:`ScenarioConfig`.

    Raises
    ------
    ScenarioError
        Naming the dotted key and the problem, e.g. ``controller.gamma: must be ...``.
    """
    _check(isinstance(data, Mapping), "", "a scenario must be a mapping of keys", ScenarioError)
    for key in data:
        _check(key in _TOP_KEYS, str(key), f"unknown key (known: {', '.join(_TOP_KEYS)})", ScenarioError)
    for key in ("workspace", "targets", "agents"):
        _check(key in data, key, "is required", ScenarioError)
    name = data.get("name", default_name)
    _check(isinstance(name, str) and name != "", "name", "must be a non-empty string", ScenarioError)

    _validate_workspace(data["workspace"], "workspace", ScenarioError)
    workspace = ccw(data["workspace"])
    ws_poly = shapely.Polygon(workspace)

    targets_raw = data["targets"]
    _check(isinstance(targets_raw, list), "targets", "must be a list of polygons", ScenarioError)
    targets = []
    for i, t in enumerate(targets_raw):
        poly = _polygon(t, f"targets[{i}]", ScenarioError)
        _check(ws_poly.intersects(poly), f"targets[{i}]", "lies outside the workspace", ScenarioError)
        targets.append(ccw(t))

    agents_raw = dict(_section(data["agents"], "agents"))
    _check("positions" in agents_raw, "agents.positions", "is required", ScenarioError)
    try:
        pos = np.asarray(agents_raw.pop("positions"), dtype=float)
    except (TypeError, ValueError) as exc:
        raise ScenarioError("agents.positions", f"must be a list of [x, y] ({exc})") from exc
    _check(pos.ndim == 2 and pos.shape[1] == 2 and len(pos) >= 1, "agents.positions",
           "must be a non-empty list of [x, y]", ScenarioError)
    _check(bool(np.all(np.isfinite(pos))), "agents.positions", "must be finite", ScenarioError)
    names_raw = agents_raw.pop("names", None)
    if names_raw is None:
        names = tuple(f"agent_{i}" for i in range(len(pos)))
    else:
        _check(isinstance(names_raw, list) and all(isinstance(n, str) and n for n in names_raw)
               and len(set(names_raw)) == len(names_raw) == len(pos),
               "agents.names", "must be a list of distinct non-empty strings, one per position", ScenarioError)
        names = tuple(names_raw)
    agents = _build(AgentsConfig, agents_raw, "agents",
                    positions=tuple((float(x), float(y)) for x, y in pos), names=names)
    _finite_positive_s(agents.sensor_radius, "agents.sensor_radius")
    _finite_positive_s(agents.max_speed, "agents.max_speed")
    inside = shapely.contains_xy(ws_poly, pos[:, 0], pos[:, 1])
    _check(bool(np.all(inside)), "agents.positions",
           f"agent {int(np.argmin(inside))} starts outside the workspace", ScenarioError)

    controller = controller_from_mapping(
        data.get("controller"), workspace=workspace, n_agents=len(pos),
        sensor_radius=agents.sensor_radius, max_speed=agents.max_speed,
    )
    if len(pos) > 1:
        from scipy.spatial import cKDTree

        pairs = cKDTree(pos).query_pairs(controller.d_min, output_type="ndarray")
        if len(pairs):
            i, j = pairs[0]
            gap = float(np.linalg.norm(pos[i] - pos[j]))
            raise ScenarioError("agents.positions",
                                f"agents {i} and {j} start {gap:.3f} m apart, closer than d_min {controller.d_min}")

    sim_raw = dict(_section(data.get("simulation"), "simulation"))
    noise = _build(SensorNoiseConfig, _section(sim_raw.pop("sensor_noise", None), "simulation.sensor_noise"),
                   "simulation.sensor_noise")
    simulation = _build(SimulationConfig, sim_raw, "simulation", sensor_noise=noise)
    _finite_positive_s(simulation.dt, "simulation.dt")
    _finite_positive_s(simulation.duration, "simulation.duration")
    steps_per_control = controller.period / simulation.dt
    _check(abs(steps_per_control - round(steps_per_control)) < 1e-9 and round(steps_per_control) >= 1,
           "simulation.dt", f"the control period {controller.period:g} s must be a whole multiple of dt "
           f"{simulation.dt:g} s", ScenarioError)
    for i, t in enumerate(simulation.snapshot_times):
        _check(0 <= t, f"simulation.snapshot_times[{i}]", "must be >= 0", ScenarioError)
    _finite_positive_s(simulation.position_noise, "simulation.position_noise", allow_zero=True)
    robot = _robot(data.get("robot"))
    dynamics, declared = _dynamics(data.get("dynamics"))
    map_file, map_settings = _map_section(data.get("map"))
    obstacles_raw = data.get("obstacles", [])
    _check(isinstance(obstacles_raw, list), "obstacles", "must be a list of polygons", ScenarioError)
    obstacles = tuple(ccw(_check_polygon(o, f"obstacles[{i}]")) for i, o in enumerate(obstacles_raw))
    return ScenarioConfig(name=name, workspace=workspace, targets=tuple(targets), agents=agents,
                          controller=controller, simulation=simulation, robot=robot, dynamics=dynamics,
                          dynamics_declared=declared, map_file=map_file, obstacles=obstacles,
                          map_settings=map_settings)


def _check_polygon(raw: Any, key: str) -> Any:
    _polygon(raw, key, ScenarioError)
    return raw


def _map_section(raw: Any) -> tuple[str, MapSettings]:
    """The ``map`` key: a file name, or a mapping with ``file`` (optional) and :class:`MapSettings` keys."""
    if raw is None:
        return "", MapSettings()
    if isinstance(raw, str):
        _check(raw != "", "map", "must be a map_server YAML file name or a mapping", ScenarioError)
        return raw, MapSettings()
    section = dict(_section(raw, "map"))
    file = section.pop("file", "")
    _check(isinstance(file, str), "map.file", f"must be a file name, got {file!r}", ScenarioError)
    deadlock = _build(DeadlockConfig, _section(section.pop("deadlock", None), "map.deadlock"), "map.deadlock")
    return file, _build(MapSettings, section, "map", deadlock=deadlock)


def _finite_positive_s(value: float, key: str, *, allow_zero: bool = False) -> None:
    _finite_positive(value, key, allow_zero=allow_zero, err=ScenarioError)
