"""Recorder throughput benchmark (prints one JSON line per configuration).

Run from the repository root::

    .venv/bin/python benchmarks/bench_recorder.py [--duration 3] [--topics 10]
    .venv/bin/python -m benchmarks.bench_recorder

The default configuration (64 KiB chunks, 0.25 s flush policy, no
compression) is the recorder's; zstd and lz4 chunk compression follow for
comparison unless ``--default-only`` is given.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coverage_controller.tools.bag_bench import bench_write_raw


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print JSON lines; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3.0, help="seconds per configuration")
    parser.add_argument("--topics", type=int, default=10, help="odometry topics, round-robin")
    parser.add_argument("--default-only", action="store_true", help="skip the compressed runs")
    args = parser.parse_args(argv)
    configs: list[str | None] = [None] if args.default_only else [None, "zstd", "lz4"]
    ok = True
    for compression in configs:
        result = bench_write_raw(
            duration_s=args.duration, topics=args.topics, compression=compression
        )
        ok = ok and result["valid"]
        print(json.dumps(result), flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
