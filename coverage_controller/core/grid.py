"""A raster over the workspace: cell centres, the inside mask, window look-ups.

Numerical integration over the workspace (mass, centroid, cost) is a sum over
cell centres times the cell area; a cell belongs to the workspace when its
centre is inside the polygon.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

__all__ = ["Raster"]


@dataclass(frozen=True, eq=False)
class Raster:
    """Square cells of side ``resolution`` covering the workspace's bounding box.

    Attributes
    ----------
    origin : (2,) float
        Lower-left corner of cell (0, 0).
    resolution : float
        Cell side in metres.
    shape : (ny, nx)
    inside : (ny, nx) bool
        Cells whose centre lies in the workspace.
    """

    origin: np.ndarray
    resolution: float
    shape: tuple[int, int]
    inside: np.ndarray

    @classmethod
    def over(cls, polygon: Sequence[Sequence[float]], resolution: float) -> Raster:
        poly = shapely.Polygon(polygon)
        xmin, ymin, xmax, ymax = poly.bounds
        nx = max(1, int(np.ceil((xmax - xmin) / resolution - 1e-9)))
        ny = max(1, int(np.ceil((ymax - ymin) / resolution - 1e-9)))
        origin = np.array([xmin, ymin], dtype=float)
        xs = origin[0] + (np.arange(nx) + 0.5) * resolution
        ys = origin[1] + (np.arange(ny) + 0.5) * resolution
        gx, gy = np.meshgrid(xs, ys)
        inside = np.asarray(shapely.contains_xy(poly, gx, gy), dtype=bool)
        inside.setflags(write=False)
        return cls(origin=origin, resolution=float(resolution), shape=(ny, nx), inside=inside)

    @property
    def cell_area(self) -> float:
        return self.resolution * self.resolution

    @property
    def xs(self) -> np.ndarray:
        return self.origin[0] + (np.arange(self.shape[1]) + 0.5) * self.resolution

    @property
    def ys(self) -> np.ndarray:
        return self.origin[1] + (np.arange(self.shape[0]) + 0.5) * self.resolution

    def centres(self, flat_index: np.ndarray) -> np.ndarray:
        """Cell centres ``(K, 2)`` of flat (row-major) indices."""
        iy, ix = np.divmod(np.asarray(flat_index), self.shape[1])
        return np.column_stack([self.origin[0] + (ix + 0.5) * self.resolution,
                                self.origin[1] + (iy + 0.5) * self.resolution])

    def window(self, centre: np.ndarray, radius: float | Sequence[float]) -> tuple[slice, slice]:
        """Row and column slices of the cells whose centres may lie within ``radius`` of ``centre``."""
        rx, ry = ((float(radius), float(radius)) if isinstance(radius, (int, float, np.floating))
                  else (radius[0], radius[1]))
        h = self.resolution
        c0 = int(np.floor((centre[0] - rx - self.origin[0]) / h))
        c1 = int(np.ceil((centre[0] + rx - self.origin[0]) / h)) + 1
        r0 = int(np.floor((centre[1] - ry - self.origin[1]) / h))
        r1 = int(np.ceil((centre[1] + ry - self.origin[1]) / h)) + 1
        ny, nx = self.shape
        return slice(min(max(r0, 0), ny), min(max(r1, 0), ny)), slice(min(max(c0, 0), nx), min(max(c1, 0), nx))

    def index_of(self, points: np.ndarray) -> np.ndarray:
        """Flat index of the cell containing each point ``(K, 2)``, clipped to the raster."""
        pts = np.asarray(points, dtype=float)
        # np.minimum(np.maximum()) rather than np.clip, whose Python wrapper costs ~5 us a call on a few points
        ix = np.minimum(np.maximum(((pts[:, 0] - self.origin[0]) / self.resolution).astype(int), 0), self.shape[1] - 1)
        iy = np.minimum(np.maximum(((pts[:, 1] - self.origin[1]) / self.resolution).astype(int), 0), self.shape[0] - 1)
        return iy * self.shape[1] + ix
