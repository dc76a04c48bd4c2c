"""``mati demo``: a networked loop over ROS 2 with the monitor watching it."""
