"""Write rosbag2 bags: ``metadata.yaml`` version 9 and MCAP storage files.

The MCAP records are written with ``mcap.writer.Writer`` rather than ``rosbags.rosbag2.Writer``, which
has no attachments or metadata records, a fixed 1 MiB chunk threshold and no early flush (1 MiB chunks
lost the whole file on SIGKILL at our rates).  This module adds rosbag2's conventions on top: the
``ros2`` profile, ``ros2msg`` schemas with the full dependency text, ``cdr`` channels with
``offered_qos_profiles`` and ``topic_type_hash``, rosbag2's Metadata record and an atomically written
``metadata.yaml`` on close, files ``<name>_<i>.mcap`` split by duration or size.

Chunks close at ``chunk_size`` (64 KiB) and whenever ``flush_interval_s`` (0.25 s) has passed (checked
on every write and by a background thread while topics are quiet), so a SIGKILL loses at most about
``1.5 * flush_interval_s``; :func:`coverage_controller.bag.recover` repairs what it leaves.  Every
public method takes a lock; do not call :meth:`BagWriter.close` from a signal handler.
"""

from __future__ import annotations

import atexit
import operator
import os
import threading
import time
import weakref
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.serde import SerdeError

from ..interface.types import message_definition, type_hash, typestore
from . import _meta
from .errors import BagExistsError, BagWriteError, UnknownTypeError

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence
    from types import TracebackType

    from rosbags.typesys.store import Typestore

__all__ = ["DEFAULT_CHUNK_SIZE", "BagWriter", "qos_profile"]

DEFAULT_CHUNK_SIZE = 64 * 1024
DEFAULT_FLUSH_INTERVAL_S = 0.25
_INFINITE = QosTime(9223372036, 854775807)  # RMW_DURATION_INFINITE as rosbag2 stores it
_COMPRESSION = {
    None: CompressionType.NONE,
    "none": CompressionType.NONE,
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
}
# Bytes a message adds to the file besides its payload: record header (9),
# message header (22) and its message-index entry (16).
_MESSAGE_OVERHEAD = 47
_U64_MAX = 2**64 - 1
# Writers still open at interpreter exit are closed (valid bag) by an atexit hook.
_OPEN_WRITERS: weakref.WeakSet[BagWriter] = weakref.WeakSet()


def _close_open_writers() -> None:
    for writer in list(_OPEN_WRITERS):
        writer.close()


atexit.register(_close_open_writers)

try:
    _MCAP_VERSION = version("mcap")
except PackageNotFoundError:  # pragma: no cover - mcap is a hard dependency
    _MCAP_VERSION = "unknown"
LIBRARY = f"coverage_controller.bag; mcap-python {_MCAP_VERSION}"


def qos_profile(
    *,
    reliability: Literal["reliable", "best_effort"] = "reliable",
    durability: Literal["volatile", "transient_local"] = "volatile",
    history: Literal["unknown", "keep_last", "keep_all"] = "unknown",
    depth: int = 0,
) -> Qos:
    """Build an offered QoS profile as rosbag2 records it from discovery.

    Parameters
    ----------
    reliability, durability : str
        The two policies that decide compatibility on playback.
    history, depth : str, int
        Discovery does not report history; rosbag2 stores ``unknown``/0.

    Returns
    -------
    rosbags.interfaces.Qos
        Deadline, lifespan and liveliness lease are infinite, liveliness
        automatic, as a default Jazzy publisher offers them.

    Raises
    ------
    BagWriteError
        A policy name is not one of the listed values.
    """
    try:
        policies = (
            QosHistory[history.upper()],
            QosReliability[reliability.upper()],
            QosDurability[durability.upper()],
        )
    except KeyError as err:
        msg = f"unknown QoS policy value {err.args[0].lower()!r}"
        raise BagWriteError(msg) from err
    return Qos(
        policies[0],
        depth,
        policies[1],
        policies[2],
        _INFINITE,
        _INFINITE,
        QosLiveliness.AUTOMATIC,
        _INFINITE,
        False,
    )


def _normalise_qos(qos: Qos | Sequence[Qos] | str | None) -> list[Qos]:
    if qos is None:
        return [qos_profile()]
    if isinstance(qos, Qos):
        return [qos]
    if isinstance(qos, str):
        return _meta.parse_qos_any(qos)
    out = list(qos)
    if not all(isinstance(x, Qos) for x in out):
        msg = "qos must be a Qos, a sequence of Qos, or a rosbag2 offered_qos_profiles string"
        raise BagWriteError(msg)
    return out


@dataclass(slots=True)
class _Topic:
    name: str
    msgtype: str
    msgdef: str
    type_hash: str
    qos: list[Qos]
    serialization_format: str
    channel_id: int = 0
    sequence: int = 0
    count: int = 0


@dataclass(slots=True)
class _OpenFile:
    """One ``.mcap`` file being written."""

    path: Path
    fh: Any
    writer: McapWriter
    stats: _meta.FileStats
    schema_ids: dict[str, int] = field(default_factory=dict)
    size_estimate: int = 0


def _open_mcap(
    path: Path, *, chunk_size: int, compression: CompressionType
) -> tuple[Any, McapWriter]:
    try:
        fh = path.open("xb")
    except FileExistsError as err:
        msg = f"{path} exists already, not overwriting"
        raise BagExistsError(msg) from err
    writer = McapWriter(
        fh,
        chunk_size=chunk_size,
        compression=compression,
        index_types=IndexType.ALL,
        repeat_channels=True,
        repeat_schemas=True,
        use_chunking=True,
        use_statistics=True,
        use_summary_offsets=True,
        enable_crcs=True,
        # the data section's CRC (in DataEnd) is the only check on Metadata, Schema and Channel records
        enable_data_crcs=True,
    )
    writer.start(profile="ros2", library=LIBRARY)
    return fh, writer


class BagWriter:
    """Write a rosbag2 bag directory with MCAP storage.

    Parameters
    ----------
    path : str or pathlib.Path
        The bag directory; created, and must not exist or be empty.
    name : str, optional
        Base name of the storage files (``<name>_0.mcap``...); defaults to the
        directory's name, as rosbag2 does.
    max_bag_duration_s : float, optional
        Start a new file when a message is this much later (by its timestamp)
        than the first message of the current file.
    max_bag_size_bytes : int, optional
        Start a new file once the current one has about this many bytes.
    compression : {None, 'zstd', 'lz4'}
        MCAP chunk compression.
    chunk_size : int
        Chunk size threshold in bytes (default 64 KiB).
    flush_interval_s : float or None
        Close the open chunk and flush to the OS at least this often
        (default 0.25 s); None disables the time-based flush.
    fsync : bool
        Also ``fsync`` on every time-based flush (power-loss safety).
    custom_data : mapping of str to str, optional
        rosbag2's ``custom_data`` in metadata.yaml (also stored in the MCAP
        files at open, so a recovery keeps it).
    ros_distro : str
        Written as ``ros_distro`` (default ``jazzy``).
    store : Typestore, optional
        For typed writes and schema texts; defaults to
        :func:`coverage_controller.interface.types.typestore`.

    Examples
    --------
    >>> with BagWriter(tmp / "run") as bag:                    # doctest: +SKIP
    ...     bag.add_topic("/agent_0/odom", "nav_msgs/msg/Odometry")
    ...     bag.write_raw("/agent_0/odom", stamp_ns, cdr_bytes)
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        name: str | None = None,
        max_bag_duration_s: float | None = None,
        max_bag_size_bytes: int | None = None,
        compression: Literal["zstd", "lz4"] | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval_s: float | None = DEFAULT_FLUSH_INTERVAL_S,
        fsync: bool = False,
        custom_data: Mapping[str, str] | None = None,
        ros_distro: str = _meta.DEFAULT_DISTRO,
        store: Typestore | None = None,
    ) -> None:
        self.path = Path(path)
        self.name = name or self.path.name
        if compression not in _COMPRESSION:
            msg = f"compression must be None, 'zstd' or 'lz4', not {compression!r}"
            raise BagWriteError(msg)
        if chunk_size <= 0:
            msg = f"chunk_size must be positive, not {chunk_size}"
            raise BagWriteError(msg)
        if max_bag_duration_s is not None and max_bag_duration_s <= 0:
            msg = f"max_bag_duration_s must be positive, not {max_bag_duration_s}"
            raise BagWriteError(msg)
        if max_bag_size_bytes is not None and max_bag_size_bytes <= 0:
            msg = f"max_bag_size_bytes must be positive, not {max_bag_size_bytes}"
            raise BagWriteError(msg)
        if flush_interval_s is not None and flush_interval_s <= 0:
            msg = f"flush_interval_s must be positive or None, not {flush_interval_s}"
            raise BagWriteError(msg)
        self._compression = _COMPRESSION[compression]
        self._chunk_size = int(chunk_size)
        self._max_duration_ns = (
            int(max_bag_duration_s * 1e9) if max_bag_duration_s is not None else None
        )
        self._max_size = int(max_bag_size_bytes) if max_bag_size_bytes is not None else None
        self._flush_interval = flush_interval_s
        self._fsync = fsync
        self._custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._ros_distro = ros_distro
        self._store = store if store is not None else typestore()

        self._lock = threading.RLock()
        self._topics: dict[str, _Topic] = {}
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self._attachments: list[tuple[str, bytes, str, int, int]] = []
        self._files: list[_meta.FileStats] = []
        self._file: _OpenFile | None = None
        self._opened = False
        self._closed = False
        self._unflushed = 0
        self._next_flush = float("inf")
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> BagWriter:
        """Create the directory and the first storage file.

        Returns
        -------
        BagWriter
            ``self``.

        Raises
        ------
        BagExistsError
            The directory exists and is not empty.
        """
        with self._lock:
            if self._opened or self._closed:
                msg = f"bag {self.path} is already {'closed' if self._closed else 'open'}"
                raise BagWriteError(msg)
            if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
                msg = f"{self.path} exists already and is not an empty directory"
                raise BagExistsError(msg)
            self.path.mkdir(parents=True, exist_ok=True)
            self._opened = True
            self._open_next_file()
            _OPEN_WRITERS.add(self)
            if self._flush_interval is not None:
                self._next_flush = time.monotonic() + self._flush_interval
                self._flusher = threading.Thread(
                    target=self._flush_loop, name=f"bag-flush:{self.name}", daemon=True
                )
                self._flusher.start()
        return self

    def __enter__(self) -> BagWriter:
        """Open (if not yet open) and return the writer."""
        if not self._opened:
            self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Close cleanly, also when the block raised (the data so far is kept)."""
        self.close()

    def close(self) -> None:
        """Finish the open file (summary, footer) and write ``metadata.yaml``.

        Idempotent.  After it the bag is complete and valid.
        """
        with self._lock:
            if self._closed or not self._opened:
                self._closed = True
                return
            self._closed = True
            self._stop.set()
            _OPEN_WRITERS.discard(self)
            self._finish_file()
            _meta.write_metadata_yaml(self.path, self._bag_metadata())
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join()

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    @property
    def files(self) -> list[Path]:
        """Storage files written so far, in order."""
        return [self.path / f.path for f in self._files]

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(f.count for f in self._files)

    @property
    def topics(self) -> dict[str, str]:
        """``{topic: msgtype}`` of the topics added."""
        return {t.name: t.msgtype for t in self._topics.values()}

    # ------------------------------------------------------------------ topics
    def add_topic(
        self,
        name: str,
        msgtype: str,
        *,
        qos: Qos | Sequence[Qos] | str | None = None,
        msgdef: str | None = None,
        rihs01: str | None = None,
        serialization_format: str = "cdr",
    ) -> None:
        """Register a topic (idempotent for the same name and type).

        Parameters
        ----------
        name : str
            Topic name, e.g. ``'/agent_0/odom'``.
        msgtype : str
            Type name, e.g. ``'nav_msgs/msg/Odometry'``.
        qos : Qos, sequence of Qos, str or None
            Offered QoS profiles (a rosbag2 ``offered_qos_profiles`` YAML
            string is accepted too); default one :func:`qos_profile`.
        msgdef, rihs01 : str, optional
            Schema text and type hash for a type the typestore does not know
            (raw writes only); by default both come from the typestore.
        serialization_format : str
            ``'cdr'``.

        Raises
        ------
        UnknownTypeError
            ``msgtype`` is unknown and no ``msgdef``/``rihs01`` was given.
        BagWriteError
            The topic exists with another type, or the writer is closed.
        """
        with self._lock:
            self._check_writable()
            existing = self._topics.get(name)
            if existing is not None:
                if existing.msgtype != msgtype:
                    msg = f"topic {name} already added with type {existing.msgtype}, not {msgtype}"
                    raise BagWriteError(msg)
                return
            if msgdef is None or rihs01 is None:
                if msgtype not in self._store.fielddefs:
                    msg = (
                        f"unknown message type {msgtype!r} for topic {name}; "
                        "pass msgdef= and rihs01= to record it raw"
                    )
                    raise UnknownTypeError(msg)
                if msgdef is None:
                    msgdef = message_definition(msgtype, store=self._store)
                if rihs01 is None:
                    rihs01 = type_hash(msgtype, store=self._store)
            topic = _Topic(
                name=name,
                msgtype=msgtype,
                msgdef=msgdef,
                type_hash=rihs01,
                qos=_normalise_qos(qos),
                serialization_format=serialization_format,
            )
            self._topics[name] = topic
            assert self._file is not None
            self._register(self._file, topic)

    def _register(self, f: _OpenFile, topic: _Topic) -> None:
        sid = f.schema_ids.get(topic.msgtype)
        if sid is None:
            data = topic.msgdef.encode()
            sid = f.writer.register_schema(topic.msgtype, "ros2msg", data)
            f.schema_ids[topic.msgtype] = sid
            f.size_estimate += 23 + len(topic.msgtype) + len(data)
        qos = _meta.qos_to_string(topic.qos)
        topic.channel_id = f.writer.register_channel(
            topic.name,
            topic.serialization_format,
            sid,
            {"offered_qos_profiles": qos, "topic_type_hash": topic.type_hash},
        )
        f.size_estimate += 70 + len(topic.name) + len(qos) + len(topic.type_hash)
        f.stats.topic_counts.setdefault(topic.name, 0)

    # ------------------------------------------------------------------ writing
    def write(
        self, topic: str, timestamp_ns: int, msg: object, *, publish_time_ns: int | None = None
    ) -> None:
        """Serialise a rosbags message object with the typestore and write it.

        Parameters
        ----------
        topic : str
            A topic added with :meth:`add_topic`.
        timestamp_ns : int
            Receive time (MCAP log time), nanoseconds.
        msg : object
            A message dataclass of the typestore, of the topic's type.
        publish_time_ns : int, optional
            Send time; defaults to ``timestamp_ns``.
        sequence : int, optional
            The MCAP message ``sequence`` (e.g. the DDS publication sequence number of the message's writer);
            default: the writer's own count of the topic's messages.

        Raises
        ------
        BagWriteError
            Unknown topic, wrong message type, closed writer, or the message
            does not serialise.
        """
        t = self._topics.get(topic)
        if t is None:
            msg_ = f"topic {topic} was not added (call add_topic first)"
            raise BagWriteError(msg_)
        mtype = getattr(msg, "__msgtype__", None)
        if mtype is not None and mtype != t.msgtype:
            msg_ = f"message of type {mtype} written to topic {topic} of type {t.msgtype}"
            raise BagWriteError(msg_)
        try:
            data = self._store.serialize_cdr(msg, t.msgtype)
        except (SerdeError, AttributeError, TypeError, ValueError, KeyError) as err:
            msg_ = f"cannot serialise message for {topic} as {t.msgtype}: {err}"
            raise BagWriteError(msg_) from err
        self.write_raw(topic, timestamp_ns, data, publish_time_ns=publish_time_ns)

    def write_raw(
        self,
        topic: str,
        timestamp_ns: int,
        data: bytes | bytearray | memoryview,
        *,
        publish_time_ns: int | None = None,
        sequence: int | None = None,
    ) -> None:
        """Write already-serialised CDR bytes (e.g. from ``raw=True`` subscriptions).

        Parameters
        ----------
        topic : str
            A topic added with :meth:`add_topic`.
        timestamp_ns : int
            Receive time (MCAP log time), nanoseconds.
        data : bytes-like
            The CDR message, encapsulation header included.
        publish_time_ns : int, optional
            Send time; defaults to ``timestamp_ns``.
        sequence : int, optional
            The MCAP message ``sequence`` (e.g. the DDS publication sequence number of the message's writer);
            default: the writer's own count of the topic's messages.

        Raises
        ------
        BagWriteError
            Unknown topic, closed writer, or a timestamp that is not an
            integer in ``[0, 2**64)``.
        """
        try:
            timestamp_ns = operator.index(timestamp_ns)
            publish_ns = (
                timestamp_ns if publish_time_ns is None else operator.index(publish_time_ns)
            )
        except TypeError as err:
            msg = f"timestamps must be integers (nanoseconds), not {type(timestamp_ns).__name__}"
            raise BagWriteError(msg) from err
        if not (0 <= timestamp_ns <= _U64_MAX and 0 <= publish_ns <= _U64_MAX):
            msg = f"timestamp {timestamp_ns} (publish {publish_ns}) outside [0, 2**64)"
            raise BagWriteError(msg)
        with self._lock:
            f = self._file
            if f is None:
                self._check_writable()
            t = self._topics.get(topic)
            if t is None:
                msg = f"topic {topic} was not added (call add_topic first)"
                raise BagWriteError(msg)
            assert f is not None
            stats = f.stats
            if (
                self._max_duration_ns is not None
                and stats.start_ns is not None
                and timestamp_ns - stats.start_ns >= self._max_duration_ns
            ) or (self._max_size is not None and stats.count and f.size_estimate >= self._max_size):
                self._split()
                f = self._file
                assert f is not None
                stats = f.stats
            t.sequence = (t.sequence + 1) & 0xFFFFFFFF
            f.writer.add_message(
                t.channel_id,
                timestamp_ns,
                data,
                publish_ns,
                t.sequence if sequence is None else int(sequence) & 0xFFFFFFFF,
            )
            f.size_estimate += len(data) + _MESSAGE_OVERHEAD
            t.count += 1
            stats.topic_counts[topic] += 1
            stats.count += 1
            if stats.start_ns is None or timestamp_ns < stats.start_ns:
                stats.start_ns = timestamp_ns
            if stats.end_ns is None or timestamp_ns > stats.end_ns:
                stats.end_ns = timestamp_ns
            self._unflushed += 1
            if time.monotonic() >= self._next_flush:
                self._flush_locked(sync=self._fsync)

    def write_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Store a named string map in the bag (an MCAP Metadata record).

        It is written at once (and again at the start of every split file),
        so it survives a kill.  :meth:`BagReader.metadata` gives it back.

        Raises
        ------
        BagWriteError
            Reserved name, non-string keys/values, or closed writer.
        """
        if name in (_meta.ROSBAG2_RECORD, _meta.CUSTOM_DATA_RECORD):
            msg = f"metadata name {name!r} is reserved for rosbag2"
            raise BagWriteError(msg)
        items = dict(data)
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in items.items()):
            msg = f"metadata {name!r} must map str to str"
            raise BagWriteError(msg)
        with self._lock:
            self._check_writable()
            self._metadata.append((name, items))
            assert self._file is not None
            self._file.writer.add_metadata(name, items)
            self._file.fh.flush()

    def attach(
        self,
        name: str,
        data: bytes,
        media_type: str = "application/octet-stream",
        *,
        log_time_ns: int | None = None,
        create_time_ns: int | None = None,
    ) -> None:
        """Store a named blob in the bag (an MCAP Attachment record).

        Parameters
        ----------
        name : str
            E.g. ``'scenario.yaml'``.
        data : bytes
            The content.
        media_type : str
            E.g. ``'application/yaml'``.
        log_time_ns, create_time_ns : int, optional
            Default: now (wall clock).

        Raises
        ------
        BagWriteError
            Closed writer or ``data`` not bytes.
        """
        if not isinstance(data, (bytes, bytearray, memoryview)):
            msg = f"attachment {name!r} must be bytes, not {type(data).__name__}"
            raise BagWriteError(msg)
        now = time.time_ns()
        entry = (
            name,
            bytes(data),
            media_type,
            now if log_time_ns is None else log_time_ns,
            now if create_time_ns is None else create_time_ns,
        )
        with self._lock:
            self._check_writable()
            self._attachments.append(entry)
            assert self._file is not None
            self._write_attachment(self._file, entry)
            self._file.fh.flush()

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (no fsync)."""
        with self._lock:
            if self._file is not None:
                self._flush_locked(sync=False)

    # ------------------------------------------------------------------ internals
    def _check_writable(self) -> None:
        if self._closed:
            msg = f"bag {self.path} is closed"
            raise BagWriteError(msg)
        if not self._opened:
            msg = f"bag {self.path} is not open (use it as a context manager or call open())"
            raise BagWriteError(msg)

    @staticmethod
    def _write_attachment(f: _OpenFile, entry: tuple[str, bytes, str, int, int]) -> None:
        name, data, media_type, log_time, create_time = entry
        f.writer.add_attachment(
            create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data
        )

    def _flush_locked(self, *, sync: bool) -> None:
        f = self._file
        assert f is not None
        if self._unflushed:
            f.writer.flush()
            if sync:
                os.fsync(f.fh.fileno())
            f.size_estimate = f.fh.tell()
            self._unflushed = 0
        if self._flush_interval is not None:
            self._next_flush = time.monotonic() + self._flush_interval

    def _flush_loop(self) -> None:
        interval = self._flush_interval
        assert interval is not None
        while not self._stop.wait(interval / 2):
            with self._lock:
                if self._closed or self._file is None:
                    return
                if self._unflushed and time.monotonic() >= self._next_flush:
                    self._flush_locked(sync=self._fsync)

    def _open_next_file(self) -> None:
        index = len(self._files)
        path = self.path / f"{self.name}_{index}.mcap"
        fh, writer = _open_mcap(path, chunk_size=self._chunk_size, compression=self._compression)
        stats = _meta.FileStats(path=path.name)
        f = _OpenFile(path=path, fh=fh, writer=writer, stats=stats)
        self._files.append(stats)
        self._file = f
        if self._custom_data:
            writer.add_metadata(_meta.CUSTOM_DATA_RECORD, dict(self._custom_data))
        for mname, items in self._metadata:
            writer.add_metadata(mname, items)
        for entry in self._attachments:
            self._write_attachment(f, entry)
        fh.flush()
        f.size_estimate = fh.tell()
        for topic in self._topics.values():
            self._register(f, topic)  # into the first chunk: adds to the estimate

    def _finish_file(self) -> None:
        f = self._file
        if f is None:
            return
        self._file = None
        f.writer.add_metadata(
            _meta.ROSBAG2_RECORD, {"serialized_metadata": _meta.dump_inner(self._bag_metadata())}
        )
        f.writer.finish()
        f.fh.flush()
        os.fsync(f.fh.fileno())
        f.fh.close()
        self._unflushed = 0

    def _split(self) -> None:
        self._finish_file()
        self._open_next_file()

    def _bag_metadata(self) -> dict[str, Any]:
        topics = [
            _meta.TopicStats(
                name=t.name,
                msgtype=t.msgtype,
                serialization_format=t.serialization_format,
                qos=t.qos,
                type_hash=t.type_hash,
                count=t.count,
            )
            for t in self._topics.values()
        ]
        return _meta.bag_metadata(
            files=self._files,
            topics=topics,
            custom_data=self._custom_data,
            ros_distro=self._ros_distro,
        )
