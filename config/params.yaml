# Parameters of the coverage graph: the params file of every node that `ros2 launch coverage_controller
# coverage.launch.py` and `covctl run` start (coverage_controller/tools/description.py gives it to each node;
# the launch arguments, e.g. scenario, are given after it and win).  See docs/ros.md for every parameter.
#
# The scenario (a built-in name or a YAML path) gives the geometry, the agents and the controller settings;
# a controller setting written here (d_min, gain, gamma, rate_hz, stale_timeout, density.*, exploration.*,
# allocation.*, cbf.*) overrides the scenario's value, so none is written here, e.g.
#     /**/controller:
#       ros__parameters:
#         density.phi0: 0.2
# Floating-point parameters need a decimal point (1.0, not 1): rclpy types parameters statically.
# Sections are matched by node name (/**/controller: in any namespace), so the file serves every team.
/**:
  ros__parameters:
    scenario: paper_two_areas
    world_frame: world
    robot_model: holonomic
    cmd_vel_stamped: false

/**/sim_agents:
  ros__parameters:
    publish_clock: true          # sim_agents owns simulated time; it must not use it itself
    real_time_factor: 1.0
    cmd_timeout: 0.5
    hold_until_matched: true
    lockstep: false

/**/controller:
  ros__parameters:
    use_sim_time: true
    pose_source: odom
    lookahead: 0.1
    max_angular_speed: 2.0
    publish_markers: true
    publish_density: true
    viz_rate_hz: 2.0
