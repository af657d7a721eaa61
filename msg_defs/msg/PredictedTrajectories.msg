# Predicted futures of the surrounding vehicles (for visualization and recording).

# Stamp = time of the prediction; frame_id = world frame.
std_msgs/Header header
# Simulation step (TrafficState.step) the prediction starts from [-].
uint64 step
# Id of each predicted vehicle, one per row N of states.
int32[] vehicle_ids
# Time between consecutive predicted states [s].
float64 dt
# Number of predicted states per vehicle [-].
uint32 horizon
# Row-major array of shape [N, horizon, 4]; the last axis is
# x [m], y [m], yaw [rad], speed [m/s]. N = len(vehicle_ids).
float32[] states
