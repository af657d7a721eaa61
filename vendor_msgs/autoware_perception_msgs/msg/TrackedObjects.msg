# The tracker's objects at one time, poses in header.frame_id.
std_msgs/Header header
TrackedObject[] objects
