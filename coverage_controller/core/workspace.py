"""The workspace polygon as the controller uses it, convex or not.

A convex workspace is kept by one half-plane barrier per edge (:mod:`.cbf`).
A non-convex one is kept by a barrier per boundary segment,
``h = dist(p, segment) - margin``: this module gives the distances, the
nearest points and the inside test that barrier needs, brings goals that
fall outside a non-convex workspace (the centroid of a non-convex region need
not lie in it) back inside, and routes an agent whose goal is hidden behind
a wall: towards the first corner of the shortest path inside the polygon
(:meth:`Workspace.route`).  See ``docs/safety.md``, "The workspace barrier".
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from .geometry import Segments, finite_pairs

__all__ = ["Workspace", "is_convex"]


def is_convex(polygon: shapely.Polygon) -> bool:
    """Whether a valid polygon is convex (its area equals its hull's, to rounding)."""
    hull = polygon.convex_hull
    return bool(abs(hull.area - polygon.area) <= 1e-9 * max(hull.area, 1.0))


class Workspace:
    """A simple polygon, counter-clockwise: its segments, the inside test, goals brought inside.

    Parameters
    ----------
    vertices : (V, 2) float
        Counter-clockwise, no repeated closing vertex.
    """

    def __init__(self, vertices: Sequence[Sequence[float]] | np.ndarray) -> None:
        v = np.asarray(vertices, dtype=float).reshape(-1, 2)
        self.vertices = v
        self.polygon = shapely.Polygon(v)
        shapely.prepare(self.polygon)
        self.convex = is_convex(self.polygon)
        self.seg_a = v
        self.seg_b = np.roll(v, -1, axis=0)
        self._segments = Segments(self.seg_a, self.seg_b)
        ab = self._segments.ab
        length = np.sqrt(self._segments.ab2)
        #: unit inward normal of each segment (the interior is on the left of a counter-clockwise edge)
        self.inward = np.column_stack([-ab[:, 1], ab[:, 0]]) / length[:, None]
        self._shrunk: dict[float, shapely.Geometry] = {}
        self._graphs: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        # reflex vertices (interior angle > 180 degrees): where shortest paths inside the polygon bend
        before, after = self.seg_a - np.roll(self.seg_a, 1, axis=0), ab
        self.reflex = np.flatnonzero(before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0] < -1e-12)

    @property
    def n_segments(self) -> int:
        return len(self.seg_a)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: strictly inside (a point on the boundary is not)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        return np.asarray(shapely.contains_xy(self.polygon, p[:, 0], p[:, 1]), dtype=bool)

    def segment_distances(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance from each point to each boundary segment, and the nearest point of the segment.

        Parameters
        ----------
        points : (N, 2) float

        Returns
        -------
        dist : (N, V) float
        nearest : (N, V, 2) float
        """
        return self._segments.nearest(points)

    def shrunk(self, clearance: float) -> shapely.Geometry:
        """The workspace shrunk by ``clearance`` (the points at least that far inside); the workspace itself
        when that is empty or ``clearance`` is 0."""
        key = float(clearance)
        geom = self._shrunk.get(key)
        if geom is None:
            geom = self.polygon.buffer(-key) if key > 0 else self.polygon
            if geom.is_empty:
                geom = self.polygon
            shapely.prepare(geom)
            self._shrunk[key] = geom
        return geom

    def bring_inside(self, points: np.ndarray, clearance: float) -> np.ndarray:
        """Each finite point outside the workspace moved to its nearest point at least ``clearance`` inside.

        Points inside (and non-finite rows) are returned as they are, so
        this is the identity on a convex workspace's centroids.

        Parameters
        ----------
        points : (N, 2) float
        clearance : float
            Metres (>= 0).

        Returns
        -------
        (N, 2) float, a new array.
        """
        p = np.array(points, dtype=float).reshape(-1, 2)
        finite = np.all(np.isfinite(p), axis=1)
        out = np.flatnonzero(finite)
        if len(out) == 0:
            return p
        out = out[~self.contains(p[out])]
        if len(out):
            target = self.shrunk(clearance)
            lines = shapely.shortest_line(target, shapely.points(p[out]))
            # the first point of each line lies on the target, the second is the input point
            p[out] = shapely.get_coordinates(lines).reshape(-1, 2, 2)[:, 0]
        return p

    def _waypoint_graph(self, clearance: float) -> tuple[np.ndarray, np.ndarray]:
        """Waypoints (the reflex vertices moved ``clearance`` inwards along their bisectors) and the lengths
        of the shortest paths between them inside the workspace (inf: none), ((R, 2), (R, R))."""
        key = float(clearance)
        got = self._graphs.get(key)
        if got is not None:
            return got
        r = self.reflex
        bis = self.inward[r] + self.inward[r - 1]                  # the two edges' inward normals at the vertex
        bis /= np.maximum(np.linalg.norm(bis, axis=1, keepdims=True), 1e-300)
        way = self.vertices[r] + clearance * bis
        way = way[self.contains(way)]
        k = len(way)
        dist = np.full((k, k), np.inf)
        if k:
            i, j = np.triu_indices(k, 1)
            seen = self._visible(way[i], way[j])
            length = np.linalg.norm(way[i] - way[j], axis=1)
            dist[i[seen], j[seen]] = length[seen]
            dist[j[seen], i[seen]] = length[seen]
            np.fill_diagonal(dist, 0.0)
            for m in range(k):                                     # Floyd-Warshall: R is a few tens at most
                dist = np.minimum(dist, dist[:, m:m + 1] + dist[m:m + 1, :])
        self._graphs[key] = (way, dist)
        return way, dist

    def _visible(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(K,) bool: the segment from ``a[k]`` to ``b[k]`` lies in the (closed) workspace."""
        a, b = np.asarray(a, dtype=float).reshape(-1, 2), np.asarray(b, dtype=float).reshape(-1, 2)
        out = np.linalg.norm(a - b, axis=1) <= 1e-12
        rest = np.flatnonzero(~out)
        if len(rest):
            lines = shapely.linestrings(np.stack([a[rest], b[rest]], axis=1))
            out[rest] = shapely.covers(self.polygon, lines)
        return out

    def route(self, points: np.ndarray, goals: np.ndarray, clearance: float) -> np.ndarray:
        """Where an agent at each point heads for its goal: the goal when the straight segment to it stays in
        the workspace; otherwise the first waypoint of the shortest path to it inside the workspace (through
        the reflex corners, ``clearance`` off them); the goal itself when no path is found (a point outside).

        Parameters
        ----------
        points, goals : (N, 2) float
            Rows with a non-finite coordinate are returned as the goal.
        clearance : float
            Metres the waypoints keep from their corners.

        Returns
        -------
        (N, 2) float, a new array.
        """
        p, out, ok = finite_pairs(points, goals)
        if len(ok) == 0 or len(self.reflex) == 0:
            return out
        blocked = ok[~self._visible(p[ok], out[ok])]
        if len(blocked) == 0:
            return out
        way, dist = self._waypoint_graph(clearance)
        k = len(way)
        if k == 0:
            return out
        src = np.repeat(p[blocked], k, axis=0)
        dst = np.repeat(out[blocked], k, axis=0)
        to = np.tile(way, (len(blocked), 1))
        leg_a = np.where(self._visible(src, to), np.linalg.norm(src - to, axis=1), np.inf).reshape(-1, k)
        leg_b = np.where(self._visible(dst, to), np.linalg.norm(dst - to, axis=1), np.inf).reshape(-1, k)
        # the shortest p -> waypoint a -> ... -> waypoint b -> goal, over every (a, b)
        total = leg_a[:, :, None] + dist[None, :, :] + leg_b[:, None, :]
        best = total.reshape(len(blocked), -1).min(axis=1)
        first = np.argmin(total.reshape(len(blocked), -1), axis=1) // k
        found = np.isfinite(best)
        out[blocked[found]] = way[first[found]]
        return out
