"""ROS parameters <-> the core's :class:`~coverage_controller.core.config.ControllerConfig`.

The controller settings are flattened into dotted ROS parameter names
(``d_min``, ``density.phi0``, ``cbf.max_iter``, ...).  The table is *built
from* the core's dataclasses: names, types and defaults come from their
fields, so there is no second copy of a default here.  This module adds what
ROS needs on top: a description per parameter, a range where the valid
values form a closed interval, and which parameters are read-only (those the
controller cannot change without being rebuilt and losing what it has
detected).  Validation lives in one place, the core: a parameter set is
turned back into a mapping and handed to
:func:`~coverage_controller.core.config.controller_from_mapping`, whose
one-line error is the refusal reason of a bad update.

The same :class:`ParamSpec` rows describe each node's own parameters
(:func:`declare`), so the launch-file test can check names without a node.

Safety parameters are *guarded* (:class:`Guard`, :func:`loosening`): at run
time a change that loosens what they guarantee (``d_min`` down, ``gamma`` up,
a CBF setting that weakens the barrier, a timeout that trusts old data
longer, ...) is refused with the reason in the SetParameters result, and one
that tightens it applies from the next step; at start-up (the command line,
a params file, a launch file) any valid value is taken.  Anyone on the
domain can call a node's parameter services, while the start-up
configuration is the operator's.
"""

from __future__ import annotations

import inspect
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import MISSING, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rclpy.parameter import parameter_value_to_python

from ..core.config import (
    AllocationConfig,
    CBFConfig,
    ControllerConfig,
    DensityConfig,
    EvidenceConfig,
    ExplorationConfig,
    ScenarioConfig,
    controller_from_mapping,
    scenario_from_mapping,
)
from ..core.dynamics import Dynamics
from ..core.errors import ConfigError, ScenarioError
from ..core.geometry import closest_pair
from ..scenarios import resolve_map_file, scenario_text

__all__ = [
    "CONTROLLER_TABLE", "DYNAMICS_PARAMETERS", "EXECUTORS", "EXECUTOR_PARAMETER", "Guard", "ParamSpec",
    "config_from_values", "dynamics_from_values",
    "controller_values", "declare", "hold_problem", "limit_problem", "load_controller_view", "loosening",
    "parameter_names_of",
    "parameter_values_of", "ros_literal", "validate_update",
]

# Scenario geometry and the agents' physical limits: given by the scenario and the agents list, not tunable.
_NOT_PARAMETERS = ("workspace", "n_agents", "sensor_radius", "max_speed")
_SECTIONS: tuple[tuple[str, type], ...] = (
    ("density", DensityConfig), ("exploration", ExplorationConfig),
    ("allocation", AllocationConfig), ("cbf", CBFConfig), ("evidence", EvidenceConfig),
)

_DESCRIPTIONS: dict[str, str] = {
    "d_min": "minimum pairwise distance the CBF guarantees (m)",
    "gain": "k of the nominal command u = -k (p - goal)",
    "gamma": "CBF class-K gain; gamma / rate_hz must be <= 1",
    "rate_hz": "control rate (Hz); a command is held for 1 / rate_hz s",
    "grid_resolution": "cell side (m) of the raster of the detected region, density and partition",
    "partition_block": "cells per side of the blocks the exact Voronoi labels are computed by (time only, never "
                       "the labels)",
    "report_min_shift": "a report from an agent that moved less than this (m), with the same rho, is not folded "
                        "in again",
    "stale_timeout": "an agent whose pose is older than this (s) is stale: zero command, out of the partition, "
                     "a growing fixed obstacle in the CBF-QP",
    "dropout_timeout": "an agent whose pose is older than this (s) is dropped: its obstacle radius stops growing",
    "density.phi0": "base density of eq. (4) on the detected region (> 0)",
    "density.weight": "weight w_i of each sensing agent's Gaussian in eq. (4)",
    "density.sigma": "standard deviations [sigma_x, sigma_y] (m) of the Gaussians of eq. (4)",
    "density.cutoff": "a Gaussian is evaluated only where it exceeds cutoff times its peak",
    "density.center": "where each Gaussian is centred: 'agent' (eq. 4) or 'detection'",
    "exploration.phi_unexplored": "density of space never inside a sensor footprint",
    "exploration.phi_explored": "residual density of space seen and found empty",
    "exploration.resolution": "cell side (m) of the exploration raster (>= grid_resolution)",
    "exploration.min_frontier_area": "unexplored area (m^2) of a cell below which an explorer heads for a frontier",
    "allocation.explore_weight": "weight of the unexplored area against detected areas when apportioning agents",
    "allocation.merge_distance": "detected regions closer than this (m) are one cluster",
    "allocation.switch_penalty": "assignment cost of leaving the cluster an agent holds",
    "allocation.stick_bonus": "assignment bonus of staying on the cluster an agent holds",
    "allocation.keep_seats": "an agent sensing the cluster it holds keeps it while the cluster has a seat for every "
                             "holder; only the others are re-assigned",
    "allocation.hysteresis": "relative change of a quota needed before agents are re-apportioned (< 1)",
    "allocation.settled_band": "once every agent senses its seat's cluster, seats move only when a cluster is "
                               "short of its share by more than this many seats (0: never settled)",
    "cbf.margin": "metres added to d_min inside the QP (solver tolerance guard)",
    "cbf.speed_sides": "sides of the polygon that linearises the speed limit in the QP",
    "cbf.boundary": "keep agents inside the workspace with one barrier per edge or boundary segment",
    "cbf.workspace_barrier": "auto (edges for a convex workspace, else segments), edges (half-planes, convex "
                             "only) or segments (a linearised distance barrier per boundary segment, any polygon)",
    "cbf.boundary_margin": "distance (m) the segments barrier keeps every agent from the workspace boundary",
    "goal_clearance": "a goal outside a non-convex workspace is moved to the nearest point this far (m) inside; "
                      "routed agents keep this far off the corners",
    "route_goals": "in a non-convex workspace, an agent whose goal is hidden behind a wall heads for the first "
                   "corner of the shortest path to it",
    "cbf.eps_abs": "OSQP absolute tolerance",
    "cbf.eps_rel": "OSQP relative tolerance",
    "cbf.max_iter": "OSQP iteration cap",
    "cbf.polishing": "OSQP polishing (an exact solve on the active set): always, on_demand or never",
    "cbf.adaptive_rho_interval": "ADMM iterations between OSQP's step-size adaptations (fixed, so that a solve "
                                 "depends on its data only)",
    "cbf.restart_rho_interval": "after an ADMM stall (the iteration cap reached), solve once more from a fresh "
                                "set-up with this step-size adaptation interval before stopping every agent (0: no "
                                "restart)",
    "cbf.clip_widening": "when the QP with distances grown by pose age and delay is infeasible, retry with each "
                         "free pair's growth cut to the room it has, before stopping every agent",
    "cbf.decompose": "solve agents that no row links in closed form and only the others with OSQP (the same "
                     "solution: the QP is block-diagonal over them; split sharing links none, so no OSQP)",
    "cbf.fallback": "when the QP has no solution: 'agents' holds only the agents whose own rows have none (split "
                    "sharing) and moves the others; 'all' stops every agent",
    "cbf.warm_start": "start OSQP from last step's solution (off: measured slower, see the README)",
    "cbf.time_limit_fraction": "OSQP time limit as a fraction of the control period (0: none; wall clock only, "
                               "not applied under use_sim_time)",
    "cbf.max_violation": "a QP solution violating a constraint by more than this (m/s) is rejected",
}

# Closed intervals only: rclpy checks ranges before any callback, so an open bound (> 0) is left to the core,
# whose reason names the problem; a range here also gives tools (rqt) their slider limits.
_RANGES: dict[str, tuple[float, float]] = {
    "density.cutoff": (0.0, 1.0),
    "allocation.hysteresis": (0.0, 1.0),
    "cbf.time_limit_fraction": (0.0, 1.0),
    "cbf.speed_sides": (4, 1024),
    "cbf.max_iter": (1, 10_000_000),
    "cbf.adaptive_rho_interval": (1, 100_000),
    "cbf.restart_rho_interval": (0, 100_000),
    "partition_block": (1, 256),
}

# The rasters and the detected map are built once (CoverageController.__init__); changing these would rebuild
# the controller and forget the detected region.
_READ_ONLY = frozenset({"grid_resolution", "exploration.resolution", "report_min_shift"})


@dataclass(frozen=True)
class Guard:
    """Which run-time changes of a safety parameter loosen what it guarantees.

    Attributes
    ----------
    looser : {"lower", "higher", "order"}
        A decrease loosens it, an increase does, or (``order``) a move along
        ``order`` from the safest value towards the loosest.
    what : str
        What the parameter guarantees (the refusal reason names it).
    order : tuple
        For ``order``: the values, from the safest to the loosest.
    """

    looser: str
    what: str
    order: tuple[Any, ...] = ()

    def loosens(self, old: Any, new: Any) -> bool:
        """Whether the change ``old -> new`` loosens the guarantee (the same value never does)."""
        if new == old:
            return False
        if self.looser == "lower":
            return bool(new < old)
        if self.looser == "higher":
            return bool(new > old)
        rank = {v: i for i, v in enumerate(self.order)}
        return new not in rank or old not in rank or rank[new] > rank[old]

    @property
    def rule(self) -> str:
        """What a run-time change may do, in a few words (``ros2 param describe``'s additional constraints)."""
        if self.looser == "lower":
            return "guarded: at run time it may only increase"
        if self.looser == "higher":
            return "guarded: at run time it may only decrease"
        return "guarded: at run time it may only change towards " + " < ".join(repr(v) for v in self.order)


# What each safety setting of the controller guarantees, and which way loosens it.  The others (the nominal
# controller, the density, the allocation, the solver's effort) change where agents go, never how close
# they may come: the CBF-QP filters every command, and a solver that stops early fails to a stop.
_GUARDS: dict[str, Guard] = {
    "d_min": Guard("lower", "the distance the CBF keeps between agents"),
    "gamma": Guard("higher", "how fast the CBF lets agents close in"),
    "stale_timeout": Guard("higher", "how old a pose may be while its agent is still commanded"),
    # a lost agent's obstacle disk grows by max_speed x its pose age until dropout_timeout, then stops
    "dropout_timeout": Guard("lower", "how far a lost agent's obstacle disk grows"),
    "cbf.margin": Guard("lower", "the solver-tolerance guard added to d_min"),
    "cbf.max_violation": Guard("higher", "how far an accepted QP solution may violate a barrier"),
    "cbf.boundary": Guard("order", "the workspace barriers", (True, False)),
    "cbf.sharing": Guard("order", "each agent's guard against a partner that stops", ("split", "joint")),
    "cbf.fallback": Guard("order", "who stops when the QP has no solution", ("all", "agents")),
    # on an infeasible QP, clip_widening cuts the pose-age growth of free pairs' distances to the room they have
    "cbf.clip_widening": Guard("order", "the pose-age growth of the safety distances", (False, True)),
}


@dataclass(frozen=True)
class ParamSpec:
    """One declared ROS parameter.

    Attributes
    ----------
    name : str
        Dotted ROS parameter name.
    type : type
        Python type of the value: float, int, bool, str, tuple (of floats) or list (of str).
    default : object
    description : str
    range : (lo, hi) or None
        Closed interval (FloatingPointRange / IntegerRange).
    read_only : bool
    guard : Guard or None
        A safety parameter: run-time changes may only tighten it (:func:`loosening`).
    """

    name: str
    type: type
    default: Any
    description: str
    range: tuple[float, float] | None = None
    read_only: bool = False
    guard: Guard | None = None

    def descriptor(self) -> Any:
        """The ``rcl_interfaces/ParameterDescriptor`` of this parameter."""
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

        d = ParameterDescriptor(name=self.name, description=self.description, read_only=self.read_only,
                                additional_constraints=self.guard.rule if self.guard else "")
        if self.range is not None:
            lo, hi = self.range
            if self.type is int:
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
            else:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        return d

    def ros_value(self, value: Any) -> Any:
        """``value`` as rclpy declares it (tuples of floats as lists)."""
        if self.type is tuple:
            return [float(v) for v in value]
        if self.type is list:
            return [str(v) for v in value]
        return self.type(value)


def _field_default(f: Any) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    raise TypeError(f"field {f.name} has no default")


def _docstring_attributes(cls: type) -> dict[str, str]:
    """``{name: first sentence}`` of the numpydoc Attributes section of a dataclass docstring."""
    out: dict[str, str] = {}
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    for i, line in enumerate(lines):
        m = re.match(r"^(\w+(?:, \w+)*) : ", line)
        if m is None:
            continue
        body = []
        for nxt in lines[i + 1:]:
            if not nxt.startswith("    "):
                break
            body.append(nxt.strip())
        for name in m.group(1).split(", "):
            out[name] = " ".join(body).split(". ")[0].rstrip(".")
    return out


def _table() -> tuple[ParamSpec, ...]:
    rows: list[ParamSpec] = []
    documented = {f"{p}{k}": v for p, cls in (("", ControllerConfig), *((f"{n}.", c) for n, c in _SECTIONS))
                  for k, v in _docstring_attributes(cls).items() if v}

    def add(name: str, default: Any) -> None:
        kind = tuple if isinstance(default, tuple) else type(default)
        text = _DESCRIPTIONS.get(name) or documented.get(name) or f"core setting {name} (see ControllerConfig)"
        rows.append(ParamSpec(name=name, type=kind, default=default, description=text,
                              range=_RANGES.get(name), read_only=name in _READ_ONLY, guard=_GUARDS.get(name)))

    sections = dict(_SECTIONS)
    for f in fields(ControllerConfig):
        if f.name in _NOT_PARAMETERS or f.name in sections:
            continue
        add(f.name, _field_default(f))
    for section, cls in _SECTIONS:
        for f in fields(cls):
            add(f"{section}.{f.name}", _field_default(f))
    return tuple(rows)


CONTROLLER_TABLE: tuple[ParamSpec, ...] = _table()
"""The controller settings as ROS parameters, in declaration order."""


def controller_values(config: ControllerConfig) -> dict[str, Any]:
    """The table's parameter values of ``config`` (dotted name -> value)."""
    out: dict[str, Any] = {}
    for spec in CONTROLLER_TABLE:
        obj: Any = config
        for part in spec.name.split("."):
            obj = getattr(obj, part)
        out[spec.name] = obj
    return out


def _nested(values: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in values.items():
        head, _, tail = name.partition(".")
        if tail:
            out.setdefault(head, {})[tail] = value
        else:
            out[head] = value
    return out


def _plain(value: Any) -> Any:
    # rclpy hands arrays back as array.array / list; the core's coercion wants lists of numbers
    if isinstance(value, (str, bytes, bool, int, float)) or value is None:
        return value
    if isinstance(value, Iterable):
        return list(value)
    return value


def config_from_values(values: Mapping[str, Any], *, base: ControllerConfig, d_min_inflation: float = 0.0
                       ) -> ControllerConfig:
    """A validated ControllerConfig from parameter values (dotted names) over ``base``'s geometry.

    Parameters
    ----------
    values : mapping of dotted name -> value
        Any subset of the table; missing names keep ``base``'s values.
    base : ControllerConfig
        Supplies the workspace, agent count, sensor radius and speed limit.
    d_min_inflation : float
        Added to ``d_min`` after validation (a unicycle's look-ahead point
        keeps ``d_min + 2 l`` so the bodies keep ``d_min``).

    Raises
    ------
    ConfigError
        The core's one-line reason, naming the parameter.
    """
    merged = controller_values(base)
    unknown = sorted(set(values) - set(merged))
    if unknown:
        raise ConfigError(unknown[0], "is not a controller parameter")
    merged.update({k: _plain(v) for k, v in values.items()})
    try:
        cfg = controller_from_mapping(_nested(merged), workspace=base.workspace, n_agents=base.n_agents,
                                      sensor_radius=base.sensor_radius, max_speed=base.max_speed)
    except ConfigError as exc:
        key = exc.key.removeprefix("controller.").removeprefix("controller")
        raise ConfigError(key, exc.problem) from exc
    if d_min_inflation:
        cfg = replace(cfg, d_min=cfg.d_min + float(d_min_inflation))
    return cfg


def loosening(current: Mapping[str, Any], update: Mapping[str, Any], specs: Mapping[str, ParamSpec]) -> str:
    """Why ``update`` loosens a guarded parameter against its ``current`` value ('' when it does not).

    Parameters
    ----------
    current, update : mapping of name -> value
    specs : mapping of name -> ParamSpec
        The node's parameters (those without a guard are never refused here).
    """
    for name, new in update.items():
        spec = specs.get(name)
        if spec is None or spec.guard is None or name not in current:
            continue
        old = _plain(current[name])
        if spec.guard.loosens(old, _plain(new)):
            return (f"{name}: refused at run time: {old!r} -> {_plain(new)!r} loosens {spec.guard.what} "
                    f"({spec.guard.rule}; a looser value is only taken at start-up)")
    return ""


def hold_problem(gamma: float, period: float, hold: float) -> str:
    """Why ``gamma`` is refused when the robots hold each command ``max(period, hold)`` s ('' when it is fine).

    The discrete-time CBF bound is on how long a command acts: a faster control rate set at run time does not
    shorten how long the robots hold each command (a simulator integrates at its own step, a driver's loop has
    its own period), so the check is against the start-up hold as well as the new period.
    """
    held = max(period, hold)
    if gamma * held <= 1.0 + 1e-12:
        return ""
    return (f"gamma: gamma x command hold must be <= 1 for discrete-time safety: the robots hold each command "
            f"{held:g} s (a faster rate_hz does not shorten the start-up hold of {hold:g} s), got {gamma:g} x "
            f"{held:g} s = {gamma * held:g}")


#: hexagonal packing: each disk of diameter d among many takes at least sqrt(3) / 2 d^2 of the plane
_PACKING_AREA = float(np.sqrt(3.0) / 2.0)
#: a stale_timeout shorter than this many control periods leaves agents stale between two of their poses
STALE_PERIODS = 2.0
#: a step of the nominal controller u = -k (p - goal) passes its goal when gain x period exceeds this
GAIN_PERIODS = 1.0


def _area(polygon: Any) -> float:
    xy = np.asarray(polygon, dtype=float)
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def limit_problem(new: ControllerConfig, old: ControllerConfig, *, positions: np.ndarray | None = None) -> str:
    """Why a run-time change from ``old`` to ``new`` leaves a team that cannot move ('' when it does not).

    A tightening has limits too (docs/ros.md): the guard (:func:`loosening`) refuses a safety setting made
    looser, this one a setting made so tight, or a nominal setting so far off, that no robot can follow.
    Each rule is checked only when its setting changes, so that an unrelated change is never refused for
    the state the team is in.

    * ``d_min`` (with ``cbf.margin``) at which the workspace cannot hold the agents: N disks of that
      diameter need ``N x sqrt(3)/2 x d^2`` of the workspace's area at least (hexagonal packing);
    * ``d_min`` raised above the distance of the closest pair now (``positions``): every such pair would be
      closer than d_min at once, and the barrier would hold the team to separate them;
    * ``stale_timeout`` below ``STALE_PERIODS`` control periods: an agent is stale between two of its poses;
    * ``dropout_timeout`` at which a lost agent's obstacle (``max_speed x dropout_timeout``) outgrows the
      workspace's diagonal;
    * ``gain`` with ``gain x period > GAIN_PERIODS``: a step of the nominal command passes its goal (the
      command flips every step: no robot follows that);
    * ``rate_hz`` whose period is longer than ``stale_timeout``: a command outlives the poses it was made on.

    Parameters
    ----------
    new, old : ControllerConfig
        The core's configuration after and before the change (``d_min`` of the controlled points).
    positions : (N, 2) float, optional
        The agents' tracked positions (NaN: unknown).
    """
    ws = np.asarray(new.workspace, dtype=float)
    n = int(new.n_agents)
    reach = new.d_min + new.cbf.margin
    if (new.d_min, new.cbf.margin) != (old.d_min, old.cbf.margin):
        area = _area(ws)
        most = float(np.sqrt(area / (_PACKING_AREA * n))) if n > 1 else math.inf
        if reach > most:
            return (f"d_min: {new.d_min:g} m (with cbf.margin {new.cbf.margin:g}) between {n} agents needs "
                    f"{n * _PACKING_AREA * reach * reach:.4g} m^2 at least, the workspace has {area:.4g} m^2 "
                    f"(at most {most:.3g} m): the team could not move")
        pair = closest_pair(np.asarray(positions, dtype=float)) if positions is not None else None
        if pair is not None and reach > old.d_min + old.cbf.margin and reach > pair[2]:
            return (f"d_min: {new.d_min:g} m is more than the closest pair's distance now ({pair[2]:.3f} m, agents "
                    f"{pair[0]} and {pair[1]}): every such pair would be closer than d_min at once and the "
                    f"barrier would hold the team to separate them; raise it to below {pair[2]:.3f} m")
    if new.stale_timeout != old.stale_timeout and new.stale_timeout < STALE_PERIODS * new.period:
        return (f"stale_timeout: {new.stale_timeout:g} s is less than {STALE_PERIODS:g} control periods "
                f"({STALE_PERIODS * new.period:g} s): an agent would be stale between two of its poses")
    if new.dropout_timeout != old.dropout_timeout:
        diag = float(np.hypot(*np.ptp(ws, axis=0)))
        if new.max_speed * new.dropout_timeout > diag:
            return (f"dropout_timeout: {new.dropout_timeout:g} s lets a lost agent's obstacle grow to "
                    f"{new.max_speed * new.dropout_timeout:.4g} m (max_speed {new.max_speed:g} m/s), beyond the "
                    f"workspace's diagonal ({diag:.3g} m): it could block every agent")
    if new.gain != old.gain and new.gain * new.period > GAIN_PERIODS:
        return (f"gain: {new.gain:g} x control period {new.period:g} s = {new.gain * new.period:g} > "
                f"{GAIN_PERIODS:g}: a step of the nominal command would pass its goal, and the command flip every "
                "step (no robot follows that)")
    if new.rate_hz != old.rate_hz and new.period > new.stale_timeout:
        return (f"rate_hz: a command every {new.period:g} s outlives stale_timeout ({new.stale_timeout:g} s): "
                "each step would act on poses older than the controller trusts")
    return ""


def validate_update(current: Mapping[str, Any], update: Mapping[str, Any], *, base: ControllerConfig,
                    d_min_inflation: float = 0.0) -> tuple[ControllerConfig | None, str]:
    """Check a parameter update against the current values: ``(config, "")`` or ``(None, reason)``.

    Only the table's names are considered; others in ``update`` are ignored.
    """
    names = {s.name for s in CONTROLLER_TABLE}
    merged = {k: v for k, v in current.items() if k in names}
    merged.update({k: v for k, v in update.items() if k in names})
    try:
        return config_from_values(merged, base=base, d_min_inflation=d_min_inflation), ""
    except ConfigError as exc:
        return None, str(exc)


def ros_literal(value: Any) -> str:
    """A ``-p name:=value`` literal that rcl parses back to the same type.

    rcl reads the value as YAML: floats keep a dot, booleans are ``true``/``false``, and strings are
    double-quoted so that ``"1"``, ``"true"`` or a path stay strings.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(float(value))
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(ros_literal(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    return str(value)


#: the rclpy executors a node can spin in (:func:`~coverage_controller.interface.runtime.spin_node`)
EXECUTORS = ("events", "single")

#: the ``executor`` parameter of every node of the project, read by :func:`~.runtime.spin_node`
EXECUTOR_PARAMETER = ParamSpec(
    "executor", str, "events",
    "rclpy executor the process spins: events (rclpy.experimental.EventsExecutor, dispatch in C++) or "
    "single (SingleThreadedExecutor, whose wait set is rebuilt in Python at every wait)", read_only=True)


def declare(node: Any, specs: Sequence[ParamSpec], *, defaults: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Declare ``specs`` on an rclpy node; return the values (overrides applied) by name.

    Parameters
    ----------
    node : rclpy.node.Node
    specs : sequence of ParamSpec
    defaults : mapping, optional
        Replaces a spec's default (e.g. the scenario's value of a setting).
    """
    defaults = defaults or {}
    declared = node.declare_parameters("", [
        (s.name, s.ros_value(defaults.get(s.name, s.default)), s.descriptor()) for s in specs
    ])
    return {p.name: p.value for p in declared}


def load_controller_view(name_or_path: str | Path) -> ScenarioConfig:
    """A scenario as the controller may see it: geometry, agents and settings, with the targets removed.

    The targets are deleted from the parsed YAML before validation, so the
    controller process never holds them.

    Raises
    ------
    ScenarioError
        Unknown scenario or invalid file (one line).
    """
    text, source = scenario_text(name_or_path)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError("", f"{source} is not valid YAML ({getattr(exc, 'problem', exc)})") from exc
    if isinstance(data, dict):
        data = dict(data)
        data["targets"] = []
    return resolve_map_file(scenario_from_mapping(data, default_name=Path(str(name_or_path)).stem), source)


def parameter_names_of(response: Any) -> list[str]:
    """Names in an ``rcl_interfaces/srv/ListParameters`` response."""
    return list(response.result.names)


def parameter_values_of(names: Sequence[str], response: Any) -> dict[str, Any]:
    """``{name: python value}`` of an ``rcl_interfaces/srv/GetParameters`` response to a request for ``names``."""
    out: dict[str, Any] = {}
    for name, value in zip(names, response.values):
        v = parameter_value_to_python(value)
        out[name] = list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v
    return out


#: a robot's dynamics as node parameters (nav2 velocity_smoother's names; the controller declares them to its
#: loop, the simulator integrates them); each default is the single integrator's (no limit, no latency)
DYNAMICS_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("max_accel", float, float("inf"), "linear acceleration limit of the bases (m/s^2; inf: none)",
              read_only=True),
    ParamSpec("max_decel", float, float("inf"), "linear deceleration limit of the bases (m/s^2, positive; inf: "
              "none)", read_only=True),
    ParamSpec("max_angular_accel", float, float("inf"), "turn-rate acceleration limit (rad/s^2; inf: none)",
              read_only=True),
    ParamSpec("max_angular_decel", float, float("inf"), "turn-rate deceleration limit (rad/s^2; inf: none)",
              read_only=True),
    ParamSpec("latency", float, 0.0, "seconds from a command's publication until the base follows it",
              read_only=True),
    ParamSpec("time_constant", float, 0.0, "first-order lag (s) of the bases' velocity (0: none)", read_only=True),
)


def dynamics_from_values(values: Mapping[str, Any], *, speed_factor: float = 1.0) -> Dynamics:
    """The :class:`~coverage_controller.core.dynamics.Dynamics` of :data:`DYNAMICS_PARAMETERS`' values.

    Raises
    ------
    ConfigError
        A bad value, naming its parameter (one line).
    """
    return Dynamics(**{spec.name: float(values[spec.name]) for spec in DYNAMICS_PARAMETERS},
                    speed_factor=float(speed_factor))
