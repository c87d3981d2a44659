"""The map as a ROS input: the ``map`` parameters, the ``map`` topic's QoS, and what a new map changes.

nav2's way, which this follows: ``map_server`` reads a map_server YAML (its
``yaml_filename`` parameter, which nav2_bringup sets from the ``map:=``
launch argument) and publishes it on the relative topic ``map``
(nav_msgs/OccupancyGrid, reliable, transient local, keep last 1), as
slam_toolbox publishes the map it builds.  Here both nodes (``controller``
and ``sim_agents``) take the same :data:`MAP_PARAMETERS`: ``map``, a
map_server YAML ('' = the scenario's map or obstacles, or none), and
``map_free_max``, ``map_unknown_free``, ``map_obstacle_margin``,
``map_lookahead`` (the scenario's ``map:`` settings, which are their
defaults).  A map on the topic replaces the one in use:
:class:`MapTracker` decides (a different map is taken and logged in one line
with its size, resolution and how many cells changed; the same map again,
e.g. one's own re-publication, changes nothing; a map that does not decode
or is in another frame is refused with one line and the old one kept).

:class:`MapSource` is the node side, shared by the controller and the simulator (two layers that may not
import each other, hence here): it declares the parameters, loads the start-up map, subscribes ``map``
and, for the controller, re-publishes a map that came from a file as map_server would (docs/maps.md, "The
map on the graph"): a map run's bag then holds the map the controller used.  The node's own
re-publication comes back to its subscription as the map in use, which changes nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.config import ScenarioConfig
from ..core.errors import ConfigError
from ..core.walls import Walls
from ..core.world_map import MapError, MapSettings, WorldMap
from .map_io import map_to_occupancy_grid, occupancy_grid_to_map, scenario_world, with_map_file
from .params import ParamSpec, declare

__all__ = ["MAP_PARAMETERS", "MAP_QOS", "MAP_TOPIC", "MapSource", "MapTracker", "change_line", "map_defaults",
           "map_settings_of", "walls_status_name"]

#: the map topic, relative (a namespace moves it with the team), as map_server's ``topic_name`` default
MAP_TOPIC = "map"

#: map_server's publisher QoS (``rclcpp::QoS(rclcpp::KeepLast(1)).transient_local().reliable()``): a node that
#: starts late still gets the map; the subscribers use the same, as nav2's costmaps do
MAP_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

MAP_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("map", str, "", "a map_server YAML (+ its PGM/PNG) whose walls the team keeps off (nav2 map_server's "
              "yaml_filename); '' = the scenario's map or obstacles, if any; a map on the topic 'map' replaces it",
              read_only=True),
    ParamSpec("map_free_max", int, 0, "largest OccupancyGrid value that is free (default: the scenario's "
              "map.free_max)", range=(0, 100), read_only=True),
    ParamSpec("map_unknown_free", bool, False, "unknown cells (-1) are traversable (default: the scenario's "
              "map.unknown_free)", read_only=True),
    ParamSpec("map_obstacle_margin", float, 0.15, "metres every robot's centre keeps from every obstacle; the "
              "simulator counts a wall collision nearer than this less 0.05 m (default: the scenario's "
              "map.obstacle_margin)", read_only=True),
    ParamSpec("map_lookahead", float, 1.0, "metres along its shortest free path an agent heads for (default: the "
              "scenario's map.lookahead)", read_only=True),
)


def walls_status_name(node_fqn: str) -> str:
    """The simulator's ``DiagnosticStatus`` name on ``/diagnostics`` for its walls: ``"<node>: walls"``
    (values ``wall_collisions``, ``min_wall_clearance``; diagnostic_updater's ``node: task`` form)."""
    return f"{node_fqn.strip('/')}: walls"


def map_defaults(scenario: ScenarioConfig) -> dict[str, Any]:
    """The scenario's ``map:`` settings as the defaults of :data:`MAP_PARAMETERS`."""
    s = scenario.map_settings
    return {"map_free_max": s.free_max, "map_unknown_free": s.unknown_free,
            "map_obstacle_margin": s.obstacle_margin, "map_lookahead": s.lookahead}


def map_settings_of(values: dict[str, Any], base: MapSettings) -> MapSettings:
    """:class:`MapSettings` of the parameter values (``base`` for the rest).

    Raises
    ------
    ConfigError
        Naming the parameter whose value cannot be used.
    """
    try:
        return replace(base, free_max=int(values["map_free_max"]), unknown_free=bool(values["map_unknown_free"]),
                       obstacle_margin=float(values["map_obstacle_margin"]),
                       lookahead=float(values["map_lookahead"]))
    except ConfigError as exc:
        raise ConfigError(f"map_{exc.key}", exc.problem) from None


def change_line(old: WorldMap | None, new: WorldMap, *, source: str) -> str:
    """The one log line of a map taken: its size, resolution and how many cells changed."""
    ny, nx = new.shape
    head = f"map from {source}: {nx} x {ny} cells at {new.resolution:g} m, {int(new.free.sum())} free"
    if old is None:
        return f"{head}; the team keeps off its walls from now on"
    if old.shape == new.shape and old.resolution == new.resolution and np.array_equal(old.origin, new.origin):
        changed = int(np.count_nonzero(old.occupancy != new.occupancy))
        return f"{head}; {changed} cells changed ({int(np.count_nonzero(old.free != new.free))} free <-> solid)"
    return f"{head}; replaces a {old.shape[1]} x {old.shape[0]} map at {old.resolution:g} m (every cell changed)"


def _same(a: WorldMap, b: WorldMap) -> bool:
    return (a.shape == b.shape and a.resolution == b.resolution and np.array_equal(a.origin, b.origin)
            and np.array_equal(a.occupancy, b.occupancy) and np.array_equal(a.free, b.free))


@dataclass
class MapTracker:
    """The map a node uses, and what a map from the topic does to it.

    Parameters
    ----------
    settings : MapSettings
        How OccupancyGrid values are read (free_max, unknown_free) and the margins the walls are built with.
    world_frame : str
        The frame every map must be in.
    world : WorldMap, optional
        The map in use (a file's, the scenario's); None: none yet.

    Attributes
    ----------
    taken, refused : int
        Maps taken from the topic and maps refused.
    """

    settings: MapSettings
    world_frame: str
    world: WorldMap | None = None
    taken: int = 0
    refused: int = 0

    def walls(self) -> Walls | None:
        """The controller's :class:`Walls` of the map in use (None without one)."""
        return Walls(self.world, self.settings) if self.world is not None else None

    def offer(self, msg: Any) -> tuple[WorldMap | None, str]:
        """A ``nav_msgs/OccupancyGrid`` from the topic: ``(the new map, its log line)`` when it is taken,
        ``(None, why)`` when it is refused, ``(None, "")`` when it is the map in use already."""
        frame = str(msg.header.frame_id)
        if frame.lstrip("/") != self.world_frame.lstrip("/"):
            self.refused += 1
            return None, (f"refused a map on '{MAP_TOPIC}': frame_id {frame!r} is not the world frame "
                          f"{self.world_frame!r}; the map in use is kept")
        try:
            world = occupancy_grid_to_map(msg, free_max=self.settings.free_max,
                                          unknown_free=self.settings.unknown_free)
        except MapError as exc:
            self.refused += 1
            return None, f"refused a map on '{MAP_TOPIC}': {exc}; the map in use is kept"
        if self.world is not None and _same(self.world, world):
            return None, ""
        line = change_line(self.world, world, source=f"'{MAP_TOPIC}'")
        self.world = world
        self.taken += 1
        return world, line


class MapSource:
    """A node's map: from its ``map`` parameter or scenario at start-up, then from the ``map`` topic.

    Parameters
    ----------
    node : rclpy.node.Node
    scenario : ScenarioConfig
        The node's scenario (its ``map:`` settings are the parameters' defaults, its map or obstacles the
        walls when the ``map`` parameter is '').
    world_frame : str
        The frame maps must be in (a map in another frame is refused).
    apply : callable
        ``apply(walls)`` with the :class:`Walls` of each map taken, the start-up one included (not called
        without one).
    publish : bool
        Re-publish a map that came from a file or the scenario on ``map`` (the controller: its bag is then
        self-contained).

    Raises
    ------
    ConfigError
        A map parameter that cannot be used, a map file that does not load (one line).
    """

    def __init__(self, node: Node, scenario: ScenarioConfig, *, world_frame: str,
                 apply: Callable[[Walls], Any], publish: bool = False) -> None:
        values = declare(node, MAP_PARAMETERS, defaults=map_defaults(scenario))
        settings = map_settings_of(values, scenario.map_settings)
        self.scenario = with_map_file(scenario, values["map"], settings)
        try:
            world = scenario_world(self.scenario)
        except MapError as exc:
            raise ConfigError("map", str(exc).removeprefix("map: ")) from None
        self.tracker = MapTracker(settings=settings, world_frame=world_frame, world=world)
        self._node = node
        self._apply = apply
        self.publisher = node.create_publisher(OccupancyGrid, MAP_TOPIC, MAP_QOS) if publish else None
        if world is not None:
            source = values["map"] or f"scenario {scenario.name}"
            node.get_logger().info(change_line(None, world, source=source))
            apply(Walls(world, settings))
            if self.publisher is not None:
                self.publisher.publish(map_to_occupancy_grid(world, stamp=node.get_clock().now().to_msg(),
                                                             frame_id=world_frame))
        self.subscription = node.create_subscription(OccupancyGrid, MAP_TOPIC, self._on_map, MAP_QOS)

    @property
    def world(self) -> WorldMap | None:
        """The map in use (None: none)."""
        return self.tracker.world

    @property
    def settings(self) -> Any:
        """The :class:`~coverage_controller.core.world_map.MapSettings` of the parameters."""
        return self.tracker.settings

    def walls(self) -> Walls | None:
        """The controller's walls of the map in use."""
        return self.tracker.walls()

    def _on_map(self, msg: OccupancyGrid) -> None:
        world, line = self.tracker.offer(msg)
        if world is None:
            if line:
                self._node.get_logger().warning(line)
            return
        self._node.get_logger().info(line)
        if self.publisher is not None:
            # another node publishes the map now (map_server, slam_toolbox): stop offering the old one to late
            # joiners, as two latched maps on one topic would reach them in no set order
            self._node.destroy_publisher(self.publisher)
            self.publisher = None
        self._apply(Walls(world, self.settings))
