"""Read rosbag2 bags: decoded messages, topics, and the bag's self-description.

Messages come from rosbags' ``AnyReader`` (which builds its types from the
schemas embedded in the bag and checks them against the RIHS01 hashes in
``metadata.yaml``); the MCAP Metadata and Attachment records (scenario text,
node parameters) come from ``mcap``'s seeking reader.  Every failure is one of
:class:`~coverage_controller.bag.errors.BagNotFoundError` (nothing there) or
:class:`~coverage_controller.bag.errors.BagFormatError` (not a bag, or
damaged), with a one-line message.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from mcap.exceptions import McapError
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2.errors import ReaderError
from rosbags.serde import SerdeError

from ..interface.types import typestore
from . import _meta
from ._scan import MAGIC, has_clean_end
from .errors import BagFormatError

if TYPE_CHECKING:
    from collections.abc import Iterable, Iterator
    from types import TracebackType

    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

__all__ = ["BagAttachment", "BagDescription", "BagMessage", "BagReader", "TopicSummary"]


class BagMessage(NamedTuple):
    """One message of a bag."""

    topic: str
    msgtype: str
    timestamp_ns: int
    message: Any


class TopicSummary(NamedTuple):
    """A topic of a bag: its type and message count."""

    msgtype: str
    count: int


@dataclass(frozen=True, slots=True)
class BagAttachment:
    """An MCAP attachment stored in the bag."""

    name: str
    media_type: str
    data: bytes
    log_time_ns: int
    create_time_ns: int

    def text(self, encoding: str = "utf-8") -> str:
        """Return the data decoded as text."""
        return self.data.decode(encoding)


@dataclass(frozen=True, slots=True)
class BagDescription:
    """What a bag says about itself.

    Attributes
    ----------
    metadata : dict
        ``{name: {key: value}}`` of the MCAP Metadata records written with
        :meth:`BagWriter.write_metadata` (rosbag2's own record excluded).
    attachments : dict
        ``{name: BagAttachment}`` written with :meth:`BagWriter.attach`.
    custom_data : dict
        rosbag2's ``custom_data``.
    """

    metadata: dict[str, dict[str, str]]
    attachments: dict[str, BagAttachment]
    custom_data: dict[str, str]


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


def _check_mcap_file(path: Path) -> None:
    try:
        with path.open("rb") as fh:
            head = fh.read(len(MAGIC))
    except OSError as err:
        msg = f"cannot read {path}: {err.strerror or _one_line(err)}"
        raise BagFormatError(msg) from err
    if head != MAGIC:
        msg = f"{path}: not an MCAP file (no MCAP magic at the start)"
        raise BagFormatError(msg)
    if not has_clean_end(path):
        msg = f"{path}: MCAP file has no footer (recording not closed?); run bag.recover on the bag"
        raise BagFormatError(msg)


def resolve_bag(path: str | os.PathLike[str]) -> tuple[Path, list[Path]]:
    """Resolve a bag path to ``(path to open, storage files)`` and check it.

    ``path`` may be a bag directory, its ``metadata.yaml`` or a single
    ``.mcap`` file.

    Raises
    ------
    BagNotFoundError
        Nothing exists at ``path``.
    BagFormatError
        ``path`` is not a readable, complete rosbag2/MCAP bag.
    """
    p = _meta.locate(path)
    if p.is_dir():
        if not (p / _meta.METADATA_FILE).is_file():
            if any(p.glob("*.mcap")):
                msg = f"{p}: no metadata.yaml (recording not closed?); run bag.recover on it"
            else:
                msg = f"{p}: not a bag (no metadata.yaml and no .mcap file)"
            raise BagFormatError(msg)
        inner = _meta.read_metadata_yaml(p)
        if inner.get("storage_identifier") != _meta.STORAGE_ID:
            msg = f"{p}: storage {inner.get('storage_identifier')!r} is not mcap"
            raise BagFormatError(msg)
        files = [p / Path(str(x)).name for x in inner.get("relative_file_paths") or []]
        if missing := [x.name for x in files if not x.is_file()]:
            msg = f"{p}: storage files listed in metadata.yaml are missing: {', '.join(missing)}"
            raise BagFormatError(msg)
        for f in files:
            _check_mcap_file(f)
        return p, files
    if p.suffix != ".mcap":
        _check_mcap_file(p)  # a non-MCAP file fails here with a clear message
        msg = f"{p}: an MCAP file must have the .mcap suffix to be read"
        raise BagFormatError(msg)
    _check_mcap_file(p)
    return p, [p]


class BagReader:
    """Read a rosbag2 bag (directory, its metadata.yaml, or one ``.mcap`` file).

    Parameters
    ----------
    path : str or pathlib.Path
        The bag.
    store : Typestore, optional
        Fallback typestore for bags without embedded schemas; defaults to
        :func:`coverage_controller.interface.types.typestore`.

    Raises
    ------
    BagNotFoundError
        Nothing exists at ``path``.
    BagFormatError
        Not a bag, or damaged (the message says which file and why).

    Examples
    --------
    >>> with BagReader(bag_dir) as bag:                          # doctest: +SKIP
    ...     for m in bag.messages(topics=["/coverage/status"]):
    ...         print(m.timestamp_ns, m.message.cost)
    """

    def __init__(self, path: str | os.PathLike[str], *, store: Typestore | None = None) -> None:
        self.path, self.files = resolve_bag(path)
        try:
            self._reader = AnyReader(
                [self.path], default_typestore=store if store is not None else typestore()
            )
            self._reader.open()
        except (AnyReaderError, ReaderError, OSError, KeyError, ValueError) as err:
            msg = f"{self.path}: cannot open bag: {_one_line(err)}"
            raise BagFormatError(msg) from err

    def __enter__(self) -> BagReader:
        """Return the open reader."""
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Close the reader."""
        self.close()

    def close(self) -> None:
        """Close the reader (idempotent)."""
        if self._reader.stack is not None:
            self._reader.close()

    # ------------------------------------------------------------------ summary
    @property
    def topics(self) -> dict[str, TopicSummary]:
        """``{topic: TopicSummary(msgtype, count)}``."""
        return {
            name: TopicSummary(info.msgtype or "", info.msgcount)
            for name, info in self._reader.topics.items()
        }

    @property
    def message_count(self) -> int:
        """Messages in the bag."""
        return self._reader.message_count

    @property
    def start_ns(self) -> int:
        """Timestamp of the first message (ns)."""
        return self._reader.start_time

    @property
    def end_ns(self) -> int:
        """Timestamp of the last message plus one (ns), as rosbags reports it."""
        return self._reader.end_time

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns``."""
        return self._reader.duration

    # ------------------------------------------------------------------ messages
    def _connections(self, topics: Iterable[str] | None) -> list[Connection]:
        if topics is None:
            return list(self._reader.connections)
        wanted = {topics} if isinstance(topics, str) else set(topics)
        return [c for c in self._reader.connections if c.topic in wanted]

    def raw_messages(
        self,
        *,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[tuple[str, str, int, bytes]]:
        """Iterate ``(topic, msgtype, timestamp_ns, cdr_bytes)`` in time order.

        Parameters
        ----------
        topics : iterable of str, optional
            Only these topics (default all).
        start_ns, stop_ns : int, optional
            Only messages with ``start_ns <= timestamp < stop_ns``.

        Raises
        ------
        BagFormatError
            A storage file turns out damaged while reading.
        """
        conns = self._connections(topics)
        if not conns:
            return
        try:
            for conn, timestamp, raw in self._reader.messages(
                connections=conns, start=start_ns, stop=stop_ns
            ):
                yield conn.topic, conn.msgtype, timestamp, raw
        except (AnyReaderError, ReaderError, OSError, KeyError, ValueError) as err:
            msg = f"{self.path}: damaged while reading: {_one_line(err)}"
            raise BagFormatError(msg) from err

    def messages(
        self,
        *,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """Iterate decoded messages ``BagMessage(topic, msgtype, timestamp_ns, message)``.

        Parameters are those of :meth:`raw_messages`.  ``message`` is a
        rosbags message dataclass built from the bag's embedded schema.

        Raises
        ------
        BagFormatError
            A message does not decode, or a storage file is damaged.
        """
        for topic, msgtype, timestamp, raw in self.raw_messages(
            topics=topics, start_ns=start_ns, stop_ns=stop_ns
        ):
            try:
                message = self._reader.typestore.deserialize_cdr(raw, msgtype)
            except (SerdeError, ValueError, IndexError, KeyError, TypeError) as err:
                msg = (
                    f"{self.path}: message on {topic} at {timestamp} does not decode "
                    f"as {msgtype}: {_one_line(err)}"
                )
                raise BagFormatError(msg) from err
            yield BagMessage(topic, msgtype, timestamp, message)

    # ------------------------------------------------------------------ self-description
    def metadata(self) -> BagDescription:
        """Return the bag's embedded metadata records and attachments.

        Records repeated in every split file are returned once (first wins).

        Raises
        ------
        BagFormatError
            A storage file's summary does not parse.
        """
        return read_description(self.files)


def read_description(files: Iterable[Path]) -> BagDescription:
    """Collect Metadata/Attachment records of ``files`` (used by the reader and info).

    Raises
    ------
    BagFormatError
        A file's summary or records do not parse.
    """
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, BagAttachment] = {}
    custom: dict[str, str] = {}
    for path in files:
        try:
            with path.open("rb") as fh:
                reader = make_reader(fh)
                for rec in reader.iter_metadata():
                    if rec.name == _meta.CUSTOM_DATA_RECORD:
                        for k, v in rec.metadata.items():
                            custom.setdefault(k, v)
                    elif rec.name != _meta.ROSBAG2_RECORD:
                        metadata.setdefault(rec.name, dict(rec.metadata))
                for att in reader.iter_attachments():
                    attachments.setdefault(
                        att.name,
                        BagAttachment(
                            att.name, att.media_type, bytes(att.data), att.log_time, att.create_time
                        ),
                    )
        except (McapError, OSError, ValueError, KeyError, EOFError) as err:
            msg = f"{path}: cannot read metadata/attachments: {_one_line(err)}"
            raise BagFormatError(msg) from err
    return BagDescription(metadata=metadata, attachments=attachments, custom_data=custom)
