# A speed limit for planner_node (topic speed_limit): the planner's reference speed v_ref is
# clamped to it until another one arrives. The fields have the meaning of nav2_msgs/SpeedLimit,
# so a Nav2 speed filter's output can be relayed field by field.

# Stamp = when the limit was set; frame_id unused.
std_msgs/Header header
# True: speed_limit is a percentage (0-100] of the unlimited reference speed; false: m/s.
bool percentage
# The limit [m/s] or [%]; 0 removes the limit. NaN, negative or too large: refused.
float64 speed_limit
