# Built-in scenario read from a map_server map (maps/lab.yaml + lab.pgm, trinary, 0.05 m): two labs joined by
# two 1.2 m doors, pillars, a bench and an unscanned (unknown) patch. The agents start in the left lab, the
# targets lie in the right one.
name: lab_map
description: Lab from a map_server YAML + PGM - two labs, two doors; 6 agents start in the left lab.
workspace: [[-1.0, -0.5], [8.0, -0.5], [8.0, 6.5], [-1.0, 6.5]]
map:
  file: maps/lab.yaml
  obstacle_margin: 0.15
targets:
  - [[6.2, 0.2], [7.6, 0.2], [7.6, 1.4], [6.2, 1.4]]
  - [[5.0, 4.4], [6.6, 4.4], [6.6, 5.6], [5.0, 5.6]]
agents:
  sensor_radius: 1.0
  max_speed: 0.5
  positions:
    - [-0.2, 0.4]
    - [0.6, 0.4]
    - [1.4, 0.4]
    - [-0.2, 1.2]
    - [0.6, 1.2]
    - [1.4, 1.2]
controller:
  d_min: 0.5
simulation:
  duration: 120
  snapshot_times: [0, 30, 60, 120]
