"""``mati demo``: a networked loop over ROS 2 with the monitor watching it.

- :mod:`~mati_monitor.demo._schedule`: the network's seeded schedule, the protocol, the plant
  (pure, no ROS),
- :mod:`~mati_monitor.demo.nodes`: the plant, network and controller ROS nodes
  (console scripts ``mati_demo_plant``, ``mati_demo_network``, ``mati_demo_controller``),
- :mod:`~mati_monitor.demo._supervise`: starting and watching the processes,
- :mod:`~mati_monitor.demo._analysis`: ground truth against the monitor's verdicts, the summary.

Importing this package does not import rclpy (nor :mod:`~mati_monitor.demo.nodes`).
"""

from mati_monitor.demo._analysis import DemoResult, LoopView, analyse, print_summary
from mati_monitor.demo._schedule import (
    BAND_NS,
    DEFAULT_DURATION_S,
    ScheduleSettings,
    TransmissionSchedule,
    choose_node,
    rk4_step,
    static_feedback,
)
from mati_monitor.demo._supervise import PROTOCOLS, demo_config, format_table, run_demo

__all__ = ['BAND_NS', 'DEFAULT_DURATION_S', 'ScheduleSettings', 'TransmissionSchedule',
           'choose_node', 'rk4_step', 'static_feedback', 'DemoResult', 'LoopView', 'analyse',
           'print_summary', 'PROTOCOLS', 'demo_config', 'format_table', 'run_demo']
