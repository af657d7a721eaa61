# One params file for the whole stack of test_e2e_stack.py: each node reads its own section.
sim_node:
  ros__parameters:
    mode: lockstep
    num_episodes: 1
    seed: 0
    behavior: probabilistic
    min_subscribers: 3          # planner, predictor, bag recorder
    wait_for_peers_s: 30.0
    command_timeout_s: 5.0      # generous: a loaded CI machine must not trigger the fallback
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
      mode: service
      service_timeout_s: 1.0
predictor_node:
  ros__parameters:
    model: cv
    device: cpu
