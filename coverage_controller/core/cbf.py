"""The centralized CBF-QP safety filter (eq. 11): OSQP, and the exact projection where it separates.

For all agents at once::

    min_u  sum_i ||u_i - u_nom_i||^2
    s.t.   dh_ij/dp_i u_i + dh_ij/dp_j u_j + gamma h_ij >= 0   (pairs i < j)
           a_m . u_i <= v cos(pi / M)                          (speed polygon)
           n_e . u_i <= gamma (b_e - n_e . p_i)                (workspace edges, convex)
          -g_s . u_i <= gamma (dist(p_i, s) - margin)          (boundary segments, non-convex)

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
with every pair.  What is left is block-diagonal over the agents no row
links, and each such agent's part of the QP is the projection of
``u_nom_i`` onto a convex polygon, solved exactly in closed form
(:func:`project_polygons`) (``CBFConfig.decompose``).  Split, no row has
two agents, so every agent is such a block, its halves among its own rows,
and the whole QP is solved so; joint, an agent in no remaining pair is, and
OSQP gets a problem over the agents of some pair, set up afresh every step.

The filter returns a :class:`CBFResult` with the solver status; it never
substitutes a command of its own: the controller decides the fallback.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .config import CBFConfig, workspace_barrier
from .obstacle_barrier import ObstacleBarrier, disk_past_margin, widened_bounds
from .workspace import Workspace

__all__ = ["CBFFilter", "CBFResult", "pairs_within", "project_polygons", "status_name"]


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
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
        The filtered command when ``ok``; with ``held``, every other
        agent's verified command (and 0 for the held ones); ``None``
        otherwise.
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
    held : (N,) bool or None
        When the QP separates per agent (split sharing, decomposed) and
        only some agents' own rows have no common point: those agents (not
        ``ok``, but the others' commands are in ``u``).  None otherwise.
    """

    u: np.ndarray | None
    ok: bool
    status: str
    iterations: int
    solve_time_s: float
    n_pairs: int
    max_violation: float
    held: np.ndarray | None = None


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


def project_polygons(dirs: np.ndarray, bounds: np.ndarray, points: np.ndarray,
                     *, tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point of each convex polygon ``{x : dirs[s] x <= bounds[s]}`` to ``points[s]``.

    Exact: the point itself when it is inside; otherwise the nearest point
    lies on an edge (the projection onto that row's line) or at a vertex
    (where two rows' lines meet), so the nearest of those candidates that
    is inside every row is the answer.  A CBF-QP agent that no pair row
    links to another is this problem: its speed polygon, workspace rows and
    extra rows around ``u_nom``.  A polygon of more than ``_DIRECT_ROWS``
    rows (a crowd: one row per neighbour) is projected on a working set of
    its rows grown by those the point violates, with the same answer, and
    the vertex search runs in chunks of polygons (bounded memory).

    Parameters
    ----------
    dirs : (S, K, 2) float
    bounds : (S, K) float
        +inf: no row.
    points : (S, 2) float
    tol : float
        Violation still counted as inside (rounding of the candidates).

    Returns
    -------
    x : (S, 2) float
    inside : (S,) bool
        False where the polygon is empty (x is then the input point).
    """
    x = np.array(points, dtype=float).reshape(-1, 2)
    s, k = np.shape(bounds)
    inside = np.ones(s, dtype=bool)
    if s == 0 or k == 0:
        return x, inside
    rows = np.isfinite(bounds)
    a = np.where(rows[..., None], dirs, 0.0)
    b = np.where(rows, bounds, 1.0)                      # no row: 0 . x <= 1
    return _project_some(a, b, x, tol, solve=_project_all if k <= _DIRECT_ROWS else _project_working_set)


def _project_some(a: np.ndarray, b: np.ndarray, x0: np.ndarray, tol: float, *,
                  solve: Callable[..., tuple[np.ndarray, np.ndarray]] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``solve`` (default :func:`_project_all`) for the points outside their polygons; a point inside is its own
    projection.  Rows (S, K, 2), (S, K) with no infinite bound."""
    x = x0.copy()
    inside = np.ones(len(x0), dtype=bool)
    out = np.flatnonzero((np.einsum("skd,sd->sk", a, x0) - b).max(axis=1) > tol)
    if len(out):
        x[out], inside[out] = (solve or _project_all)(a[out], b[out], x0[out], tol)
    return x, inside


#: rows up to which a polygon is projected with all of its rows at once (its vertex search costs O(K^3));
#: a polygon with more is projected on a working set of rows grown by those its point violates
_DIRECT_ROWS = 24
#: rows added to a working set per round
_GROW = 8
#: elements of the largest temporary array of a vertex search (32 MiB of float64): polygons in chunks
_CHUNK_ELEMENTS = 1 << 22


def _project_all(a: np.ndarray, b: np.ndarray, x0: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project_polygons` on every row at once, for points ``x0`` (S, 2) outside their polygons; rows
    (S, K, 2), (S, K) with no infinite bound (padding is ``0 . x <= 1``)."""
    x = x0.copy()
    inside = np.ones(len(x0), dtype=bool)
    # onto the line of each row x0 violates: with the multiplier t > 0 of that row alone, such a point is
    # optimal (KKT) as soon as it meets every row, which is the common case (u_nom beyond one side)
    norm2 = (a * a).sum(axis=2)                          # (S, K)
    t = (np.einsum("skd,sd->sk", a, x0) - b) / np.where(norm2 > 0, norm2, np.inf)
    edge = x0[:, None, :] - t[..., None] * a             # (S, K, 2)
    d2 = np.where((t > 0) & (_worst(edge, a, b) <= tol), (t * t) * norm2, np.inf)
    best = np.argmin(d2, axis=1)
    found = np.isfinite(d2[np.arange(len(x0)), best])
    x[found] = edge[np.flatnonzero(found), best[found]]
    rest = np.flatnonzero(~found)
    if len(rest):
        # otherwise the nearest point is a vertex, where two rows' lines meet, with x0 - v in the cone of
        # their directions (both multipliers >= 0): those few candidates first, then, for a polygon none of
        # them serves (rounding at a multiplier of 0, or an empty polygon), every vertex
        xr, got = _nearest_vertex(a[rest], b[rest], x0[rest], tol, cone=True)
        if not got.all():
            again = np.flatnonzero(~got)
            xr[again], got[again] = _nearest_vertex(a[rest[again]], b[rest[again]], x0[rest[again]], tol, cone=False)
        x[rest] = np.where(got[:, None], xr, x0[rest])
        inside[rest[~got]] = False
    return x, inside


def _project_working_set(a: np.ndarray, b: np.ndarray, x0: np.ndarray,
                         tol: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_project_all`'s answer for polygons of many rows, by constraint generation.

    Each polygon is projected on a working set of its rows (first the
    ``_DIRECT_ROWS`` its point violates most).  Dropping rows only enlarges
    a polygon, so when the projection meets every row it is the projection
    onto the whole polygon, and when the working set has no common point
    neither has the polygon; otherwise the ``_GROW`` rows it violates most
    join the set (none of them is in it: the set's rows are met), and again.
    A crowd gives an agent one row per neighbour within the pruning radius
    (170 at 0.55 m spacing and gamma 0.5 /s), nearly all far from binding.
    """
    s, k = b.shape
    x = x0.copy()
    inside = np.ones(s, dtype=bool)
    viol = np.einsum("skd,sd->sk", a, x0) - b
    work = np.zeros((s, k), dtype=bool)
    np.put_along_axis(work, np.argsort(-viol, axis=1)[:, :_DIRECT_ROWS], True, axis=1)
    todo = np.arange(s)
    while len(todo):
        w = work[todo]
        r = int(w.sum(axis=1).max())
        idx = np.argsort(~w, axis=1, kind="stable")[:, :r]   # each polygon's working rows first
        valid = np.take_along_axis(w, idx, axis=1)
        sa = np.where(valid[..., None], np.take_along_axis(a[todo], idx[..., None], axis=1), 0.0)
        sb = np.where(valid, np.take_along_axis(b[todo], idx, axis=1), 1.0)
        xs, ins = _project_some(sa, sb, x0[todo], tol)
        # the rows outside the working set (its own rows are met: by the search's test, which rounds as it
        # does, so they are not tested again and cannot stall the loop)
        v = np.where(w, -np.inf, np.einsum("skd,sd->sk", a[todo], xs) - b[todo])
        done = ~ins | (v.max(axis=1) <= tol)
        x[todo[done]] = xs[done]
        inside[todo[done]] = ins[done]
        more = np.flatnonzero(~done)
        if len(more) == 0:
            break
        vm = v[more]
        add = np.argsort(-vm, axis=1)[:, :_GROW]
        grow = np.take_along_axis(vm, add, axis=1) > tol
        rows = np.repeat(todo[more], add.shape[1]).reshape(add.shape)
        work[rows[grow], add[grow]] = True
        todo = todo[more]
    return x, inside


def _nearest_vertex(a: np.ndarray, b: np.ndarray, x0: np.ndarray, tol: float,
                    *, cone: bool) -> tuple[np.ndarray, np.ndarray]:
    """The nearest vertex ``a_k . v = b_k, a_l . v = b_l`` meeting every row, per polygon: (S, 2), found (S,).

    With ``cone``, only vertices where ``x0 - v`` is a non-negative combination of ``a_k`` and ``a_l`` (the
    KKT condition of the projection) are checked against every row.
    """
    s, k = b.shape
    ki, li = np.triu_indices(k, 1)
    chunk = max(1, _CHUNK_ELEMENTS // max(len(ki) * k, 1))
    if s > chunk:          # bounded memory: the full search holds (S, K(K-1)/2, K) candidate checks
        parts = [_nearest_vertex(a[i:i + chunk], b[i:i + chunk], x0[i:i + chunk], tol, cone=cone)
                 for i in range(0, s, chunk)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    a1, a2, b1, b2 = a[:, ki], a[:, li], b[:, ki], b[:, li]
    det = a1[..., 0] * a2[..., 1] - a1[..., 1] * a2[..., 0]
    meet = np.abs(det) > 1e-12
    det = np.where(meet, det, 1.0)
    vertex = np.stack([(b1 * a2[..., 1] - b2 * a1[..., 1]) / det, (a1[..., 0] * b2 - a2[..., 0] * b1) / det],
                      axis=2)                            # (S, K(K-1)/2, 2)
    r = x0[:, None, :] - vertex
    if cone:
        lk = (r[..., 0] * a2[..., 1] - r[..., 1] * a2[..., 0]) / det
        ll = (a1[..., 0] * r[..., 1] - a1[..., 1] * r[..., 0]) / det
        meet &= (lk >= 0) & (ll >= 0)
    si, pi = np.nonzero(meet)
    cand = vertex[si, pi]
    worst = (np.einsum("qkd,qd->qk", a[si], cand) - b[si]).max(axis=1)
    d2 = np.full(meet.shape, np.inf)
    ok = worst <= tol
    d2[si[ok], pi[ok]] = (r[si[ok], pi[ok]] ** 2).sum(axis=1)
    best = np.argmin(d2, axis=1)
    found = np.isfinite(d2[np.arange(s), best])
    return vertex[np.arange(s), best], found


def _violations(dirs: np.ndarray, bounds: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(S,) largest violation ``max_k a_k . x - b_k`` (0 when none) of points ``x`` (S, 2) for rows (S, K, 2),
    (S, K)."""
    return np.max(np.einsum("skd,sd->sk", dirs, x) - bounds, axis=1, initial=0.0)


def _worst(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Largest row violation ``max_k a_k . c - b_k`` of candidates ``c`` (S, C, 2) for rows (S, K, 2), (S, K)."""
    return (c[:, :, None, 0] * a[:, None, :, 0] + c[:, :, None, 1] * a[:, None, :, 1] - b[:, None, :]).max(axis=2)


class CBFFilter:
    """The CBF-QP for ``n_agents`` single integrators in a polygon workspace (convex or not).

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
        Simple polygon, counter-clockwise: kept by one half-plane row per edge
        when convex, else by a row per boundary segment within reach
        (``settings.workspace_barrier``, :meth:`_segment_rows`).
    settings : CBFConfig
    prune : bool
        Leave out pairs that cannot meet within one period (default); False
        keeps every pair (the reference the pruning is tested against).
    extra_rows : int
        Further linear rows per agent whose values change every step, given
        to :meth:`filter` (a unicycle's turn-rate limit: 2).
    obstacles : ObstacleBarrier, optional
        A map's obstacles: each agent gets its rows (:mod:`.obstacle_barrier`).
    """

    def __init__(self, *, n_agents: int, d_min: float, gamma: float, max_speed: float, period: float,
                 workspace: Sequence[Sequence[float]], settings: CBFConfig, prune: bool = True,
                 extra_rows: int = 0, obstacles: ObstacleBarrier | None = None) -> None:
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
        self.workspace = Workspace(ws)
        self.barrier = workspace_barrier(settings, self.workspace) if settings.boundary else "off"
        self.boundary_margin = float(settings.boundary_margin)
        edges = np.roll(ws, -1, axis=0) - ws
        normals = np.column_stack([edges[:, 1], -edges[:, 0]])
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        self._edge_n = normals if self.barrier == "edges" else np.zeros((0, 2))
        self._edge_b = np.einsum("ij,ij->i", normals, ws) if self.barrier == "edges" else np.zeros(0)
        self.obstacles = obstacles
        self.decompose = bool(settings.decompose)
        self._solver: osqp.OSQP | None = None        # the last OSQP problem solved (a new one every step)
        self._u: np.ndarray | None = None            # last step's accepted command, for warm_start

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

    @staticmethod
    def _keep(pairs: np.ndarray, fix: np.ndarray, gone: np.ndarray) -> np.ndarray:
        """Drop pairs of two fixed agents (both still) and pairs with an absent agent."""
        if len(pairs) == 0 or not (fix.any() or gone.any()):
            return pairs
        i, j = pairs[:, 0], pairs[:, 1]
        return pairs[~(fix[i] & fix[j]) & ~gone[i] & ~gone[j]]

    def _agent_rows(self, pos: np.ndarray, fix: np.ndarray, extra_dirs: np.ndarray | None,
                    extra_bounds: np.ndarray | None, tol: float,
                    extra: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Each agent's own rows ``a . u_i <= b`` (speed polygon, workspace edges, obstacles, extra rows),
        tightened by ``tol``: directions (N, K, 2) and bounds (N, K); a bound of +inf is no row.

        ``extra`` (N,) widens each agent's boundary and obstacle margins as it widens its pairs' safety
        distance (its braking distance, its position's uncertainty): see :func:`widened_bounds`."""
        n, m = self.n, len(self._speed_dirs)
        speed_u = np.full((n, m), self.v_in - tol)
        speed_u[fix] = 0.0                                                # the polygon shrinks to u = 0
        parts_a = [np.broadcast_to(self._speed_dirs, (n, m, 2))]
        parts_b = [speed_u]
        if len(self._edge_n):
            slack = self._edge_b[None, :] - pos @ self._edge_n.T          # (N, E) distance inside each edge
            edge_u = widened_bounds(slack, None if extra is None else extra[:, None], gamma=self.gamma,
                                    v_in=self.v_in) - tol                 # outside: move back in
            edge_u[fix] = np.inf
            parts_a.append(np.broadcast_to(self._edge_n, (n, len(self._edge_n), 2)))
            parts_b.append(edge_u)
        elif self.barrier == "segments":
            seg_a, seg_b = self._segment_rows(pos, fix, tol, extra)
            parts_a.append(seg_a)
            parts_b.append(seg_b)
        if self.obstacles is not None:
            obs_a, obs_b = self.obstacles.rows(pos, fixed=fix, gamma=self.gamma, max_speed=self.vmax,
                                               v_in=self.v_in, tol=tol, extra=extra)
            parts_a.append(obs_a)
            parts_b.append(obs_b)
        if self.extra_rows:
            assert extra_dirs is not None and extra_bounds is not None
            parts_a.append(extra_dirs)
            parts_b.append(np.where(fix[:, None], np.inf, extra_bounds - tol))
        return np.concatenate(parts_a, axis=1), np.concatenate(parts_b, axis=1)

    def _disk_past_margin(self, pos: np.ndarray, fix: np.ndarray, extra: np.ndarray,
                          velocity: np.ndarray | None) -> np.ndarray:
        """(N,) bool: the agents not held whose stopping disk (radius ``extra``) reaches past the margin of a
        workspace edge or segment or of an obstacle while they are outside it, and whose ``velocity`` approaches
        it (:func:`~.obstacle_barrier.disk_past_margin`); none without ``velocity``.

        There the rows allow any command that does not close on the boundary (:func:`widened_bounds`' cut),
        among them one along it; but a base with inertia that is sent along a wall while its velocity still
        points at it loses its approach speed slower than a stop would take it off (its acceleration goes to
        the new direction), and brakes into the margin: the property test found 0.1 to 3 mm in 6 of 750
        random runs.  A stop brakes along the velocity, within the disk.  A base that does not approach the
        boundary keeps not approaching it under any command the cut row allows (its velocity moves straight
        towards the command), so it is not held."""
        past = np.zeros(self.n, dtype=bool)
        if velocity is None or not np.any(extra > 0):
            return past
        vel = np.nan_to_num(np.asarray(velocity, dtype=float).reshape(self.n, 2))
        if len(self._edge_n):
            slack = self._edge_b[None, :] - pos @ self._edge_n.T
            past |= np.any(disk_past_margin(slack, extra[:, None], vel @ self._edge_n.T), axis=1)
        elif self.barrier == "segments":
            dist, nearest = self.workspace.segment_distances(pos)
            with np.errstate(invalid="ignore", divide="ignore"):
                g = (pos[:, None, :] - nearest) / dist[..., None]       # away from the segment
            closing = np.where(dist > 1e-12, -np.einsum("nvk,nk->nv", g, vel), 1.0)
            past |= np.any(disk_past_margin(dist - self.boundary_margin, extra[:, None], closing), axis=1)
        if self.obstacles is not None:
            past |= self.obstacles.disk_past_margin(pos, extra, vel)
        return past & ~fix

    def _segment_rows(self, pos: np.ndarray, fix: np.ndarray, tol: float,
                      extra: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The non-convex workspace's barrier rows ``a . u_i <= b``: (N, R, 2), (N, R), +inf padded.

        For an agent inside, one row per boundary segment within reach: the
        barrier ``h = dist(p, segment) - margin`` linearised at ``p``,
        ``g . u >= -gamma h`` with ``g`` the unit vector from the segment's
        nearest point to ``p`` (the gradient of the distance).  The distance
        to a segment is convex, so ``h(p + T u) >= h(p) + T g . u >=
        (1 - gamma T) h(p)`` along the whole straight step: with ``h >= 0``
        at every segment the agent never meets the boundary, whatever the
        polygon's shape.  A segment farther than ``margin + v / gamma`` has a
        row the speed polygon implies (``|g . u| <= v``) and is left out, as
        the pair rows beyond the pruning radius are.  An agent within the
        margin is pushed away at up to half the inscribed speed, as the edge
        barrier pushes an agent outside back in.  An agent outside (or on the
        boundary) gets one row only: towards its nearest boundary point
        (along that segment's inward normal when it is on it), at
        ``min(gamma (d + margin), v_in / 2)``.
        """
        n = self.n
        ws = self.workspace
        dist, nearest = ws.segment_distances(pos)                      # (N, V), (N, V, 2)
        inside = ws.contains(pos)
        on = dist <= 1e-12
        with np.errstate(invalid="ignore", divide="ignore"):
            g = (pos[:, None, :] - nearest) / dist[..., None]        # away from the segment
        g = np.where(on[..., None], ws.inward[None, :, :], g)
        h = dist - self.boundary_margin
        a = -g
        b = widened_bounds(h, None if extra is None else extra[:, None], gamma=self.gamma, v_in=self.v_in) - tol
        use = inside[:, None] & (b < self.vmax)                        # within reach (else implied by speed)
        out = np.flatnonzero(~inside)
        if len(out):
            k = np.argmin(dist[out], axis=1)
            d = dist[out, k]
            towards = np.where((d > 1e-12)[:, None], -g[out, k], ws.inward[k])   # into the workspace
            a[out, k] = -towards
            b[out, k] = -np.minimum(self.gamma * (d + self.boundary_margin), 0.5 * self.v_in) - tol
            use[out, k] = True
        use[fix] = False
        r = int(use.sum(axis=1).max(initial=0))
        order = np.argsort(~use, axis=1, kind="stable")[:, :r]            # each agent's rows first
        keep = np.take_along_axis(use, order, axis=1)
        rows_a = np.where(keep[..., None], np.take_along_axis(a, order[..., None], axis=1), 0.0)
        rows_b = np.where(keep, np.take_along_axis(b, order, axis=1), np.inf)
        return rows_a.reshape(n, r, 2), rows_b.reshape(n, r)

    def _assemble(self, pairs: np.ndarray, nrm: np.ndarray, agents: np.ndarray,
                  dirs: np.ndarray) -> sp.csc_matrix:
        """The constraint matrix over ``agents`` (sorted): pair rows, then each agent's own rows."""
        m = len(agents)
        col = np.full(self.n, -1, dtype=np.intp)
        col[agents] = np.arange(m)
        p = len(pairs)
        i, j = col[pairs[:, 0]], col[pairs[:, 1]]
        if self.split:       # row 2k: agent i's half, row 2k+1: agent j's half
            prow = (2 * np.arange(p)[:, None] + np.array([0, 0, 1, 1])[None, :]).ravel()
        else:                # row k: the paper's joint row
            prow = np.repeat(np.arange(p), 4)
        pcol = np.stack([2 * i, 2 * i + 1, 2 * j, 2 * j + 1], axis=1).ravel()
        pval = np.stack([nrm[:, 0], nrm[:, 1], -nrm[:, 0], -nrm[:, 1]], axis=1).ravel()
        n_pair_rows = p * (2 if self.split else 1)
        k = dirs.shape[1]
        srow = n_pair_rows + np.repeat(np.arange(m * k), 2)
        scol = np.tile(np.arange(2 * m).reshape(m, 1, 2), (1, k, 1)).ravel()
        rows = np.concatenate([prow, srow])
        cols = np.concatenate([pcol, scol])
        vals = np.concatenate([pval, dirs[agents].ravel()])
        return sp.csc_matrix((vals, (rows, cols)), shape=(n_pair_rows + m * k, 2 * m))

    def _with_halves(self, dirs: np.ndarray, bounds: np.ndarray, pos: np.ndarray, pairs: np.ndarray,
                     extra: np.ndarray, fix: np.ndarray, tol: float, *, clip: bool = False,
                     agents: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Own rows ``dirs`` (S, K, 2), ``bounds`` (S, K) of ``agents`` (default: all) with each agent's
        halves of its pairs appended as rows ``a . u_i <= b``, tightened by ``tol`` and padded with +inf.

        A half whose bound is at least the speed limit is left out: every point of the speed polygon meets
        it (``a`` is a unit vector and the polygon lies inside the speed disk).
        """
        nrm, low = self._pair_rows(pos, pairs, extra, fix, clip=clip)
        who = pairs.ravel()                                  # rows 2k, 2k+1: agent i's half, agent j's half
        a = np.repeat(nrm, 2, axis=0) * np.tile([-1.0, 1.0], len(pairs))[:, None]
        b = -low - tol
        sel = b < self.vmax                                  # also drops a fixed agent's half (lower -inf)
        if agents is not None:
            slot = np.full(self.n, -1, dtype=np.intp)
            slot[agents] = np.arange(len(agents))
            who = slot[who]
            sel &= who >= 0
        who, a, b = who[sel], a[sel], b[sel]
        order = np.argsort(who, kind="stable")
        who, a, b = who[order], a[order], b[order]
        count = np.bincount(who, minlength=len(bounds))
        r = int(count.max(initial=0))
        rank = np.arange(len(who)) - (np.cumsum(count) - count)[who]
        half_a = np.zeros((len(bounds), r, 2))
        half_b = np.full((len(bounds), r), np.inf)
        half_a[who, rank] = a
        half_b[who, rank] = b
        return np.concatenate([dirs, half_a], axis=1), np.concatenate([bounds, half_b], axis=1)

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
        with np.errstate(over="ignore"):     # agents ~1e154 m apart: h = inf, a row that never binds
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
               velocity: np.ndarray | None = None,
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
        velocity : (N, 2) float, optional
            The agents' measured velocities, given for bases with inertia
            (``extra_radius`` holds their braking distance): an agent whose
            stopping disk reaches past a boundary's margin while it is outside
            it and approaches it is held (``u_i = 0``, a stop:
            :meth:`_disk_past_margin`).  None: no agent is held so.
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
        extra_dirs = extra_bounds = None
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
        # a robot whose stopping disk reaches past a boundary's margin while it is outside it is held (a stop):
        # the continuation the barrier's argument covers (docs/safety.md, "With inertia")
        fix = fix | self._disk_past_margin(pos, fix, extra, velocity)
        un[fix] = 0.0
        s = self.settings
        radius = self.prune_radius + 2.0 * float(extra.max(initial=0.0))
        pairs = self._keep(pairs_within(pos, radius), fix, gone)
        p = len(pairs)
        tol = s.max_violation                       # every row is tightened by it, so an accepted point meets
        dirs, bounds = self._agent_rows(pos, fix, extra_dirs, extra_bounds, tol, extra)   # the true rows
        # the QP is block-diagonal over the agents no row links: those are solved in closed form, the others
        # by OSQP.  Split, no row has two agents (each half is one agent's row): every agent is alone, with
        # its halves of its pairs among its own rows.  Joint, the agents of some pair are linked.
        separable = self.decompose and self.split
        if not self.decompose:
            coupled = np.arange(self.n)
        else:
            coupled = np.zeros(0, dtype=np.intp) if separable else np.unique(pairs)
        alone = np.ones(self.n, dtype=bool)
        alone[coupled] = False
        u = np.zeros((self.n, 2))
        own_dirs, own_bounds = dirs, bounds
        if separable and p:
            dirs, bounds = self._with_halves(dirs, bounds, pos, pairs, extra, fix, tol)
        lone_dirs, lone_bounds = dirs[alone], bounds[alone]
        u[alone], inside = project_polygons(lone_dirs, lone_bounds, un[alone])
        agent_viol = np.zeros(self.n)
        agent_viol[alone] = _violations(lone_dirs, lone_bounds, u[alone])
        status, iters = "solved", 0
        if separable and not inside.all() and s.clip_widening and p and np.any(extra > 0):
            # an agent's rows with both partners' growth have no common point (a crowd whose pose ages
            # jittered): that agent's halves once more with each free pair's growth cut to the room it has
            redo = np.flatnonzero(~inside)
            cut_dirs, cut_bounds = self._with_halves(own_dirs[redo], own_bounds[redo], pos, pairs, extra, fix,
                                                     tol, clip=True, agents=redo)
            u[redo], inside[redo] = project_polygons(cut_dirs, cut_bounds, un[redo])
            agent_viol[redo] = _violations(cut_dirs, cut_bounds, u[redo])
            status = "solved+clipped"
        held = None
        if not inside.all():
            status = "primal_infeasible" + ("+clipped" if status.endswith("+clipped") else "")
            if separable:
                # split, an agent's part is its own: the others' points stand; these have none (held at u = 0,
                # what an agent that stops without warning does, which every partner's half already allows for)
                held = ~inside
                u[held] = 0.0
                agent_viol[held] = 0.0
            else:
                agent_viol[:] = math.inf
        elif len(coupled):
            x, status, qp_viol, iters = self._solve_coupled(pos, un, fix, extra, pairs, coupled, dirs, bounds,
                                                            t0=t0)
            u[coupled] = x.reshape(-1, 2)
            agent_viol[coupled] = qp_viol
        viol = float(agent_viol.max(initial=0.0))
        elapsed = time.perf_counter() - t0
        if not (status.split("+")[0] in _ACCEPTABLE and viol <= s.max_violation):
            self._u = None
            if status.split("+")[0] in _ACCEPTABLE:
                status = f"rejected:violation_{viol:.2e}"
            if held is not None and viol <= s.max_violation:
                return CBFResult(u, False, status, iters, elapsed, p, viol, held)
            return CBFResult(None, False, status, iters, elapsed, p, viol)
        self._u = u.copy()
        return CBFResult(u, True, status, iters, elapsed, p, viol)

    @property
    def time_limit(self) -> float | None:
        """OSQP's time limit per solve (s), or None when there is none."""
        s = self.settings
        return s.time_limit_fraction * self.period if s.time_limit_fraction > 0 else None

    def _solve_coupled(self, pos: np.ndarray, un: np.ndarray, fix: np.ndarray, extra: np.ndarray,
                       pairs: np.ndarray, agents: np.ndarray, dirs: np.ndarray, bounds: np.ndarray,
                       *, t0: float) -> tuple[np.ndarray, str, float, int]:
        """OSQP on the agents of some pair: (point, status, violation, iterations).

        ``t0`` (``time.perf_counter()``) is when the step's filter started: a restart after an ADMM stall
        only gets what is left of the time limit.
        """
        s = self.settings
        tol = s.max_violation
        nrm, lower_pairs = self._pair_rows(pos, pairs, extra, fix)
        A = self._assemble(pairs, nrm, agents, dirs)
        own = bounds[agents].ravel()
        lower = np.concatenate([lower_pairs + tol, np.full(len(own), -np.inf)])
        upper = np.concatenate([np.full(len(lower_pairs), np.inf), own])
        q = -un[agents].ravel()
        limit = self.time_limit
        self._setup(A, q, lower, upper, interval=s.adaptive_rho_interval, time_limit=limit)
        assert self._solver is not None
        if s.warm_start and self._u is not None:
            self._solver.warm_start(x=self._u[agents].ravel())
        res, x, status, viol, iters = self._solve(A, lower, upper)
        if status in _INFEASIBLE and s.clip_widening and len(pairs) and np.any(extra > 0):
            # the widened rows have no solution (crowded agents whose pose ages jittered): once more with each
            # free pair's widening cut to the room it has, before everyone is stopped
            _, clipped = self._pair_rows(pos, pairs, extra, fix, clip=True)
            lower[: len(lower_pairs)] = clipped + tol
            self._solver.update(l=lower)
            res, x, status, viol, more = self._solve(A, lower, upper)
            iters += more
            status = f"{status}+clipped"
        left = None if limit is None else limit - (time.perf_counter() - t0)
        if status.startswith("max_iter_reached") and s.restart_rho_interval > 0 and (left is None or left > 0):
            # ADMM stalled (its step size cycling: a crowd of 32 agents on swarm_200 kept a dual residual of
            # 0.02 for 50000 iterations, and converged in 3475 at an interval of 50): once more from a fresh
            # set-up with another adaptation interval, before everyone is stopped
            self._setup(A, q, lower, upper, interval=s.restart_rho_interval, time_limit=left)
            res, x, status, viol, more = self._solve(A, lower, upper)
            iters += more
            status = f"{status}+restarted"
        return x, status, viol, iters

    def _setup(self, A: sp.csc_matrix, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, *, interval: int,
               time_limit: float | None) -> None:
        """A fresh OSQP problem (``self._solver``) with the settings and this step-size adaptation interval."""
        s = self.settings
        solver = osqp.OSQP()
        solver.setup(sp.identity(A.shape[1], format="csc"), q, A, lower, upper,
                     verbose=False, eps_abs=s.eps_abs, eps_rel=s.eps_rel, max_iter=s.max_iter,
                     polishing=s.polishing == "always", warm_starting=s.warm_start,
                     time_limit=1e10 if time_limit is None else time_limit, scaled_termination=False,
                     adaptive_rho_interval=interval)
        self._solver = solver

    def _solve(self, A: sp.csc_matrix, lower: np.ndarray,
               upper: np.ndarray) -> tuple[Any, np.ndarray, str, float, int]:
        """One solve of the set-up problem, polished on demand: (result, point, status, violation, iterations)."""
        s = self.settings
        assert self._solver is not None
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
    def _check(res: Any, A: sp.csc_matrix, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, str, float]:
        """The solver's point, its status name and its largest constraint violation (inf if unusable)."""
        status = status_name(res.info.status_val)
        x = np.asarray(res.x, dtype=float) if res.x is not None else np.full(A.shape[1], np.nan)
        if status not in _ACCEPTABLE:
            return x, status, math.inf
        if not np.all(np.isfinite(x)):
            return x, "rejected:non_finite", math.inf
        ax = A @ x
        return x, status, float(max(np.max(lower - ax, initial=0.0), np.max(ax - upper, initial=0.0)))
