"""Running the ROS stack as processes: the demo, `iann-mppi multi`, `bag replan`, and the process
and monitoring helpers they share."""
