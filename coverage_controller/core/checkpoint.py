"""The detected and explored maps, and the allocation's seats, in a file: a restarted controller resumes
where it was.

The controller node writes :func:`save_maps` every ``checkpoint_period`` while
its map changes and reads :func:`load_maps` when it starts.  A file of its own,
not the bag: a controller restarts without a recorder too, and the bag is an
open file of another process.  The file is an ``.npz`` (bit-packed rasters and
the rasters' geometry), written to a temporary name and renamed over the old
one, so a crash leaves either the previous file or the new one, never half of
one; it is not fsync'ed (a process crash keeps the OS's cache: what the rename
covers is a killed controller, not a power cut).
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .detected import DetectedMap
from .errors import StateError
from .grid import Raster

__all__ = ["Resumed", "load_maps", "save_maps"]

#: 2: the evidence of each cell (sparse: the flat indices and values of the cells whose evidence is not 0) beside
#: the detected bits; 1 (read still): the detected bits alone, each detected cell taken as hit once
_FORMAT = 2
_READ_FORMATS = (1, 2)


def _geometry(raster: Raster) -> np.ndarray:
    """Origin (x, y), resolution and shape (rows, columns) of a raster, as floats."""
    return np.array([float(raster.origin[0]), float(raster.origin[1]), float(raster.resolution),
                     float(raster.shape[0]), float(raster.shape[1])])


def save_maps(path: str | Path, detected_map: DetectedMap, *, t: float, scenario: str = "",
              seats: np.ndarray | None = None, agents: Sequence[str] = ()) -> None:
    """Write the map's ``detected``, ``evidence`` and ``explored`` rasters (and the time ``t``, s, and the
    scenario's name) to ``path`` atomically.

    ``seats`` : (N,) int, optional
        The allocation's seats (:attr:`~.controller.CoverageController.seats`) of the agents named
        ``agents``, in that order: without them a restarted controller allocates afresh, and an agent that
        covered a target may be sent exploring.

    Raises
    ------
    OSError
        The file cannot be written (the old one, if any, is left as it was).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    arrays: dict[str, np.ndarray] = {
        "format": np.array(_FORMAT), "t": np.array(float(t)), "scenario": np.array(str(scenario)),
        "fine": _geometry(detected_map.fine), "coarse": _geometry(detected_map.coarse),
        "detected": np.packbits(detected_map.detected.ravel()), "explored": np.packbits(detected_map.explored.ravel())}
    ev = detected_map.evidence.ravel()
    held = np.flatnonzero(ev)
    arrays["evidence_index"] = held.astype(np.int64)
    arrays["evidence_value"] = ev[held].astype(np.int16)
    if seats is not None:
        arrays["seats"] = np.asarray(seats, dtype=np.int64)
        arrays["agents"] = np.array([str(a) for a in agents], dtype=str)
    with tmp.open("wb") as f:
        # (numpy 2's stubs take **arrays as possibly its allow_pickle, which numpy 1.26, Ubuntu 24.04's, lacks)
        np.savez(f, **arrays)  # type: ignore[arg-type]
    os.replace(tmp, path)


class Resumed(NamedTuple):
    """What :func:`load_maps` read besides the maps.

    Attributes
    ----------
    t : float
        When the checkpoint was written (s, the controller's clock).
    seats : (N,) int or None
        The seats of the agents asked for; None when the file has none, or has them for other agents.
    """

    t: float
    seats: np.ndarray | None


def load_maps(path: str | Path, detected_map: DetectedMap, *, scenario: str = "",
              agents: Sequence[str] = ()) -> Resumed:
    """Set the map's ``detected`` (and evidence) and ``explored`` rasters from a file of :func:`save_maps`.

    A file of format 1 (detected bits, no evidence) is read with each detected cell's evidence as one hit.

    A checkpoint of another scenario (its name, when both are given) is refused like one of other rasters.
    Its seats come back when they are of ``agents`` (the same names in the same order).

    Raises
    ------
    FileNotFoundError
        No such file.
    StateError
        The file is not one of :func:`save_maps`, or its rasters are not this
        map's (another workspace or resolution): one line, the map unchanged.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            fmt = int(z["format"])
            if fmt not in _READ_FORMATS:
                raise StateError(f"{path}: checkpoint format {fmt}, expected one of "
                                 f"{', '.join(map(str, _READ_FORMATS))}")
            theirs = str(z["scenario"])
            if scenario and theirs and theirs != scenario:
                raise StateError(f"{path}: a checkpoint of scenario {theirs!r}, not {scenario!r}")
            for name, raster in (("fine", detected_map.fine), ("coarse", detected_map.coarse)):
                if not np.allclose(z[name], _geometry(raster), rtol=0.0, atol=1e-9):
                    raise StateError(f"{path}: the {name} raster of the checkpoint is not this controller's "
                                     "(another workspace or resolution)")
            t = float(z["t"])
            det = np.unpackbits(z["detected"], count=detected_map.detected.size).astype(bool)
            expl = np.unpackbits(z["explored"], count=detected_map.explored.size).astype(bool)
            evidence = None
            if fmt >= 2:
                index, value = np.asarray(z["evidence_index"]), np.asarray(z["evidence_value"])
                if (index.shape != value.shape or index.ndim != 1 or not np.issubdtype(index.dtype, np.integer)
                        or not np.issubdtype(value.dtype, np.integer)
                        or np.any((index < 0) | (index >= detected_map.detected.size))):
                    raise StateError(f"{path}: its evidence is not of cells of this map")
                evidence = np.zeros(detected_map.detected.size, dtype=np.int64)
                evidence[index] = value
            seats = None
            if "seats" in z.files and [str(a) for a in z["agents"]] == [str(a) for a in agents]:
                seats = np.asarray(z["seats"], dtype=np.intp)
                if seats.shape != (len(agents),) or np.any((seats < -1) | (seats >= detected_map.detected.size)):
                    raise StateError(f"{path}: its seats are not cells of this map")
    except (FileNotFoundError, StateError):
        raise
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise StateError(f"{path}: not a controller checkpoint ({' '.join(str(exc).split())})") from None
    if evidence is None:
        detected_map.detected = det.reshape(detected_map.detected.shape)
    else:
        detected_map.set_evidence(evidence.reshape(detected_map.detected.shape))
    detected_map.explored = expl.reshape(detected_map.explored.shape)
    return Resumed(t, seats)
