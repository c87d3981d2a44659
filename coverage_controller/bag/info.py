"""What ``ros2 bag info`` shows, as data (:func:`info`) and as text (:func:`format_info`).

Like ``ros2 bag info`` the data come from ``metadata.yaml`` when the bag has
one; a bag without it (a recording that was killed, or a bare ``.mcap`` file)
is summarised from the files themselves (their summary sections, or a full
tolerant scan when a file has none), and ``BagInfo.source`` says which.
With ``metadata.yaml``, each file is also checked cheaply against it (it
exists, it ends with the MCAP footer, its summary holds the messages the
metadata counts): ``BagInfo.warnings`` says where a file is shorter than the
metadata claims, so the counts shown are not taken for what the file holds.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from . import _meta
from ._scan import has_clean_end
from ._summary import merge_topics, storage_files, summarize_file
from .errors import BagFormatError

__all__ = ["BagInfo", "FileInfo", "TopicInfo", "format_info", "info"]


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """A topic of the bag."""

    name: str
    msgtype: str
    count: int
    serialization_format: str
    qos: list[dict[str, Any]] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class FileInfo:
    """A storage file of the bag (``size`` is None when the file is missing)."""

    path: str
    size: int | None
    start_ns: int
    duration_ns: int
    count: int


@dataclass(frozen=True, slots=True)
class BagInfo:
    """The data ``ros2 bag info`` prints.

    Attributes
    ----------
    path : pathlib.Path
        The bag.
    files : list of FileInfo
        Storage files in order.
    size : int
        Bag size in bytes (sum over the files present).
    storage_identifier, ros_distro : str
        From metadata.yaml (``mcap``, ``jazzy``).
    start_ns, end_ns, duration_ns : int
        Time span (``end_ns = start_ns + duration_ns``).
    message_count : int
        Messages.
    topics : list of TopicInfo
        Topics with type, count and serialisation format.
    custom_data : dict
        rosbag2's ``custom_data``.
    source : {'metadata.yaml', 'scan'}
        Where the numbers come from: ``metadata.yaml``, or the storage files
        themselves (their summary sections, or a full scan of a file that
        has none).
    warnings : tuple of str
        One line per storage file that is shorter than ``metadata.yaml``
        claims (missing, truncated, or with fewer messages); empty when the
        files agree with it, and for a bag summarised from its files.
    """

    path: Path
    files: list[FileInfo]
    size: int
    storage_identifier: str
    ros_distro: str
    start_ns: int
    end_ns: int
    duration_ns: int
    message_count: int
    topics: list[TopicInfo]
    custom_data: dict[str, str]
    source: Literal["metadata.yaml", "scan"]
    warnings: tuple[str, ...] = ()


def _from_metadata(bag: Path, inner: dict[str, Any]) -> BagInfo:
    try:
        start = int(inner["starting_time"]["nanoseconds_since_epoch"])
        duration = int(inner["duration"]["nanoseconds"])
        topics = [
            TopicInfo(
                name=str(e["topic_metadata"]["name"]),
                msgtype=str(e["topic_metadata"]["type"]),
                count=int(e["message_count"]),
                serialization_format=str(e["topic_metadata"].get("serialization_format", "")),
                qos=_meta.qos_to_list(
                    _meta.parse_qos_any(e["topic_metadata"].get("offered_qos_profiles"))
                ),
            )
            for e in inner.get("topics_with_message_count") or []
        ]
        entries = {
            Path(str(e["path"])).name: e for e in inner.get("files") or [] if isinstance(e, dict)
        }
        files = []
        for rel in inner["relative_file_paths"]:
            name = Path(str(rel)).name
            e = entries.get(name, {})
            fpath = bag / name
            files.append(
                FileInfo(
                    path=name,
                    size=fpath.stat().st_size if fpath.is_file() else None,
                    start_ns=int((e.get("starting_time") or {}).get("nanoseconds_since_epoch", 0)),
                    duration_ns=int((e.get("duration") or {}).get("nanoseconds", 0)),
                    count=int(e.get("message_count", 0)),
                )
            )
        count = int(inner["message_count"])
    except (KeyError, TypeError, ValueError) as err:
        msg = (
            f"{bag / _meta.METADATA_FILE}: malformed rosbag2 metadata ({type(err).__name__}: {err})"
        )
        raise BagFormatError(msg) from err
    custom = inner.get("custom_data") or {}
    return BagInfo(
        path=bag,
        files=files,
        size=sum(f.size or 0 for f in files),
        storage_identifier=str(inner.get("storage_identifier", "")),
        ros_distro=str(inner.get("ros_distro", "")),
        start_ns=start,
        end_ns=start + duration,
        duration_ns=duration,
        message_count=count,
        topics=topics,
        custom_data={str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {},
        source="metadata.yaml",
        warnings=tuple(_shorter_than_metadata(bag, files)),
    )


def _shorter_than_metadata(bag: Path, files: list[FileInfo]) -> list[str]:
    """Files that hold less than ``metadata.yaml`` claims: missing, without the MCAP footer, or fewer
    messages in their summary.  Cheap: the file's tail and summary section, never a scan of its records."""
    out = []
    for f in files:
        path = bag / f.path
        if f.size is None:
            out.append(f"{f.path}: missing, but metadata.yaml lists it with {f.count} messages")
        elif not has_clean_end(path):
            out.append(f"{f.path}: shorter than metadata.yaml claims (it ends without the MCAP footer: "
                       f"truncated, or still being written); metadata.yaml counts {f.count} messages in it")
        else:
            try:
                held = summarize_file(path).stats.count
            except BagFormatError as exc:
                out.append(f"{f.path}: its summary section does not parse ({exc})")
                continue
            if held < f.count:
                out.append(f"{f.path}: holds {held} messages, but metadata.yaml counts {f.count}")
    return out


def _from_files(bag: Path, paths: list[Path]) -> BagInfo:
    summaries = [summarize_file(p) for p in paths]
    files = [
        FileInfo(
            path=s.path.name,
            size=s.size,
            start_ns=s.stats.start_ns or 0,
            duration_ns=(s.stats.end_ns - s.stats.start_ns) if s.stats.start_ns is not None else 0,
            count=s.stats.count,
        )
        for s in summaries
    ]
    starts = [s.stats.start_ns for s in summaries if s.stats.start_ns is not None]
    ends = [s.stats.end_ns for s in summaries if s.stats.end_ns is not None]
    start = min(starts) if starts else 0
    end = max(ends) if ends else 0
    custom: dict[str, str] = {}
    for s in summaries:
        custom.update(s.metadata.get(_meta.CUSTOM_DATA_RECORD, {}))
    return BagInfo(
        path=bag,
        files=files,
        size=sum(s.size for s in summaries),
        storage_identifier=_meta.STORAGE_ID,
        ros_distro="",
        start_ns=start,
        end_ns=end,
        duration_ns=end - start,
        message_count=sum(s.stats.count for s in summaries),
        topics=[
            TopicInfo(t.name, t.msgtype, t.count, t.serialization_format, _meta.qos_to_list(t.qos))
            for t in merge_topics(summaries)
        ],
        custom_data=custom,
        source="scan",
    )


def info(path: str | os.PathLike[str]) -> BagInfo:
    """Return the data ``ros2 bag info`` shows for a bag.

    Parameters
    ----------
    path : str or pathlib.Path
        Bag directory, its ``metadata.yaml``, or one ``.mcap`` file.

    Returns
    -------
    BagInfo
        From ``metadata.yaml`` if present, else from the storage files.

    Raises
    ------
    BagNotFoundError
        Nothing exists at ``path``.
    BagFormatError
        Not a bag: no metadata.yaml and no ``.mcap`` file, or unparsable.
    """
    p = _meta.locate(path)
    if p.is_file():
        return _from_files(p, [p])
    if (p / _meta.METADATA_FILE).is_file():
        return _from_metadata(p, _meta.read_metadata_yaml(p))
    files = storage_files(p)
    if not files:
        msg = f"{p}: not a bag (no metadata.yaml and no .mcap file)"
        raise BagFormatError(msg)
    return _from_files(p, files)


def _format_size(size: int) -> str:
    value = float(size)
    units = ["B", "KiB", "MiB", "GiB", "TiB"]
    index = 0
    while value >= 1024 and index < len(units) - 1:
        value /= 1024
        index += 1
    return f"{value:.0f} {units[index]}" if index == 0 else f"{value:.1f} {units[index]}"


def _format_time(ns: int) -> str:
    sec, nsec = divmod(ns, 1_000_000_000)
    local = time.localtime(sec)
    date = f"{time.strftime('%b', local)} {local.tm_mday:2d} {local.tm_year}"
    return f"{date} {time.strftime('%H:%M:%S', local)}.{nsec:09d} ({sec}.{nsec:09d})"


def format_info(bag: BagInfo) -> str:
    """Render :class:`BagInfo` as ``ros2 bag info`` (Jazzy) prints it.

    Returns
    -------
    str
        Multi-line text, starting with an empty line as ``ros2 bag info`` does.
    """
    pad = " " * 19
    lines = [""]
    names = [f.path for f in bag.files] or [""]
    lines.append(f"{'Files:':<19}{names[0]}")
    lines.extend(pad + n for n in names[1:])
    lines.append(f"{'Bag size:':<19}{_format_size(bag.size)}")
    lines.append(f"{'Storage id:':<19}{bag.storage_identifier}")
    lines.append(f"{'ROS Distro:':<19}{bag.ros_distro}")
    sec, nsec = divmod(bag.duration_ns, 1_000_000_000)
    lines.append(f"{'Duration:':<19}{sec}.{nsec:09d}s")
    lines.append(f"{'Start:':<19}{_format_time(bag.start_ns)}")
    lines.append(f"{'End:':<19}{_format_time(bag.end_ns)}")
    lines.append(f"{'Messages:':<19}{bag.message_count}")
    topic_lines = [
        f"Topic: {t.name} | Type: {t.msgtype} | Count: {t.count} | "
        f"Serialization Format: {t.serialization_format}"
        for t in bag.topics
    ] or [""]
    lines.append(f"{'Topic information:':<19}{topic_lines[0]}")
    lines.extend(pad + t for t in topic_lines[1:])
    lines.append(f"{'Service:':<19}0")
    lines.append("Service information: ")
    return "\n".join(lines) + "\n"
