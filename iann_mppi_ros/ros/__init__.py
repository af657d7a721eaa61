"""ROS layer: thin rclpy wrappers and message conversions (layers: README.md, "Architecture")."""
