"""ROS 2 nodes of the package (thin rclpy wrappers; one console script each)."""
