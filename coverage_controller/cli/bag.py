"""``covctl bag info|validate|recover BAG``: what ``ros2 bag info`` shows, integrity, repair of a killed recording."""

from __future__ import annotations

import argparse
import sys

from ..bag import BagError, format_info, info, recover, validate
from .common import PROG, Parser, fail

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bag_command", metavar="ACTION", parser_class=Parser)
    sub.required = True
    for name, text in (("info", "topics, counts, duration, size (like ros2 bag info)"),
                       ("validate", "check every file, record and count; exit 1 when damaged"),
                       ("recover", "repair a bag whose recorder was killed (the original is kept)")):
        q = sub.add_parser(name, help=text)
        q.add_argument("bag", help="bag directory, its metadata.yaml, or an .mcap file")


def run(args: argparse.Namespace) -> int:
    try:
        if args.bag_command == "info":
            summary = info(args.bag)
            print(format_info(summary))
            for line in summary.warnings:
                print(f"{PROG}: warning: {line}", file=sys.stderr)
            if summary.warnings:
                print(f"{PROG}: warning: the counts above are metadata.yaml's, not what the files hold; "
                      f"'{PROG} bag validate {args.bag}' checks every record", file=sys.stderr)
            return 0
        if args.bag_command == "validate":
            report = validate(args.bag)
            print(report.summary())
            return 0 if report.ok else 1
        print(recover(args.bag).summary())
        return 0
    except BagError as exc:
        return fail(exc)
