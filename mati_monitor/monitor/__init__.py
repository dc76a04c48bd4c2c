"""The pure interval monitor of a loop (no ROS): events, settings, scalar and vectorised paths."""
