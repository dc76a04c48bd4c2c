"""Launch the mati_monitor node with its params file (needs a full ROS 2 install).

    ros2 launch mati_monitor mati_monitor.launch.py
    ros2 launch mati_monitor mati_monitor.launch.py config:=/path/to/loops.yaml \\
        params_file:=/path/to/params.yaml use_sim_time:=true

``config`` and ``use_sim_time`` override the params file only when given: by default the
params file decides.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _node(context):
    overrides = {}
    config = LaunchConfiguration('config').perform(context)
    if config:
        # launch_ros passes this override in a temporary params file, against which the node
        # would resolve a relative path: make it relative to where `ros2 launch` runs.
        overrides['config'] = os.path.abspath(os.path.expanduser(config))
    sim_time = LaunchConfiguration('use_sim_time').perform(context).strip().lower()
    if sim_time:
        if sim_time not in ('true', 'false'):
            raise ValueError(f'use_sim_time must be true or false, found {sim_time!r}')
        overrides['use_sim_time'] = sim_time == 'true'
    parameters = [LaunchConfiguration('params_file').perform(context)]
    if overrides:
        parameters.append(overrides)
    return [Node(package='mati_monitor', executable='mati_monitor', name='mati_monitor',
                 output='screen', emulate_tty=True, parameters=parameters)]


def generate_launch_description():
    share = get_package_share_directory('mati_monitor')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=os.path.join(share, 'config',
                                                                        'params.yaml'),
                              description='Parameters of the node (ros__parameters YAML).'),
        DeclareLaunchArgument('config', default_value='',
                              description='Loop config file (default: the one of the params '
                              'file).'),
        DeclareLaunchArgument('use_sim_time', default_value='',
                              description='true to follow /clock (default: the params file).'),
        OpaqueFunction(function=_node),
    ])
