"""Check that a bag is complete and self-consistent.

:func:`validate` scans every record of every storage file (it does not trust
the indexes) and compares three accounts of the bag: the full scan, each
file's MCAP Statistics record, and ``metadata.yaml``.  It returns a report
whose ``problems`` list is empty for a valid bag; each problem is one line
naming the file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import _meta
from ._summary import FullScan, full_scan, storage_files
from .errors import BagFormatError

__all__ = ["FileCheck", "ValidationReport", "validate"]


@dataclass(slots=True)
class FileCheck:
    """The checks of one storage file.

    Attributes
    ----------
    path : pathlib.Path
        The file.
    size : int
        Bytes.
    messages_scanned : int
        Messages a full scan found.
    messages_in_statistics : int or None
        Messages the Statistics record claims (None: no Statistics record).
    problems : list of str
        What is wrong with this file (empty: valid).
    """

    path: Path
    size: int = 0
    messages_scanned: int = 0
    messages_in_statistics: int | None = None
    problems: list[str] = field(default_factory=list)


@dataclass(slots=True)
class ValidationReport:
    """Result of :func:`validate`.

    Attributes
    ----------
    path : pathlib.Path
        The bag (directory or single file).
    files : list of FileCheck
        Per storage file.
    problems : list of str
        Every problem found, bag-level ones and the files' (empty: valid).
    """

    path: Path
    files: list[FileCheck]
    problems: list[str]

    @property
    def ok(self) -> bool:
        """True when no problem was found."""
        return not self.problems

    def summary(self) -> str:
        """``'valid: ...'`` or one line per problem."""
        if self.ok:
            n = sum(f.messages_scanned for f in self.files)
            return f"valid: {self.path} ({len(self.files)} file(s), {n} messages)"
        return "\n".join([f"invalid: {self.path}", *(f"  - {p}" for p in self.problems)])


def check_file(path: Path) -> tuple[FileCheck, FullScan]:
    """Run the per-file checks on one ``.mcap`` file (full scan)."""
    check = FileCheck(path=path)
    scan = full_scan(path)
    state = scan.state
    check.size = state.size
    check.messages_scanned = scan.message_count
    name = path.name
    add = check.problems.append
    if not state.header_ok:
        add(f"{name}: {state.stop_reason or 'not an MCAP file'}")
        return check, scan
    if state.profile != "ros2":
        add(f"{name}: MCAP profile is {state.profile!r}, not 'ros2'")
    if not state.clean_end:
        add(f"{name}: {state.stop_reason} (no closing MCAP magic)")
    for bad in state.bad_chunks:
        add(f"{name}: {bad}")
    if scan.orphan_messages:
        add(f"{name}: {scan.orphan_messages} message(s) on channels never defined")
    if state.clean_end and not state.data_end:
        add(f"{name}: no DataEnd record before the footer")
    for cid, ch in scan.channels.items():
        schema = scan.schemas.get(ch.schema_id)
        if schema is None:
            add(f"{name}: channel {cid} ({ch.topic}) refers to missing schema {ch.schema_id}")
        elif schema.encoding != "ros2msg" or not schema.data:
            add(f"{name}: schema {schema.name} is not an embedded ros2msg definition")
        if ch.message_encoding != "cdr":
            add(f"{name}: channel {ch.topic} encoding is {ch.message_encoding!r}, not 'cdr'")
        if "offered_qos_profiles" not in ch.metadata:
            add(f"{name}: channel {ch.topic} has no offered_qos_profiles")
    if not state.clean_end:
        return check, scan
    if scan.footer is None or scan.footer.summary_start == 0:
        add(f"{name}: no summary section")
        return check, scan
    st = scan.statistics
    if st is None:
        add(f"{name}: summary has no Statistics record")
        return check, scan
    check.messages_in_statistics = st.message_count
    if st.message_count != scan.message_count:
        add(
            f"{name}: Statistics says {st.message_count} messages, "
            f"full scan finds {scan.message_count}"
        )
    for cid in sorted(set(st.channel_message_counts) | set(scan.counts)):
        claimed = st.channel_message_counts.get(cid, 0)
        found = scan.counts.get(cid, 0)
        if claimed != found:
            topic = scan.channels[cid].topic if cid in scan.channels else f"channel {cid}"
            add(f"{name}: {topic}: Statistics says {claimed} messages, full scan finds {found}")
    if scan.message_count and (
        st.message_start_time != scan.start_ns or st.message_end_time != scan.end_ns
    ):
        add(
            f"{name}: Statistics time span [{st.message_start_time}, {st.message_end_time}] "
            f"differs from the scanned [{scan.start_ns}, {scan.end_ns}]"
        )
    if st.chunk_count != len(state.chunk_offsets):
        add(f"{name}: Statistics says {st.chunk_count} chunks, file has {len(state.chunk_offsets)}")
    if st.channel_count != len(scan.channels):
        add(
            f"{name}: Statistics says {st.channel_count} channels, "
            f"file defines {len(scan.channels)}"
        )
    offsets = {ci.chunk_start_offset for ci in scan.chunk_indexes}
    if offsets != state.chunk_offsets:
        add(f"{name}: chunk index lists {len(offsets)} chunks, file has {len(state.chunk_offsets)}")
    for cid, ch in scan.summary_channels.items():
        if cid not in scan.channels or scan.channels[cid].topic != ch.topic:
            add(f"{name}: summary channel {cid} ({ch.topic}) is not the data section's")
    return check, scan


def _as_int(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _check_metadata(inner: dict[str, Any], scans: dict[str, FullScan], problems: list[str]) -> None:
    add = problems.append
    if inner.get("version") not in (8, 9):
        add(f"metadata.yaml: version {inner.get('version')!r} (expected 9)")
    if inner.get("storage_identifier") != _meta.STORAGE_ID:
        add(f"metadata.yaml: storage_identifier {inner.get('storage_identifier')!r}, not 'mcap'")
    total = sum(s.message_count for s in scans.values())
    if _as_int(inner.get("message_count")) != total:
        add(f"metadata.yaml: message_count {inner.get('message_count')!r}, full scan finds {total}")
    found: dict[str, tuple[str, str, int]] = {}
    for s in scans.values():
        for cid, ch in s.channels.items():
            schema = s.schemas.get(ch.schema_id)
            have = found.get(ch.topic)
            n = s.counts.get(cid, 0) + (have[2] if have else 0)
            found[ch.topic] = (
                schema.name if schema else "",
                ch.metadata.get("topic_type_hash", ""),
                n,
            )
    listed: set[str] = set()
    for entry in inner.get("topics_with_message_count") or []:
        try:
            tm = entry["topic_metadata"]
            topic, msgtype, count = tm["name"], tm["type"], entry["message_count"]
        except (KeyError, TypeError):
            add("metadata.yaml: a topics_with_message_count entry lacks name/type/message_count")
            continue
        listed.add(topic)
        if topic not in found:
            if count:
                add(f"metadata.yaml: topic {topic} ({count} messages) is in no storage file")
            continue
        ftype, fhash, fcount = found[topic]
        if count != fcount:
            add(f"metadata.yaml: {topic}: message_count {count}, full scan finds {fcount}")
        if msgtype != ftype:
            add(f"metadata.yaml: {topic}: type {msgtype}, storage schema is {ftype}")
        digest = tm.get("type_description_hash", "")
        if digest and fhash and digest != fhash:
            add(f"metadata.yaml: {topic}: type_description_hash differs from the channel's")
    for topic in sorted(set(found) - listed):
        add(f"metadata.yaml: topic {topic} of the storage files is not listed")
    starts = [s.start_ns for s in scans.values() if s.start_ns is not None]
    ends = [s.end_ns for s in scans.values() if s.end_ns is not None]
    if starts and ends:
        start = (inner.get("starting_time") or {}).get("nanoseconds_since_epoch")
        duration = (inner.get("duration") or {}).get("nanoseconds")
        if start != min(starts) or duration != max(ends) - min(starts):
            add(
                f"metadata.yaml: starting_time/duration {start}/{duration} differ from the "
                f"scanned {min(starts)}/{max(ends) - min(starts)}"
            )
    for entry in inner.get("files") or []:
        if not isinstance(entry, dict) or entry.get("path") is None:
            add("metadata.yaml: a files entry has no path")
            continue
        fname = Path(str(entry["path"])).name
        s = scans.get(fname)
        if s is None:
            continue
        if _as_int(entry.get("message_count")) != s.message_count:
            add(
                f"metadata.yaml: file {fname}: message_count {entry.get('message_count')!r}, "
                f"full scan finds {s.message_count}"
            )
        if s.start_ns is not None and s.end_ns is not None:
            fstart = (entry.get("starting_time") or {}).get("nanoseconds_since_epoch")
            fdur = (entry.get("duration") or {}).get("nanoseconds")
            if fstart != s.start_ns or fdur != s.end_ns - s.start_ns:
                add(f"metadata.yaml: file {fname}: starting_time/duration differ from the scan")
    names = [Path(str(x)).name for x in inner.get("relative_file_paths") or []]
    entries = [e for e in inner.get("files") or [] if isinstance(e, dict)]
    fnames = [Path(str(e.get("path", ""))).name for e in entries]
    if fnames and fnames != names:
        add("metadata.yaml: files and relative_file_paths list different files")


def validate(path: str | os.PathLike[str]) -> ValidationReport:
    """Validate a bag directory (or a single ``.mcap`` file).

    Checks: MCAP magic at both ends; every record and chunk parses (CRCs
    included); summary section and Statistics present; Statistics, chunk
    index and a full scan agree; and, for a directory, that ``metadata.yaml``
    parses and its file list, message counts (total, per topic, per file),
    types and time span match the full scan.

    Parameters
    ----------
    path : str or pathlib.Path
        Bag directory, its ``metadata.yaml``, or one ``.mcap`` file.

    Returns
    -------
    ValidationReport
        ``report.problems`` is empty when the bag is valid.

    Raises
    ------
    BagNotFoundError
        Nothing exists at ``path``.
    """
    p = _meta.locate(path)
    problems: list[str] = []
    if p.is_file():
        check, _scan = check_file(p)
        return ValidationReport(path=p, files=[check], problems=list(check.problems))

    inner: dict[str, Any] | None = None
    if not (p / _meta.METADATA_FILE).is_file():
        problems.append("metadata.yaml is missing")
    else:
        try:
            inner = _meta.read_metadata_yaml(p)
        except BagFormatError as err:
            problems.append(f"metadata.yaml: {err}")
    present = storage_files(p)
    if inner is not None:
        listed = [p / Path(str(x)).name for x in inner.get("relative_file_paths") or []]
        for f in listed:
            if not f.is_file():
                problems.append(f"{f.name}: listed in metadata.yaml but missing")
        for f in present:
            if f not in listed:
                problems.append(f"{f.name}: storage file not listed in metadata.yaml")
        files = [f for f in listed if f.is_file()]
    else:
        files = present
    if not files:
        problems.append("no storage (.mcap) file")
    checks: list[FileCheck] = []
    scans: dict[str, FullScan] = {}
    for f in files:
        check, scan = check_file(f)
        checks.append(check)
        scans[f.name] = scan
        problems.extend(check.problems)
    if inner is not None:
        _check_metadata(inner, scans, problems)
    return ValidationReport(path=p, files=checks, problems=problems)
