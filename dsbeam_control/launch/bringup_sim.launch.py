"""Launch file for full ROS 2 installs, mirroring ``dsbeam bringup --sim``.

``ros2 launch dsbeam_control bringup_sim.launch.py namespace:=left record:=runs/left view:=true``
(``one_process:=true``: sim_node and the controller in one process, ``sim_arm``, as
``dsbeam bringup --sim --one-process``).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, LaunchConfigurationNotEquals, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    """Simulator and controller with the shared parameter files."""
    sim_params = os.path.join(get_package_share_directory('dsbeam_sim_node'), 'config',
                              'sim_node.yaml')
    ctl_params = os.path.join(get_package_share_directory('dsbeam_control'), 'config',
                              'controller.yaml')
    scene = LaunchConfiguration('scene')
    namespace = LaunchConfiguration('namespace')
    record = LaunchConfiguration('record')
    one_process = LaunchConfiguration('one_process')
    return LaunchDescription([
        DeclareLaunchArgument('scene', default_value='', description='scene YAML file'),
        DeclareLaunchArgument('namespace', default_value='',
                              description="the arm's namespace (dsbeam bringup --namespace)"),
        DeclareLaunchArgument('record', default_value='',
                              description='bag folder to record the run to (empty: none)'),
        DeclareLaunchArgument('view', default_value='false',
                              description='serve the live view for Foxglove (true/false)'),
        Node(package='dsbeam_control', executable='recorder', name='recorder',
             namespace=namespace, parameters=[{'bag_path': record}], output='screen',
             condition=LaunchConfigurationNotEquals('record', '')),
        DeclareLaunchArgument('one_process', default_value='false',
                              description='sim_node and the controller in one process'),
        Node(package='dsbeam_sim_node', executable='sim_node', name='sim_node',
             namespace=namespace, parameters=[sim_params, {'scene_file': scene}],
             output='screen', condition=UnlessCondition(one_process)),
        Node(package='dsbeam_control', executable='controller', name='controller',
             namespace=namespace, parameters=[ctl_params], output='screen',
             condition=UnlessCondition(one_process)),
        # Both nodes keep their own names (no name= here: it would rename both); only
        # sim_node declares scene_file.
        Node(package='dsbeam_sim_node', executable='sim_arm', namespace=namespace,
             parameters=[sim_params, ctl_params, {'scene_file': scene}], output='screen',
             condition=IfCondition(one_process)),
        Node(package='dsbeam_control', executable='viewer', name='viewer',
             namespace=namespace, output='screen',
             condition=IfCondition(LaunchConfiguration('view'))),
    ])
