"""The detected and explored maps in a file, so that a restarted controller resumes where it was.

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
from pathlib import Path

import numpy as np

from .detected import DetectedMap
from .errors import StateError
from .grid import Raster

__all__ = ["load_maps", "save_maps"]

_FORMAT = 1


def _geometry(raster: Raster) -> np.ndarray:
    """Origin (x, y), resolution and shape (rows, columns) of a raster, as floats."""
    return np.array([float(raster.origin[0]), float(raster.origin[1]), float(raster.resolution),
                     float(raster.shape[0]), float(raster.shape[1])])


def save_maps(path: str | Path, detected_map: DetectedMap, *, t: float, scenario: str = "") -> None:
    """Write the map's ``detected`` and ``explored`` rasters (and the time ``t``, s, and the scenario's name) to
    ``path`` atomically.

    Raises
    ------
    OSError
        The file cannot be written (the old one, if any, is left as it was).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with tmp.open("wb") as f:
        np.savez(f, format=np.array(_FORMAT), t=np.array(float(t)), scenario=np.array(str(scenario)),
                 fine=_geometry(detected_map.fine), coarse=_geometry(detected_map.coarse),
                 detected=np.packbits(detected_map.detected.ravel()),
                 explored=np.packbits(detected_map.explored.ravel()))
    os.replace(tmp, path)


def load_maps(path: str | Path, detected_map: DetectedMap, *, scenario: str = "") -> float:
    """Set the map's ``detected`` and ``explored`` rasters from a file of :func:`save_maps`; returns its time.

    A checkpoint of another scenario (its name, when both are given) is refused like one of other rasters.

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
            if int(z["format"]) != _FORMAT:
                raise StateError(f"{path}: checkpoint format {int(z['format'])}, expected {_FORMAT}")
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
    except FileNotFoundError:
        raise
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise StateError(f"{path}: not a controller checkpoint ({' '.join(str(exc).split())})") from None
    detected_map.detected = det.reshape(detected_map.detected.shape)
    detected_map.explored = expl.reshape(detected_map.explored.shape)
    return t
