"""Certified MATI for networked control loops, and a ROS 2 monitor that checks it live.

The core modules (model loading, protocols, the bound, LMI/SOS certificates, the interval
monitor, MCAP writing and reading) import neither rclpy nor any ROS message package; only
``mati_monitor.ros.node`` and the demo do. Importing this package therefore stays cheap.
"""

__version__ = '0.1.0'

__all__ = ['__version__']
