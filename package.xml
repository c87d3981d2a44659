<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coverage_controller</name>
  <version>0.1.0</version>
  <description>Multi-agent coverage controller (Voronoi/CVT coverage with detection-driven recruitment and a CBF-QP safety filter), a simulator of the agents, and a bag recorder.</description>
  <maintainer email="maintainer@example.com">coverage_controller maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every package the code imports (test/test_package_xml.py compares this file with the imports).
       Keys checked against ros/rosdistro (rosdep/python.yaml, jazzy/distribution.yaml). -->

  <!-- ROS 2 -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>coverage_interfaces</exec_depend>
  <!-- /tf and /tf_static (pose_source tf); setup_env.sh builds a fallback of TFMessage alone where it is absent -->
  <exec_depend>tf2_msgs</exec_depend>
  <!-- launch/coverage.launch.py and .xml, and the `ros2 launch` verb -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>launch_xml</exec_depend>
  <exec_depend>ros2launch</exec_depend>

  <!-- Python -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-shapely</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- No rosdep key exists for these (rosdistro has none; a key that does not resolve would make
       `rosdep install` fail for the whole workspace), so they are not declared here: install them with
       pip at the versions requirements.txt pins (docs/ros.md, "Building with colcon"). mujoco (pip:
       mujoco-core) is needed only by the simulator's MuJoCo plant (plant:=mujoco).
       no-rosdep-key: osqp mcap lz4 zstandard numba mujoco -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>mcap-ros2-support</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
