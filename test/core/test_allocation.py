"""Apportionment and assignment of agents to detected clusters."""

import numpy as np
import pytest

from coverage_controller.core.allocation import EXPLORE, allocate, apportion


def test_apportion_is_proportional_and_sums_to_the_seats():
    assert apportion(15, np.array([8.41, 6.76, 5.29])).tolist() == [6, 5, 4]
    assert apportion(10, np.array([6.25, 6.25])).tolist() == [5, 5]
    assert apportion(15, np.array([5.76, 5.76, 5.76])).tolist() == [5, 5, 5]
    rng = np.random.default_rng(0)
    for _ in range(100):
        w = rng.uniform(0, 10, rng.integers(1, 8))
        seats = int(rng.integers(0, 40))
        out = apportion(seats, w)
        assert out.sum() == (seats if w.sum() > 0 else 0)
        assert np.all(np.abs(out - seats * w / w.sum()) < 1.0 + 1e-9)     # quota rule of largest remainder


def test_apportion_minimum_one_seat_per_cluster():
    out = apportion(9, np.array([30.0, 2.0, 4.0, 0.5]), minimum=1)
    assert out.sum() == 9 and np.all(out >= 1)
    assert apportion(2, np.array([30.0, 2.0, 4.0]), minimum=1).tolist() == [1, 0, 1]   # largest first


def test_apportion_hysteresis_keeps_incumbents_on_near_ties():
    w = np.array([1.0, 1.0 + 1e-6, 1.0])
    assert apportion(4, w).tolist() == [1, 2, 1]
    assert apportion(4, w, incumbents=np.array([2, 1, 1]), hysteresis=0.3).tolist() == [2, 1, 1]


def _alloc(**kw):
    base = dict(explore_weight=0.15, switch_penalty=3.0, stick_bonus=1.0, hysteresis=0.3, previous=None)
    base.update(kw)
    return allocate(**base)


def test_nearest_non_members_are_recruited_and_members_stay():
    dist = np.array([[0.5], [4.0], [9.0], [2.0]])
    members = np.array([0, EXPLORE, EXPLORE, EXPLORE])
    a = _alloc(distances=dist, members=members, areas=np.array([5.0]), unexplored_area=0.0,
               active=np.ones(4, bool))
    assert a.assignment.tolist() == [0, 0, 0, 0]
    a = _alloc(distances=dist, members=members, areas=np.array([5.0]), unexplored_area=40.0,
               active=np.ones(4, bool))
    # 4 seats, weights 5 : 6 -> 2 cover (the member and the nearest), 2 explore
    assert a.assignment.tolist() == [0, EXPLORE, EXPLORE, 0]


def test_surplus_members_move_to_the_cluster_that_lacks_agents():
    dist = np.array([[0.0, 6.0], [0.0, 5.0], [0.0, 7.0], [0.0, 8.0], [6.0, 0.0]])
    members = np.array([0, 0, 0, 0, 1])
    a = _alloc(distances=dist, members=members, areas=np.array([4.0, 4.0]), unexplored_area=0.0,
               active=np.ones(5, bool))
    assert sorted(np.bincount(a.assignment, minlength=2).tolist()) == [2, 3]
    assert a.assignment[4] == 1
    assert a.assignment[1] == 1 or np.bincount(a.assignment)[1] == 2     # the nearest surplus agent moves


def test_committed_agents_never_go_back_to_exploring():
    dist = np.array([[0.0], [3.0], [3.0]])
    members = np.array([0, EXPLORE, EXPLORE])
    prev = np.array([0, 0, EXPLORE])
    a = _alloc(distances=dist, members=members, areas=np.array([1.0]), unexplored_area=100.0,
               active=np.ones(3, bool), previous=prev)
    assert a.assignment[0] == 0 and a.assignment[1] == 0


def test_inactive_agents_get_no_seat():
    dist = np.array([[1.0], [1.0]])
    a = _alloc(distances=dist, members=np.array([EXPLORE, EXPLORE]), areas=np.array([3.0]), unexplored_area=0.0,
               active=np.array([True, False]))
    assert a.assignment.tolist() == [0, EXPLORE]


def test_keep_seats_settled_agents_keep_them_without_an_assignment(monkeypatch):
    """Every agent senses the cluster it holds and the quotas have room: nobody moves, nothing is solved."""
    import coverage_controller.core.allocation as alloc_mod

    def no_solve(cost):
        raise AssertionError(f"an assignment was solved ({cost.shape})")

    monkeypatch.setattr(alloc_mod, "linear_sum_assignment", no_solve)
    rng = np.random.default_rng(2)
    prev = np.array([0, 0, 0, 1, 1, 2, 2, 2])
    dist = rng.uniform(0, 5, (8, 3))
    dist[np.arange(8), prev] = 0.0
    a = _alloc(distances=dist, members=prev.copy(), areas=np.array([3.0, 2.0, 3.0]), unexplored_area=0.0,
               active=np.ones(8, bool), previous=prev, keep_seats=True)
    assert a.assignment.tolist() == prev.tolist()


def test_keep_seats_only_the_surplus_of_a_shrinking_cluster_and_agents_on_their_way_move():
    # cluster 1 grew (quotas 3 : 3), cluster 0 holds 4: one of cluster 0's holders moves, the nearest to cluster 1;
    # agent 5 is on its way to cluster 1 (senses nothing) and takes part, cluster 1's member keeps its seat
    dist = np.array([[0.0, 6.0], [0.0, 2.0], [0.0, 7.0], [0.0, 8.0], [6.0, 0.0], [9.0, 4.0]])
    members = np.array([0, 0, 0, 0, 1, EXPLORE])
    prev = np.array([0, 0, 0, 0, 1, 1])
    kw = dict(distances=dist, members=members, areas=np.array([4.0, 4.0]), unexplored_area=0.0,
              active=np.ones(6, bool), previous=prev)
    kept = _alloc(keep_seats=True, **kw)
    assert kept.quotas.tolist() == [3, 3]
    assert kept.assignment.tolist() == [0, 1, 0, 0, 1, 1]
    # the same as the all-agents assignment here (both optimal), which also moves only agent 1
    assert _alloc(keep_seats=False, **kw).assignment.tolist() == kept.assignment.tolist()


@pytest.mark.parametrize("seed", range(20))
def test_keep_seats_fills_every_quota_like_the_full_assignment(seed):
    """Seeded invariants: the same quotas and explorers, every seat filled, committed agents never explore."""
    rng = np.random.default_rng(seed)
    n, k = int(rng.integers(3, 30)), int(rng.integers(1, 5))
    dist = rng.uniform(0, 10, (n, k))
    members = np.where(rng.random(n) < 0.5, rng.integers(0, k, n), EXPLORE)
    dist[members >= 0, members[members >= 0]] = 0.0
    prev = np.where(rng.random(n) < 0.6, rng.integers(-1, k, n), EXPLORE)
    kw = dict(distances=dist, members=members, areas=rng.uniform(0.5, 5, k), unexplored_area=float(rng.uniform(0, 40)),
              active=rng.random(n) < 0.9, previous=prev)
    kept, full = _alloc(keep_seats=True, **kw), _alloc(keep_seats=False, **kw)
    assert kept.quotas.tolist() == full.quotas.tolist() and kept.explorers == full.explorers
    act = kw["active"]
    np.testing.assert_array_equal(np.bincount(kept.assignment[act & (kept.assignment >= 0)], minlength=k)[:k],
                                  kept.quotas)
    assert np.count_nonzero(kept.assignment[act] == EXPLORE) == kept.explorers
    committed = act & ((members >= 0) | (prev >= 0))
    assert np.all(kept.assignment[committed] >= 0)
    assert np.all(kept.assignment[~act] == EXPLORE)


def test_settle_keeps_seats_within_the_band_and_moves_one_seat_per_excess():
    from coverage_controller.core.allocation import settle
    held = np.array([43, 41, 24])
    # shares 42.07 / 42.07 / 23.86: cluster 1 is 1.07 short, within a band of 1.5 -> nothing moves
    w = np.array([64.0, 64.0, 36.3])
    assert settle(held, w, band=1.5).tolist() == [43, 41, 24]
    # the plain quota rule (band 1) would move one seat, from the largest surplus
    assert settle(held, w, band=1.0).tolist() == [42, 42, 24]
    # a real shortfall (cluster 2 grew): seats move until every shortfall is within the band
    out = settle(held, np.array([64.0, 64.0, 60.0]), band=1.5)
    share = held.sum() * np.array([64.0, 64.0, 60.0]) / 188.0
    assert out.sum() == held.sum() and np.all(share - out <= 1.5) and np.all(out >= 1)
    assert out[2] > 24


def test_settled_team_is_not_re_apportioned_on_area_noise():
    """Every agent senses the cluster of its seat: a share that crosses an integer moves nobody."""
    n = 8
    dist = np.where(np.arange(2)[None, :] == (np.arange(n) >= 5)[:, None], 0.0, 15.0)
    members = (np.arange(n) >= 5).astype(int)          # 5 on cluster 0, 3 on cluster 1
    areas = np.array([4.0, 3.5])                         # shares 4.27 / 3.73: largest remainder says 4 / 4
    common = dict(distances=dist, members=members, areas=areas, unexplored_area=0.0, active=np.ones(n, bool),
                  previous=members.copy(), keep_seats=True)
    assert _alloc(**common).assignment.tolist() != members.tolist()      # no band: one agent crosses 15 m
    a = _alloc(**common, settled_band=1.5)
    assert a.assignment.tolist() == members.tolist() and a.quotas.tolist() == [5, 3]
    # not settled (an agent on its way to cluster 1): largest remainder decides, as before
    members2 = members.copy()
    members2[4] = EXPLORE
    prev2 = members.copy()
    prev2[4] = 1
    b = _alloc(**{**common, "members": members2, "previous": prev2}, settled_band=1.5)
    assert b.quotas.tolist() == [4, 4]
