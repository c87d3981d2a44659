"""The centralized CBF-QP safety filter (eq. 11), solved with OSQP.

For all agents at once::

    min_u  sum_i ||u_i - u_nom_i||^2
    s.t.   dh_ij/dp_i u_i + dh_ij/dp_j u_j + gamma h_ij >= 0   (pairs i < j)
           a_m . u_i <= v cos(pi / M)                          (speed polygon)
           n_e . u_i <= gamma (b_e - n_e . p_i)                (workspace edges)

with ``h_ij = ||p_i - p_j||^2 - d^2``.  Each pair row is divided by
``2 ||p_i - p_j||`` so every row is in m/s.  The speed limit is a regular
``M``-gon inscribed in the speed disk, inside the QP: clipping afterwards
would break the barrier condition.  With a zero-order hold of period ``T``
and ``gamma T <= 1`` a satisfied pair constraint gives
``h(t+T) >= (1 - gamma T) h(t) >= 0`` exactly (the quadratic term is >= 0),
and the boundary rows are linear, so the sampled system is safe too.

With ``sharing = "split"`` (the default) each pair's row is replaced by two
rows, one per agent, each guaranteeing half of the barrier
(``dh/dp_i u_i + gamma h / 2 >= 0``); their sum is the paper's row, so every
split-feasible command is feasible for the paper's QP, and an agent that
stops without warning (a fault, an e-stop, a dropped link with a command
timeout) still cannot be hit: its partner's half alone keeps
``h(t+T) >= (1 - gamma T / 2) h(t)``.  The paper's joint row lets one agent
rely on the other moving away, which a robot that has just died does not
do (measured in the safety campaign: 8 to 24 mm below d_min at the moment an
agent was killed).  ``sharing = "joint"`` is the paper's QP as written.

Pairs far enough apart that their row is implied by the speed limits are
left out (see :attr:`CBFFilter.prune_radius`): the solution is the same as
with every pair.

The filter returns a :class:`CBFResult` with the solver status; it never
substitutes a command of its own: the controller decides the fallback.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .config import CBFConfig

__all__ = ["CBFFilter", "CBFResult", "pairs_within", "status_name"]


@contextlib.contextmanager
def _quiet_stdout():
    """Silence the process's stdout file descriptor (C code printing) for the duration."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)

_ACCEPTABLE = ("solved", "solved_inaccurate")
_INFEASIBLE = ("primal_infeasible", "primal_infeasible_inaccurate")


def status_name(status_val: int) -> str:
    """OSQP status as a short lower-case name (``solved``, ``primal_infeasible`` ...).

    Compared by name because OSQP 1.x renumbered the codes.
    """
    try:
        name = osqp.SolverStatus(status_val).name
    except ValueError:
        return f"unknown_{status_val}"
    return name.removeprefix("OSQP_").lower()


@dataclass(frozen=True)
class CBFResult:
    """Outcome of one CBF-QP solve.

    Attributes
    ----------
    u : (N, 2) float or None
        The filtered command when ``ok``; ``None`` otherwise.
    ok : bool
        Solved (or solved inaccurately) *and* every constraint verified to
        within ``max_violation``, with a finite result.
    status : str
        OSQP status name, or ``"rejected:<why>"`` when the check failed.
    iterations : int
    solve_time_s : float
        Wall time of assembly and solve.
    n_pairs : int
        Pair constraints in the QP after pruning.
    max_violation : float
        Largest constraint violation of the returned point (m/s).
    """

    u: np.ndarray | None
    ok: bool
    status: str
    iterations: int
    solve_time_s: float
    n_pairs: int
    max_violation: float


def pairs_within(positions: np.ndarray, radius: float) -> np.ndarray:
    """All index pairs ``(i, j), i < j`` closer than ``radius``, sorted, shape (P, 2)."""
    pos = np.asarray(positions, dtype=float)
    if len(pos) < 2:
        return np.zeros((0, 2), dtype=np.intp)
    if not math.isfinite(radius):
        i, j = np.triu_indices(len(pos), k=1)
        return np.column_stack([i, j]).astype(np.intp)
    pairs = cKDTree(pos).query_pairs(radius, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.intp)
    pairs = np.sort(pairs, axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order].astype(np.intp)


class CBFFilter:
    """Reusable CBF-QP for ``n_agents`` single integrators in a convex workspace.

    Parameters
    ----------
    n_agents : int
    d_min : float
        Guaranteed minimum pairwise distance (m).
    gamma : float
    max_speed : float
    period : float
        Control period ``T`` (s); ``gamma * T <= 1`` is required.
    workspace : (V, 2) float
        Convex polygon, counter-clockwise.
    settings : CBFConfig
    prune : bool
        Leave out pairs that cannot meet within one period (default); False
        keeps every pair (the reference the pruning is tested against).
    extra_rows : int
        Further linear rows per agent whose values change every step, given
        to :meth:`filter` (a unicycle's turn-rate limit: 2).
    """

    def __init__(self, *, n_agents: int, d_min: float, gamma: float, max_speed: float, period: float,
                 workspace: Sequence[Sequence[float]], settings: CBFConfig, prune: bool = True,
                 extra_rows: int = 0) -> None:
        if gamma * period > 1.0 + 1e-12:
            raise ValueError(f"gamma * period must be <= 1, got {gamma * period:g}")
        self.n = int(n_agents)
        self.d = float(d_min) + settings.margin
        self.d_min = float(d_min)
        self.gamma = float(gamma)
        self.vmax = float(max_speed)
        self.period = float(period)
        self.settings = settings
        self.prune = bool(prune)
        self.split = settings.sharing == "split"
        self.extra_rows = int(extra_rows)
        m = settings.speed_sides
        ang = (2 * np.arange(m) + 1) * math.pi / m
        self._speed_dirs = np.column_stack([np.cos(ang), np.sin(ang)])
        self.v_in = self.vmax * math.cos(math.pi / m)
        ws = np.asarray(workspace, dtype=float)
        edges = np.roll(ws, -1, axis=0) - ws
        normals = np.column_stack([edges[:, 1], -edges[:, 0]])
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        self._edge_n = normals if settings.boundary else np.zeros((0, 2))
        self._edge_b = np.einsum("ij,ij->i", normals, ws) if settings.boundary else np.zeros(0)
        self._solver: osqp.OSQP | None = None
        self._fresh = True
        self._pairs = np.zeros((0, 2), dtype=np.intp)
        self._keys = np.zeros(0, dtype=np.intp)
        self._perm = np.zeros(0, dtype=np.intp)
        self._A: sp.csc_matrix | None = None
        self._x: np.ndarray | None = None
        self._y: np.ndarray | None = None
        self._static = self._static_rows()

    # ------------------------------------------------------------------ assembly

    @property
    def prune_radius(self) -> float:
        """Pairs farther apart than this have a redundant barrier row.

        A pair's row ``n . (u_i - u_j) >= -gamma h / (2 D)`` can only bind if
        ``gamma (D^2 - d^2) / (2 D) < 2 v``: the speed limits bound the closing
        speed by ``2 v``.  Beyond ``D* = 2v/gamma + sqrt((2v/gamma)^2 + d^2)``
        the row is implied by the speed rows, so leaving it out changes
        nothing: the pruned QP has the same solution as the all-pairs QP, and
        such a pair cannot come within ``d`` in one period either
        (``D* >= d + 2 v T`` because ``gamma T <= 1``).
        """
        if not self.prune:
            return math.inf
        a = 2.0 * self.vmax / self.gamma
        return a + math.sqrt(a * a + self.d * self.d) + 1e-9

    def _static_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Row, column, value triplets of each agent's own rows: speed polygon, boundary, extra rows.

        The speed and boundary values are the same every step; the values of
        the ``extra_rows`` (e.g. a unicycle's turn-rate limit, which depends
        on its heading) are filled in by :meth:`filter`.
        """
        n, dirs, nrm = self.n, self._speed_dirs, self._edge_n
        per_agent = np.vstack([dirs, nrm, np.zeros((self.extra_rows, 2))])   # (M + E + R, 2)
        k = len(per_agent)
        rows = np.repeat(np.arange(n * k), 2)
        agent = np.repeat(np.arange(n), k)
        cols = np.stack([2 * agent, 2 * agent + 1], axis=1).ravel()
        vals = np.tile(per_agent, (n, 1)).ravel()
        return rows, cols, vals

    @staticmethod
    def _keep(pairs: np.ndarray, fix: np.ndarray, gone: np.ndarray) -> np.ndarray:
        """Drop pairs of two fixed agents (both still) and pairs with an absent agent."""
        if len(pairs) == 0 or not (fix.any() or gone.any()):
            return pairs
        i, j = pairs[:, 0], pairs[:, 1]
        return pairs[~(fix[i] & fix[j]) & ~gone[i] & ~gone[j]]

    def _covers(self, needed: np.ndarray) -> bool:
        """Whether the current pattern holds every pair in ``needed``."""
        if len(needed) == 0:
            return True
        if len(self._keys) == 0:
            return False
        keys = needed[:, 0] * self.n + needed[:, 1]
        pos = np.searchsorted(self._keys, keys)
        return bool(np.all((pos < len(self._keys)) & (self._keys[np.minimum(pos, len(self._keys) - 1)] == keys)))

    def _new_pattern(self, pairs: np.ndarray) -> None:
        """Fix the sparsity pattern for ``pairs`` (sorted) and the order of its CSC data."""
        p = len(pairs)
        i, j = pairs[:, 0], pairs[:, 1]
        if self.split:       # row 2k: agent i's half, row 2k+1: agent j's half
            prow = (2 * np.arange(p)[:, None] + np.array([0, 0, 1, 1])[None, :]).ravel()
        else:                # row k: the paper's joint row
            prow = np.repeat(np.arange(p), 4)
        pcol = np.stack([2 * i, 2 * i + 1, 2 * j, 2 * j + 1], axis=1).ravel()
        srow, scol, _ = self._static
        n_pair_rows = p * (2 if self.split else 1)
        rows = np.concatenate([prow, srow + n_pair_rows])
        cols = np.concatenate([pcol, scol])
        m_rows = n_pair_rows + self.n * (len(self._speed_dirs) + len(self._edge_n) + self.extra_rows)
        order = sp.csc_matrix((np.arange(1, len(rows) + 1, dtype=float), (rows, cols)), shape=(m_rows, 2 * self.n))
        order.sort_indices()
        self._perm = order.data.astype(np.intp) - 1
        self._A = order.copy()
        self._pairs = pairs
        self._keys = pairs[:, 0] * self.n + pairs[:, 1]
        self._fresh = True
        self._y = None                   # the rows changed: last step's duals no longer match them

    def _pair_rows(self, pos: np.ndarray, pairs: np.ndarray, extra: np.ndarray,
                   fix: np.ndarray | None = None, *, clip: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Unit directions and lower bounds of the pair rows (two per pair when split).

        With ``clip`` the widening of a pair of free agents is cut to the
        room the pair has now (see ``CBFConfig.clip_widening``).
        """
        i, j = pairs[:, 0], pairs[:, 1]
        delta = pos[i] - pos[j]
        dist = np.linalg.norm(delta, axis=1)
        safe = dist > 1e-9
        nrm = np.zeros_like(delta)
        nrm[safe] = delta[safe] / dist[safe, None]
        nrm[~safe] = (1.0, 0.0)          # coincident agents: separate them along x
        widen = extra[i] + extra[j]
        fix = np.zeros(len(pos), dtype=bool) if fix is None else fix
        if clip:
            # less a sliver that keeps h above what the rows' tightening by max_violation needs for u = 0 to
            # satisfy them: gamma h / (4 dist) >= tol with h ~ 2 dist room, so room >= 2 tol / gamma (4: twice
            # that).  A pair with a fixed partner (a stale agent, whose radius grows with the time it may have
            # moved unseen) keeps the full widening: its partner is pushed out of that disk.
            room = dist - self.d - 4.0 * self.settings.max_violation / self.gamma
            widen = np.where(fix[i] | fix[j], widen, np.minimum(widen, np.maximum(room, 0.0)))
        d = self.d + widen
        h = dist**2 - d**2
        full = np.where(safe, -self.gamma * h / (2.0 * np.maximum(dist, 1e-9)), self.v_in)
        if not self.split:
            # agents already closer than d: ask for separation, but no faster than feasible
            return nrm, np.minimum(full, 0.9 * self.v_in)
        fi, fj = fix[i], fix[j]
        # each agent guarantees half of the pair's barrier, all of it against a fixed partner
        low_i = np.where(fj, np.minimum(full, 0.9 * self.v_in), np.minimum(0.5 * full, 0.45 * self.v_in))
        low_j = np.where(fi, np.minimum(full, 0.9 * self.v_in), np.minimum(0.5 * full, 0.45 * self.v_in))
        low_i = np.where(fi, -np.inf, low_i)
        low_j = np.where(fj, -np.inf, low_j)
        return nrm, np.column_stack([low_i, low_j]).ravel()

    def filter(self, positions: np.ndarray, u_nom: np.ndarray, *, fixed: np.ndarray | None = None,
               extra_radius: np.ndarray | None = None, absent: np.ndarray | None = None,
               agent_rows: tuple[np.ndarray, np.ndarray] | None = None) -> CBFResult:
        """Solve the QP for the current positions and nominal commands.

        Parameters
        ----------
        positions : (N, 2) float
        u_nom : (N, 2) float
        fixed : (N,) bool, optional
            Agents held still (``u_i = 0``): obstacles the others avoid, e.g.
            agents whose odometry is stale.
        extra_radius : (N,) float, optional
            Added to the safety distance of every pair an agent is in (m),
            e.g. ``max_speed * age`` for a stale agent's uncertain position.
        absent : (N,) bool, optional
            Agents with no known position (their rows of ``positions`` may be
            NaN): left out of every constraint and held at ``u_i = 0``.
        agent_rows : ((N, R, 2) float, (N, R) float), optional
            The ``R = extra_rows`` rows ``a . u_i <= b`` of every agent this
            step (required when the filter was built with ``extra_rows``).

        Returns
        -------
        CBFResult
        """
        t0 = time.perf_counter()
        pos = np.array(positions, dtype=float).reshape(self.n, 2)
        un = np.array(u_nom, dtype=float).reshape(self.n, 2)
        fix = np.zeros(self.n, dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool).reshape(self.n)
        extra = np.zeros(self.n) if extra_radius is None else np.asarray(extra_radius, dtype=float).reshape(self.n)
        gone = np.zeros(self.n, dtype=bool) if absent is None else np.asarray(absent, dtype=bool).reshape(self.n)
        if gone.any():
            pos[gone] = 0.0
            un[gone] = 0.0
            extra = extra.copy()
            extra[gone] = 0.0
            fix = fix | gone
        if self.extra_rows:
            if agent_rows is None:
                raise ValueError(f"this filter has {self.extra_rows} extra rows per agent: give agent_rows")
            extra_dirs = np.asarray(agent_rows[0], dtype=float).reshape(self.n, self.extra_rows, 2)
            extra_bounds = np.asarray(agent_rows[1], dtype=float).reshape(self.n, self.extra_rows)
            if not (np.all(np.isfinite(extra_dirs)) and np.all(extra_bounds >= 0)):
                return CBFResult(None, False, "rejected:bad_agent_rows", 0, time.perf_counter() - t0, 0, math.inf)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(un)) and np.all(np.isfinite(extra))
                and np.all(extra >= 0)):
            return CBFResult(None, False, "rejected:non_finite_input", 0, time.perf_counter() - t0, 0, math.inf)
        un[fix] = 0.0
        radius = self.prune_radius + 2.0 * float(extra.max(initial=0.0))
        needed = self._keep(pairs_within(pos, radius), fix, gone)
        if not (self._solver is not None and self._covers(needed)):
            # a new sparsity pattern: every pair within radius + band, so that it lasts many steps
            self._new_pattern(self._keep(pairs_within(pos, radius + self.settings.pattern_band), fix, gone))
        pairs = self._pairs
        p = len(pairs)
        nrm, lower_pairs = self._pair_rows(pos, pairs, extra, fix)
        if p:
            dist = np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1)
            live = (dist <= radius) & ~(fix[pairs[:, 0]] & fix[pairs[:, 1]]) & ~gone[pairs[:, 0]] & ~gone[pairs[:, 1]]
            rows_live = np.repeat(live, 2) if self.split else live
            lower_pairs = np.where(rows_live, lower_pairs, -np.inf)   # rows of pairs out of range are inactive
        else:
            live = rows_live = np.zeros(0, dtype=bool)
        pval = np.stack([nrm[:, 0], nrm[:, 1], -nrm[:, 0], -nrm[:, 1]], axis=1).ravel()
        A = self._A
        svals = self._static[2]
        if self.extra_rows:
            svals = svals.copy()
            svals.reshape(self.n, -1, 2)[:, -self.extra_rows:, :] = extra_dirs
        A.data[:] = np.concatenate([pval, svals])[self._perm]

        # every row is tightened by the accepted violation, so an accepted point meets the true rows
        tol = self.settings.max_violation
        lower_pairs = lower_pairs + tol
        speed_u = np.full((self.n, len(self._speed_dirs)), self.v_in - tol)
        speed_u[fix] = 0.0                                                # the polygon shrinks to u = 0
        if len(self._edge_n):
            slack = self._edge_b[None, :] - pos @ self._edge_n.T          # (N, E) distance inside each edge
            edge_u = np.maximum(self.gamma * slack, -0.5 * self.v_in) - tol  # outside: move back in
            edge_u[fix] = np.inf
        else:
            edge_u = np.zeros((self.n, 0))
        if self.extra_rows:
            extra_u = np.where(fix[:, None], np.inf, extra_bounds - tol)
            upper_static = np.hstack([speed_u, edge_u, extra_u]).ravel()
        else:
            upper_static = np.hstack([speed_u, edge_u]).ravel()
        lower = np.concatenate([lower_pairs, np.full(len(upper_static), -np.inf)])
        upper = np.concatenate([np.full(len(lower_pairs), np.inf), upper_static])
        q = -un.ravel()

        s = self.settings
        if self._fresh:
            solver = osqp.OSQP()
            time_limit = s.time_limit_fraction * self.period if s.time_limit_fraction > 0 else 1e10
            solver.setup(sp.identity(2 * self.n, format="csc"), q, A, lower, upper,
                         verbose=False, eps_abs=s.eps_abs, eps_rel=s.eps_rel, max_iter=s.max_iter,
                         polishing=s.polishing == "always", warm_starting=s.warm_start, time_limit=time_limit,
                         scaled_termination=False, adaptive_rho_interval=s.adaptive_rho_interval)
            self._solver, self._fresh = solver, False
        else:
            # the values go to OSQP even when unchanged: the refactorisation that comes with them also resets
            # ADMM's adapted step size (skipping it took 325 iterations per step at N = 200 instead of 125)
            self._solver.update(q=q, l=lower, u=upper, Ax=A.data)
        p = int(live.sum())
        if s.warm_start and self._x is not None:
            self._solver.warm_start(x=self._x, y=self._y)      # both: warm-starting x alone clears y
        res, x, status, viol, iters = self._solve(A, lower, upper)
        if status in _INFEASIBLE and s.clip_widening and p and np.any(extra > 0):
            # the widened rows have no solution (crowded agents whose pose ages jittered): once more with each
            # free pair's widening cut to the room it has, before everyone is stopped
            _, clipped = self._pair_rows(pos, pairs, extra, fix, clip=True)
            lower[: len(lower_pairs)] = np.where(rows_live, clipped, -np.inf) + tol
            self._solver.update(l=lower)
            res, x, status, viol, more = self._solve(A, lower, upper)
            iters += more
            status = f"{status}+clipped"
        elapsed = time.perf_counter() - t0
        if not (status.split("+")[0] in _ACCEPTABLE and viol <= s.max_violation):
            self._x = self._y = None
            if status.split("+")[0] in _ACCEPTABLE:
                status = f"rejected:violation_{viol:.2e}"
            return CBFResult(None, False, status, iters, elapsed, p, viol)
        self._x = x
        y = np.asarray(res.y, dtype=float) if res.y is not None else None
        self._y = y if y is not None and y.shape == lower.shape and np.all(np.isfinite(y)) else None
        return CBFResult(x.reshape(self.n, 2), True, status, iters, elapsed, p, viol)

    def _solve(self, A: sp.csc_matrix, lower: np.ndarray,
               upper: np.ndarray) -> tuple[Any, np.ndarray, str, float, int]:
        """One solve of the set-up problem, polished on demand: (result, point, status, violation, iterations)."""
        s = self.settings
        if s.polishing == "always":
            with _quiet_stdout():      # OSQP prints "Polishing not needed" on stdout even with verbose off
                res = self._solver.solve(raise_error=False)
        else:
            res = self._solver.solve(raise_error=False)
        iters = int(res.info.iter)
        x, status, viol = self._check(res, A, lower, upper)
        if status in _ACCEPTABLE and viol > s.max_violation and s.polishing == "on_demand":
            # ADMM is close but not within tolerance: polish (an exact solve on the active set), warm-started
            self._solver.update_settings(polishing=True)
            y = np.asarray(res.y, dtype=float) if res.y is not None else None
            self._solver.warm_start(x=x, y=y if y is not None and np.all(np.isfinite(y)) else None)
            with _quiet_stdout():      # OSQP prints "Polishing not needed" on stdout even with verbose off
                res = self._solver.solve(raise_error=False)
            self._solver.update_settings(polishing=False)
            iters += int(res.info.iter)
            x, status, viol = self._check(res, A, lower, upper)
            status = status if status not in _ACCEPTABLE else f"{status}+polished"
        return res, x, status, viol, iters

    @staticmethod
    def _check(res, A: sp.csc_matrix, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, str, float]:
        """The solver's point, its status name and its largest constraint violation (inf if unusable)."""
        status = status_name(res.info.status_val)
        x = np.asarray(res.x, dtype=float) if res.x is not None else np.full(A.shape[1], np.nan)
        if status not in _ACCEPTABLE:
            return x, status, math.inf
        if not np.all(np.isfinite(x)):
            return x, "rejected:non_finite", math.inf
        ax = A @ x
        return x, status, float(max(np.max(lower - ax, initial=0.0), np.max(ax - upper, initial=0.0)))
