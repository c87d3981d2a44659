"""rosbag2 ``metadata.yaml`` (version 9) and QoS serialisation (private).

The layout is the one Jazzy's rosbag2 writes and reads (``rosbag2_storage``'s
``BagMetadata`` encoder, metadata version 9), checked field by field against
what ``rosbags.rosbag2.Writer(version=9, storage_plugin=MCAP)`` writes:

``version``, ``storage_identifier`` (``mcap``), ``duration.nanoseconds``,
``starting_time.nanoseconds_since_epoch``, ``message_count``,
``topics_with_message_count`` (``topic_metadata``: ``name``, ``type``,
``serialization_format``, ``offered_qos_profiles`` as a YAML *list* of
profiles with string enums, ``type_description_hash``; and
``message_count``), ``compression_format`` and ``compression_mode`` (empty:
MCAP chunk compression is internal to the storage plugin, as rosbag2 records
it), ``relative_file_paths``, ``files`` (``path``, ``starting_time``,
``duration``, ``message_count``), ``custom_data`` and ``ros_distro``.

Two deliberate differences from rosbags: ``custom_data`` is always a mapping
(rosbags writes ``null`` when empty, which rosbag2's yaml-cpp decoder cannot
convert to a map), and ``ros_distro`` is ``jazzy`` rather than ``rosbags``.

In the MCAP channel records, ``offered_qos_profiles`` is the same list dumped
to a YAML string, and ``topic_type_hash`` carries the RIHS01 hash, as
rosbag2_storage_mcap writes them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from rosbags.interfaces import Qos
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

from .errors import BagFormatError, BagNotFoundError

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
STORAGE_ID = "mcap"
ROSBAG2_RECORD = "rosbag2"  # name of the MCAP Metadata record rosbag2 writes on close
CUSTOM_DATA_RECORD = "rosbag2_custom_data"  # ours: custom_data, written at open
DEFAULT_DISTRO = "jazzy"


@dataclass(slots=True)
class TopicStats:
    """One topic of a bag, as metadata.yaml lists it."""

    name: str
    msgtype: str
    serialization_format: str
    qos: list[Qos]
    type_hash: str
    count: int = 0


@dataclass(slots=True)
class FileStats:
    """One storage file of a bag, as metadata.yaml lists it."""

    path: str
    start_ns: int | None = None
    end_ns: int | None = None
    count: int = 0
    topic_counts: dict[str, int] = field(default_factory=dict)

    def add(self, timestamp_ns: int) -> None:
        """Account for one message at ``timestamp_ns``."""
        if self.start_ns is None or timestamp_ns < self.start_ns:
            self.start_ns = timestamp_ns
        if self.end_ns is None or timestamp_ns > self.end_ns:
            self.end_ns = timestamp_ns
        self.count += 1


def qos_to_list(qos: Sequence[Qos]) -> list[dict[str, Any]]:
    """Return QoS profiles as metadata.yaml v9 writes them (list of dicts)."""
    return [dict(x) for x in dump_qos_v9(list(qos))]


def qos_to_string(qos: Sequence[Qos]) -> str:
    """Return QoS profiles as the YAML string of the MCAP channel metadata."""
    if not qos:
        return "[]"
    return yaml.safe_dump(qos_to_list(qos), default_flow_style=False, sort_keys=False).strip()


def parse_qos_any(value: str | list[Any] | None) -> list[Qos]:
    """Parse QoS profiles from a v8/v9 YAML string or a v9 list.

    Raises
    ------
    BagFormatError
        The value is not a QoS profile list.
    """
    if not value:
        return []
    try:
        return parse_qos(value)
    except (ReaderError, KeyError, TypeError, AttributeError) as err:
        msg = f"invalid offered_qos_profiles: {err}"
        raise BagFormatError(msg) from err


def bag_metadata(
    *,
    files: Sequence[FileStats],
    topics: Sequence[TopicStats],
    custom_data: Mapping[str, str] | None = None,
    ros_distro: str = DEFAULT_DISTRO,
) -> dict[str, Any]:
    """Build the ``rosbag2_bagfile_information`` mapping.

    Parameters
    ----------
    files : sequence of FileStats
        The storage files in order.
    topics : sequence of TopicStats
        Every topic with its total message count.
    custom_data : mapping of str to str, optional
        rosbag2's ``custom_data``.
    ros_distro : str
        rosbag2's ``ros_distro``.

    Returns
    -------
    dict
        The inner mapping (what goes under ``rosbag2_bagfile_information``).
    """
    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    start = min(starts) if starts else 0
    duration = max(ends) - start if ends else 0
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.count for f in files),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": qos_to_list(t.qos),
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.count,
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.start_ns or 0},
                "duration": {
                    "nanoseconds": (f.end_ns - f.start_ns) if f.start_ns is not None else 0
                },
                "message_count": f.count,
            }
            for f in files
        ],
        "custom_data": {str(k): str(v) for k, v in (custom_data or {}).items()},
        "ros_distro": ros_distro,
    }


def dump_inner(inner: Mapping[str, Any]) -> str:
    """YAML text of the inner mapping (the ``serialized_metadata`` of the MCAP record)."""
    return yaml.safe_dump(dict(inner), default_flow_style=False, sort_keys=False)


def write_metadata_yaml(bag_dir: Path, inner: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, fsync, rename).

    Returns
    -------
    pathlib.Path
        The path written.
    """
    path = Path(bag_dir) / METADATA_FILE
    tmp = path.with_name(METADATA_FILE + ".tmp")
    text = yaml.safe_dump(
        {"rosbag2_bagfile_information": dict(inner)}, default_flow_style=False, sort_keys=False
    )
    with tmp.open("w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)
    return path


def read_metadata_yaml(bag_dir: Path) -> dict[str, Any]:
    """Read and minimally check ``metadata.yaml``.

    Returns
    -------
    dict
        The inner ``rosbag2_bagfile_information`` mapping.

    Raises
    ------
    BagFormatError
        The file is unreadable, not YAML or lacks the rosbag2 layout.
    FileNotFoundError
        There is no metadata.yaml.
    """
    path = Path(bag_dir) / METADATA_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        msg = f"{path}: not a text file"
        raise BagFormatError(msg) from err
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        msg = f"{path}: not valid YAML ({first})"
        raise BagFormatError(msg) from err
    if not isinstance(data, dict) or not isinstance(data.get("rosbag2_bagfile_information"), dict):
        msg = f"{path}: no rosbag2_bagfile_information mapping"
        raise BagFormatError(msg)
    inner = data["rosbag2_bagfile_information"]
    for key in ("version", "storage_identifier", "relative_file_paths", "message_count"):
        if key not in inner:
            msg = f"{path}: rosbag2_bagfile_information has no {key!r}"
            raise BagFormatError(msg)
    return inner


def locate(path: str | os.PathLike[str]) -> Path:
    """The bag a user named: a directory or one storage file (its ``metadata.yaml`` names its directory).

    Raises
    ------
    BagNotFoundError
        Nothing exists at ``path``.
    """
    p = Path(path)
    if not p.exists():
        msg = f"bag not found: {p}"
        raise BagNotFoundError(msg)
    return p.parent if p.is_file() and p.name == METADATA_FILE else p


def split_index(name: str) -> tuple[int, str]:
    """Sort key of ``<name>_<i>.mcap`` files: by ``i``, then by name."""
    stem = Path(name).stem
    head, _, tail = stem.rpartition("_")
    return (int(tail), name) if head and tail.isdigit() else (2**31, name)
