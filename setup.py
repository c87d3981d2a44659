"""ament_python packaging of coverage_controller (layout as ros2/demos demo_nodes_py).

The repo root is the working package: ./covctl and ./run_tests run the source
tree. This file is what colcon (or pip) uses to install it into a ROS prefix:
  lib/coverage_controller/<console script>      (found by `ros2 run`)
  lib/python3.X/site-packages/{coverage_controller,sim_agents}
  share/coverage_controller/{package.xml,launch/,config/}
  share/ament_index/resource_index/packages/coverage_controller
"""
import os
import xml.etree.ElementTree as ET
from glob import glob

from setuptools import find_packages, setup

package_name = 'coverage_controller'
here = os.path.dirname(os.path.abspath(__file__))


def _files(pattern):
    # Paths relative to this directory (setuptools wants them so), sorted.
    return sorted(glob(pattern, root_dir=here))


# One version, the one in package.xml.
version = ET.parse(os.path.join(here, 'package.xml')).getroot().findtext('version').strip()

setup(
    name=package_name,
    version=version,
    packages=find_packages(
        where=here,
        include=['coverage_controller', 'coverage_controller.*', 'sim_agents', 'sim_agents.*'],
        exclude=['test', 'test.*'],
    ),
    package_data={package_name: ['scenarios/*.yaml', 'scenarios/maps/*.yaml', 'scenarios/maps/*.pgm']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', _files('launch/*.launch.py') + _files('launch/*.launch.xml')),
        ('share/' + package_name + '/config', _files('config/*.yaml') + _files('config/*.xml')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='coverage_controller maintainers',
    maintainer_email='maintainer@example.com',
    description='Multi-agent coverage controller, agent simulator and recorder (ROS 2 Jazzy).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'covctl = coverage_controller.cli.main:main',
            'controller = coverage_controller.nodes.controller_node:main',
            'sim_agents = sim_agents.sim_node:main',
            'recorder = coverage_controller.nodes.recorder_node:main',
        ],
    },
)
