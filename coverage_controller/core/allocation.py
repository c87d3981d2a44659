"""Recruitment and allocation: which agent covers which detected cluster.

The paper's CVT never tells an agent whose cell holds no detected mass that a target exists, and never
moves agents between distant targets.  This layer does (docs/design.md, "Recruitment and allocation"):

1. *apportionment*: the agents are shared by the largest-remainder method among the detected clusters
   in proportion to their discovered areas, and an exploration bucket weighted by ``explore_weight``
   times the unexplored area; every cluster keeps at least one agent, and covering agents are never
   sent back to exploring;
2. *assignment*: a minimum-cost assignment (``linear_sum_assignment``) fills the seats (distance, plus
   ``switch_penalty`` for leaving a cluster, less ``stick_bonus`` for keeping last step's seat); with
   ``keep_seats`` agents that sense the cluster they hold keep it, and only the others are assigned;
3. *settled*: once every agent senses its seat's cluster, seats move only when a cluster is short of
   its share by more than ``settled_band`` seats (:func:`settle`), one seat at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["Allocation", "allocate", "apportion", "settle"]

EXPLORE = -1


def apportion(seats: int, weights: np.ndarray, *, incumbents: np.ndarray | None = None,
              hysteresis: float = 0.0, minimum: int = 0) -> np.ndarray:
    """Largest-remainder apportionment of ``seats`` in proportion to ``weights``.

    With ``minimum = 1`` every bucket of positive weight gets at least one
    seat while seats last (buckets whose share is below the minimum are
    given it and the rest is apportioned among the others, as in
    apportionment with a floor); the result is then unbiased whenever every
    share is at least the minimum.

    Parameters
    ----------
    seats : int
    weights : (K,) float, >= 0
    incumbents : (K,) int, optional
        Current holders; a bucket holding more than its floor gets
        ``hysteresis`` added to its remainder, so near-ties keep the status quo.
    hysteresis : float in [0, 1)

    Returns
    -------
    (K,) int summing to ``seats`` (all zero if every weight is zero).
    """
    w = np.asarray(weights, dtype=float)
    if minimum > 0 and seats > 0:
        fixed = np.zeros(len(w), dtype=bool)
        positive = w > 0
        if minimum * int(positive.sum()) >= seats:      # fewer seats than clusters: largest weights first
            order = np.lexsort((np.arange(len(w)), -w))
            out = np.zeros(len(w), dtype=int)
            out[order[: seats // minimum]] = minimum
            out[order[0]] += seats - int(out.sum())
            return out
        for _ in range(len(w) + 1):
            free = positive & ~fixed
            left = seats - minimum * int(fixed.sum())
            if left <= 0 or not free.any():
                break
            share = left * w / float(w[free].sum())
            small = free & (share < minimum)
            if not small.any():
                break
            fixed |= small
        if fixed.any():
            left = seats - minimum * int(fixed.sum())
            sub_w = np.where(fixed, 0.0, w)
            inc = None if incumbents is None else np.asarray(incumbents)
            out = apportion(left, sub_w, incumbents=inc, hysteresis=hysteresis)
            out[fixed] += minimum
            return out
    out = np.zeros(len(w), dtype=int)
    total = float(w.sum())
    if seats <= 0 or total <= 0 or len(w) == 0:
        return out
    share = seats * w / total
    out = np.floor(share + 1e-12).astype(int)
    rem = share - out
    if incumbents is not None and hysteresis > 0:
        rem = rem + hysteresis * (np.asarray(incumbents) > out)
    left = seats - int(out.sum())
    if left > 0:
        order = np.lexsort((np.arange(len(w)), -rem))
        out[order[:left]] += 1
    return out


def settle(held: np.ndarray, weights: np.ndarray, *, band: float) -> np.ndarray:
    """Keep ``held`` seats unless a bucket is short of its share by more than ``band``.

    The share of bucket ``c`` is ``sum(held) * weights[c] / sum(weights)``.
    While some bucket's shortfall ``share - seats`` exceeds ``band``, one seat
    moves to it from the bucket with the largest surplus ``seats - share``
    among those holding more than one seat.

    Parameters
    ----------
    held : (K,) int, >= 1
    weights : (K,) float, > 0
    band : float, >= 0

    Returns
    -------
    (K,) int with the same sum as ``held``.
    """
    out = np.array(held, dtype=int)
    w = np.asarray(weights, dtype=float)
    share = out.sum() * w / float(w.sum())
    for _ in range(int(out.sum())):
        short = share - out
        need = int(np.argmax(short))
        if short[need] <= band:
            break
        surplus = np.where(out > 1, out - share, -np.inf)
        give = int(np.argmax(surplus))
        if not np.isfinite(surplus[give]) or give == need:
            break
        out[give] -= 1
        out[need] += 1
    return out


@dataclass(frozen=True)
class Allocation:
    """Result of :func:`allocate`.

    Attributes
    ----------
    assignment : (N,) int
        Cluster index (0..K-1) per agent, or ``-1`` for exploring.
    quotas : (K,) int
    explorers : int
    """

    assignment: np.ndarray
    quotas: np.ndarray
    explorers: int


def allocate(*, distances: np.ndarray, members: np.ndarray, areas: np.ndarray, unexplored_area: float,
             active: np.ndarray, previous: np.ndarray | None, explore_weight: float, switch_penalty: float,
             stick_bonus: float, hysteresis: float, keep_seats: bool = False,
             settled_band: float = 0.0) -> Allocation:
    """Decide which agents explore and which cover each detected cluster.

    Parameters
    ----------
    distances : (N, K) float
        Distance from each agent to the nearest cell of each cluster.
    members : (N,) int
        Cluster each agent currently senses (nearest if several), ``-1`` if none.
    areas : (K,) float
        Discovered area of each cluster (m^2).
    unexplored_area : float
    active : (N,) bool
        Agents that take part (stale and missing agents do not).
    previous : (N,) int or None
        Last step's assignment (cluster ids must be comparable, see controller).
    explore_weight, switch_penalty, stick_bonus, hysteresis : float
        See :class:`~.config.AllocationConfig`.
    keep_seats : bool
        An agent keeps last step's seat while it senses the cluster it holds
        (an explorer: while it senses none) and that cluster (exploration)
        still has a seat for every holder; the optimal assignment then seats
        only the others on the seats left (see
        :class:`~.config.AllocationConfig`).  False: every agent takes part in
        the assignment every step.
    settled_band : float
        When every active agent senses the cluster of last step's seat, the
        quotas are :func:`settle` of the seats held with this band (seats);
        0 leaves largest remainder in charge throughout.

    Returns
    -------
    Allocation
    """
    n, k = distances.shape
    assignment = np.full(n, EXPLORE, dtype=int)
    idx = np.flatnonzero(active)
    if k == 0 or len(idx) == 0:
        return Allocation(assignment, np.zeros(k, dtype=int), len(idx))
    mem = members[idx]
    n_act = len(idx)
    counts = np.bincount(mem[mem >= 0], minlength=k)[:k]
    prev = np.full(n_act, EXPLORE) if previous is None else np.asarray(previous)[idx]
    committed = (mem >= 0) | (prev >= 0)
    weights = np.concatenate([areas, [explore_weight * unexplored_area]])
    seats = apportion(n_act, weights)
    explorers = min(int(seats[-1]), n_act - int(committed.sum()))
    # the status quo is last step's seats (stable), not who happens to be within sensing reach right now
    # (an agent at a cluster's edge flickers in and out of reach, and with it the tie-break: measured with
    # 200 agents, agents kept being moved between clusters long after every target was discovered)
    held = np.bincount(prev[prev >= 0], minlength=k)[:k] if previous is not None else counts
    settled = (settled_band > 0 and previous is not None and bool(np.all(mem >= 0)) and bool(np.all(mem == prev))
               and bool(np.all(held >= 1)) and bool(np.all(areas > 0)))
    if settled:
        quotas = settle(held, areas, band=settled_band)
    else:
        quotas = apportion(n_act - explorers, areas, incumbents=held, hysteresis=hysteresis, minimum=1)

    seats_of = np.concatenate([quotas, [explorers]])             # seats per cluster, then exploration (last)
    free = seats_of.copy()
    stay = np.zeros(n_act, dtype=bool)
    if keep_seats and previous is not None:
        bucket = np.where(prev >= 0, prev, k)                     # last step's seat; k = exploring
        holders = np.bincount(bucket, minlength=k + 1)
        # an agent keeps its seat while its bucket has room for every holder and it senses the cluster it holds
        # (an explorer: senses none; one that now senses a cluster is committed to one and cannot stay exploring).
        # Agents still on their way take part: locking them made the paper runs' "all sensing" 5.6 s later
        # (13.0 -> 18.6 s), as an agent far from its seat could no longer swap with one that came closer
        stay = (holders[bucket] <= seats_of[bucket]) & np.where(bucket == k, mem < 0, mem == prev)
        free -= np.bincount(bucket[stay], minlength=k + 1)
        assignment[idx[stay]] = np.where(bucket[stay] == k, EXPLORE, bucket[stay])
    ask = np.flatnonzero(~stay)
    if len(ask) == 0:
        return Allocation(assignment, quotas, explorers)
    # seat columns: the free slots of each cluster, then exploration slots
    seat_cluster = np.concatenate([np.repeat(np.arange(k), free[:k]), np.full(free[k], EXPLORE)])
    big = 1e6
    d = distances[idx[ask]]
    m, pv, cm = mem[ask], prev[ask], committed[ask]
    explore_col = seat_cluster == EXPLORE
    cols = np.where(explore_col, 0, seat_cluster)
    cover = np.where(m[:, None] == cols[None, :], 0.0, d[:, cols] + switch_penalty * (m >= 0)[:, None])
    cost = np.where(explore_col[None, :], np.where(cm, big, 0.0)[:, None], cover)
    cost -= stick_bonus * ((pv[:, None] == seat_cluster[None, :]) & (seat_cluster[None, :] != EXPLORE))
    rows, cols = linear_sum_assignment(cost)
    assignment[idx[ask[rows]]] = seat_cluster[cols]
    return Allocation(assignment, quotas, explorers)
