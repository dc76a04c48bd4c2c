"""The ROS 2 node (imports rclpy; nothing outside ``ros/`` and ``demo/`` may)."""
