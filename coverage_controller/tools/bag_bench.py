"""Recorder throughput benchmark: sustained ``write_raw`` rate for odometry messages.

:func:`bench_write_raw` is what ``benchmarks/bench_recorder.py`` (and a later
``covctl bench``) runs: real ``nav_msgs/msg/Odometry`` CDR bytes (716 bytes,
serialised once by the typestore) are written round-robin to ``topics``
odometry topics through :meth:`BagWriter.write_raw` with the default 64 KiB
chunks and flush policy, for ``duration_s`` of wall time; then the bag is
closed and validated (not timed).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..bag import validate
from ..bag.writer import DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_INTERVAL_S, BagWriter
from ..interface.types import typestore

__all__ = ["bench_write_raw", "odometry_cdr"]


def odometry_cdr() -> bytes:
    """Return one realistic ``nav_msgs/msg/Odometry`` message as CDR bytes."""
    t = typestore().types
    vec = t["geometry_msgs/msg/Vector3"]
    msg = t["nav_msgs/msg/Odometry"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=12, nanosec=345_000_000), frame_id="world"
        ),
        child_frame_id="agent_0/base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=1.5, y=-2.25, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.38, w=0.92),
            ),
            covariance=np.linspace(0.0, 1.0, 36),
        ),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=vec(x=0.4, y=0.1, z=0.0), angular=vec(x=0.0, y=0.0, z=0.2)
            ),
            covariance=np.zeros(36),
        ),
    )
    return bytes(typestore().serialize_cdr(msg, "nav_msgs/msg/Odometry"))


def bench_write_raw(
    *,
    duration_s: float = 3.0,
    topics: int = 10,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    flush_interval_s: float | None = DEFAULT_FLUSH_INTERVAL_S,
    compression: Literal["zstd", "lz4"] | None = None,
    out_dir: Path | None = None,
) -> dict[str, Any]:
    """Measure sustained ``write_raw`` throughput.

    Parameters
    ----------
    duration_s : float
        Wall time to keep writing.
    topics : int
        Number of odometry topics (``/agent_<i>/odom``), written round-robin.
    chunk_size, flush_interval_s, compression
        Passed to :class:`BagWriter` (defaults: the writer's).
    out_dir : pathlib.Path, optional
        Where to put the bag; default a temporary directory removed after.

    Returns
    -------
    dict
        ``benchmark``, ``messages``, ``seconds``, ``msgs_per_s``,
        ``mib_per_s`` (payload), ``payload_bytes``, ``file_bytes``,
        ``close_s``, ``valid`` and the settings used.
    """
    payload = odometry_cdr()
    names = [f"/agent_{i}/odom" for i in range(topics)]
    with tempfile.TemporaryDirectory(prefix="bench_bag_") as tmp:
        bag_dir = (Path(out_dir) if out_dir is not None else Path(tmp)) / "bench"
        writer = BagWriter(
            bag_dir,
            chunk_size=chunk_size,
            flush_interval_s=flush_interval_s,
            compression=compression,
        )
        writer.open()
        for name in names:
            writer.add_topic(name, "nav_msgs/msg/Odometry")
        write = writer.write_raw
        count = 0
        stamp = time.time_ns()
        t0 = time.perf_counter()
        deadline = t0 + duration_s
        batch = 1000
        while True:
            for i in range(batch):
                write(names[i % topics], stamp + count + i, payload)
            count += batch
            now = time.perf_counter()
            if now >= deadline:
                break
        elapsed = now - t0
        c0 = time.perf_counter()
        writer.close()
        close_s = time.perf_counter() - c0
        file_bytes = sum(p.stat().st_size for p in writer.files)
        report = validate(bag_dir)
    return {
        "benchmark": "bag.write_raw",
        "msgtype": "nav_msgs/msg/Odometry",
        "payload_bytes": len(payload),
        "topics": topics,
        "chunk_size": chunk_size,
        "flush_interval_s": flush_interval_s,
        "compression": compression or "none",
        "messages": count,
        "seconds": round(elapsed, 4),
        "msgs_per_s": round(count / elapsed, 1),
        "mib_per_s": round(count * len(payload) / elapsed / 2**20, 2),
        "file_bytes": file_bytes,
        "close_s": round(close_s, 4),
        "valid": report.ok,
    }
