"""What a faulty peer can send, refused cheaply: oversized and over-counted detections, huge poses, a /clock
rclpy's time source cannot take; and the recorder's sequence-gap count."""

from __future__ import annotations

import time

import numpy as np
import pytest
from rosgraph_msgs.msg import Clock

from coverage_controller.core.detected import SensorReport
from coverage_controller.interface import detection as det
from coverage_controller.interface.detection import detection_cdr, detection_problem, report_from_cdr
from coverage_controller.interface.frames import time_message
from coverage_controller.interface.pose import MAX_POSE_BYTES, odometry_cdr, pose_from_cdr
from coverage_controller.interface.runtime import clock_problem
from coverage_controller.nodes.recorder_node import SequenceGaps


def _detection(regions: int, *, agent: str = "agent_1", frame: str = "world") -> bytes:
    rings = tuple(np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]]) + 0.01 * j for j in range(regions))
    rep = SensorReport(agent=1, origin=(0.0, 0.0), radius=1.0, detected=True, polygons=rings)
    return detection_cdr(rep, agent=agent, stamp=time_message(3.0), frame_id=frame)


def test_a_detection_of_too_many_regions_is_refused_from_its_first_bytes() -> None:
    data = _detection(1000)
    print(f"\n1000 regions: {len(data)} bytes")
    assert detection_problem(data, expected_agent="agent_1", expected_frame="world") == "1000 regions (at most 64)"
    report, stamp_ns, why, dropped = report_from_cdr(data, agent_index=1, expected_agent="agent_1",
                                                     expected_frame="world", default_radius=1.0)
    assert report is None and why == "1000 regions (at most 64)" and dropped == 1000 and stamp_ns == 3_000_000_000
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        detection_problem(data, expected_agent="agent_1", expected_frame="world")
    t_check = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(20):
        report_from_cdr(data, agent_index=1, expected_agent="agent_1", expected_frame="world", default_radius=1.0)
    t_refuse = (time.perf_counter() - t0) / 20
    print(f"refused unread: detection_problem {t_check * 1e6:.1f} us, report_from_cdr {t_refuse * 1e6:.1f} us "
          f"(a full decode took 9.6 ms)")


def test_header_refusals_come_before_the_regions_and_good_bytes_pass() -> None:
    assert detection_problem(_detection(3, agent="agent_2"), expected_agent="agent_1") == \
        "agent 'agent_2' on the topic of 'agent_1'"
    assert "is not the world frame" in detection_problem(_detection(3, frame="map"), expected_frame="world")
    assert detection_problem(_detection(det.MAX_REGIONS), expected_agent="agent_1", expected_frame="world") is None
    assert detection_problem(b"\x00\x01\x00\x00") is None          # not the plain layout: the decoder decides


def test_bytes_beyond_the_largest_valid_detection_or_pose_are_refused_unread() -> None:
    big = b"\x00\x01\x00\x00" + bytes(det.MAX_DETECTION_BYTES)
    assert detection_problem(big).startswith(f"{len(big)} bytes (at most")
    assert report_from_cdr(big, agent_index=0)[2].startswith(f"{len(big)} bytes")
    from nav_msgs.msg import Odometry

    odom = odometry_cdr(position=(1.0, 2.0), yaw=0.0, velocity=(0.0, 0.0, 0.0), stamp=time_message(1.0),
                        frame_id="world", child_frame_id="a/base_link")
    assert pose_from_cdr(odom, msg_type=Odometry)[0] is not None
    pose, stamp, why = pose_from_cdr(odom + bytes(MAX_POSE_BYTES), msg_type=Odometry)
    assert pose is None and why.endswith(f"(at most {MAX_POSE_BYTES})")


@pytest.mark.parametrize("sec, nanosec, bad", [(-23, 0, True), (-1, 999_999_999, True), (0, 0, False),
                                               (7, 50_000_000, False)])
def test_clock_problem_names_what_the_time_source_cannot_take(sec, nanosec, bad) -> None:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = sec, nanosec
    why = clock_problem(msg)
    assert (why is not None) == bad
    if bad:
        assert why.startswith("/clock at a negative time (")


def test_sequence_gaps_of_one_publisher_are_exact() -> None:
    g = SequenceGaps()
    for s in [1, 2, 3, 7, 8, 10, 11]:
        g.add(s)
    assert g.missing == 4
    g.add(None)
    assert g.missing == 4


def test_sequence_gaps_leave_out_what_a_running_publisher_sent_before_the_node_joined() -> None:
    """Two publishers, one of them running long before the recorder: its first number is 15335, not a loss."""
    g = SequenceGaps()
    for seq in (1, 2, 15335, 3, 15336, 5, 15338):
        g.add(seq, publishers=2)
    assert g.missing == 2                         # 4 of the new publisher, 15337 of the old one
    g = SequenceGaps()
    for seq in (1, 2, 15335):
        g.add(seq)                                # one publisher: a jump is a loss
    assert g.missing == 15332


@pytest.mark.parametrize("seed", range(5))
def test_sequence_gaps_of_two_publishers_count_what_was_skipped(seed) -> None:
    """A flood beside a 20 Hz publisher (numbers apart) and two equal-rate publishers (interleaved): each skipped
    number is counted once."""
    rng = np.random.default_rng(seed)
    for fast in (100, 1):
        a = list(range(1, 201))                        # 20 Hz
        b = list(range(1, 200 * fast + 1))             # the other one
        msgs = sorted([(k / 20.0, s) for k, s in enumerate(a)] + [(k / (20.0 * fast), s) for k, s in enumerate(b)])
        keep = rng.random(len(msgs)) > 0.3
        keep[:2] = True                                # each stream's first message arrives
        g = SequenceGaps()
        for (_, s), k in zip(msgs, keep):
            if k:
                g.add(s)
        total_skipped = int(np.count_nonzero(~keep))
        # the numbers skipped after a stream's last message received are never known to be missing
        assert total_skipped - 20 <= g.missing <= total_skipped, (fast, g.missing, total_skipped)
