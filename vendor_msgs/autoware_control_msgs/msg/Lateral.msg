# Steering of an Ackermann vehicle: the angle of one virtual front tyre (bicycle model),
# positive to the left [rad], and its rate [rad/s] (valid when the flag below is true).
builtin_interfaces/Time stamp
builtin_interfaces/Time control_time
float32 steering_tire_angle
float32 steering_tire_rotation_rate
bool is_defined_steering_tire_rotation_rate
