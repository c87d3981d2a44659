"""Visualisation: RViz markers of the coverage state and the density as an ``OccupancyGrid``."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import shapely
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Quaternion, Vector3
from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ..core.partition import voronoi_cells
from .frames import header

__all__ = ["coverage_markers", "density_grid", "grid_to_density"]

_BLACK = ColorRGBA(r=0.0, g=0.0, b=0.0, a=1.0)
_BLUE = ColorRGBA(r=0.1, g=0.3, b=0.9, a=0.8)
_RED = ColorRGBA(r=0.9, g=0.1, b=0.1, a=1.0)
_GREEN = ColorRGBA(r=0.1, g=0.7, b=0.2, a=1.0)
_ORANGE = ColorRGBA(r=1.0, g=0.55, b=0.0, a=0.5)


def density_grid(density: np.ndarray, *, inside: np.ndarray, origin: Sequence[float], resolution: float,
                 stamp: Time, frame_id: str) -> OccupancyGrid:
    """``nav_msgs/OccupancyGrid`` of a density raster, scaled to 0..100 by its maximum.

    Cells outside the workspace are -1 (unknown).  Row-major from the lower-left
    cell, as the core's Raster.
    """
    d = np.nan_to_num(np.asarray(density, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    ny, nx = d.shape
    top = float(d.max()) if d.size else 0.0
    scaled = np.rint(100.0 * d / top) if top > 0 else np.zeros_like(d)
    cells = np.where(np.asarray(inside, dtype=bool), np.clip(scaled, 0, 100), -1).astype(np.int8)
    msg = OccupancyGrid(header=header(stamp, frame_id))
    msg.info.map_load_time = stamp
    msg.info.resolution = float(resolution)
    msg.info.width = nx
    msg.info.height = ny
    msg.info.origin.position = Point(x=float(origin[0]), y=float(origin[1]), z=0.0)
    msg.info.origin.orientation = Quaternion(w=1.0)
    msg.data = cells.ravel()
    return msg


def grid_to_density(msg: OccupancyGrid) -> tuple[np.ndarray, np.ndarray, float]:
    """Density scaled 0..1 ``(ny, nx)`` (unknown cells 0), origin ``(2,)`` and resolution of a grid."""
    cells = np.asarray(msg.data, dtype=np.int8).reshape(msg.info.height, msg.info.width).astype(float)
    origin = np.array([msg.info.origin.position.x, msg.info.origin.position.y])
    return np.where(cells < 0, 0.0, cells / 100.0), origin, float(msg.info.resolution)


def _marker(*, ns: str, mid: int, mtype: int, stamp: Time, frame_id: str, scale: float, color: ColorRGBA,
            points: np.ndarray | None = None) -> Marker:
    m = Marker(header=header(stamp, frame_id), ns=ns, id=mid, type=mtype, action=Marker.ADD)
    m.pose.orientation = Quaternion(w=1.0)
    m.scale = Vector3(x=scale, y=scale, z=scale)
    m.color = color
    if points is not None:
        m.points = [Point(x=float(x), y=float(y), z=0.0) for x, y in points]
    return m


def _exterior(geom: shapely.Geometry) -> np.ndarray:
    if shapely.is_empty(geom):
        return np.zeros((0, 2))
    if isinstance(geom, shapely.Polygon):
        return np.asarray(geom.exterior.coords)[:, :2]
    parts = [g for g in shapely.get_parts(geom) if isinstance(g, shapely.Polygon) and not g.is_empty]
    return np.asarray(max(parts, key=lambda g: g.area).exterior.coords)[:, :2] if parts else np.zeros((0, 2))


def coverage_markers(*, positions: np.ndarray, workspace: Sequence[Sequence[float]], centroids: np.ndarray,
                     goals: np.ndarray, sensor_radius: float, detected_cells: np.ndarray, resolution: float,
                     stamp: Time, frame_id: str) -> MarkerArray:
    """RViz markers of the coverage state.

    Namespaces: ``voronoi`` (cells clipped to the workspace, LINE_STRIP per
    agent), ``sensor`` (disk footprints, LINE_STRIP per agent), ``centroids``
    and ``goals`` (SPHERE_LIST), ``detected`` (CUBE_LIST of detected cells).

    Parameters
    ----------
    positions, centroids, goals : (N, 2) float
    workspace : (V, 2) float
    sensor_radius : float
    detected_cells : (K, 2) float
        Centres of the detected raster cells.
    resolution : float
        Their side (m).
    stamp : builtin_interfaces/Time
    frame_id : str
    """
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    out = MarkerArray()
    delete_all = Marker(header=header(stamp, frame_id), action=Marker.DELETEALL)
    out.markers.append(delete_all)
    for i, cell in enumerate(voronoi_cells(pos, workspace)):
        ring = _exterior(cell)
        if len(ring):
            out.markers.append(_marker(ns="voronoi", mid=i, mtype=Marker.LINE_STRIP, stamp=stamp,
                                       frame_id=frame_id, scale=0.03, color=_BLACK, points=ring))
    ang = np.linspace(0.0, 2.0 * math.pi, 33)
    circle = sensor_radius * np.column_stack([np.cos(ang), np.sin(ang)])
    for i, p in enumerate(pos):
        out.markers.append(_marker(ns="sensor", mid=i, mtype=Marker.LINE_STRIP, stamp=stamp, frame_id=frame_id,
                                   scale=0.02, color=_BLUE, points=p + circle))
    for ns, pts, color in (("centroids", centroids, _RED), ("goals", goals, _GREEN)):
        arr = np.asarray(pts, dtype=float).reshape(-1, 2)
        arr = arr[np.all(np.isfinite(arr), axis=1)]
        out.markers.append(_marker(ns=ns, mid=0, mtype=Marker.SPHERE_LIST, stamp=stamp, frame_id=frame_id,
                                   scale=0.12, color=color, points=arr))
    cells = np.asarray(detected_cells, dtype=float).reshape(-1, 2)
    det = _marker(ns="detected", mid=0, mtype=Marker.CUBE_LIST, stamp=stamp, frame_id=frame_id,
                  scale=float(resolution), color=_ORANGE, points=cells)
    det.scale.z = 0.01
    out.markers.append(det)
    return out
