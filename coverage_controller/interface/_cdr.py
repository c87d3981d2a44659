"""The CDR wire format, read and written directly for the per-agent streams.

The three streams a node takes per agent (poses, detections, commands: 200
agents, 600 messages a control step) are read from their bytes: a CDR
little-endian body (what every ROS 2 middleware on x86 and ARM sends) of the
expected layout is parsed with struct and numpy for the few fields in use
(0.8 us for an Odometry against 13 us through :class:`RawDecoder`).  Anything
else (big-endian, a truncated or odd buffer) raises :class:`Odd`, and the
codec falls back to :class:`RawDecoder` and the message functions, which
decide exactly as they do for a message object.  Writers build the bytes a
node publishes; a test holds each to what rclpy serialises.  Alignment is
relative to the CDR body, after the 4-byte encapsulation; padding is zero.
"""

from __future__ import annotations

import functools
import struct
from typing import Any

from builtin_interfaces.msg import Time
from rosbags.serde import SerdeError

from .frames import Reason
from .types import typestore

__all__ = ["ENCAPSULATION", "FAST_ERRORS", "Odd", "RawDecoder", "align", "begin", "body", "decoder", "header_fields",
           "put_string", "string"]

CDR_LE = b"\x00\x01"
ENCAPSULATION = CDR_LE + b"\x00\x00"          # CDR little-endian, no options
U32 = struct.Struct("<I")
STAMP = struct.Struct("<iI")


class RawDecoder:
    """Decodes the CDR bytes of a raw subscription into a message with the ROS fields.

    rclpy builds a received message through the generated Python classes,
    whose constructors and checked setters dominate (37 us for an Odometry);
    rosbags' CDR deserializer (the typestore of :mod:`.types`, which also
    knows ``coverage_interfaces``) builds plain dataclasses with the same
    field names in 15 us.  Every parser of the interface reads either kind.

    Parameters
    ----------
    msg_type : type
        The rclpy message class the topic carries (``nav_msgs.msg.Odometry``).
    """

    def __init__(self, msg_type: type) -> None:
        package = msg_type.__module__.split(".")[0]
        self.type_name = f"{package}/msg/{msg_type.__name__}"
        self._deserialize = typestore().deserialize_cdr

    def __call__(self, data: bytes) -> tuple[Any | None, Reason]:
        """``(message, None)``, or ``(None, reason)`` for bytes that are not a ``type_name``."""
        try:
            return self._deserialize(data, self.type_name), None
        except SerdeError as err:
            return None, f"undecodable {self.type_name}: {' '.join(str(err).split())}"


class Odd(ValueError):
    """Not the plain layout the fast path reads (the caller falls back to RawDecoder)."""


#: what a fast parser raises on bytes it does not read (the caller falls back to RawDecoder)
FAST_ERRORS = (Odd, struct.error, ValueError, UnicodeDecodeError)


@functools.cache
def decoder(msg_type: type) -> RawDecoder:
    """The (cached) :class:`RawDecoder` of a message class."""
    return RawDecoder(msg_type)


def body(data: bytes) -> memoryview:
    """The CDR body after the encapsulation header; :class:`Odd` unless little-endian."""
    if data[:2] != CDR_LE:
        raise Odd("not CDR little-endian")
    return memoryview(data)[4:]


def string(buf: memoryview, off: int) -> tuple[str, int]:
    """The string at ``off`` (aligned to 4) and the offset after it."""
    off = (off + 3) & ~3
    (n,) = U32.unpack_from(buf, off)
    end = off + 4 + n
    if n == 0 or end > len(buf) or buf[end - 1] != 0:
        raise Odd("string")
    return bytes(buf[off + 4:end - 1]).decode("utf-8"), end


def header_fields(buf: memoryview) -> tuple[int, int, str, int]:
    """``(sec, nanosec, frame_id, offset after)`` of the ``std_msgs/Header`` a body starts with."""
    sec, nanosec = STAMP.unpack_from(buf, 0)
    frame_id, off = string(buf, 8)
    return sec, nanosec, frame_id, off


def begin(stamp: Time, frame_id: str) -> bytearray:
    """Encapsulation (CDR little-endian) and a ``std_msgs/Header``."""
    out = bytearray(ENCAPSULATION)
    out += STAMP.pack(int(stamp.sec), int(stamp.nanosec))
    put_string(out, frame_id)
    return out


def put_string(out: bytearray, text: str) -> None:
    """Append a CDR string (aligned to 4, NUL-terminated)."""
    raw = text.encode("utf-8") + b"\x00"
    align(out, 4)
    out += U32.pack(len(raw)) + raw


def align(out: bytearray, n: int) -> None:
    """Pad ``out`` with zeros to a multiple of ``n`` bytes of the body."""
    out += bytes(-(len(out) - 4) % n)
