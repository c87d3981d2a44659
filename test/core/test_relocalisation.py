"""Poses through a localiser's frame (ControlLoop.pose's frame): a relocalisation is not a hijack."""

from __future__ import annotations

import math

import numpy as np
from peer_scene import BASE, DT

from coverage_controller.core.config import scenario_from_mapping
from coverage_controller.core.health import PeerChecks
from coverage_controller.core.loop import ControlLoop


def _run(jump: float, *, with_frame: bool, steps: int = 60, at: int = 20):
    """Three agents obeying their commands; at step ``at`` agent 1's localiser moves map -> odom by ``jump`` in x.
    Returns the loop and the steps."""
    loop = ControlLoop(scenario_from_mapping(BASE).controller, checks=PeerChecks())
    true = np.array([[4.0, 5.0], [5.0, 5.0], [6.0, 5.0]])
    frames = np.zeros((3, 3))
    outs = []
    t = 0.0
    for k in range(steps):
        if k == at:
            frames[1, 0] += jump
        for i in range(3):
            pose = (true[i, 0] + frames[i, 0], true[i, 1] + frames[i, 1], 0.0)
            loop.pose_at(i, pose, t, frame=tuple(frames[i]) if with_frame else None)
        out = loop.step(t)
        outs.append(out)
        true = true + DT * out.commands
        t += DT
    return loop, outs


def test_a_map_to_odom_jump_is_taken_as_a_relocalisation_not_a_second_source() -> None:
    loop, outs = _run(0.6, with_frame=True)
    assert loop.counts["implausible_poses"] == 0
    assert all(not o.state.inconsistent and not o.state.uncontrolled for o in outs)
    # the margin covers the jump, in the safety radius (never d_min) for the window, then it is gone
    jump_step = outs[20]
    assert math.isclose(jump_step.state.extra_radius[1], 0.6, rel_tol=1e-9)
    assert jump_step.state.extra_radius[0] == 0.0
    assert loop.config.d_min == 0.5
    assert (60 - 20) * DT < PeerChecks().relocalisation_window
    assert math.isclose(outs[-1].state.extra_radius[1], 0.6, rel_tol=1e-9)      # still within the window


def test_the_same_jump_without_the_frame_holds_the_agent() -> None:
    loop, outs = _run(0.6, with_frame=False)
    assert loop.counts["implausible_poses"] > 0
    assert any(1 in o.state.inconsistent for o in outs[20:])


def test_a_small_correction_without_the_frame_trips_the_follow_check_and_with_it_does_not() -> None:
    _, plain = _run(0.25, with_frame=False)
    assert any(1 in o.state.uncontrolled for o in plain[20:])
    _, framed = _run(0.25, with_frame=True)
    assert not any(o.state.uncontrolled for o in framed)


def test_the_margin_ends_after_the_window() -> None:
    loop, outs = _run(0.3, with_frame=True, steps=20 + int(PeerChecks().relocalisation_window / DT) + 5)
    assert outs[25].state.extra_radius[1] >= 0.3 - 1e-12
    assert outs[-1].state.extra_radius[1] == 0.0
    assert loop.counts["relocalisations"] == 1


def test_poses_without_frames_are_as_before() -> None:
    a, outs_a = _run(0.0, with_frame=False, steps=30)
    b, outs_b = _run(0.0, with_frame=True, steps=30)
    for x, y in zip(outs_a, outs_b):
        np.testing.assert_array_equal(x.velocities, y.velocities)
        np.testing.assert_array_equal(x.state.extra_radius, y.state.extra_radius)
