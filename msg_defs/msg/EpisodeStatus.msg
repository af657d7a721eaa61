# Progress and outcome of the current simulation episode.

# Stamp = simulation time; frame_id unused.
std_msgs/Header header
# Episode counter, 0 for the first episode since the simulator started [-].
uint32 episode
# Simulation step within the episode [-].
uint64 step
# Simulation time since episode start [s].
float64 time
# Seed of the episode's random generator [-].
int64 seed
# True once the ego has completed the merge into the target lane.
bool merged
# True once the ego has collided with another vehicle (three-circle check).
bool collided
# True when the episode has ended (merged, collided or out of time).
bool done
# Time from episode start to the completed merge [s]; NaN until merged.
float64 merge_time
# Behavior model of the surrounding drivers (e.g. "probabilistic", "uncooperative",
# "cooperative").
string behavior_model
# Why the episode ended: "" (still running), "merged", "collision" or "time_limit".
string termination_reason
# Commands applied so far this episode that were fallbacks, by who substituted them: the
# simulator itself (no command in time: ControlCommand.STATUS_FALLBACK_TIMEOUT) ...
uint32 sim_fallback_steps
# ... or the planner (its command's status was a fallback: predictor, stale state, invalid input)
uint32 planner_fallback_steps
# ... of which planned with constant velocity because the configured predictor failed
# (STATUS_FALLBACK_PREDICTOR). All three 0: every command was planned as configured.
uint32 predictor_fallback_steps
