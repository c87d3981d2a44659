"""Errors raised by the bag subpackage.

Every error subclasses a built-in as well as :class:`BagError`, so a caller can
catch what it expects (``FileNotFoundError`` for a missing bag, ``ValueError``
for a damaged one) without importing this module.  :class:`UnknownTypeError` is the
interface layer's (the typestore raises it), re-exported here.  Every message is one line
and names the path it is about.
"""

from __future__ import annotations

from ..core.errors import CoverageError
from ..interface.errors import UnknownTypeError

__all__ = [
    "BagError",
    "BagExistsError",
    "BagFormatError",
    "BagNotFoundError",
    "BagWriteError",
    "UnknownTypeError",
]


class BagError(CoverageError):
    """Base class of every error the bag subpackage raises on purpose."""


class BagNotFoundError(BagError, FileNotFoundError):
    """The bag directory or file does not exist."""


class BagExistsError(BagError, FileExistsError):
    """The writer's target directory exists already and is not empty."""


class BagFormatError(BagError, ValueError):
    """A path is not a rosbag2/MCAP bag, or the bag is damaged.

    A damaged bag (for example one whose recorder was SIGKILLed) can usually
    be repaired with :func:`coverage_controller.bag.recover`.
    """


class BagWriteError(BagError, RuntimeError):
    """The writer was used wrongly (closed, unknown topic, type mismatch)."""

