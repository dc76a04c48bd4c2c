"""Install mati_monitor as an ament_python package and as a plain pip package."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'mati_monitor'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.json')),
    ],
    python_requires='>=3.11',
    install_requires=[
        'setuptools',
        'numpy>=1.26',
        'scipy>=1.10',
        'cvxpy>=1.5',
        'clarabel>=0.9',
        'PyYAML>=6',
        'matplotlib>=3.8',
        'mcap>=1.2',
        'mcap-ros2-support>=0.5',
        # mati replay / fleet of rosbag2 sqlite3 (.db3) and ROS 1 (.bag) bags
        'rosbags>=0.10',
        'ros-jazzy-rclpy[fastrtps]',
        'ros-jazzy-common-interfaces',
    ],
    extras_require={
        'test': ['pytest>=8', 'hypothesis>=6', 'rosbags>=0.10', 'ruff>=0.5', 'websockets>=12'],
        # mati fleet --engine ray: a local Ray instance, a cluster, Ray Client (ray://)
        'fleet': ['ray[client]>=2.9'],
        # the node's Foxglove WebSocket server (parameter foxglove_port), no bridge needed
        'foxglove': ['foxglove-sdk>=0.30,<0.31'],
    },
    package_data={package_name: ['py.typed']},
    zip_safe=True,
    maintainer='mati_monitor developers',
    maintainer_email='mati_monitor@example.com',
    description='Certified MATI for networked control loops and a ROS 2 monitor node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'mati = mati_monitor.cli.main:main',
            'mati_monitor = mati_monitor.ros.node:main',
            # The demo's nodes, as ros2/demos registers talker and listener.
            'mati_demo_plant = mati_monitor.demo.nodes:plant_main',
            'mati_demo_network = mati_monitor.demo.nodes:network_main',
            'mati_demo_controller = mati_monitor.demo.nodes:controller_main',
        ],
    },
)
