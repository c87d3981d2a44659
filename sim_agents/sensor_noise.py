"""A noisy disk sensor: the simulated detector's errors, seeded (pure: numpy and shapely).

:class:`NoisySensor` takes the exact reports of :meth:`~sim_agents.world.World.sense` and returns what a
detector that is wrong at times would report (:class:`~coverage_controller.core.config.SensorNoiseConfig`):

* a false negative: a report of an agent that senses a target says it senses nothing;
* noise on every polygon vertex (the reported outline a little off);
* a false positive: a blob (a disk of ``blob_radius`` at a uniform random point of the footprint, less the
  targets) added to the report, which then says it senses something;
* noise on the reported footprint centre.

In that order, per report, agent by agent, from one generator seeded by ``seed``: a run with the same seed
draws the same errors.  Coordinates travel as float32 (``geometry_msgs/Point32``), as the exact ones do.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from coverage_controller.core.config import SensorNoiseConfig
from coverage_controller.core.detected import SensorReport
from coverage_controller.core.geometry import FOOTPRINT_QUAD_SEGS

__all__ = ["NoisySensor"]


def _f32(xy: np.ndarray) -> np.ndarray:
    return np.asarray(xy, dtype=float).astype(np.float32).astype(float)


class NoisySensor:
    """Seeded errors on disk-sensor reports.

    Parameters
    ----------
    noise : SensorNoiseConfig
    targets : shapely geometry
        The targets' union (ground truth): a false blob is put where none is.
    """

    def __init__(self, noise: SensorNoiseConfig, *, targets: shapely.Geometry) -> None:
        self.noise = noise
        self.targets = targets
        self.rng = np.random.default_rng(noise.seed)
        #: errors drawn so far, by kind: false_positives, false_negatives
        self.counts = {"false_positives": 0, "false_negatives": 0}

    def apply(self, reports: Sequence[SensorReport]) -> list[SensorReport]:
        """The reports as the noisy detector gives them (a new list; the given reports are not changed)."""
        nz = self.noise
        out = []
        for rep in reports:
            polygons = list(rep.polygons)
            detected = bool(rep.detected)
            if detected and nz.false_negative_rate > 0 and self.rng.random() < nz.false_negative_rate:
                polygons, detected = [], False
                self.counts["false_negatives"] += 1
            if nz.vertex_sigma > 0 and polygons:
                polygons = [_f32(p + self.rng.normal(0.0, nz.vertex_sigma, np.shape(p))) for p in polygons]
            if nz.false_positive_rate > 0 and self.rng.random() < nz.false_positive_rate:
                blob = self._blob(np.asarray(rep.origin, dtype=float), float(rep.radius))
                if blob:
                    polygons.extend(blob)
                    detected = True
                    self.counts["false_positives"] += 1
            origin = rep.origin
            if nz.origin_sigma > 0:
                o = _f32(np.asarray(rep.origin, dtype=float) + self.rng.normal(0.0, nz.origin_sigma, 2))
                origin = (float(o[0]), float(o[1]))
            out.append(SensorReport(agent=rep.agent, origin=origin, radius=rep.radius, detected=detected,
                                    polygons=tuple(polygons)))
        return out

    def _blob(self, origin: np.ndarray, radius: float) -> list[np.ndarray]:
        """The rings of a false blob in the footprint at ``origin``, where no target is (may be none)."""
        r = self.noise.blob_radius
        reach = max(radius - r, 0.0)
        ang = self.rng.uniform(0.0, 2.0 * np.pi)
        dist = reach * np.sqrt(self.rng.uniform())
        centre = origin + dist * np.array([np.cos(ang), np.sin(ang)])
        disk = shapely.buffer(shapely.Point(centre), r, quad_segs=max(FOOTPRINT_QUAD_SEGS // 4, 2))
        geom = shapely.difference(disk, self.targets)
        rings = []
        for part in shapely.get_parts(geom):
            if shapely.get_type_id(part) == shapely.GeometryType.POLYGON and shapely.area(part) > 0:
                rings.append(_f32(shapely.get_coordinates(shapely.get_exterior_ring(part))[:-1]))
        return rings
