"""The transform buffer against tf2's documented lookup semantics (core/transforms.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coverage_controller.core.transforms import Transform, TransformBuffer, interpolate, locate


def yaw_q(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def tf(x: float, y: float, yaw: float = 0.0, t: float | None = None) -> Transform:
    return Transform((x, y, 0.0), yaw_q(yaw), t)


def robot(buffer: TransformBuffer, *, odom_times=(1.0, 2.0), map_times=(1.5,)) -> None:
    for t in map_times:
        assert buffer.set_transform("map", "odom", tf(1.0, 0.0, math.pi / 2, t)) is None
    for t in odom_times:
        assert buffer.set_transform("odom", "base_link", tf(t, 0.0, 0.0, t)) is None


def test_latest_is_the_oldest_part_of_the_chain() -> None:
    """tf2: lookupTransform at time 0 is taken at the latest common time, the newest time every edge has."""
    b = TransformBuffer()
    robot(b, odom_times=(1.0, 2.0, 3.0), map_times=(0.5, 2.5))
    got, why = b.lookup("map", "base_link")
    assert why == "" and got is not None
    assert got.stamp == 2.5
    # odom -> base_link interpolated at 2.5 (x = 2.5), rotated by map -> odom's quarter turn, shifted by 1
    assert got.translation == pytest.approx((1.0, 2.5, 0.0))
    assert got.xy_yaw()[2] == pytest.approx(math.pi / 2)


def test_a_time_outside_an_edge_is_refused_not_extrapolated() -> None:
    b = TransformBuffer()
    robot(b, odom_times=(1.0, 2.0), map_times=(0.5, 1.5))
    got, why = b.lookup("map", "base_link", 2.0)
    assert got is None and "extrapolation into the future" in why and "map -> odom" in why
    got, why = b.lookup("map", "base_link", 0.9)
    assert got is None and "extrapolation into the past" in why and "odom -> base_link" in why
    assert b.lookup("map", "base_link", 1.2)[0] is not None


def test_one_sample_answers_only_at_its_own_time() -> None:
    b = TransformBuffer()
    robot(b, odom_times=(1.0,), map_times=(1.0,))
    assert b.lookup("map", "base_link", 1.0)[0] is not None
    got, why = b.lookup("map", "base_link", 1.1)
    assert got is None and "only 1.000000000 s is in the buffer" in why


def test_static_edges_hold_at_every_time_and_a_static_chain_is_unstamped() -> None:
    b = TransformBuffer()
    assert b.set_transform("world", "map", tf(5.0, 0.0), static=True) is None
    assert b.set_transform("base_link", "laser", tf(0.2, 0.0), static=True) is None
    robot(b, odom_times=(1.0, 2.0), map_times=(1.0, 2.0))
    got, _ = b.lookup("world", "laser")
    assert got is not None and got.stamp == 2.0
    assert got.translation == pytest.approx((6.0, 2.2, 0.0))
    only_static, why = b.lookup("world", "map", 123.0)
    assert why == "" and only_static is not None and only_static.stamp == 123.0
    assert b.lookup("world", "map")[0].stamp is None          # tf2: time 0
    assert b.set_transform("world", "map", tf(0.0, 0.0, t=3.0)) is not None   # a static edge stays static


def test_inverse_and_across_branches() -> None:
    b = TransformBuffer()
    robot(b)
    assert b.set_transform("odom", "other", tf(0.0, 1.0, t=1.0)) is None
    assert b.set_transform("odom", "other", tf(0.0, 1.0, t=2.0)) is None
    got, _ = b.lookup("base_link", "other", 2.0)        # up from other to odom, down to base_link
    assert got.translation == pytest.approx((-2.0, 1.0, 0.0))
    back, _ = b.lookup("other", "base_link", 2.0)
    assert back.translation == pytest.approx((2.0, -1.0, 0.0))


def test_interpolation_slerps_the_rotation() -> None:
    a, c = tf(0.0, 0.0, 0.0, 0.0), tf(2.0, 0.0, math.pi / 2, 1.0)
    mid = interpolate(a, c, 0.5)
    assert mid.translation == pytest.approx((1.0, 0.0, 0.0))
    assert mid.xy_yaw()[2] == pytest.approx(math.pi / 4)


@pytest.mark.parametrize(("parent", "child", "transform", "static", "reason"), [
    ("map", "odom2", Transform((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 1.0), False, "not finite"),
    ("map", "odom2", Transform((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 2.0), 1.0), False, "not normalised"),
    ("elsewhere", "odom", tf(0.0, 0.0, t=1.0), False, "two parents"),
    ("base_link", "map", tf(0.0, 0.0, t=1.0), False, "cycle"),
    ("odom", "odom", tf(0.0, 0.0, t=1.0), False, "its own parent"),
    ("", "odom", tf(0.0, 0.0, t=1.0), False, "empty frame name"),
    ("odom", "base_link", tf(0.0, 0.0, t=-20.0), False, "older than the buffer"),
    ("map", "odom", tf(0.0, 0.0), True, "is static, but the edge is dynamic"),
])
def test_bad_input_is_refused_with_a_reason(parent: str, child: str, transform: Transform, static: bool,
                                            reason: str) -> None:
    b = TransformBuffer()
    robot(b)
    before = b.lookup("map", "base_link")
    why = b.set_transform(parent, child, transform, static=static)
    assert why is not None and reason in why
    assert b.lookup("map", "base_link") == before       # nothing of the tree changed


def test_unknown_frames_and_separate_trees_are_named() -> None:
    b = TransformBuffer()
    robot(b)
    assert "frame 'world' (target) is not in the tree" in b.lookup("world", "base_link")[1]
    assert b.set_transform("a", "b", tf(0.0, 0.0), static=True) is None
    assert "not connected" in b.lookup("map", "b")[1]


def test_the_cache_forgets_old_samples() -> None:
    b = TransformBuffer(cache_time=1.0)
    for k in range(30):
        assert b.set_transform("odom", "base_link", tf(0.1 * k, 0.0, t=0.1 * k)) is None
    assert "extrapolation into the past" in b.lookup("odom", "base_link", 1.0)[1]
    assert b.lookup("odom", "base_link", 2.0)[0] is not None


def test_a_sample_out_of_order_is_inserted_in_time() -> None:
    b = TransformBuffer()
    for t in (1.0, 3.0, 2.0):
        b.set_transform("odom", "base_link", tf(t, 0.0, t=t))
    got, _ = b.lookup("odom", "base_link", 2.5)
    assert got.translation[0] == pytest.approx(2.5)


def test_locate_gives_the_pose_its_time_and_the_localisers_frame() -> None:
    b = TransformBuffer()
    robot(b, odom_times=(1.0, 2.0), map_times=(1.0, 3.0))    # map -> odom post-dated, as AMCL does
    got, why = locate(b, global_frame="map", odom_frame="odom", base_frame="base_link")
    assert why == "" and got is not None
    assert got.stamp == 2.0
    assert got.pose == pytest.approx((1.0, 2.0, math.pi / 2))
    assert got.frame == pytest.approx((1.0, 0.0, math.pi / 2))


def test_compose_inverse_round_trip_seeded() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        a = Transform(tuple(rng.normal(size=3)), tuple(q))
        p = tuple(rng.normal(size=3))
        back = a.inverse().apply(a.apply(p))
        assert back == pytest.approx(p, abs=1e-12)
        ident = a.compose(a.inverse())
        assert ident.translation == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
