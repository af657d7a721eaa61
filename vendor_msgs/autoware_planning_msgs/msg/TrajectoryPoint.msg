# One point of a Trajectory: its time after the header stamp, the pose, and the motion there
# (velocities [m/s], acceleration [m/s^2] of the absolute motion, yaw rate [rad/s], wheel
# angles [rad]).
builtin_interfaces/Duration time_from_start
geometry_msgs/Pose pose
float32 longitudinal_velocity_mps
float32 lateral_velocity_mps
float32 acceleration_mps2
float32 heading_rate_rps
float32 front_wheel_angle_rad
float32 rear_wheel_angle_rad
