# Built-in scenario with walls: an office of six rooms off a corridor (walls as obstacle polygons).
# Doors 1.2 m wide (>= 2 d_min), the corridor 1.6 m; the agents start together in the lower-left room,
# the targets lie in two other rooms.
name: office_rooms
description: Office - six rooms off a corridor, 1.2 m doors; 6 agents start in one room, targets in two others.
workspace: [[0, 0], [12, 0], [12, 8], [0, 8]]
obstacles:
  # the corridor's lower wall (y 3.0 .. 3.2), doors at x 1.4-2.6, 5.4-6.6, 9.4-10.6
  - [[0, 3.0], [1.4, 3.0], [1.4, 3.2], [0, 3.2]]
  - [[2.6, 3.0], [5.4, 3.0], [5.4, 3.2], [2.6, 3.2]]
  - [[6.6, 3.0], [9.4, 3.0], [9.4, 3.2], [6.6, 3.2]]
  - [[10.6, 3.0], [12, 3.0], [12, 3.2], [10.6, 3.2]]
  # the corridor's upper wall (y 4.8 .. 5.0), the same doors
  - [[0, 4.8], [1.4, 4.8], [1.4, 5.0], [0, 5.0]]
  - [[2.6, 4.8], [5.4, 4.8], [5.4, 5.0], [2.6, 5.0]]
  - [[6.6, 4.8], [9.4, 4.8], [9.4, 5.0], [6.6, 5.0]]
  - [[10.6, 4.8], [12, 4.8], [12, 5.0], [10.6, 5.0]]
  # walls between the rooms
  - [[3.9, 0], [4.1, 0], [4.1, 3.0], [3.9, 3.0]]
  - [[7.9, 0], [8.1, 0], [8.1, 3.0], [7.9, 3.0]]
  - [[3.9, 5.0], [4.1, 5.0], [4.1, 8], [3.9, 8]]
  - [[7.9, 5.0], [8.1, 5.0], [8.1, 8], [7.9, 8]]
targets:
  - [[9.4, 6.0], [11.0, 6.0], [11.0, 7.5], [9.4, 7.5]]
  - [[4.8, 0.6], [6.8, 0.6], [6.8, 2.2], [4.8, 2.2]]
agents:
  sensor_radius: 1.0
  max_speed: 0.5
  positions:
    - [0.8, 0.8]
    - [1.6, 0.8]
    - [2.4, 0.8]
    - [0.8, 1.6]
    - [1.6, 1.6]
    - [2.4, 1.6]
controller:
  d_min: 0.5
map:
  obstacle_margin: 0.15
simulation:
  duration: 150
  snapshot_times: [0, 30, 60, 150]
  stop_when_all_sensing: false
