"""The coverage graph for ``ros2 launch``: simulated agents (or real robots), the controller and the recorder.

    ros2 launch coverage_controller coverage.launch.py scenario:=paper_three_areas
    ros2 launch coverage_controller coverage.launch.py namespace:=team1 record:=true bag_dir:=/tmp/team1_bag
    ros2 launch coverage_controller coverage.launch.py sim:=false params_file:=my_robots.yaml
    ros2 launch coverage_controller coverage.launch.py sim:=mujoco      # agents that are MuJoCo bodies with mass

``ros2 launch coverage_controller coverage.launch.py --show-args`` lists the arguments.  The nodes, their
parameters, remappings and the recorder's settings are not written here: they are
``coverage_controller.tools.description``'s, the one definition of the graph that ``covctl run`` starts too.
This file only declares its arguments and turns the description into launch_ros ``Node`` actions (see
docs/ros.md).
"""

from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from coverage_controller.tools.description import LAUNCH_ARGUMENTS, PACKAGE, describe_from_launch


def _parameter(value):
    # strings stay strings (launch_ros would read "1" or "true" as YAML); the other values keep their types
    return ParameterValue(value, value_type=str) if isinstance(value, str) else value


def _nodes(context: LaunchContext) -> list:
    values = {a.name: LaunchConfiguration(a.name).perform(context) for a in LAUNCH_ARGUMENTS}
    graph = describe_from_launch(values, enclosing_namespace=context.launch_configurations.get("ros_namespace", ""))
    return [Node(package=PACKAGE, executable=n.executable, name=n.name, namespace=graph.namespace,
                 output="screen", parameters=[*([n.params_file] if n.params_file else []),
                                              {k: _parameter(v) for k, v in n.parameters.items()}],
                 remappings=list(n.remappings))
            for n in graph.nodes]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        *(DeclareLaunchArgument(a.name, default_value=a.default, description=a.description) for a in LAUNCH_ARGUMENTS),
        OpaqueFunction(function=_nodes),
    ])
