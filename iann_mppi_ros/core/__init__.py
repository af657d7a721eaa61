"""ROS-free core of IANN-MPPI: vehicle models, risk, cost, spline prior, Biased-MPPI, planner.

Nothing in this package imports rclpy, the simulator or a predictor implementation.
"""
