# One params file for the whole stack of test_e2e_stack.py: each node reads its own section.
sim_node:
  ros__parameters:
    mode: lockstep
    num_episodes: 1
    seed: 0
    behavior: probabilistic
    min_subscribers: 4          # planner, predictor, bag recorder, the test's monitor
    wait_for_peers_s: 30.0
    lockstep_timeout_s: 60.0    # a dead planner only; a slow one is waited for
    scenario:
      episode:
        time_limit: 9.6         # 32 steps
planner_node:
  ros__parameters:
    planner:
      device: cpu
      sampling:
        num_samples: 500
        samples_per_spline: 100
    predictor:
      mode: service             # lockstep: waits for every answer (lockstep_timeout_s: 10 s)
predictor_node:
  ros__parameters:
    model: student
    device: cpu
    warmup_candidates: 500      # the planner's K above
