"""Per-file summaries of MCAP storage files (private; used by recover, validate, info)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from mcap.exceptions import McapError
from mcap.reader import make_reader

from ..interface.types import type_hash, typestore
from . import _meta
from ._scan import (
    Attachment,
    Channel,
    ChunkIndex,
    Footer,
    Message,
    Metadata,
    Scanner,
    ScanState,
    Schema,
    Statistics,
    has_clean_end,
)
from .errors import BagFormatError, UnknownTypeError

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping

    from rosbags.typesys.store import Typestore


@dataclass(slots=True)
class FileSummary:
    """What one storage file holds.

    Attributes
    ----------
    path : pathlib.Path
        The file.
    size : int
        Bytes.
    stats : FileStats
        Messages, time span, per-topic counts.
    topics : list of TopicStats
        The file's channels as topics (``count`` = messages in this file).
    metadata : dict
        All MCAP Metadata records, rosbag2's included.
    from_index : bool
        True when read from the summary section, False after a full scan.
    """

    path: Path
    size: int
    stats: _meta.FileStats
    topics: list[_meta.TopicStats]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    from_index: bool = True


@dataclass(slots=True)
class FullScan:
    """Everything a full scan of one file found (for validation)."""

    state: ScanState
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    message_count: int = 0
    orphan_messages: int = 0
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: int = 0
    statistics: Statistics | None = None
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    summary_channels: dict[int, Channel] = field(default_factory=dict)
    footer: Footer | None = None


def channel_topic(
    channel: Channel | object,
    schema_name: str,
    *,
    count: int = 0,
    store: Typestore | None = None,
) -> _meta.TopicStats:
    """Turn an MCAP channel (ours or mcap's record) into a TopicStats."""
    meta: Mapping[str, str] = getattr(channel, "metadata", {}) or {}
    digest = meta.get("topic_type_hash", "")
    if not digest and schema_name:
        try:
            digest = type_hash(schema_name, store=store if store is not None else typestore())
        except UnknownTypeError:
            digest = ""
    return _meta.TopicStats(
        name=channel.topic,
        msgtype=schema_name,
        serialization_format=channel.message_encoding,
        qos=_meta.parse_qos_any(meta.get("offered_qos_profiles")),
        type_hash=digest,
        count=count,
    )


def full_scan(path: Path) -> FullScan:
    """Scan every record of ``path`` (tolerant; see :class:`._scan.Scanner`)."""
    scanner = Scanner(path)
    out = FullScan(state=scanner.state)
    for in_summary, rec in scanner.records():
        if isinstance(rec, Footer):
            out.footer = rec
            continue
        if in_summary:
            if isinstance(rec, Statistics):
                out.statistics = rec
            elif isinstance(rec, ChunkIndex):
                out.chunk_indexes.append(rec)
            elif isinstance(rec, Channel):
                out.summary_channels[rec.id] = rec
            elif isinstance(rec, Schema):
                out.schemas.setdefault(rec.id, rec)
            continue
        if isinstance(rec, Message):
            if rec.channel_id not in out.channels:
                out.orphan_messages += 1
                continue
            out.message_count += 1
            out.counts[rec.channel_id] = out.counts.get(rec.channel_id, 0) + 1
            t = rec.log_time
            if out.start_ns is None or t < out.start_ns:
                out.start_ns = t
            if out.end_ns is None or t > out.end_ns:
                out.end_ns = t
        elif isinstance(rec, Channel):
            out.channels[rec.id] = rec
        elif isinstance(rec, Schema):
            out.schemas[rec.id] = rec
        elif isinstance(rec, Metadata):
            out.metadata.setdefault(rec.name, rec.metadata)
        elif isinstance(rec, Attachment):
            out.attachments += 1
    return out


def _from_scan(path: Path, scan: FullScan, store: Typestore | None) -> FileSummary:
    stats = _meta.FileStats(
        path=path.name, start_ns=scan.start_ns, end_ns=scan.end_ns, count=scan.message_count
    )
    topics = []
    for cid, ch in scan.channels.items():
        schema = scan.schemas.get(ch.schema_id)
        count = scan.counts.get(cid, 0)
        topics.append(channel_topic(ch, schema.name if schema else "", count=count, store=store))
        stats.topic_counts[ch.topic] = stats.topic_counts.get(ch.topic, 0) + count
    return FileSummary(
        path=path,
        size=scan.state.size,
        stats=stats,
        topics=topics,
        metadata=dict(scan.metadata),
        from_index=False,
    )


def summarize_file(path: Path, *, store: Typestore | None = None) -> FileSummary:
    """Summarise one file from its summary section, or by a full scan if it has none.

    Raises
    ------
    BagFormatError
        The file's summary section exists but does not parse.
    """
    path = Path(path)
    if not has_clean_end(path):
        return _from_scan(path, full_scan(path), store)
    try:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except (McapError, OSError, ValueError, KeyError, EOFError) as err:
        msg = f"{path}: summary section does not parse: {' '.join(str(err).split())}"
        raise BagFormatError(msg) from err
    if summary is None or summary.statistics is None:
        return _from_scan(path, full_scan(path), store)
    st = summary.statistics
    count = st.message_count
    stats = _meta.FileStats(
        path=path.name,
        start_ns=st.message_start_time if count else None,
        end_ns=st.message_end_time if count else None,
        count=count,
    )
    topics = []
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        n = st.channel_message_counts.get(cid, 0)
        topics.append(channel_topic(ch, schema.name if schema else "", count=n, store=store))
        stats.topic_counts[ch.topic] = stats.topic_counts.get(ch.topic, 0) + n
    return FileSummary(
        path=path, size=path.stat().st_size, stats=stats, topics=topics, metadata=metadata
    )


def merge_topics(summaries: Iterable[FileSummary]) -> list[_meta.TopicStats]:
    """Merge per-file topics into bag topics (first appearance order, summed counts)."""
    merged: dict[str, _meta.TopicStats] = {}
    for s in summaries:
        for t in s.topics:
            have = merged.get(t.name)
            if have is None:
                merged[t.name] = _meta.TopicStats(
                    t.name, t.msgtype, t.serialization_format, list(t.qos), t.type_hash, t.count
                )
            else:
                have.count += t.count
    return list(merged.values())


def storage_files(bag_dir: Path) -> list[Path]:
    """The ``*.mcap`` files of a bag directory in split order."""
    return sorted(Path(bag_dir).glob("*.mcap"), key=lambda p: _meta.split_index(p.name))
