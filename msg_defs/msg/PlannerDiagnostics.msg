# Per-planning-step diagnostics of the MPPI planner.

# Stamp = time the planning step finished; frame_id unused.
std_msgs/Header header
# Simulation step (TrafficState.step) this planning step answered [-].
uint64 step
# Wall time of the whole planning step, prediction included [ms].
float64 solve_time_ms
# Wall time spent in the predictor (service call or local model) [ms].
float64 prediction_time_ms
# Names of the cost terms (e.g. goal, lane, velocity, control, steering_rate, jerk,
# boundary, risk); same length and order as cost_term_values.
string[] cost_term_names
# Value of each cost term for the executed plan, summed over the horizon (when the planner
# does not re-predict for the plan: the MPPI-weighted mean over the samples) [cost units].
float64[] cost_term_values
# Total cost of the lowest-cost sample [cost units].
float64 best_cost
# Cost of the executed plan without the risk term ("planning cost") [cost units].
float64 planning_cost
# Effective sample size of the MPPI weights, 1 / sum(w^2), in [1, K] [samples].
float64 effective_sample_size
# Share of the total MPPI weight held by samples drawn around the left-lane spline [0..1].
float64 weight_share_left_spline
# Share of the total MPPI weight held by samples drawn around the right-lane spline [0..1].
float64 weight_share_right_spline
# Share of the total MPPI weight held by samples drawn around the nominal sequence [0..1].
float64 weight_share_nominal
# Name of the predictor that produced the predictions used (e.g. "cv", "idm", "sgan").
string predictor_name
# One of ControlCommand.STATUS_* (same meaning).
uint8 status
# Human-readable detail for status (empty when OK).
string status_text
# Number of input messages rejected by validation since the node started [-].
uint32 rejected_messages
