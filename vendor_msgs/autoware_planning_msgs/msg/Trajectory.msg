# A planned trajectory: points in header.frame_id, in time order.
std_msgs/Header header
autoware_planning_msgs/TrajectoryPoint[] points
