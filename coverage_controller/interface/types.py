"""The typestore: ROS 2 Jazzy's message types plus our ``coverage_interfaces``.

Nothing here needs rclpy or the generated Python message classes: the custom
types are parsed from the ``.msg`` text with rosbags' ``get_types_from_msg``
and registered on top of rosbags' built-in Jazzy store.  The ``.msg`` files are
looked up, in this order,

1. in the source tree, ``msg_defs/msg`` next to the ``coverage_controller``
   package (a checkout or an editable install);
2. in the ament index, ``share/coverage_interfaces/msg`` (the built interface
   package of an installed workspace);
3. in the ament index, ``share/coverage_controller/msg_defs/msg``.

:func:`message_definition` returns the schema text that goes into an MCAP
``Schema`` record.  It is the concatenation rosbag2 writes: the type's own
definition, then for every dependency a line of 80 ``=``, a line
``MSG: pkg/Name`` and the dependency's definition.  For our own types the text
of the ``.msg`` file is used verbatim (comments included, as rosbag2's
message-definition cache does); for the standard types the definition rosbags
generates from its store (same fields, no comments).
"""

from __future__ import annotations

import functools
import weakref
from pathlib import Path
from typing import TYPE_CHECKING

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import TypesysError

from .errors import DefinitionError, UnknownTypeError

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence

    from rosbags.typesys.store import Typestore

__all__ = [
    "CUSTOM_PACKAGE",
    "custom_type_names",
    "find_msg_dir",
    "load_typestore",
    "message_definition",
    "type_hash",
    "typestore",
]

CUSTOM_PACKAGE = "coverage_interfaces"
_SEPARATOR = "=" * 80
_SOURCE_MSG_DIR = Path(__file__).resolve().parents[2] / "msg_defs" / "msg"
# Original .msg texts of the custom types, per typestore built by load_typestore().
_MSG_TEXTS: weakref.WeakKeyDictionary[Typestore, dict[str, str]] = weakref.WeakKeyDictionary()


def _ament_share(package: str) -> Path | None:
    """Return the share directory of ``package`` from the ament index, or None."""
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        return None
    try:
        return Path(get_package_share_directory(package))
    except (LookupError, OSError, ValueError):
        # PackageNotFoundError is a KeyError; an unset AMENT_PREFIX_PATH is an OSError.
        return None


def find_msg_dir() -> Path | None:
    """Find the directory holding ``Detection.msg`` and ``CoverageStatus.msg``.

    Returns
    -------
    pathlib.Path or None
        The first candidate directory that contains ``.msg`` files (source
        tree first, then the ament index), or None when there is none.
    """
    candidates: list[Path] = [_SOURCE_MSG_DIR]
    share = _ament_share(CUSTOM_PACKAGE)
    if share is not None:
        candidates.append(share / "msg")
    share = _ament_share("coverage_controller")
    if share is not None:
        candidates.append(share / "msg_defs" / "msg")
    for candidate in candidates:
        if candidate.is_dir() and any(candidate.glob("*.msg")):
            return candidate
    return None


def _custom_texts(msg_dirs: Iterable[Path]) -> dict[str, str]:
    """Read every ``.msg`` file of ``msg_dirs`` into ``{'pkg/msg/Name': text}``."""
    texts: dict[str, str] = {}
    for directory in msg_dirs:
        for path in sorted(Path(directory).glob("*.msg")):
            name = f"{CUSTOM_PACKAGE}/msg/{path.stem}"
            texts.setdefault(name, path.read_text(encoding="utf-8"))
    return texts


def load_typestore(*, msg_dirs: Sequence[Path] | None = None) -> Typestore:
    """Build a new typestore: ROS 2 Jazzy plus the ``coverage_interfaces`` types.

    Parameters
    ----------
    msg_dirs : sequence of pathlib.Path, optional
        Directories of ``.msg`` files of the ``coverage_interfaces`` package;
        by default the one :func:`find_msg_dir` finds (if any).

    Returns
    -------
    rosbags.typesys.store.Typestore
        A fresh store; the custom definition texts are kept on it for
        :func:`message_definition`.

    Raises
    ------
    DefinitionError
        A ``.msg`` file does not parse.
    """
    if msg_dirs is None:
        found = find_msg_dir()
        msg_dirs = [found] if found is not None else []
    store = get_typestore(Stores.ROS2_JAZZY)
    texts = _custom_texts(msg_dirs)
    types = {}
    for name, text in texts.items():
        try:
            types.update(get_types_from_msg(text, name))
        except TypesysError as err:
            msg = f"cannot parse message definition {name}: {err}"
            raise DefinitionError(msg) from err
    store.register(types)
    _MSG_TEXTS[store] = texts
    return store


@functools.cache
def typestore() -> Typestore:
    """Return the shared default typestore (built once; do not register into it).

    Returns
    -------
    rosbags.typesys.store.Typestore
        Jazzy types plus ``coverage_interfaces/msg/Detection`` and
        ``coverage_interfaces/msg/CoverageStatus`` when their ``.msg`` files
        are found.
    """
    return load_typestore()


def custom_type_names(*, store: Typestore | None = None) -> list[str]:
    """Return the ``coverage_interfaces`` types registered on ``store``."""
    store = store if store is not None else typestore()
    return sorted(_MSG_TEXTS.get(store, {}))


def _check_known(store: Typestore, msgtype: str) -> None:
    if msgtype not in store.fielddefs:
        hint = ""
        if msgtype.startswith(f"{CUSTOM_PACKAGE}/"):
            hint = " (no msg_defs/msg directory or ament share/coverage_interfaces/msg found)"
        msg = f"unknown message type {msgtype!r}{hint}"
        raise UnknownTypeError(msg)


def _denormalize(msgtype: str) -> str:
    """``'pkg/msg/Name'`` -> ``'pkg/Name'`` as in rosbag2's ``MSG:`` lines."""
    parts = msgtype.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) == 3 else msgtype


def message_definition(msgtype: str, *, store: Typestore | None = None) -> str:
    """Return the full ``ros2msg`` schema text for ``msgtype``, as rosbag2 writes it.

    Parameters
    ----------
    msgtype : str
        Type name, e.g. ``'nav_msgs/msg/Odometry'``.
    store : Typestore, optional
        Defaults to :func:`typestore`.

    Returns
    -------
    str
        The type's definition followed by every dependency, each introduced by
        80 ``=`` and ``MSG: pkg/Name``.

    Raises
    ------
    UnknownTypeError
        ``msgtype`` is not in the store.
    """
    store = store if store is not None else typestore()
    _check_known(store, msgtype)
    texts: dict[str, str] = _MSG_TEXTS.get(store, {})
    subdefs: dict[str, tuple[str, str]] = {}
    own, _ = store.gendefhash(msgtype, subdefs, ros_version=2)

    def text_of(name: str, generated: str) -> str:
        text = texts.get(name, generated)
        return text if text.endswith("\n") else text + "\n"

    parts = [text_of(msgtype, own)]
    parts.extend(
        f"{_SEPARATOR}\nMSG: {_denormalize(name)}\n{text_of(name, sub[0])}"
        for name, sub in subdefs.items()
    )
    return "".join(parts)


def type_hash(msgtype: str, *, store: Typestore | None = None) -> str:
    """Return the ``RIHS01_...`` type description hash of ``msgtype``.

    Raises
    ------
    UnknownTypeError
        ``msgtype`` is not in the store.
    """
    store = store if store is not None else typestore()
    _check_known(store, msgtype)
    return store.hash_rihs01(msgtype)
