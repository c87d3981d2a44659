"""Errors of the interface layer (message types and codecs).

Each subclasses a built-in as well as :class:`InterfaceError` (itself a
:class:`~coverage_controller.core.errors.CoverageError`), so callers can catch
what they expect; messages are one line.  Codecs never raise for bad message
contents: they return a one-line reason instead (:data:`.frames.Reason`).
"""

from __future__ import annotations

from ..core.errors import CoverageError

__all__ = ["DefinitionError", "InterfaceError", "UnknownTypeError"]


class InterfaceError(CoverageError):
    """Base class of every error the interface layer raises on purpose."""


class UnknownTypeError(InterfaceError, LookupError):
    """A message type is not in the typestore (neither ROS 2 Jazzy nor ``coverage_interfaces``)."""


class DefinitionError(InterfaceError, ValueError):
    """A ``.msg`` definition of ``coverage_interfaces`` does not parse."""
