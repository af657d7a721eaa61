"""ROS layer: thin rclpy wrappers and message conversions (see ARCHITECTURE.md, section 2)."""
