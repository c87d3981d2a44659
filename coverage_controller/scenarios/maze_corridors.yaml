# Built-in scenario with walls: a maze-like serpentine of three walls, corridors 2.3 m wide.
# The agents start together at the bottom; the targets lie in the middle and the top corridor.
name: maze_corridors
description: Maze - a serpentine of 2.3 m corridors; 6 agents start at the bottom, targets in two far corridors.
workspace: [[0, 0], [10, 0], [10, 10], [0, 10]]
obstacles:
  - [[0, 2.4], [8.0, 2.4], [8.0, 2.6], [0, 2.6]]
  - [[2.0, 4.9], [10, 4.9], [10, 5.1], [2.0, 5.1]]
  - [[0, 7.4], [8.0, 7.4], [8.0, 7.6], [0, 7.6]]
  - [[4.5, 3.4], [5.5, 3.4], [5.5, 4.0], [4.5, 4.0]]
targets:
  - [[1.0, 5.8], [2.6, 5.8], [2.6, 6.8], [1.0, 6.8]]
  - [[7.0, 8.4], [8.6, 8.4], [8.6, 9.4], [7.0, 9.4]]
agents:
  sensor_radius: 1.0
  max_speed: 0.5
  positions:
    - [0.8, 0.6]
    - [1.6, 0.6]
    - [2.4, 0.6]
    - [0.8, 1.4]
    - [1.6, 1.4]
    - [2.4, 1.4]
controller:
  d_min: 0.5
map:
  obstacle_margin: 0.15
simulation:
  duration: 200
  snapshot_times: [0, 40, 80, 200]
