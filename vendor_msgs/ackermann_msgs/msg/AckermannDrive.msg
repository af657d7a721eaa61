# Drive command of a vehicle with Ackermann steering.
# steering_angle [rad], positive to the left; steering_angle_velocity [rad/s] (0: as fast as
# possible); speed [m/s] (negative: backwards); acceleration [m/s^2]; jerk [m/s^3].
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
