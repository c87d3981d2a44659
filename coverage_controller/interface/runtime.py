"""How every node of the project meets rclpy: its main loop and the QoS event callbacks of per-agent streams.

:func:`spin_node` is the ``main()`` of every node (Jazzy's init/spin/shutdown
pattern, SIGINT and SIGTERM handled alike, a last word while the context is
still valid, one-line errors); :func:`stream_events` keeps rclpy's default QoS
event handlers on the first agent's streams only; :func:`guard_clock` keeps a
``/clock`` message that rclpy's time source cannot take (a negative time)
from killing a node that runs on simulated time.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental.events_executor import EventsExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.time_source import TimeSource
from rclpy.utilities import try_shutdown

from ..core.errors import ConfigError, CoverageError
from .params import EXECUTOR_PARAMETER, EXECUTORS

__all__ = ["clock_problem", "guard_clock", "spin_node", "stream_events"]


def clock_problem(msg: Any) -> str | None:
    """Why rclpy's time source cannot take a ``rosgraph_msgs/Clock`` message, or None.

    ``TimeSource.clock_callback`` builds ``rclpy.time.Time.from_msg(msg.clock)``,
    which raises ``ValueError: Seconds value must not be negative`` for a
    negative ``sec``, from inside the executor's spin: the node exits.
    """
    sec, nanosec = int(msg.clock.sec), int(msg.clock.nanosec)
    if sec < 0:
        return f"/clock at a negative time ({sec + nanosec * 1e-9:.3f} s)"
    return None


def guard_clock(node: Any, on_refused: Callable[[str], None] | None = None) -> None:
    """Put a check in front of the node's time source: a ``/clock`` it cannot take is refused, not fatal.

    Under ``use_sim_time`` rclpy's :class:`~rclpy.time_source.TimeSource`
    subscribes ``/clock`` with its ``clock_callback``; a message
    :func:`clock_problem` names (a negative time) is dropped here and
    ``on_refused(reason)`` is called (default: a throttled warning), every
    other message goes to the time source unchanged.  Idempotent, and
    applied again whenever parameters change (``use_sim_time`` set at run
    time creates the subscription then).  No rclpy code is changed: the
    subscription's ``callback`` is rclpy's public, settable attribute.
    """
    report = on_refused if on_refused is not None else (
        lambda why: node.get_logger().warn(f"refused {why}: the node's clock keeps its time",
                                           throttle_duration_sec=5.0))

    def wrap(_params: Any = None) -> None:
        for sub in node.subscriptions:
            cb = sub.callback
            if not isinstance(getattr(cb, "__self__", None), TimeSource):
                continue                       # not the time source's /clock subscription (or guarded already)

            def checked(msg: Any, take: Callable[[Any], None] = cb) -> None:
                why = clock_problem(msg)
                if why is None:
                    take(msg)
                else:
                    report(why)
            sub.callback = checked

    wrap()
    if not getattr(node, "_coverage_clock_guarded", False):
        node._coverage_clock_guarded = True
        node.add_post_set_parameters_callback(wrap)


def stream_events(index: int, *, publisher: bool) -> Any:
    """QoS event callbacks for agent ``index``'s topic: rclpy's defaults for the first agent only.

    rclpy gives every publisher and subscription default event handlers (an
    "incompatible QoS" and an "incompatible type" warning), and its
    executor re-enters every one of them, in Python, each time it waits: with
    200 agents (600 per-agent endpoints in the controller) building the wait
    set took more time than the callbacks it dispatched (23 % of the
    controller's and 38 % of the simulator's time, py-spy, lockstep).  Every
    agent's streams have the same QoS and type, so a mismatch shows on the
    first agent's topics, which keep the warnings.
    """
    cls = PublisherEventCallbacks if publisher else SubscriptionEventCallbacks
    return cls() if index == 0 else cls(use_default_callbacks=False)


def _make_executor(node: Any) -> Any:
    """The executor named by the node's ``executor`` parameter (its class's ``DEFAULT_EXECUTOR``, else
    ``events``, when it declares none)."""
    kind = (node.get_parameter(EXECUTOR_PARAMETER.name).value if node.has_parameter(EXECUTOR_PARAMETER.name)
            else getattr(node, "DEFAULT_EXECUTOR", EXECUTOR_PARAMETER.default))
    if kind == "single":
        return SingleThreadedExecutor()
    if kind == "events":
        return EventsExecutor()
    raise ConfigError(EXECUTOR_PARAMETER.name, f"must be one of {', '.join(EXECUTORS)}, got {kind!r}")


def spin_node(make_node: Callable[[], Any], *, prog: str, args: Sequence[str] | None = None) -> int:
    """Initialise rclpy, build a node, spin it until SIGINT/SIGTERM, shut down; return an exit status.

    Jazzy's pattern (``rclpy.init``; spin; ``except (KeyboardInterrupt,
    ExternalShutdownException)``; ``destroy_node``; ``try_shutdown``) with
    two changes.  rclpy's own signal handlers are not installed: they would
    shut the context down at once, and the node could then no longer publish
    its last word (the controller's zero commands).  And SIGINT/SIGTERM do not
    raise KeyboardInterrupt: raised inside a message conversion running in C,
    it surfaces as a RuntimeError from ``take_message``.  The handler only
    sets a flag and wakes the executor (a guard condition, or the events
    executor's ``wake``); the spin loop sees the flag, the node's
    ``on_shutdown(executor)`` (if any: the controller's zero commands, the
    recorder's drain and close) runs while the context is still valid, then
    the node is destroyed and the context shut down.  The executor is the node's ``executor`` parameter
    (:data:`~.params.EXECUTOR_PARAMETER`).  A command line rcl cannot parse
    (``--ros-args -p`` without a rule) fails in ``rclpy.init``: one line and
    exit 2 as well.

    Parameters
    ----------
    make_node : callable
        Builds the node (after ``rclpy.init``).
    prog : str
        Name used in one-line error messages.
    args : sequence of str, optional
        Command line (``--ros-args ...``); default ``sys.argv``.

    Returns
    -------
    int
        0 after a clean stop, 2 when the node could not be configured.
    """
    try:
        rclpy.init(args=list(args) if args is not None else None, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as exc:
        print(f"{prog}: error: bad ROS arguments: {str(exc).splitlines()[0].split(', at ')[0]}", file=sys.stderr)
        return 2
    stop = threading.Event()
    wake: list[Any] = []

    def request_stop(signum: int, frame: FrameType | None) -> None:
        stop.set()
        for trigger in wake:
            trigger()

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            node = make_node()
            executor = _make_executor(node)
        except (CoverageError, ParameterException, ValueError, OSError) as exc:
            print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
            return 2
        guard_clock(node)                       # a node that guarded its clock itself keeps its handler
        executor.add_node(node)
        if isinstance(executor, SingleThreadedExecutor):
            wake.append(node.create_guard_condition(lambda: None).trigger)
        else:
            wake.append(executor.wake)          # the events executor supports no guard conditions
        try:
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.25)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            hook = getattr(node, "on_shutdown", None)
            if hook is not None and node.context.ok():
                hook(executor)
            executor.shutdown()
            node.destroy_node()
        return 0
    finally:
        try_shutdown()
        for s, h in previous.items():
            signal.signal(s, h)
