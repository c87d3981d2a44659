"""``covctl replay``: publish a bag's messages again with their recorded timing (like ``ros2 bag play``).

Messages are published as they are stored: the raw CDR bytes go to
``Publisher.publish(bytes)`` (rclpy's ``publish_raw``), with a publisher of
the recorded type per topic and the QoS its publishers offered when it was
recorded (reliability and durability; keep-last ``queue_depth``).  Message
``i`` is sent ``(t_i - t_0) / rate`` wall seconds after the start, ``t`` being
the log time.  With ``clock_hz`` the bag time is published on ``/clock``
(rosgraph_msgs/Clock) at that rate and before each message, so nodes with
``use_sim_time`` follow the bag; a recorded ``/clock`` topic is then not
replayed.  SIGINT/SIGTERM stop at once (cleanly).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from ..bag import BagReader, info
from ..bag.errors import BagFormatError
from ..interface.frames import clock_message
from ..interface.names import CLOCK_TOPIC, compatible_qos, message_class

__all__ = ["replay", "ros_qos"]


def ros_qos(offered: Sequence[dict[str, Any]], *, depth: int = 100) -> Any:
    """An rclpy ``QoSProfile`` compatible with the recorded offers (reliable only if all were, ...).

    Parameters
    ----------
    offered : sequence of dict
        ``offered_qos_profiles`` as :func:`~coverage_controller.bag.info` gives them.
    depth : int
    """
    return compatible_qos(
        best_effort=[str(q.get("reliability", "reliable")).lower() == "best_effort" for q in offered],
        transient_local=[str(q.get("durability", "volatile")).lower() == "transient_local" for q in offered],
        depth=depth)


def replay(path: str | Path, *, rate: float = 1.0, loop: bool = False, topics: Sequence[str] | None = None,
           clock_hz: float | None = None, domain_id: int | None = None, start_offset_s: float = 0.0,
           delay_s: float = 0.0, quiet: bool = True, stop: threading.Event | None = None,
           queue_depth: int = 100) -> dict[str, Any]:
    """Publish a bag's messages with their recorded timing.

    Parameters
    ----------
    path : str or pathlib.Path
        Bag directory, its ``metadata.yaml`` or one ``.mcap`` file.
    rate : float
        Speed factor (2: twice as fast).
    loop : bool
        Start again at the end, until stopped.
    topics : sequence of str, optional
        Only these topics.
    clock_hz : float, optional
        Publish ``/clock`` from the bag time at this rate.
    domain_id : int, optional
        ROS domain (default: ``ROS_DOMAIN_ID``).
    start_offset_s : float
        Skip the first seconds of the bag.
    delay_s : float
        Wait this long after creating the publishers (discovery) before the first message.
    quiet : bool
        No progress line on stderr.
    stop : threading.Event, optional
        Set it to stop (the CLI sets it from SIGINT/SIGTERM).
    queue_depth : int

    Returns
    -------
    dict
        ``published``, ``clock_messages``, ``loops``, ``topics``, ``bag_duration_s``, ``wall_time_s``.

    Raises
    ------
    BagNotFoundError, BagFormatError
        Missing or damaged bag, a topic not in the bag, or a type that is not installed (one line).
    """
    if not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"rate must be a positive number, got {rate!r}")
    summary = info(path)
    offered = {t.name: t for t in summary.topics}
    wanted = list(topics) if topics else [t.name for t in summary.topics]
    if unknown := [t for t in wanted if t not in offered]:
        raise BagFormatError(f"{summary.path}: no topic {', '.join(unknown)} in the bag "
                             f"(it has {', '.join(sorted(offered)) or 'none'})")
    if clock_hz is not None:
        wanted = [t for t in wanted if t != CLOCK_TOPIC]
    classes: dict[str, type] = {}
    for name in wanted:
        try:
            classes[name] = message_class(offered[name].msgtype)
        except LookupError as exc:
            raise BagFormatError(f"{summary.path}: {exc}") from None

    stop = stop or threading.Event()
    handlers: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        def request_stop(signum: int, frame: FrameType | None) -> None:
            stop.set()
        handlers = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    ctx = Context()
    init_kw = {"domain_id": domain_id} if domain_id is not None else {}
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO, **init_kw)
    published = clocks = loops = 0
    wall0 = time.monotonic()
    try:
        node = rclpy.create_node("coverage_replay", context=ctx)
        pubs = {name: node.create_publisher(classes[name], name, ros_qos(offered[name].qos, depth=queue_depth))
                for name in wanted}
        clock_pub = None
        if clock_hz is not None:
            clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, 10)
        if delay_s > 0:
            stop.wait(delay_s)
        start_ns = summary.start_ns + int(round(start_offset_s * 1e9))
        while not stop.is_set():
            loops += 1
            wall_start = time.monotonic()
            next_clock = wall_start
            with BagReader(path) as bag:
                for topic, _msgtype, ts, raw in bag.raw_messages(topics=wanted, start_ns=start_ns):
                    due = wall_start + (ts - start_ns) * 1e-9 / rate
                    while True:
                        now = time.monotonic()
                        if clock_pub is not None and now >= next_clock:
                            bag_now = start_ns + int((now - wall_start) * rate * 1e9)
                            clock_pub.publish(clock_message(min(bag_now, ts) * 1e-9))
                            clocks += 1
                            next_clock += 1.0 / clock_hz
                        if now >= due or stop.is_set():
                            break
                        wake = min(due, next_clock) if clock_pub is not None else due
                        stop.wait(max(min(wake - now, 0.05), 0.0))
                    if stop.is_set():
                        break
                    if clock_pub is not None:
                        clock_pub.publish(clock_message(ts * 1e-9))
                        clocks += 1
                    pubs[topic].publish(bytes(raw))
                    published += 1
                    if not quiet and published % 500 == 0:
                        print(f"\rreplay: {(ts - start_ns) * 1e-9:7.2f} s of bag time, {published} messages",
                              end="", file=sys.stderr, flush=True)
            if not loop:
                break
        # let reliable publishers deliver what is queued before the context goes
        for pub in pubs.values():
            pub.wait_for_all_acked(Duration(seconds=1))
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
        for s, h in handlers.items():
            signal.signal(s, h)
        if not quiet:
            print(file=sys.stderr)
    return {"published": published, "clock_messages": clocks, "loops": loops, "topics": len(wanted),
            "bag_duration_s": summary.duration_ns * 1e-9, "wall_time_s": round(time.monotonic() - wall0, 3)}
