"""The ROS 2 node (imports rclpy; nothing outside ``ros/`` and ``demo/`` may).

``node`` is the process (console script ``mati_monitor`` = :func:`main`: signals, exit
codes), ``monitor_node`` the rclpy node :class:`MatiMonitorNode`, ``params`` its declarative
parameter table, ``args`` its command line before rclpy (start-up errors, where relative
paths are relative to), ``graph`` what it asks of the ROS graph (message classes, header
stamps, the type of a channel, offered QoS and Deadline), ``eventlog`` its log lines,
``shutdown`` what the signals do when. The names below are loaded on first use:
importing them eagerly here would make ``python -m mati_monitor.ros.node`` run a second copy
of that module, and would import rclpy before :func:`main` has its signal handlers.
"""

__all__ = ['main', 'MatiMonitorNode']


def __getattr__(name: str):
    if name == 'main':
        from mati_monitor.ros.node import main

        return main
    if name == 'MatiMonitorNode':
        from mati_monitor.ros._monitor_node import MatiMonitorNode

        return MatiMonitorNode
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
