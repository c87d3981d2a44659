"""A small transform buffer with tf2's lookup semantics: the tree of frames a robot's TF describes.

Pure Python (no rclpy, no message type): :mod:`coverage_controller.interface.tf` decodes ``TFMessage``
bytes into :meth:`TransformBuffer.set_transform` calls, and the controller node and ``covctl check``
feed one buffer each the same way, so that a recording re-runs on the poses the node looked up.

The semantics are those tf2's ``BufferCore`` documents:

- each frame has at most one parent; an edge holds the samples of the last ``cache_time`` seconds
  (tf2's default 10 s), or one static transform valid at every time (``/tf_static``);
- ``lookup(target, source, None)`` (tf2's ``lookupTransform`` at time 0) is taken at the *latest
  common time* of the chain: the oldest of the newest samples of its dynamic edges; a chain of static
  edges only is unstamped (time None, tf2's time 0);
- ``lookup(target, source, t)`` interpolates each dynamic edge at ``t`` (translation linearly,
  rotation by slerp) and refuses a ``t`` before an edge's first sample or after its last (tf2's
  extrapolation into the past / the future); an edge with one sample answers only at its own time.

Unlike tf2, which logs and keeps going, the buffer refuses with a one-line reason what would make a
tree ambiguous: a second parent of a frame, a cycle, a non-finite transform, a quaternion whose norm
is off 1 by more than tf2's tolerance, a sample older than the cache.  A lookup names a frame that
is not in the tree, and two frames in separate trees.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

__all__ = ["CACHE_TIME_S", "QUATERNION_TOLERANCE", "Transform", "TransformBuffer", "Located", "locate"]

#: seconds of samples an edge keeps (tf2's default buffer length)
CACHE_TIME_S = 10.0
#: | |q|^2 - 1 | above which a rotation is refused as not normalised (tf2's QUATERNION_NORMALIZATION_TOLERANCE)
QUATERNION_TOLERANCE = 1e-2
#: samples closer in time than this (s) are the same time (tf2 does not interpolate below 5 ns)
_SAME_TIME_S = 5e-9

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class Transform:
    """A rigid transform ``T_parent_child``: a point ``p`` of the child frame is ``R p + t`` in the parent's.

    Attributes
    ----------
    translation : (3,) float
    rotation : (4,) float
        Unit quaternion ``(x, y, z, w)``.
    stamp : float or None
        Seconds; None for a static transform (or a chain of static ones).
    """

    translation: Vec3
    rotation: Quat
    stamp: float | None = None

    def compose(self, other: Transform) -> Transform:
        """``self * other`` (``T_a_b * T_b_c = T_a_c``), stamped like ``self``."""
        t = _add(_rotate(self.rotation, other.translation), self.translation)
        return Transform(t, _normalised(_qmul(self.rotation, other.rotation)), self.stamp)

    def inverse(self) -> Transform:
        """``T_child_parent``."""
        qi = (-self.rotation[0], -self.rotation[1], -self.rotation[2], self.rotation[3])
        t = _rotate(qi, self.translation)
        return Transform((-t[0], -t[1], -t[2]), qi, self.stamp)

    def apply(self, point: Vec3) -> Vec3:
        """A point of the child frame in the parent's."""
        return _add(_rotate(self.rotation, point), self.translation)

    def xy_yaw(self) -> tuple[float, float, float]:
        """``(x, y, yaw)``: the planar part (REP-103: yaw about z)."""
        x, y, z, w = self.rotation
        return (self.translation[0], self.translation[1],
                math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))

    def stamped(self, stamp: float | None) -> Transform:
        return Transform(self.translation, self.rotation, stamp)


IDENTITY = Transform((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _qmul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _rotate(q: Quat, v: Vec3) -> Vec3:
    x, y, z, w = q
    # v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    cx, cy, cz = y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0]
    dx, dy, dz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return (v[0] + 2.0 * (w * cx + dx), v[1] + 2.0 * (w * cy + dy), v[2] + 2.0 * (w * cz + dz))


def _normalised(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _slerp(a: Quat, b: Quat, s: float) -> Quat:
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    if dot < 0.0:                                   # the shorter way round
        b, dot = (-b[0], -b[1], -b[2], -b[3]), -dot
    theta = math.acos(min(dot, 1.0))
    if theta < 1e-9:                                # the same rotation (sin(theta) would divide by ~0)
        return _normalised(tuple(x + s * (y - x) for x, y in zip(a, b)))  # type: ignore[arg-type]
    sa, sb = math.sin((1.0 - s) * theta), math.sin(s * theta)
    k = 1.0 / math.sin(theta)
    return _normalised(tuple(k * (sa * x + sb * y) for x, y in zip(a, b)))  # type: ignore[arg-type]


def interpolate(a: Transform, b: Transform, t: float) -> Transform:
    """The transform at time ``t`` between samples ``a`` and ``b`` (stamped ``t``), as tf2 interpolates."""
    assert a.stamp is not None and b.stamp is not None
    span = b.stamp - a.stamp
    if span <= _SAME_TIME_S:
        return a.stamped(t)
    s = (t - a.stamp) / span
    tr = tuple(x + s * (y - x) for x, y in zip(a.translation, b.translation))
    return Transform(tr, _slerp(a.rotation, b.rotation, s), t)  # type: ignore[arg-type]


def transform_problem(translation: Vec3, rotation: Quat) -> str | None:
    """Why a transform is refused (None when it is good): not finite, or a quaternion that is not normalised."""
    if not all(math.isfinite(v) for v in (*translation, *rotation)):
        return "not finite"
    n2 = sum(v * v for v in rotation)
    if abs(n2 - 1.0) > QUATERNION_TOLERANCE:
        return f"quaternion not normalised (|q| = {math.sqrt(n2):.4g})"
    return None


class _Edge:
    """The samples of one ``parent -> child`` edge, oldest first (or one static transform)."""

    __slots__ = ("parent", "static", "times", "values")

    def __init__(self, parent: str, static: bool) -> None:
        self.parent = parent
        self.static = static
        self.times: list[float] = []
        self.values: list[Transform] = []

    def latest(self) -> float | None:
        return None if self.static else self.times[-1]

    def at(self, t: float | None) -> tuple[Transform | None, str]:
        """The edge's transform at ``t`` (None: its newest), or ``(None, why)``."""
        if self.static:
            return self.values[0], ""
        if t is None:
            return self.values[-1], ""
        times = self.times
        if len(times) == 1:
            if abs(times[0] - t) <= _SAME_TIME_S:
                return self.values[0], ""
            return None, (f"would need extrapolation at {t:.9f} s, but only {times[0]:.9f} s is in the buffer")
        if t < times[0] - _SAME_TIME_S:
            return None, (f"would need extrapolation into the past: {t:.9f} s is before the oldest sample "
                          f"({times[0]:.9f} s)")
        if t > times[-1] + _SAME_TIME_S:
            return None, (f"would need extrapolation into the future: {t:.9f} s is after the newest sample "
                          f"({times[-1]:.9f} s)")
        k = bisect.bisect_left(times, t)
        if k < len(times) and abs(times[k] - t) <= _SAME_TIME_S:
            return self.values[k], ""
        if k > 0 and abs(times[k - 1] - t) <= _SAME_TIME_S:
            return self.values[k - 1], ""
        k = min(max(k, 1), len(times) - 1)
        return interpolate(self.values[k - 1], self.values[k], t), ""


class TransformBuffer:
    """The latest ``cache_time`` seconds of a TF tree, and lookups through it (see the module's docstring).

    Parameters
    ----------
    cache_time : float
        Seconds of samples kept per dynamic edge (> 0).
    """

    def __init__(self, *, cache_time: float = CACHE_TIME_S) -> None:
        if not (math.isfinite(cache_time) and cache_time > 0):
            raise ValueError(f"cache_time must be a positive finite number of seconds, got {cache_time!r}")
        self.cache_time = float(cache_time)
        self._edges: dict[str, _Edge] = {}

    @property
    def frames(self) -> set[str]:
        """Every frame the tree names (children and parents)."""
        return set(self._edges) | {e.parent for e in self._edges.values()}

    def parent(self, frame: str) -> str | None:
        edge = self._edges.get(frame)
        return None if edge is None else edge.parent

    def clear(self) -> None:
        """Forget every edge (after the clock went back: tf2_ros clears its buffer on a time jump back)."""
        self._edges.clear()

    def set_transform(self, parent: str, child: str, transform: Transform, *, static: bool = False) -> str | None:
        """Add a sample of ``T_parent_child`` (``transform.stamp`` in seconds; ignored for a static one).

        Returns
        -------
        str or None
            None when taken, else why it was refused (one line): empty or equal frame names, a
            non-finite or non-normalised transform, a second parent, a cycle, a sample older than the
            cache, a dynamic sample of a static edge or the other way round.
        """
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if not parent or not child:
            return "empty frame name"
        if parent == child:
            return f"frame {child!r} is its own parent"
        why = transform_problem(transform.translation, transform.rotation)
        if why:
            return f"transform {parent} -> {child}: {why}"
        edge = self._edges.get(child)
        if edge is not None and edge.parent != parent:
            return f"frame {child!r} has two parents: {edge.parent!r} and {parent!r}"
        if edge is None:
            # a cycle: the child is the new parent's ancestor (or the parent itself)
            f: str | None = parent
            while f is not None:
                if f == child:
                    return f"transform {parent} -> {child} closes a cycle"
                f = self.parent(f)
            edge = self._edges[child] = _Edge(parent, static)
        elif edge.static != static:
            return (f"transform {parent} -> {child} is {'static' if static else 'dynamic'}, but the edge is "
                    f"{'static' if edge.static else 'dynamic'}")
        q = _normalised(transform.rotation)
        if static:
            edge.times, edge.values = [0.0], [Transform(transform.translation, q, None)]
            return None
        t = transform.stamp
        if t is None or not math.isfinite(t):
            return f"transform {parent} -> {child}: no stamp"
        if edge.times and t < edge.times[-1] - self.cache_time:
            return (f"transform {parent} -> {child} at {t:.3f} s is older than the buffer's {self.cache_time:g} s "
                    f"(newest {edge.times[-1]:.3f} s)")
        sample = Transform(transform.translation, q, float(t))
        k = bisect.bisect_left(edge.times, t)
        if k < len(edge.times) and edge.times[k] == t:
            edge.values[k] = sample                     # the same time again: the newer message wins (as tf2)
        else:
            edge.times.insert(k, float(t))
            edge.values.insert(k, sample)
        cut = bisect.bisect_left(edge.times, edge.times[-1] - self.cache_time)
        if cut:
            del edge.times[:cut], edge.values[:cut]
        return None

    def _chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to the root."""
        out = [frame]
        while (p := self.parent(out[-1])) is not None:
            out.append(p)
        return out

    def _path(self, target: str, source: str) -> tuple[list[str], list[str], str]:
        """The frames from ``source`` up to the common ancestor and from ``target`` up to it (ancestor excluded),
        and ``""``; or ``([], [], why)``."""
        known = self.frames
        for role, f in (("target", target), ("source", source)):
            if f not in known:
                return [], [], f"frame {f!r} ({role}) is not in the tree"
        up_s, up_t = self._chain(source), self._chain(target)
        common = set(up_s) & set(up_t)
        if not common:
            return [], [], f"frames {source!r} and {target!r} are not connected (two trees)"
        ancestor = next(f for f in up_s if f in common)
        return up_s[:up_s.index(ancestor)], up_t[:up_t.index(ancestor)], ""

    def latest_common_time(self, target: str, source: str) -> tuple[float | None, str]:
        """The time a lookup of ``T_target_source`` at "latest" is taken at: the oldest of the newest samples of
        the chain's dynamic edges (None: static edges only); ``(None, why)`` when there is no chain."""
        up_s, up_t, why = self._path(target.lstrip("/"), source.lstrip("/"))
        if why:
            return None, why
        times = [t for f in (*up_s, *up_t) if (t := self._edges[f].latest()) is not None]
        return (min(times) if times else None), ""

    def lookup(self, target: str, source: str, time: float | None = None) -> tuple[Transform | None, str]:
        """``T_target_source`` at ``time`` (None: the latest common time), stamped with the time it was taken at.

        Returns
        -------
        (Transform, "") or (None, why)
        """
        target, source = target.lstrip("/"), source.lstrip("/")
        up_s, up_t, why = self._path(target, source)
        if why:
            return None, why
        if time is None:
            times = [t for f in (*up_s, *up_t) if (t := self._edges[f].latest()) is not None]
            time = min(times) if times else None
        # T_ancestor_source and T_ancestor_target, each composed from the ancestor down
        ts = tt = IDENTITY
        for chain, acc in ((up_s, "s"), (up_t, "t")):
            total = IDENTITY
            for f in reversed(chain):
                edge = self._edges[f]
                value, why = edge.at(time)
                if value is None:
                    return None, f"{edge.parent} -> {f}: {why}"
                total = total.compose(value)
            if acc == "s":
                ts = total
            else:
                tt = total
        return tt.inverse().compose(ts).stamped(time), ""


@dataclass(frozen=True)
class Located:
    """A robot's pose from its TF: the base frame in the global frame, and the localiser's frame with it.

    Attributes
    ----------
    pose : (float, float, float)
        ``(x, y, yaw)`` of the base frame in the global frame.
    stamp : float or None
        The time the chain was taken at (its oldest part's newest sample); None for a static chain.
    frame : (float, float, float)
        ``(x, y, yaw)`` of the odometry frame in the global frame at that time (the localiser's
        correction: a relocalisation moves it, the robot's own motion does not).
    """

    pose: tuple[float, float, float]
    stamp: float | None
    frame: tuple[float, float, float]


def locate(buffer: TransformBuffer, *, global_frame: str, odom_frame: str, base_frame: str,
           time: float | None = None) -> tuple[Located | None, str]:
    """A robot's pose: ``T_global_base`` at ``time`` (None: the latest common time of the chain
    global <- base), as ``T_global_odom * T_odom_base``; ``(None, why)`` when it cannot be looked up."""
    if time is None:
        time, why = buffer.latest_common_time(global_frame, base_frame)
        if why:
            return None, why
    to_odom, why = buffer.lookup(global_frame, odom_frame, time)
    if to_odom is None:
        return None, why
    odom_base, why = buffer.lookup(odom_frame, base_frame, time)
    if odom_base is None:
        return None, why
    return Located(to_odom.compose(odom_base).xy_yaw(), time, to_odom.xy_yaw()), ""
