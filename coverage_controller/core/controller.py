"""The centralized coverage controller: one step = sensor reports in, safe commands out.

``CoverageController.step(positions, reports, t)`` does, in order:

1. fold the sensor reports into the detected region and the explored space
   (:mod:`.detected`; the controller never sees the targets);
2. evaluate eq. (4) on the detected region (:mod:`.density`);
3. partition the workspace into Voronoi cells of the agents (eq. 1,
   :mod:`.partition`) and integrate mass and centroids (:mod:`.centroids`);
4. decide who explores and who covers which detected cluster
   (:mod:`.allocation`) and pick each agent's goal: the density-weighted
   centroid of its cell within its cluster (CVT, the paper), the nearest
   point of the cluster it is recruited to, or the centroid of the
   unexplored part of its cell (exploration);
5. ``u_nom = -k (p_i - goal_i)`` (eq. 10) through the CBF-QP (eq. 11,
   :mod:`.cbf`); if the QP is not solved, every agent is stopped (zero
   velocity keeps every barrier where it is, so it is safe whenever the
   current state is), and the status says so.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import shapely
from scipy import ndimage
from scipy.spatial import cKDTree

from .allocation import EXPLORE, allocate
from .cbf import CBFFilter
from .centroids import CellMoments, cell_moments
from .config import ControllerConfig
from .deadlock import DeadlockResolver
from .density import mixture_at_cells, mixture_on_raster
from .detected import DetectedMap, SensorReport, clean_polygons
from .errors import ConfigError, StateError
from .geodesic import GeodesicCells
from .geometry import min_pairwise_distance
from .grid import Raster
from .partition import labels_at, raster_labels
from .walls import Walls
from .workspace import Workspace

__all__ = ["CoverageController", "StepDiagnostics", "MODES"]

#: goal kinds, in the order of ``StepDiagnostics.mode`` codes
MODES = ("cover", "recruit", "explore", "frontier", "spread", "idle")
_COVER, _RECRUIT, _EXPLORE, _FRONTIER, _SPREAD, _IDLE = range(len(MODES))


@dataclass(frozen=True)
class StepDiagnostics:
    """What one controller step computed, for the status topic, metrics and figures.

    Attributes
    ----------
    t : float
        Time of the step (s).
    cost : float
        Locational cost H (eq. 2) of eq. (4) over the detected region.
    mass : (N,) float
        Eq. (4) mass of each agent's Voronoi cell within the detected region.
    centroid : (N, 2) float
        Density-weighted centroid of that cell part (NaN when massless).
    goal : (N, 2) float
        Point each agent was steered to.
    mode : (N,) int
        Index into :data:`MODES`.
    assignment : (N,) int
        Cluster per agent (-1: exploring).
    sensing : (N,) bool
        ``rho_i`` as last reported.
    n_clusters, explorers : int
    quotas : (K,) int
    unexplored_area : float
    qp_status : str
        The filter's status; ``fallback:<status>`` when every agent was
        stopped, ``held:<status>`` when only the ``held`` agents were.
    qp_ok : bool
        The commands are the QP's: every agent's part solved, or every
        part but those of the ``held`` agents (held still).  False: the
        fallback, every agent stopped.
    qp_solve_time_s : float
    qp_iterations, n_pairs : int
    min_distance : float
    step_time_s : float
    held : (N,) bool
        Agents held still because their own part of the QP had no solution
        (``cbf.fallback: agents``, split sharing).
    """

    t: float
    cost: float
    mass: np.ndarray
    centroid: np.ndarray
    goal: np.ndarray
    mode: np.ndarray
    assignment: np.ndarray
    sensing: np.ndarray
    n_clusters: int
    explorers: int
    quotas: np.ndarray
    unexplored_area: float
    qp_status: str
    qp_ok: bool
    qp_solve_time_s: float
    qp_iterations: int
    n_pairs: int
    min_distance: float
    step_time_s: float
    held: np.ndarray | None = None


def _cell_totals(mass_ac: np.ndarray, mx_ac: np.ndarray, my_ac: np.ndarray, pts: np.ndarray, phi: np.ndarray,
                 owner: np.ndarray, pos: np.ndarray, cell_area: float) -> CellMoments:
    """Each agent's whole-cell moments from its per-cluster ones (:func:`~.centroids.cell_moments`' values,
    summed in another order), and the cost of eq. (2).

    The cost is expanded about each agent, ``sum phi ||q - p||^2 = S2 - 2 p . S1 + ||p||^2 S0``, with the
    points taken about the middle of their bounding box (so the second moments stay small and the
    cancellation costs at most ~1e-12 relative): one more weighted sum instead of a gather of every
    point's agent position.
    """
    mass = mass_ac.sum(axis=1)
    mx, my = mx_ac.sum(axis=1), my_ac.sum(axis=1)
    centroid = np.full((len(pos), 2), np.nan)
    ok = mass > 0
    centroid[ok, 0] = mx[ok] / mass[ok]
    centroid[ok, 1] = my[ok] / mass[ok]
    if len(pts) == 0:
        return CellMoments(mass=mass, centroid=centroid, cost=np.zeros(len(pos)))
    # the middle of the points' box (row-major sorted: the first and the last point bound y)
    mid = (0.5 * (pts[:, 0].min() + pts[:, 0].max()), 0.5 * (pts[0, 1] + pts[-1, 1]))
    qx, qy = pts[:, 0] - mid[0], pts[:, 1] - mid[1]
    s2 = np.bincount(owner, weights=phi * (qx * qx + qy * qy), minlength=len(pos))[: len(pos)] * cell_area
    px, py = pos[:, 0] - mid[0], pos[:, 1] - mid[1]
    s1x, s1y = mx - mass * mid[0], my - mass * mid[1]
    cost = np.maximum(s2 - 2.0 * (px * s1x + py * s1y) + (px * px + py * py) * mass, 0.0)
    return CellMoments(mass=mass, centroid=centroid, cost=cost)


class CoverageController:
    """Centralized detection-and-coverage controller (pure: no ROS).

    Parameters
    ----------
    config : ControllerConfig
    extra_rows : int
        Linear rows per agent given to every :meth:`step` as ``agent_rows``
        (a unicycle's turn-rate limit, :func:`~.robot_model.turn_rate_rows`: 2).
    walls : Walls, optional
        A map's obstacles (:mod:`.walls`): free-space rasters, geodesic cells,
        goals routed along free paths, the obstacle barrier.  None: no map, the
        workspace polygon alone (as before).
    """

    def __init__(self, config: ControllerConfig, *, extra_rows: int = 0, walls: Walls | None = None) -> None:
        self.config = config
        self.extra_rows = int(extra_rows)
        self.n = config.n_agents
        self.workspace = Workspace(config.workspace)
        self.walls = walls
        self._set_rasters(walls)
        self.map = DetectedMap(self.fine, self.coarse, min_shift=config.report_min_shift, evidence=config.evidence,
                               sight=walls.sight if walls is not None else None)
        self.deadlock = self._make_deadlock(walls)
        self.cbf = self._make_cbf(config)
        self.rho = np.zeros(self.n, dtype=bool)
        self._det_centre = np.full((self.n, 2), np.nan)
        self._prev_cell = np.full(self.n, -1, dtype=np.intp)   # a cell of last step's assigned cluster
        self._prev_core = np.full(self.n, -1, dtype=np.intp)   # and its nearest most-evidenced cell (not checkpointed)
        self._frontier = np.full(self.n, -1, dtype=np.intp)    # sticky frontier goal per explorer
        self._blind_since = np.full(self.n, np.nan)           # since when a covering agent senses nothing at its goal
        self._reexamining = np.zeros(self.n, dtype=bool)       # heading for its cluster's nearest cell to look again
        self._parts: GeodesicCells | None = None               # a map's geodesic cells of this step
        self.n_present = 0                                     # agents taking part in this step
        self._boundary_trees: dict[bytes, cKDTree] = {}      # k-d tree of each cluster's boundary cells, by cells
        self._cells_key: tuple | None = None                 # what _detected_cells last computed for
        self._cells: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.steps = 0
        #: wall time (s) of each stage of the last step: observe, clusters, density, partition,
        #: centroids, allocation, exploration, paths (on a map: the waypoints along free paths), cbf
        self.timings: dict[str, float] = {}

    def _set_rasters(self, walls: Walls | None) -> None:
        """The rasters of the workspace (only its free space on a map) and what is derived from them."""
        config = self.config
        self.fine = Raster.over(config.workspace, config.grid_resolution)
        self.coarse = Raster.over(config.workspace, config.exploration.resolution)
        if walls is not None:
            self.fine = walls.free_raster(self.fine)
            self._geo_fine = walls.partition(self.fine)
            # the space to explore: the free cells a sensor sees from where the robots can go
            self.coarse = walls.seeable_raster(walls.free_raster(self.coarse), radius=config.sensor_radius,
                                               viewpoints=self._geo_fine)
            # the explorers' cells are the fine raster's, read at the coarse cells' centres: a coarse raster of
            # its own would close passages narrower than a few of its cells
            self._coarse_on_fine = self.fine.index_of(self.coarse.centres(np.flatnonzero(self.coarse.inside.ravel())))
        self._coarse_idx = np.flatnonzero(self.coarse.inside.ravel())
        self._coarse_pts = self.coarse.centres(self._coarse_idx)
        self._coarse_pos = np.full(self.coarse.shape[0] * self.coarse.shape[1], -1, dtype=np.intp)
        self._coarse_pos[self._coarse_idx] = np.arange(len(self._coarse_idx))   # flat cell -> row of _coarse_pts

    def set_walls(self, walls: Walls | None) -> None:
        """Take another map while the team runs (a newer ``map``), keeping what has been sensed.

        The rasters keep their shape (the workspace's bounding box), so the
        detected map keeps its evidence where the new map is free and its
        explored cells where the new map is free; what lies in a wall now is
        dropped.  Seats stay (cells of the same raster); sticky frontiers,
        cached cluster trees and the step's geodesic cells are recomputed.
        The CBF gets the new map's obstacle rows.  None: no map, the
        workspace polygon alone.
        """
        old = self.map
        self.walls = walls
        self._set_rasters(walls)
        self.map = DetectedMap(self.fine, self.coarse, min_shift=old.min_shift, evidence=old.evidence_rule,
                               sight=walls.sight if walls is not None else None)
        if old.explored.any() or np.any(old.evidence):   # sensed already (before: as if built with the map)
            self.map.set_evidence(np.where(self.fine.inside, old.evidence, 0).astype(old.evidence.dtype))
            self.map.explored = old.explored & self.coarse.inside
            self.map.version = old.version + 1
        self.cbf = self._make_cbf(self.config)
        self.deadlock = self._make_deadlock(walls)
        self._frontier[:] = -1
        self._parts = None
        self._boundary_trees = {}
        self._cells_key = None
        self._cells = None

    def _make_deadlock(self, walls: Walls | None) -> DeadlockResolver | None:
        """A map's narrow passages: a standstill short of the goal resolved by a sidestep (docs/maps.md)."""
        rule = walls.settings.deadlock if walls is not None else None
        return (DeadlockResolver(self.n, rule, reach=2.0 * self.config.d_min) if rule is not None and rule.enabled
                else None)

    def _make_cbf(self, config: ControllerConfig) -> CBFFilter:
        return CBFFilter(n_agents=self.n, d_min=config.d_min, gamma=config.gamma, max_speed=config.max_speed,
                         period=config.period, workspace=config.workspace, settings=config.cbf,
                         extra_rows=self.extra_rows,
                         obstacles=self.walls.barrier if self.walls is not None else None)

    @property
    def seats(self) -> np.ndarray:
        """(N,) int: per agent, a fine-raster cell of the cluster last step seated it on (-1: exploring, or
        not allocated); a step maps it to that step's cluster labels.  A copy."""
        return self._prev_cell.copy()

    def restore_seats(self, seats: np.ndarray) -> None:
        """Take the seats of :attr:`seats` (a checkpoint's) as last step's allocation.

        Raises
        ------
        StateError
            Not (N,) integers from -1 to the number of fine cells - 1.
        """
        cells = np.asarray(seats)
        if (cells.shape != (self.n,) or not np.issubdtype(cells.dtype, np.integer)
                or np.any((cells < -1) | (cells >= self.fine.shape[0] * self.fine.shape[1]))):
            raise StateError(f"seats must be {self.n} fine-raster cells or -1, got {cells!r}")
        self._prev_cell[:] = cells
        self._prev_core[:] = -1                                # a checkpoint holds the nearest cells only

    def reconfigure(self, config: ControllerConfig) -> None:
        """Take new settings at run time, keeping the detected map and the agents' state.

        The rasters are fixed when the controller is built, so the workspace,
        the number of agents and both resolutions cannot change.

        Raises
        ------
        ConfigError
            Naming the first fixed setting that differs.
        """
        for name in ("workspace", "n_agents", "grid_resolution"):
            if getattr(config, name) != getattr(self.config, name):
                raise ConfigError(name, "cannot change while the controller runs")
        if config.exploration.resolution != self.config.exploration.resolution:
            raise ConfigError("exploration.resolution", "cannot change while the controller runs")
        self.cbf = self._make_cbf(config)
        self.map.min_shift = float(config.report_min_shift)
        if config.evidence != self.map.evidence_rule:
            self.map.evidence_rule = config.evidence
            self.map.set_evidence(self.map.evidence)          # clamped to the new range, detected re-derived
        self.config = config

    # ------------------------------------------------------------------ inputs

    def observe(self, reports: Iterable[SensorReport]) -> None:
        """Fold sensor reports into the detected map and rho."""
        reports = list(reports)
        for rep in reports:
            if not 0 <= rep.agent < self.n:
                raise StateError(f"report for agent {rep.agent}, but there are {self.n} agents")
        self.map.update_many(reports)
        for rep in reports:
            self.rho[rep.agent] = bool(rep.detected)
            if rep.detected and rep.polygons and self.config.density.center == "detection":
                geom = clean_polygons(rep.polygons)
                if not shapely.is_empty(geom) and shapely.area(geom) > 0:
                    c = shapely.centroid(geom)
                    self._det_centre[rep.agent] = (shapely.get_x(c), shapely.get_y(c))

    def density_raster(self, positions: np.ndarray) -> np.ndarray:
        """Eq. (4) on the detected region (0 elsewhere) over the fine raster, for display.

        Parameters
        ----------
        positions : (N, 2) float

        Returns
        -------
        (ny, nx) float
        """
        pos = np.array(positions, dtype=float).reshape(self.n, 2)
        cfg = self.config
        centres = self._det_centre if cfg.density.center == "detection" else pos
        rho = self.rho & np.all(np.isfinite(centres), axis=1)
        mix = mixture_on_raster(self.fine, means=np.where(rho[:, None], centres, 0.0), rho=rho,
                                weights=cfg.density.weight, sigmas=np.asarray(cfg.density.sigma, dtype=float),
                                cutoff=cfg.density.cutoff)
        return np.where(self.map.detected, cfg.density.phi0 + mix, 0.0)

    def _validate(self, positions: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        pos = np.array(positions, dtype=float)
        if pos.shape != (self.n, 2):
            raise StateError(f"positions must have shape ({self.n}, 2), got {pos.shape}")
        need = np.ones(self.n, dtype=bool) if active is None else active
        if not np.all(np.isfinite(pos[need])):
            raise StateError("positions must be finite (of every active agent)")
        return pos

    # ------------------------------------------------------------------ the step

    def step(self, positions: np.ndarray, reports: Iterable[SensorReport] = (), t: float = 0.0, *,
             active: np.ndarray | None = None, extra_radius: np.ndarray | None = None,
             agent_rows: tuple[np.ndarray, np.ndarray] | None = None,
             nominal: np.ndarray | None = None,
             velocity: np.ndarray | None = None) -> tuple[np.ndarray, StepDiagnostics]:
        """One control step.

        Parameters
        ----------
        positions : (N, 2) float
            Current agent positions (copied, never modified).  Rows of
            agents with no known position may be NaN (they must be inactive).
        reports : iterable of SensorReport
            Sensor reports received since the last step.
        t : float
            Time of the step (s).
        active : (N,) bool, optional
            Agents to control (default: all).  An inactive agent with a known
            position (stale odometry) gets a zero command, is left out of the
            partition and the allocation (the others re-balance over its
            share), and stays in the CBF-QP as a fixed obstacle; one with a
            NaN position (never heard from, or dropped) is left out entirely.
        extra_radius : (N,) float, optional
            Safety-distance growth per agent (m), e.g. ``max_speed * age`` of
            a stale agent's last position.
        agent_rows : ((N, R, 2), (N, R)) float, optional
            The per-agent rows ``a . u_i <= b`` (``R = extra_rows``) for this
            step, e.g. :func:`~.robot_model.turn_rate_rows` of the headings.
        nominal : (N, 2) float, optional
            Where finite, the nominal command of an active agent instead of
            the goal-seeking one (an evasion: :meth:`~.loop.ControlLoop.step`);
            the CBF-QP filters it as any.
        velocity : (N, 2) float, optional
            The agents' measured velocities, for the CBF-QP's hold of an agent
            whose stopping disk reaches past a wall's margin
            (:meth:`~.cbf.CBFFilter.filter`).

        Returns
        -------
        commands : (N, 2) float
            Velocity commands, ``||u_i|| <= max_speed``.
        diagnostics : StepDiagnostics
        """
        t0 = time.perf_counter()
        act = np.ones(self.n, dtype=bool) if active is None else np.asarray(active, dtype=bool).reshape(self.n).copy()
        pos_all = self._validate(positions, act)
        present = np.all(np.isfinite(pos_all), axis=1)
        marks = [time.perf_counter()]
        self.observe(reports)
        marks.append(time.perf_counter())
        cfg = self.config
        ca = self.fine.cell_area
        idx = np.flatnonzero(act)                       # the agents that take part in coverage
        n = len(idx)
        pos = pos_all[idx]
        goal_all = np.where(present[:, None], pos_all, np.nan)
        mode_all = np.full(self.n, _IDLE, dtype=int)
        assign_all = np.full(self.n, EXPLORE, dtype=int)
        if n == 0:
            self.timings = {}
            return self._finish(t0, t, pos_all, present, act, goal_all, mode_all, assign_all, extra_radius,
                                agent_rows, cost=0.0, mass=np.zeros(self.n), centroid=np.full((self.n, 2), np.nan), k=0,
                                quotas=np.zeros(0, dtype=int), explorers=0, nominal=nominal, velocity=velocity)

        # ---- clusters of the detected region and each agent's distance to them
        labels, k = self.map.clusters(cfg.allocation.merge_distance)
        flat_labels = labels.ravel()
        d_flat, d_pts, d_lab, areas = self._detected_cells(k, flat_labels, ca)
        dist, near = self._cluster_distances(pos, labels, k)
        self._parts = None                                # this step's geodesic cells, once computed
        self.n_present = len(pos)
        members = np.full(n, EXPLORE, dtype=int)
        if k:
            best = np.argmin(dist, axis=1)
            within = dist[np.arange(n), best] <= cfg.sensor_radius
            members[within] = best[within]

        marks.append(time.perf_counter())
        # ---- eq. (4) on the detected cells, Voronoi labels, per (agent, cluster) moments
        centres = self._det_centre[idx] if cfg.density.center == "detection" else pos
        rho = self.rho[idx] & np.all(np.isfinite(centres), axis=1)
        sig = np.asarray(cfg.density.sigma, dtype=float)
        if len(d_flat):
            phi = cfg.density.phi0 + mixture_at_cells(
                self.fine, d_flat, means=np.where(rho[:, None], centres, 0.0), rho=rho,
                weights=cfg.density.weight, sigmas=sig, cutoff=cfg.density.cutoff)
            marks.append(time.perf_counter())
            if self.walls is None:
                owner = labels_at(self.fine, d_flat, pos, block=cfg.partition_block)
            else:
                # geodesic cells; a detected cell no agent can reach weighs nothing
                self._parts = self._geo_fine.cells(pos, key="all")
                owner = self._parts.owner[d_flat]
                phi = np.where(owner >= 0, phi, 0.0)
                owner = np.maximum(owner, 0)
        else:
            phi = np.zeros(0)
            owner = np.zeros(0, dtype=np.intp)
            marks.append(time.perf_counter())
        marks.append(time.perf_counter())
        kk = max(k, 1)
        key = owner * kk + d_lab
        mass_ac = np.bincount(key, weights=phi, minlength=n * kk)[: n * kk].reshape(n, kk) * ca
        mx_ac = np.bincount(key, weights=phi * d_pts[:, 0], minlength=n * kk)[: n * kk].reshape(n, kk) * ca
        my_ac = np.bincount(key, weights=phi * d_pts[:, 1], minlength=n * kk)[: n * kk].reshape(n, kk) * ca
        cover = _cell_totals(mass_ac, mx_ac, my_ac, d_pts, phi, owner, pos, ca)

        marks.append(time.perf_counter())
        # ---- allocation (previous seats mapped to today's cluster labels through a remembered cell)
        prev_cell = self._prev_cell[idx]
        prev = None
        if k and np.any(prev_cell >= 0):
            prev = self._previous_seats(prev_cell, flat_labels, d_pts, d_lab, pos, core_cell=self._prev_core[idx])
        alloc = allocate(
            distances=dist, members=members, areas=areas, unexplored_area=self.map.unexplored_area(),
            active=np.ones(n, dtype=bool), previous=prev, explore_weight=cfg.allocation.explore_weight,
            switch_penalty=cfg.allocation.switch_penalty, stick_bonus=cfg.allocation.stick_bonus,
            hysteresis=cfg.allocation.hysteresis, keep_seats=cfg.allocation.keep_seats,
            settled_band=cfg.allocation.settled_band,
        )
        assign = alloc.assignment

        # ---- goals
        goal = pos.copy()
        mode = np.full(n, _IDLE, dtype=int)
        seated = np.flatnonzero(assign >= 0)
        c = assign[seated]
        m = mass_ac[seated, c]
        cover_here = m > 0
        # the centroid of the agent's part of its cluster, or (no mass there yet) the cluster's nearest point
        with np.errstate(invalid="ignore", divide="ignore"):
            centroid_c = np.column_stack([mx_ac[seated, c] / m, my_ac[seated, c] / m])
        goal[seated] = np.where(cover_here[:, None], self._inside(centroid_c), near[seated, c])
        mode[seated] = np.where(cover_here, _COVER, _RECRUIT)
        if cfg.evidence.reexamine_after > 0:
            self._reexamine(t, idx, pos, assign, near, goal, mode)
        explorers = np.flatnonzero(assign < 0)
        marks.append(time.perf_counter())
        if len(explorers):
            self._explore_goals(pos, idx, explorers, goal, mode)
        marks.append(time.perf_counter())
        self.timings = dict(zip(("observe", "clusters", "density", "partition", "centroids", "allocation",
                                 "exploration"), np.diff(marks)))
        self._prev_cell[:] = -1
        self._prev_core[:] = -1
        if k:
            has = assign >= 0
            nearest_cells = self.fine.index_of(near[np.arange(n), np.maximum(assign, 0)])
            self._prev_cell[idx[has]] = nearest_cells[has]
            seated = np.flatnonzero(has)
            self._prev_core[idx[seated]] = self._seat_cells(pos[seated], assign[seated], d_flat, d_pts, d_lab, k)
        if self.walls is not None:
            tp = time.perf_counter()
            goal = self._along_free_paths(pos, goal)
            self.timings["paths"] = time.perf_counter() - tp
        elif cfg.route_goals and not self.workspace.convex:
            goal = self.workspace.route(pos, goal, cfg.goal_clearance)
        goal_all[idx] = goal
        mode_all[idx] = mode
        assign_all[idx] = assign
        mass_all = np.zeros(self.n)
        mass_all[idx] = cover.mass
        centroid_all = np.full((self.n, 2), np.nan)
        centroid_all[idx] = cover.centroid
        return self._finish(t0, t, pos_all, present, act, goal_all, mode_all, assign_all, extra_radius,
                            agent_rows, cost=float(cover.cost.sum()), mass=mass_all, centroid=centroid_all, k=k,
                            quotas=alloc.quotas, explorers=int(len(explorers)), nominal=nominal,
                            velocity=velocity)

    def _seat_cells(self, pos: np.ndarray, clusters: np.ndarray, d_flat: np.ndarray, d_pts: np.ndarray,
                    d_lab: np.ndarray, k: int) -> np.ndarray:
        """The second cell by which each seated agent's seat is remembered: its nearest cell among its
        cluster's cells holding the cluster's most evidence (:meth:`_previous_seats` falls back on it).

        The most-evidenced cells are the ones seen most often as target: a target's cells climb to the
        cap at every report, a one-off false claim or a vertex's noise adds one hit to cells that the next
        look clears.  Remembered by its nearest cell alone, a seat went with a false blob merged on the
        near side of its cluster: noise campaign seed 7000027 (13 agents, false
        positives 4.2 %, false negatives 25.6 %) lost an agent's seat to the disc every 1 to 3 s as the
        blobs between it and the disc came and went, and it went back and forth between the disc, the
        sliver and exploring for the last 10 s (ending 0.03 m beyond sensing reach).  With exact reports
        no detected cell is ever cleared, so any cell of the cluster gives the same label: the paper runs
        are unchanged.

        Parameters
        ----------
        pos : (m, 2) float
            The seated agents' positions.
        clusters : (m,) int
            Their clusters, 0..K-1.
        d_flat : (D,) int
            The detected cells (flat fine-raster indices).
        d_pts : (D, 2) float
            Their centres.
        d_lab : (D,) int
            Their clusters, 0..K-1.
        k : int
            The number of clusters.

        Returns
        -------
        (m,) int
            A flat fine-raster cell per agent.
        """
        if len(pos) == 0:
            return np.zeros(0, dtype=np.intp)
        ev = self.map.evidence.ravel()[d_flat]
        top = np.full(k, np.iinfo(ev.dtype).min, dtype=ev.dtype)
        np.maximum.at(top, d_lab, ev)
        best = np.flatnonzero(ev == top[d_lab])
        # one tree for every cluster: a cluster's cells lie on their own plane, far from every other's
        span = 1.0 + float(np.ptp(d_pts)) + float(np.max(np.abs(pos))) if len(d_pts) else 1.0
        tree = cKDTree(np.column_stack([d_pts[best], d_lab[best] * 4.0 * span]))
        _, row = tree.query(np.column_stack([pos, clusters * 4.0 * span]))
        return np.asarray(d_flat[best[np.atleast_1d(row)]], dtype=np.intp)

    def _previous_seats(self, prev_cell: np.ndarray, flat_labels: np.ndarray, d_pts: np.ndarray,
                        d_lab: np.ndarray, pos: np.ndarray, *, core_cell: np.ndarray | None = None) -> np.ndarray:
        """Last step's seats in today's cluster labels, through each agent's remembered cell.

        The remembered cell is the agent's nearest cell of its cluster: for an agent still on its way, a
        cell of the cluster's edge, which another agent's noisy report can take out of the map for a step
        (a vertex a little off, a missed detection, a false blob merged on its side).  Such a seat is not
        lost: it maps to the cluster of the nearest detected cell within ``allocation.merge_distance`` of
        the remembered one (the distance within which cells are one cluster), else to the cluster of its
        second remembered cell (``core_cell``, :meth:`_seat_cells`) if that is still detected, and is
        lost only when neither is (the cluster is gone).

        A remembered cell within the agent's own sensing reach is not carried over: the agent sees that
        place itself, and its absence is the agent's own finding (its footprint saw it empty), not someone
        else's noise.  Carried over, such a seat moves the agent that has just cleared a false claim under
        it onto the real cluster next to the claim's remnant, and the remnant recruits an agent from afar
        (``test_phantom``: 33 phantom cells 10 s after the claims stopped).  With exact reports a detected
        cell never clears, so none of this applies (the paper runs are unchanged).

        Parameters
        ----------
        prev_cell : (n,) int
            Each active agent's remembered fine cell (-1: it explored).
        flat_labels : (ny * nx,) int
            Today's cluster label of every fine cell (0: not detected; 1..K).
        d_pts : (D, 2) float
            Today's detected cells' centres.
        d_lab : (D,) int
            Their clusters, 0..K-1.
        pos : (n, 2) float
            The active agents' positions.
        core_cell : (n,) int, optional
            Each agent's nearest most-evidenced cell of its cluster last step (-1: none).

        Returns
        -------
        (n,) int
            The cluster (0..K-1) of each agent's last seat, or ``EXPLORE``.
        """
        prev = np.where(prev_cell >= 0, flat_labels[np.maximum(prev_cell, 0)] - 1, EXPLORE)
        lost = np.flatnonzero((prev_cell >= 0) & (prev < 0))
        if len(lost):
            r = float(self.config.sensor_radius)
            seen = np.hypot(*(self.fine.centres(prev_cell[lost]) - pos[lost]).T) <= r
            lost = lost[~seen]                             # the agent saw its remembered place empty: the seat goes
        if len(lost) and len(d_pts):
            reach = float(self.config.allocation.merge_distance) + 0.5 * self.fine.resolution
            dist, row = cKDTree(d_pts).query(self.fine.centres(prev_cell[lost]), distance_upper_bound=reach)
            dist, row = np.atleast_1d(dist), np.atleast_1d(np.asarray(row, dtype=np.intp))
            found = np.isfinite(dist)
            prev[lost[found]] = d_lab[row[found]]
            lost = lost[~found]
        if len(lost) and core_cell is not None:
            core = np.asarray(core_cell)[lost]
            prev[lost] = np.where(core >= 0, flat_labels[np.maximum(core, 0)] - 1, EXPLORE)
        return prev

    def _reexamine(self, t: float, idx: np.ndarray, pos: np.ndarray, assign: np.ndarray, near: np.ndarray,
                   goal: np.ndarray, mode: np.ndarray) -> None:
        """Send a covering agent that senses nothing at its goal to look at its cluster again.

        An agent seated on a cluster whose goal (the centroid of its part) lies within half a footprint
        of it, and whose reports have said "nothing here" for ``evidence.reexamine_after`` s, heads for
        the cluster's nearest cell instead (mode ``recruit``) until it senses something or loses its
        seat: its reports clear the cells it finds empty, and the cluster goes when they all are.  A
        cluster whose centroid lies outside it (a ring a false claim left, two pieces an agent sits
        between) would otherwise hold it where it never looks.

        Parameters
        ----------
        t : float
        idx : (n,) int
            The active agents (rows of the other arrays).
        pos : (n, 2) float
        assign : (n,) int
        near : (n, K, 2) float
            Each agent's nearest point of each cluster.
        goal : (n, 2) float
            Changed in place.
        mode : (n,) int
            Changed in place.
        """
        rho = self.rho[idx]
        seated = assign >= 0
        reach = 0.5 * self.config.sensor_radius
        blind = (mode == _COVER) & ~rho & (np.hypot(*(pos - goal).T) <= reach)
        since = np.where(blind, np.where(np.isnan(self._blind_since[idx]), t, self._blind_since[idx]), np.nan)
        look = seated & ~rho & (self._reexamining[idx] | (blind & (t - since >= self.config.evidence.reexamine_after)))
        rows = np.flatnonzero(look)
        goal[rows] = near[rows, assign[rows]]
        mode[rows] = _RECRUIT
        self._blind_since[idx] = since
        self._reexamining[idx] = look

    def _detected_cells(self, k: int, flat_labels: np.ndarray,
                        ca: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The detected cells (D,), their centres (D, 2), cluster 0..K-1 (D,) and the clusters' areas (K,).

        Kept while the map and the merge distance stay the same (a settled run changes neither).
        """
        key = (id(self.map), self.map.version, self.config.allocation.merge_distance, k)
        if self._cells_key != key:
            d_flat = self.map.detected_index()                          # sorted; labels > 0 exactly there
            d_lab = flat_labels[d_flat] - 1                            # cluster 0..K-1 per detected cell
            self._cells = (d_flat, self.fine.centres(d_flat), d_lab, np.bincount(d_lab, minlength=k)[:k] * ca)
            self._cells_key = key
        assert self._cells is not None
        return self._cells

    def _finish(self, t0: float, t: float, pos_all: np.ndarray, present: np.ndarray, act: np.ndarray,
                goal: np.ndarray, mode: np.ndarray, assign: np.ndarray, extra_radius: np.ndarray | None,
                agent_rows: tuple[np.ndarray, np.ndarray] | None, *,
                cost: float, mass: np.ndarray, centroid: np.ndarray, k: int, quotas: np.ndarray,
                explorers: int, nominal: np.ndarray | None = None,
                velocity: np.ndarray | None = None) -> tuple[np.ndarray, StepDiagnostics]:
        """Nominal command through the CBF-QP, the fallback, and the diagnostics."""
        cfg = self.config
        u_nom = np.zeros((self.n, 2))
        u_nom[act] = -cfg.gain * (pos_all[act] - goal[act])
        if nominal is not None:
            given = act & np.all(np.isfinite(nominal), axis=1)
            u_nom[given] = nominal[given]
        if self.deadlock is not None:                 # the nominal command only: the QP's rows are untouched
            u_nom = self.deadlock.adjust(t, pos_all, u_nom, act, eligible=mode != _COVER, keep=self.rho)
        extra = np.zeros(self.n) if extra_radius is None else np.nan_to_num(
            np.asarray(extra_radius, dtype=float).reshape(self.n), nan=0.0, posinf=0.0)
        tq = time.perf_counter()
        res = self.cbf.filter(np.where(present[:, None], pos_all, 0.0), u_nom, fixed=~act, extra_radius=extra,
                              absent=~present, agent_rows=agent_rows, velocity=velocity)
        self.timings["cbf"] = time.perf_counter() - tq
        held = np.zeros(self.n, dtype=bool)
        if res.ok:
            assert res.u is not None
            u = res.u.copy()
            status = res.status
        elif res.held is not None and cfg.cbf.fallback == "agents":
            # only these agents' own rows have no common point: they stop, the others keep their commands
            assert res.u is not None
            u = res.u.copy()
            held = res.held.copy()
            status = f"held:{res.status}"
        else:
            u = np.zeros((self.n, 2))
            status = f"fallback:{res.status}"
        u[~act] = 0.0
        self.steps += 1
        diag = StepDiagnostics(
            t=float(t), cost=cost, mass=mass, centroid=centroid, goal=goal, mode=mode, assignment=assign,
            sensing=self.rho.copy(), n_clusters=k, explorers=explorers, quotas=quotas,
            unexplored_area=self.map.unexplored_area(), qp_status=status, qp_ok=res.ok or bool(held.any()),
            qp_solve_time_s=res.solve_time_s, qp_iterations=res.iterations, n_pairs=res.n_pairs,
            min_distance=min_pairwise_distance(pos_all[present]), step_time_s=time.perf_counter() - t0, held=held,
        )
        return u, diag

    def _along_free_paths(self, pos: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Where each agent heads on a map: its goal moved into its own geodesic cell (a passable cell), then
        the point ``lookahead`` metres along its shortest free path to it."""
        assert self.walls is not None
        geo = self._geo_fine
        parts = self._parts if self._parts is not None else geo.cells(pos, key="all")
        return geo.waypoints(parts, pos, goals, lookahead=self.walls.settings.lookahead)

    def _explorer_owner(self, pos: np.ndarray, explorers: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(C,) int: the explorer (a position in ``explorers``) owning each coarse workspace cell (geodesic on a
        map, -1: none reaches it), and on a map (C,) float, the length of its free path to the cell (None
        without a map)."""
        epos = pos[explorers]
        if self.walls is None:
            return raster_labels(self.coarse, epos).ravel()[self._coarse_idx], None
        every = len(epos) == self.n_present                   # every agent explores: the step's own cells
        if self._parts is None:
            self._parts = self._geo_fine.cells(pos, key="all")
        if every:
            parts = self._parts
            owner = parts.owner[self._coarse_on_fine]
        else:
            # from every agent's cells of this step: only the cells of the agents that do not explore change
            use = np.zeros(len(pos), dtype=bool)
            use[explorers] = True
            parts = self._geo_fine.cells(pos, active=use, key="explorers", start_from="all")
            rank = np.full(len(pos) + 1, -1, dtype=np.intp)   # an agent's position in explorers (-1: none)
            rank[explorers] = np.arange(len(explorers))
            owner = rank[parts.owner[self._coarse_on_fine]]
        return owner, parts.distance[self._coarse_on_fine]

    def _inside(self, goals: np.ndarray) -> np.ndarray:
        """Goals brought into a non-convex workspace (``goal_clearance`` inside); as they are in a convex one.

        A centroid of workspace points lies in a convex workspace; in a
        non-convex one the centroid of a non-convex part of a cell (an L
        around a corner) may lie outside, where no agent can go.
        """
        if self.workspace.convex:
            return goals
        return self.workspace.bring_inside(goals, self.config.goal_clearance)

    def _cluster_distances(self, pos: np.ndarray, labels: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Distance from every agent to each cluster, and the nearest cluster point.

        The nearest point of a cluster from outside lies on its boundary, so
        only boundary cells are searched; an agent whose cell is in the
        cluster is at distance 0 from it (its own cell centre).

        Returns
        -------
        dist : (N, K) float
        near : (N, K, 2) float
        """
        n = len(pos)
        dist = np.full((n, k), np.inf)
        near = np.zeros((n, k, 2))
        if k == 0:
            return dist, near
        flat = labels.ravel()
        bflat = self.map.boundary_index()
        blab = flat[bflat] - 1
        own_cell = self.fine.index_of(pos)
        inside_ws = ((pos >= self.fine.origin) & (pos < self.fine.origin + np.array(self.fine.shape[::-1])
                                                  * self.fine.resolution)).all(axis=1)
        own_lab = np.where(inside_ws, flat[own_cell] - 1, -1)
        trees: dict[bytes, cKDTree] = {}
        for c in range(k):
            cells = bflat[blab == c]
            key = cells.tobytes()
            # a cluster whose boundary did not change since last step keeps its tree (while agents discover,
            # measured on the bench: 21 % of the trees at N = 200 and 61 % at N = 1000 on 1M cells)
            tree = self._boundary_trees.get(key)
            if tree is None:
                tree = cKDTree(self.fine.centres(cells))
            trees[key] = tree
            pts = tree.data
            dd, ii = tree.query(pos)
            dist[:, c] = dd
            near[:, c] = pts[ii]
            mine = own_lab == c
            dist[mine, c] = 0.0
            near[mine, c] = self.fine.centres(own_cell[mine])
        self._boundary_trees = trees
        return dist, near

    def _open_within(self, cells: np.ndarray, r: float) -> np.ndarray:
        """Whether an unexplored workspace cell's centre lies within ``r - h`` of each coarse cell's centre.

        The test ``d + h <= r`` is made on the distance in cells times ``h``,
        exactly as a Euclidean distance transform of the explored raster
        would give it, but only over the window of offsets that can pass.

        Parameters
        ----------
        cells : (K,) int
            Flat indices of coarse cells.

        Returns
        -------
        (K,) bool
        """
        h = self.coarse.resolution
        ny, nx = self.coarse.shape
        reach = max(int(np.floor(r / h)), 0)
        dy, dx = np.mgrid[-reach: reach + 1, -reach: reach + 1]
        ok = np.sqrt((dy * dy + dx * dx).astype(float)) * h + h <= r
        dy, dx = dy[ok], dx[ok]
        if len(dy) == 0:
            return np.zeros(len(cells), dtype=bool)
        cy, cx = np.divmod(np.asarray(cells), nx)
        yy, xx = cy[:, None] + dy[None, :], cx[:, None] + dx[None, :]
        valid = (yy >= 0) & (yy < ny) & (xx >= 0) & (xx < nx)
        open_cells = (~self.map.explored & self.coarse.inside).ravel()
        return (valid & open_cells[np.where(valid, yy * nx + xx, 0)]).any(axis=1)

    def _explore_goals(self, pos: np.ndarray, idx: np.ndarray, explorers: np.ndarray, goal: np.ndarray,
                       mode: np.ndarray) -> None:
        """Goals of exploring agents, on the coarse exploration layer.

        The unexplored space is partitioned among the explorers only (agents
        covering a cluster are busy).  An explorer heads for the centroid of
        the unexplored part of its cell while a footprint there would still
        see unexplored space; otherwise for the unexplored cell of its own
        cell nearest to it (a frontier), or, with none in its cell, the
        nearest unexplored cell anywhere.  With nothing left unexplored it
        spreads (CVT on a uniform density over its cell).  A frontier goal
        is kept until it is explored.
        """
        e = self.config.exploration
        r = self.config.sensor_radius
        unexplored = ~self.map.explored.ravel()[self._coarse_idx]
        epos = pos[explorers]
        owner, path_length = self._explorer_owner(pos, explorers)
        reach = owner >= 0                           # all of them without a map
        unexplored &= reach
        if not unexplored.any():
            mom = cell_moments(self._coarse_pts[reach], np.ones(int(reach.sum())), owner[reach], epos,
                               cell_area=self.coarse.cell_area)
            goal[explorers] = self._inside(mom.centroid)
            mode[explorers] = _SPREAD
            return
        upts = self._coarse_pts[unexplored]
        uown = owner[unexplored]
        uidx = np.flatnonzero(unexplored)            # positions in self._coarse_pts
        ne = len(explorers)
        mom = cell_moments(upts, np.ones(len(upts)), uown, epos, cell_area=self.coarse.cell_area)
        centroid = self._inside(mom.centroid)
        area = np.bincount(uown, minlength=ne)[:ne] * self.coarse.cell_area
        has_c = np.all(np.isfinite(centroid), axis=1)
        seen_from_c = np.zeros(ne, dtype=bool)
        if has_c.any():
            # only when the footprint at the centroid surely reaches an unexplored cell centre (one coarse
            # cell of margin: the centroid's own cell centre is up to h/sqrt(2) away, and the agent approaches
            # its goal asymptotically); otherwise an explorer can sit at a centroid that explores nothing
            seen_from_c[has_c] = self._open_within(self.coarse.index_of(centroid[has_c]), r)
        use_centroid = (area >= max(e.min_frontier_area, 1e-12)) & seen_from_c
        # the nearest unexplored cell of each explorer's own cell (a frontier): least d2 per owner, ties to the
        # lowest position, found without sorting the unexplored cells
        d2 = ((upts - epos[uown]) ** 2).sum(axis=1) if path_length is None else path_length[unexplored] ** 2
        least = np.full(ne, np.inf)
        np.minimum.at(least, uown, d2)
        cand = np.flatnonzero(d2 == least[uown])
        grp, at = np.unique(uown[cand], return_index=True)
        first = np.full(ne, -1, dtype=np.intp)
        first[grp] = uidx[cand[at]]
        still_open = np.zeros(len(self._coarse_pts), dtype=bool)
        still_open[uidx] = True
        g = idx[explorers]                           # global agent indices
        sticky = self._frontier[g]
        keep = (sticky >= 0) & still_open[np.maximum(sticky, 0)]   # no zig-zag between frontier cells
        frontier = np.where(keep, sticky, first)
        lost = np.flatnonzero(frontier < 0)
        if len(lost):
            # explorers with no unexplored cell of their own: the nearest one anywhere (one distance transform)
            blocked = self.map.explored | ~self.coarse.inside
            ny_i, nx_i = ndimage.distance_transform_edt(blocked, return_distances=False, return_indices=True)
            cell = self.coarse.index_of(epos[lost])
            frontier[lost] = self._coarse_pos[ny_i.ravel()[cell] * self.coarse.shape[1] + nx_i.ravel()[cell]]
        goal[explorers] = np.where(use_centroid[:, None], centroid, self._coarse_pts[frontier])
        mode[explorers] = np.where(use_centroid, _EXPLORE, _FRONTIER)
        self._frontier[g] = np.where(use_centroid, -1, frontier)
