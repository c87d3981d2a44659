<?xml version="1.0"?>
<!--
  The coverage graph, for those who launch XML files: a thin include of coverage.launch.py, which builds the
  nodes from the package's one graph description (coverage_controller/tools/description.py). Its arguments
  (scenario, params_file, namespace, sim, use_sim_time, record, bag_dir, team_clock, pose_source,
  tf_convention) pass through:

    ros2 launch coverage_controller coverage.launch.xml scenario:=paper_three_areas record:=true
    ros2 launch coverage_controller coverage.launch.xml sim:=mujoco

  Without a ROS installation `covctl run SCENARIO` starts the same graph as processes.
-->
<launch>
  <include file="$(find-pkg-share coverage_controller)/launch/coverage.launch.py"/>
</launch>
