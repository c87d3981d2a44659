"""``covctl replay BAG``: publish a bag's messages again with their recorded timing (like ``ros2 bag play``)."""

from __future__ import annotations

import argparse
import json

from ..bag import BagError
from ..tools.replay import replay
from .common import fail, nonneg_float, nonneg_int, positive_float

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="bag directory, its metadata.yaml, or an .mcap file")
    p.add_argument("--rate", type=positive_float, default=1.0, metavar="R", help="speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end (until Ctrl-C)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics (default: all)")
    p.add_argument("--clock", type=positive_float, nargs="?", const=40.0, metavar="HZ",
                   help="publish /clock from the bag time (default 40 Hz when given without a rate)")
    p.add_argument("--start-offset", type=nonneg_float, default=0.0, metavar="S",
                   help="skip the first S seconds of the bag")
    p.add_argument("--delay", type=nonneg_float, default=0.0, metavar="S",
                   help="wait S seconds after creating the publishers (discovery) before playing")
    p.add_argument("--domain-id", type=nonneg_int, metavar="ID", help="ROS domain id (default: ROS_DOMAIN_ID)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def run(args: argparse.Namespace) -> int:
    try:
        stats = replay(args.bag, rate=args.rate, loop=args.loop, topics=args.topics, clock_hz=args.clock,
                       domain_id=args.domain_id, start_offset_s=args.start_offset, delay_s=args.delay,
                       quiet=args.quiet)
    except BagError as exc:
        return fail(exc)
    print(json.dumps(stats))
    return 0
