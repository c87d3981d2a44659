"""Maps the ROS way: a map_server YAML + PGM/PNG file, and ``nav_msgs/OccupancyGrid``.

:func:`load_map_file` reads a map as nav2's ``map_server`` does
(``nav2_map_server/src/map_io.cpp``, ``loadMapYaml`` and ``loadMapFromFile``):

- the YAML's keys ``image`` (relative to the YAML's folder unless absolute),
  ``resolution``, ``origin`` (``[x, y, yaw]``), ``free_thresh``,
  ``occupied_thresh`` and ``negate`` (0/1 or a boolean) are required, ``mode``
  (``trinary``, ``scale``, ``raw``) defaults to ``trinary``;
- a pixel's ``shade`` is the mean of its red, green and blue channels on a
  0..1 scale (in ``trinary`` mode, an image with alpha averages the opacity
  in too); ``occ = shade`` when ``negate``, else ``1 - shade``;
- ``trinary``: ``occ > occupied_thresh`` is 100, ``occ < free_thresh`` is 0,
  anything else -1; ``scale``: a pixel that is not opaque is -1, then as
  trinary but the values between the thresholds are
  ``rint((occ - free) / (occupied - free) * 100)``; ``raw``:
  ``round(shade * 255)`` when it is 0..100, else -1;
- the image's top row is the map's last row (the OccupancyGrid starts at the
  bottom left).

Beyond what map_server checks, a map whose numbers cannot be used is refused
with one line (:class:`~coverage_controller.core.world_map.MapError`): a
missing image, a resolution that is not a positive finite number, an origin
that is not finite, a rotated origin, thresholds outside 0..1, no free cell.

:func:`save_map_file` writes a map in trinary mode with map_saver's pixels
(free 254, occupied 0, unknown 205) and ROS 1 map_saver's thresholds
(free 0.196, occupied 0.65): with nav2's default free threshold of 0.25 an
unknown pixel (205, occ 0.196) would read back as free.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from nav_msgs.msg import OccupancyGrid
from PIL import Image, UnidentifiedImageError

from ..core.config import ScenarioConfig
from ..core.errors import ScenarioError
from ..core.world_map import MapError, MapSettings, WorldMap, rasterise_obstacles
from .frames import header, yaw_of, yaw_to_quaternion

__all__ = ["MAP_MODES", "MapFile", "load_map_file", "map_to_occupancy_grid", "occupancy_grid_to_map",
           "read_map_yaml", "save_map_file", "scenario_world", "with_map_file"]

MAP_MODES = ("trinary", "scale", "raw")


@dataclass(frozen=True)
class MapFile:
    """What a map_server YAML says, and the OccupancyGrid values its image gives.

    Attributes
    ----------
    image : Path
        The image file, resolved against the YAML's folder.
    resolution : float
    origin : (3,) float
        ``x, y, yaw`` of the lower-left pixel.
    negate : bool
    occupied_thresh, free_thresh : float
    mode : str
        One of :data:`MAP_MODES`.
    values : (height, width) int8 or None
        OccupancyGrid values, row 0 at the bottom; None until the image is read.
    """

    image: Path
    resolution: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str
    values: np.ndarray | None = None

    def world_map(self, *, free_max: int = 0, unknown_free: bool = False) -> WorldMap:
        """The core's map of this file (its image must have been read)."""
        if self.values is None:
            raise MapError(f"map: {self.image}: image not read")
        h, w = self.values.shape
        return WorldMap.from_occupancy(self.values, width=w, height=h, resolution=self.resolution,
                                       origin=self.origin[:2], yaw=self.origin[2], free_max=free_max,
                                       unknown_free=unknown_free)


def _number(doc: Mapping[str, Any], key: str, where: str) -> float:
    if key not in doc:
        raise MapError(f"{where}: missing key '{key}'")
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MapError(f"{where}: '{key}' must be a number, got {v!r}")
    return float(v)


def read_map_yaml(path: str | os.PathLike[str]) -> MapFile:
    """The metadata of a map_server YAML (the image is not read: :func:`load_map_file` reads both).

    Raises
    ------
    MapError
        A YAML that cannot be read, a key missing or of the wrong kind, a value that cannot be used.
    """
    where = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise MapError(f"{where}: cannot read the map file ({e.__class__.__name__}: {e})") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise MapError(f"{where}: not YAML ({' '.join(str(e).split())})") from None
    if not isinstance(doc, dict):
        raise MapError(f"{where}: a map file is a YAML mapping (image, resolution, origin, ...)")
    image = doc.get("image")
    if not isinstance(image, str) or not image:
        raise MapError(f"{where}: 'image' must be a non-empty file name, got {image!r}")
    image_path = Path(image) if os.path.isabs(image) else Path(path).parent / image
    resolution = _number(doc, "resolution", where)
    if not math.isfinite(resolution) or resolution <= 0.0:
        raise MapError(f"{where}: resolution must be a positive finite number of metres, got {doc['resolution']!r}")
    origin = doc.get("origin")
    if not isinstance(origin, list) or len(origin) != 3 \
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in origin):
        raise MapError(f"{where}: 'origin' must be three numbers [x, y, yaw], got {origin!r}")
    org = (float(origin[0]), float(origin[1]), float(origin[2]))
    if not all(math.isfinite(v) for v in org):
        raise MapError(f"{where}: origin must be finite, got {list(org)}")
    free = _number(doc, "free_thresh", where)
    occupied = _number(doc, "occupied_thresh", where)
    for key, v in (("free_thresh", free), ("occupied_thresh", occupied)):
        if not (math.isfinite(v) and 0.0 <= v <= 1.0):
            raise MapError(f"{where}: {key} must be in 0..1, got {v!r}")
    mode = doc.get("mode", "trinary")
    if mode not in MAP_MODES:
        raise MapError(f"{where}: mode must be one of {', '.join(MAP_MODES)}, got {mode!r}")
    if "negate" not in doc:
        raise MapError(f"{where}: missing key 'negate'")
    negate = doc["negate"]
    if isinstance(negate, bool):
        neg = negate
    elif isinstance(negate, int):
        neg = negate != 0
    else:
        raise MapError(f"{where}: 'negate' must be 0, 1 or a boolean, got {negate!r}")
    if mode == "scale" and not free < occupied:
        raise MapError(f"{where}: free_thresh must be below occupied_thresh in scale mode, "
                       f"got {free} and {occupied}")
    return MapFile(image=image_path, resolution=resolution, origin=org, negate=neg, occupied_thresh=occupied,
                   free_thresh=free, mode=str(mode))


def _pixels(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Shade 0..1 of every pixel (H, W) (mean of red, green and blue), and the opacity 0..1 (H, W) or None."""
    try:
        with Image.open(path) as img:
            img.load()
            mode = img.mode
            if mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(img, dtype=np.float64)
                top = 65535.0 if mode.startswith("I;16") or arr.max(initial=0) > 255 else 255.0
                return arr / top, None
            has_alpha = mode in ("RGBA", "LA", "PA") or (mode == "P" and "transparency" in img.info)
            rgba = np.asarray(img.convert("RGBA"), dtype=np.float64) / 255.0
    except FileNotFoundError:
        raise MapError(f"map image {path}: no such file") from None
    except (OSError, UnidentifiedImageError, ValueError) as e:
        raise MapError(f"map image {path}: cannot read it ({' '.join(str(e).split())})") from None
    shade = rgba[..., :3].mean(axis=2)
    return shade, (rgba[..., 3] if has_alpha else None)


def _values(meta: MapFile, shade: np.ndarray, alpha: np.ndarray | None) -> np.ndarray:
    """OccupancyGrid values (H, W), image row order, by map_server's rules."""
    if meta.mode == "trinary" and alpha is not None:
        shade = (3.0 * shade + alpha) / 4.0                 # map_server averages the opacity in
    occ = shade if meta.negate else 1.0 - shade
    out = np.full(shade.shape, -1, dtype=np.int8)
    if meta.mode == "raw":
        pct = np.round(shade * 255.0)
        ok = (pct >= 0) & (pct <= 100)
        out[ok] = pct[ok].astype(np.int8)
        return out
    occupied = meta.occupied_thresh < occ
    free = occ < meta.free_thresh
    out[occupied] = 100
    out[free & ~occupied] = 0
    if meta.mode == "scale":
        mid = ~occupied & ~free
        out[mid] = np.rint((occ[mid] - meta.free_thresh) / (meta.occupied_thresh - meta.free_thresh)
                           * 100.0).astype(np.int8)
        if alpha is not None:
            out[alpha < 1.0] = -1
    return out


def load_map_file(path: str | os.PathLike[str]) -> MapFile:
    """A map_server YAML and its image: :class:`MapFile` with ``values`` (row 0 at the bottom).

    Raises
    ------
    MapError
        Anything :func:`read_map_yaml` refuses, an image that is missing or unreadable.
    """
    meta = read_map_yaml(path)
    shade, alpha = _pixels(meta.image)
    values = _values(meta, shade, alpha)[::-1].copy()
    values.setflags(write=False)
    return MapFile(image=meta.image, resolution=meta.resolution, origin=meta.origin, negate=meta.negate,
                   occupied_thresh=meta.occupied_thresh, free_thresh=meta.free_thresh, mode=meta.mode,
                   values=values)


def save_map_file(world: WorldMap, yaml_path: str | os.PathLike[str], *, image_name: str | None = None) -> Path:
    """Write ``world`` in trinary mode: a PGM (free 254, solid 0, unknown 205) and a YAML; its path.

    What reads back is the map's free / solid / unknown, not values between 1 and 99.
    """
    yp = Path(yaml_path)
    name = image_name or yp.with_suffix(".pgm").name
    occ = world.occupancy
    pix = np.full(occ.shape, 205, dtype=np.uint8)
    pix[world.free & (occ >= 0)] = 254
    pix[~world.free & (occ >= 0)] = 0
    Image.fromarray(pix[::-1].copy(), mode="L").save(yp.parent / name)
    # the shortest decimal of the float32 resolution (0.05, not 0.05000000074505806), as map_saver writes it
    doc = {"image": name, "mode": "trinary", "resolution": float(str(np.float32(world.resolution))),
           "origin": [float(world.origin[0]), float(world.origin[1]), 0.0], "negate": 0,
           "occupied_thresh": 0.65, "free_thresh": 0.196}
    yp.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return yp


def occupancy_grid_to_map(msg: OccupancyGrid, *, free_max: int = 0, unknown_free: bool = False) -> WorldMap:
    """The core's map of a ``nav_msgs/OccupancyGrid`` (the frame is the caller's to check).

    Raises
    ------
    MapError
        A grid whose size, resolution, origin or values cannot be used, a rotated one, one without a free cell.
    """
    info = msg.info
    q = info.origin.orientation
    yaw, why = yaw_of(q.x, q.y, q.z, q.w)
    if yaw is None:
        raise MapError(f"map: origin {why}")
    data = np.asarray(msg.data, dtype=np.int8)
    return WorldMap.from_occupancy(data, width=int(info.width), height=int(info.height),
                                   resolution=float(info.resolution),
                                   origin=(float(info.origin.position.x), float(info.origin.position.y)),
                                   yaw=yaw, free_max=free_max, unknown_free=unknown_free)


def map_to_occupancy_grid(world: WorldMap, *, stamp: Time, frame_id: str) -> OccupancyGrid:
    """``nav_msgs/OccupancyGrid`` of a map (its values as they are, row 0 at the bottom)."""
    msg = OccupancyGrid(header=header(stamp, frame_id))
    ny, nx = world.shape
    msg.info.map_load_time = stamp
    msg.info.resolution = float(world.resolution)
    msg.info.width = nx
    msg.info.height = ny
    msg.info.origin.position = Point(x=float(world.origin[0]), y=float(world.origin[1]), z=0.0)
    msg.info.origin.orientation = yaw_to_quaternion(0.0)
    msg.data = world.occupancy.ravel()
    return msg


def with_map_file(scenario: ScenarioConfig, map_file: str | Path, settings: MapSettings | None = None
                  ) -> ScenarioConfig:
    """``scenario`` with the walls of a map_server YAML instead of its own map or obstacles ('' = unchanged)."""
    if not str(map_file):
        return scenario if settings is None else replace(scenario, map_settings=settings)
    return replace(scenario, map_file=str(Path(map_file).expanduser().resolve()), obstacles=(),
                   map_settings=settings if settings is not None else scenario.map_settings)


def scenario_world(scenario: ScenarioConfig) -> WorldMap | None:
    """The scenario's walls as a map: its map_server map, or its obstacle polygons rasterised; None: neither.

    Raises
    ------
    MapError
        The map does not load (one line).
    ScenarioError
        Both a map and obstacles.
    """
    s = scenario.map_settings
    if scenario.map_file and scenario.obstacles:
        raise ScenarioError("obstacles", "give a map or obstacles, not both")
    if scenario.map_file:
        return load_map_file(scenario.map_file).world_map(free_max=s.free_max, unknown_free=s.unknown_free)
    if scenario.obstacles:
        return rasterise_obstacles(workspace=scenario.workspace, obstacles=scenario.obstacles,
                                   resolution=s.resolution)
    return None
