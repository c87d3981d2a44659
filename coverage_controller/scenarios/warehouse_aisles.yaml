# Built-in scenario with walls: a warehouse, four rows of shelves with 1.4 m aisles and a cross aisle.
# The agents start together in the loading area on the left; one target lies in an aisle, one beyond the racks.
name: warehouse_aisles
description: Warehouse - four rows of shelves, 1.4 m aisles, a cross aisle; 8 agents start at the loading area.
workspace: [[0, 0], [14, 0], [14, 10], [0, 10]]
obstacles:
  - [[2.5, 1.6], [6.5, 1.6], [6.5, 2.2], [2.5, 2.2]]
  - [[7.5, 1.6], [11.5, 1.6], [11.5, 2.2], [7.5, 2.2]]
  - [[2.5, 3.6], [6.5, 3.6], [6.5, 4.2], [2.5, 4.2]]
  - [[7.5, 3.6], [11.5, 3.6], [11.5, 4.2], [7.5, 4.2]]
  - [[2.5, 5.6], [6.5, 5.6], [6.5, 6.2], [2.5, 6.2]]
  - [[7.5, 5.6], [11.5, 5.6], [11.5, 6.2], [7.5, 6.2]]
  - [[2.5, 7.6], [6.5, 7.6], [6.5, 8.2], [2.5, 8.2]]
  - [[7.5, 7.6], [11.5, 7.6], [11.5, 8.2], [7.5, 8.2]]
  # a pillar in the loading area
  - [[0.8, 7.0], [1.2, 7.0], [1.2, 7.4], [0.8, 7.4]]
targets:
  - [[9.0, 4.5], [10.6, 4.5], [10.6, 5.3], [9.0, 5.3]]
  - [[12.3, 0.3], [13.7, 0.3], [13.7, 1.4], [12.3, 1.4]]
agents:
  sensor_radius: 1.0
  max_speed: 0.5
  positions:
    - [0.6, 2.0]
    - [1.4, 2.0]
    - [0.6, 2.8]
    - [1.4, 2.8]
    - [0.6, 3.6]
    - [1.4, 3.6]
    - [0.6, 4.4]
    - [1.4, 4.4]
controller:
  d_min: 0.5
map:
  obstacle_margin: 0.15
simulation:
  duration: 150
  snapshot_times: [0, 30, 60, 150]
