# Motion along base_link's x axis: velocity [m/s], acceleration [m/s^2], jerk [m/s^3]
# (positive forward); the flags say which optional values were filled in.
builtin_interfaces/Time stamp
builtin_interfaces/Time control_time
float32 velocity
float32 acceleration
float32 jerk
bool is_defined_acceleration
bool is_defined_jerk
