# Control applied to the ego vehicle for one simulation step (kinematic bicycle model input).

# Status codes (shared with PlannerDiagnostics.status).
# Planned normally with the configured predictor.
uint8 STATUS_OK=0
# The latest TrafficState was too old; the command is a safe fallback (e.g. gentle braking).
uint8 STATUS_FALLBACK_STALE_STATE=1
# The inputs failed validation (NaN, inconsistent sizes, ...); the command is a safe fallback.
uint8 STATUS_FALLBACK_INVALID_INPUT=2
# Planned with the constant-velocity fallback predictor because the configured one failed.
uint8 STATUS_FALLBACK_PREDICTOR=3
# Applied by the simulator itself because no command arrived in time.
uint8 STATUS_FALLBACK_TIMEOUT=4

# Stamp = time the command was produced; frame_id unused.
std_msgs/Header header
# Simulation step (TrafficState.step) this command answers [-].
uint64 step
# Front-wheel steering angle, positive turns left [rad].
float64 steering_angle
# Longitudinal acceleration [m/s^2].
float64 acceleration
# One of the STATUS_* constants above.
uint8 status
# Human-readable detail for status (empty when STATUS_OK).
string status_text
