# Snapshot of the traffic scene at one simulation step, published by the simulator.

# Stamp = simulation time of the snapshot (the /clock time); frame_id = world frame.
std_msgs/Header header
# Simulation step counter of this snapshot (0 at episode start) [-].
uint64 step
# State of the ego (planned) vehicle.
VehicleState ego
# States of all surrounding vehicles, in no particular order (match them by id).
VehicleState[] vehicles
