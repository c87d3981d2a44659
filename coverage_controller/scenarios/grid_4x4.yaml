# Built-in scenario (issue #14). The controller is given the workspace, the agents and the
# controller settings only; `targets` is ground truth for the simulator.
# A user's layout that broke the figures: 16 agents on a square 4 x 4 grid, 0.7 m apart, in the
# middle of the workspace (every Voronoi vertex between them is shared by four cells), and four
# 2 m square targets near the corners. Every controller/simulation key not given here takes its
# default (the one parameter set).
name: grid_4x4
description: 16 agents on a 4 x 4 grid (0.7 m spacing) in the middle of a 10 m square, four 2 m square targets near the corners.
workspace: [[0, 0], [10, 0], [10, 10], [0, 10]]
targets:
  - [[1, 1], [3, 1], [3, 3], [1, 3]]
  - [[7, 1], [9, 1], [9, 3], [7, 3]]
  - [[7, 7], [9, 7], [9, 9], [7, 9]]
  - [[1, 7], [3, 7], [3, 9], [1, 9]]
agents:
  sensor_radius: 1.0
  max_speed: 0.5
  positions:
    - [3.95, 3.95]
    - [4.65, 3.95]
    - [5.35, 3.95]
    - [6.05, 3.95]
    - [3.95, 4.65]
    - [4.65, 4.65]
    - [5.35, 4.65]
    - [6.05, 4.65]
    - [3.95, 5.35]
    - [4.65, 5.35]
    - [5.35, 5.35]
    - [6.05, 5.35]
    - [3.95, 6.05]
    - [4.65, 6.05]
    - [5.35, 6.05]
    - [6.05, 6.05]
controller:
  d_min: 0.5
simulation:
  duration: 80
  snapshot_times: [0, 10, 25, 80]
