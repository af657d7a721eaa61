# Geometry of the straight multi-lane road (lanes parallel to the x axis).

# Stamp = time the geometry was published; frame_id = world frame.
std_msgs/Header header
# Lateral position of each lane's centreline, index = lane index [m].
float64[] lane_centers_y
# Width of every lane [m].
float64 lane_width
# Lateral position of the lower (right-hand) road boundary [m].
float64 boundary_low_y
# Lateral position of the upper (left-hand) road boundary [m].
float64 boundary_high_y
# Index into lane_centers_y of the lane the ego starts in [-].
int32 source_lane
# Index into lane_centers_y of the lane the ego must merge into [-].
int32 target_lane
# The ego's reference speed v_ref (the local goal runs v_ref * H * dt ahead, the velocity term
# tracks it); 0 when the publisher does not know it: the planner then uses its configured
# planner.reference_speed [m/s].
float64 reference_speed  # [m/s] the ego's reference speed v_ref
