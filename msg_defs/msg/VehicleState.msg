# Kinematic state and footprint of one vehicle on the straight road.
# World frame: x along the road (driving direction), y to the left, origin fixed by the scenario.

# Vehicle identifier, unique within an episode. The ego uses the id the simulator assigns it.
int32 id
# Position of the vehicle's reference point (centre of the footprint) along the road [m].
float64 x
# Lateral position of the reference point [m].
float64 y
# Heading, counter-clockwise from the +x axis [rad].
float64 yaw
# Longitudinal speed [m/s].
float64 speed
# Footprint length along the heading [m].
float64 length
# Footprint width across the heading [m].
float64 width
# Index into RoadGeometry.lane_centers_y of the lane containing the reference point;
# -1 when the vehicle is off the road.
int32 lane_index
