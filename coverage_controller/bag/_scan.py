"""A tolerant, offset-exact MCAP record scanner (private).

mcap's own readers either need the summary section (``SeekingReader``) or stop
with an exception on the first short read (``StreamReader``), and neither says
where the last complete record ended.  Recovery and validation need exactly
that, so this module walks the file record by record on an ``mmap`` and stops
cleanly at the first record that is truncated (its length runs past the end of
the file), reporting the offset.  Chunks are decompressed and their CRC is checked; a damaged chunk
(or any record) whose framing is intact is skipped and reported rather than
ending the scan.

Record layouts follow the MCAP specification (opcode u8, length u64, body).
"""

from __future__ import annotations

import mmap
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import lz4.frame
import zstandard

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_OPLEN = struct.Struct("<BQ")
_MSGHDR = struct.Struct("<HIQQ")
_CHUNKHDR = struct.Struct("<QQQI")
_STATS = struct.Struct("<QHIIIIQQ")
_FOOTER = struct.Struct("<QQI")
_MAX_RECORD = 4 * 2**30


class _Malformed(Exception):
    """A record body does not parse (internal; turned into a scan stop)."""


@dataclass(frozen=True, slots=True)
class Schema:
    """An MCAP Schema record."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True, slots=True)
class Channel:
    """An MCAP Channel record."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True, slots=True)
class Message:
    """An MCAP Message record."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass(frozen=True, slots=True)
class Metadata:
    """An MCAP Metadata record."""

    name: str
    metadata: dict[str, str]


@dataclass(frozen=True, slots=True)
class Attachment:
    """An MCAP Attachment record."""

    log_time: int
    create_time: int
    name: str
    media_type: str
    data: bytes


@dataclass(frozen=True, slots=True)
class Statistics:
    """An MCAP Statistics record."""

    message_count: int
    schema_count: int
    channel_count: int
    attachment_count: int
    metadata_count: int
    chunk_count: int
    message_start_time: int
    message_end_time: int
    channel_message_counts: dict[int, int]


@dataclass(frozen=True, slots=True)
class ChunkIndex:
    """The part of an MCAP ChunkIndex record that validation checks."""

    message_start_time: int
    message_end_time: int
    chunk_start_offset: int
    chunk_length: int


@dataclass(frozen=True, slots=True)
class Footer:
    """An MCAP Footer record."""

    summary_start: int
    summary_offset_start: int
    summary_crc: int


Record = Schema | Channel | Message | Metadata | Attachment | Statistics | ChunkIndex | Footer


@dataclass(slots=True)
class ScanState:
    """What a scan found besides the records it yielded.

    Attributes
    ----------
    size : int
        File size in bytes.
    header_ok : bool
        The file starts with the MCAP magic and a Header record.
    profile, library : str
        From the Header record.
    clean_end : bool
        A Footer record followed by the closing magic ends the file exactly.
    data_end : bool
        A DataEnd record was seen (the writer got to ``finish``).
    data_end_offset : int
        Offset just after the last complete data-section record: everything
        from here to ``size`` is dropped by a recovery.
    stop_reason : str
        Empty after a clean end, else why the scan stopped (one line).
    chunks : int
        Chunks decoded.
    bad_chunks : list of str
        One line per chunk or record that was skipped although its framing
        was intact (CRC mismatch, bad compression, fields that do not parse).
    bad_chunk_bytes : int
        Bytes in skipped chunks and records.
    chunk_offsets : set of int
        File offsets of every Chunk record (to check ChunkIndex records).
    """

    size: int = 0
    header_ok: bool = False
    profile: str = ""
    library: str = ""
    clean_end: bool = False
    data_end: bool = False
    data_end_offset: int = 0
    stop_reason: str = ""
    chunks: int = 0
    bad_chunks: list[str] = field(default_factory=list)
    bad_chunk_bytes: int = 0
    chunk_offsets: set[int] = field(default_factory=set)


class _Cursor:
    """Little-endian field reader over a memoryview (raises _Malformed)."""

    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf: memoryview, pos: int, end: int) -> None:
        self.buf = buf
        self.pos = pos
        self.end = end

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > self.end:
            raise _Malformed("field runs past the end of its record")
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return _U16.unpack(self.take(2))[0]

    def u32(self) -> int:
        return _U32.unpack(self.take(4))[0]

    def u64(self) -> int:
        return _U64.unpack(self.take(8))[0]

    def string(self) -> str:
        try:
            return str(self.take(self.u32()), "utf-8")
        except UnicodeDecodeError as err:
            raise _Malformed("string field is not UTF-8") from err

    def string_map(self) -> dict[str, str]:
        size = self.u32()
        sub = _Cursor(self.buf, self.pos, self.pos + size)
        if sub.end > self.end:
            raise _Malformed("map field runs past the end of its record")
        out: dict[str, str] = {}
        while sub.pos < sub.end:
            key = sub.string()
            out[key] = sub.string()
        self.pos = sub.end
        return out


def _parse(op: int, buf: memoryview, start: int, end: int) -> Record | None:
    """Parse one record body; None for record kinds the scanner does not return."""
    cur = _Cursor(buf, start, end)
    if op == OP_MESSAGE:
        if end - start < _MSGHDR.size:
            raise _Malformed("message record shorter than its header")
        channel_id, sequence, log_time, publish_time = _MSGHDR.unpack_from(buf, start)
        return Message(channel_id, sequence, log_time, publish_time, bytes(buf[start + 22 : end]))
    if op == OP_SCHEMA:
        sid = cur.u16()
        name = cur.string()
        encoding = cur.string()
        return Schema(sid, name, encoding, bytes(cur.take(cur.u32())))
    if op == OP_CHANNEL:
        cid = cur.u16()
        schema_id = cur.u16()
        topic = cur.string()
        encoding = cur.string()
        return Channel(cid, schema_id, topic, encoding, cur.string_map())
    if op == OP_METADATA:
        name = cur.string()
        return Metadata(name, cur.string_map())
    if op == OP_ATTACHMENT:
        log_time = cur.u64()
        create_time = cur.u64()
        name = cur.string()
        media_type = cur.string()
        data = bytes(cur.take(cur.u64()))
        crc = cur.u32()
        if crc:
            body_crc = zlib.crc32(buf[start : cur.pos - 4])
            if body_crc != crc:
                raise _Malformed(f"attachment {name!r} CRC mismatch")
        return Attachment(log_time, create_time, name, media_type, data)
    if op == OP_STATISTICS:
        if end - start < _STATS.size + 4:
            raise _Malformed("statistics record too short")
        fixed = _STATS.unpack_from(buf, start)
        cur.pos = start + _STATS.size
        size = cur.u32()
        counts: dict[int, int] = {}
        sub = _Cursor(buf, cur.pos, cur.pos + size)
        while sub.pos < sub.end:
            cid = sub.u16()
            counts[cid] = sub.u64()
        return Statistics(*fixed, counts)
    if op == OP_CHUNK_INDEX:
        return ChunkIndex(cur.u64(), cur.u64(), cur.u64(), cur.u64())
    if op == OP_FOOTER:
        if end - start != _FOOTER.size:
            raise _Malformed("footer record has the wrong length")
        return Footer(*_FOOTER.unpack_from(buf, start))
    return None


_DECOMPRESS: dict[str, Callable[[bytes, int], bytes]] = {
    "": lambda data, _size: data,
    "zstd": lambda data, size: zstandard.ZstdDecompressor().decompress(data, max_output_size=size),
    "lz4": lambda data, _size: lz4.frame.decompress(data),
}


def _decode_chunk(buf: memoryview, start: int, end: int) -> bytes:
    """Return the decompressed, CRC-checked records of a Chunk body."""
    if end - start < _CHUNKHDR.size + 4:
        raise _Malformed("chunk record shorter than its header")
    _t0, _t1, size, crc = _CHUNKHDR.unpack_from(buf, start)
    cur = _Cursor(buf, start + _CHUNKHDR.size, end)
    compression = cur.string()
    data = bytes(cur.take(cur.u64()))
    decompress = _DECOMPRESS.get(compression)
    if decompress is None:
        raise _Malformed(f"unsupported chunk compression {compression!r}")
    try:
        raw = decompress(data, size)
    except (zstandard.ZstdError, RuntimeError, ValueError) as err:
        raise _Malformed(f"chunk does not decompress ({compression}): {err}") from err
    if len(raw) != size:
        raise _Malformed(f"chunk decompresses to {len(raw)} bytes, header says {size}")
    if crc and zlib.crc32(raw) != crc:
        raise _Malformed("chunk CRC mismatch")
    return raw


def _chunk_records(raw: bytes) -> list[Record]:
    """Parse every record of a decompressed chunk (all or nothing)."""
    view = memoryview(raw)
    pos = 0
    out: list[Record] = []
    while pos < len(raw):
        if pos + 9 > len(raw):
            raise _Malformed("chunk ends inside a record header")
        op, length = _OPLEN.unpack_from(view, pos)
        body = pos + 9
        if body + length > len(raw):
            raise _Malformed("record runs past the end of its chunk")
        rec = _parse(op, view, body, body + length)
        if rec is not None:
            out.append(rec)
        pos = body + length
    return out


class Scanner:
    """Walk an MCAP file's records in file order, tolerating damage.

    Parameters
    ----------
    path : pathlib.Path
        The ``.mcap`` file.

    Notes
    -----
    Iterate :meth:`records`; afterwards :attr:`state` says how the scan
    ended.  Records inside chunks are yielded in place of their chunk.
    Each item is ``(in_summary, record)``: ``in_summary`` is True for the
    records after DataEnd (the summary section).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.state = ScanState()

    def records(self) -> Iterator[tuple[bool, Record]]:
        """Yield ``(in_summary, record)`` until the end or the first damage."""
        with self.path.open("rb") as fh:
            size = self.state.size = Path(fh.name).stat().st_size
            if size == 0:
                self.state.stop_reason = "file is empty"
                return
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                view = memoryview(mm)
                try:
                    yield from self._walk(view, size)
                finally:
                    view.release()

    def _walk(self, view: memoryview, size: int) -> Iterator[tuple[bool, Record]]:
        state = self.state
        if size < len(MAGIC) or bytes(view[: len(MAGIC)]) != MAGIC:
            state.stop_reason = "no MCAP magic at the start of the file"
            return
        pos = len(MAGIC)
        state.data_end_offset = pos
        in_summary = False
        while True:
            if pos == size:
                state.stop_reason = (
                    "file ends without a footer (writer did not close it)"
                    if state.header_ok
                    else "file ends before the header record"
                )
                return
            if pos + 9 > size:
                state.stop_reason = f"truncated record header at offset {pos}"
                return
            op, length = _OPLEN.unpack_from(view, pos)
            body = pos + 9
            if length > _MAX_RECORD or body + length > size:
                state.stop_reason = f"truncated record (opcode 0x{op:02x}) at offset {pos}"
                return
            end = body + length
            if not state.header_ok:
                if op != OP_HEADER:
                    state.stop_reason = "first record is not an MCAP header"
                    return
                try:
                    cur = _Cursor(view, body, end)
                    state.profile = cur.string()
                    state.library = cur.string()
                except _Malformed as err:
                    state.stop_reason = f"header record does not parse: {err}"
                    return
                state.header_ok = True
                pos = state.data_end_offset = end
                continue
            if op == OP_CHUNK:
                state.chunk_offsets.add(pos)
                try:
                    recs = _chunk_records(_decode_chunk(view, body, end))
                except _Malformed as err:
                    state.bad_chunks.append(f"chunk at offset {pos}: {err}")
                    state.bad_chunk_bytes += end - pos
                else:
                    state.chunks += 1
                    for rec in recs:
                        yield in_summary, rec
                pos = end
                if not in_summary:
                    state.data_end_offset = pos
                continue
            try:
                rec = _parse(op, view, body, end)
            except _Malformed as err:
                # Framing is intact (the length fits), so skip the record and go on.
                state.bad_chunks.append(f"record 0x{op:02x} at offset {pos}: {err}")
                state.bad_chunk_bytes += end - pos
                pos = end
                if not in_summary:
                    state.data_end_offset = pos
                continue
            if op == OP_DATA_END:
                state.data_end = True
                in_summary = True
                (data_crc,) = struct.unpack_from("<I", view, body) if length >= 4 else (0,)
                # written when the writer enables it (ours does): a CRC of every byte before this record, the
                # only check on records that have none of their own (Metadata, Schema, Channel)
                if data_crc and zlib.crc32(view[:pos]) != data_crc:
                    state.bad_chunks.append(f"data section before offset {pos}: CRC mismatch")
            if op == OP_FOOTER and rec.summary_crc and rec.summary_start:
                # the summary's CRC runs from its start up to the footer's summary_crc field; without this a
                # flipped byte in a summary record (a schema's text, found by the recover property test) passed
                got = zlib.crc32(view[rec.summary_start : body + 16])
                if not 0 < rec.summary_start <= pos or got != rec.summary_crc:
                    state.bad_chunks.append(f"summary section at offset {rec.summary_start}: CRC mismatch")
                    state.bad_chunk_bytes += pos - min(max(rec.summary_start, 0), pos)
            if rec is not None:
                yield in_summary, rec
            pos = end
            if not in_summary:
                state.data_end_offset = pos
            if op == OP_FOOTER:
                if size - pos == len(MAGIC) and bytes(view[pos:size]) == MAGIC:
                    state.clean_end = True
                    state.stop_reason = ""
                else:
                    state.stop_reason = "footer is not followed by the closing MCAP magic"
                return


def has_clean_end(path: Path) -> bool:
    """Cheap check: the file ends with a Footer record and the MCAP magic."""
    tail = 9 + _FOOTER.size + len(MAGIC)
    try:
        with Path(path).open("rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            if size < len(MAGIC) + tail:
                return False
            fh.seek(0)
            head = fh.read(len(MAGIC))
            fh.seek(size - tail)
            data = fh.read(tail)
    except OSError:
        return False
    return head == MAGIC and data[0] == OP_FOOTER and data[-len(MAGIC) :] == MAGIC


def peek_compression(path: Path) -> str | None:
    """Return the compression of the first chunk ('' for none), or None if there is none.

    Walks top-level records without decoding them; stops at the first chunk,
    at damage, or after 64 records.
    """
    try:
        with Path(path).open("rb") as fh:
            if fh.read(len(MAGIC)) != MAGIC:
                return None
            for _ in range(64):
                head = fh.read(9)
                if len(head) < 9:
                    return None
                op, length = _OPLEN.unpack(head)
                if op == OP_CHUNK:
                    fixed = fh.read(_CHUNKHDR.size + 4)
                    if len(fixed) < _CHUNKHDR.size + 4:
                        return None
                    (n,) = _U32.unpack_from(fixed, _CHUNKHDR.size)
                    name = fh.read(min(n, 16))
                    return name.decode("ascii", "replace") if len(name) == n else None
                fh.seek(length, 1)
    except OSError:
        return None
    return None
