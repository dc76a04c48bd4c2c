"""Launch the mati_monitor node with its params file (needs a full ROS 2 install).

    ros2 launch mati_monitor mati_monitor.launch.py
    ros2 launch mati_monitor mati_monitor.launch.py config:=/path/to/loops.yaml \\
        params_file:=/path/to/params.yaml use_sim_time:=true
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    share = get_package_share_directory('mati_monitor')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=os.path.join(share, 'config',
                                                                        'params.yaml'),
                              description='Parameters of the node (ros__parameters YAML).'),
        DeclareLaunchArgument('config', default_value=os.path.join(share, 'config',
                                                                   'loops_example2.yaml'),
                              description='Loop config file.'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='Follow /clock.'),
        Node(package='mati_monitor', executable='mati_monitor', name='mati_monitor',
             output='screen', emulate_tty=True,
             parameters=[LaunchConfiguration('params_file'),
                         {'config': LaunchConfiguration('config'),
                          'use_sim_time': LaunchConfiguration('use_sim_time')}]),
    ])
