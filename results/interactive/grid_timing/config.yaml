command: iann-mppi eval --workers 2 --predictors cv,idm_oracle,student --runs 100
  --behaviors probabilistic,uncooperative,cooperative --out build/grid_timing
git_revision: eb896cb27f5af69ade6343b93cdc8f3a64b8ccbd
machine: AMD EPYC (x86_64), 2 cores
fingerprint: 9ad955cb9109afbe
planner:
  horizon: 17
  prediction_horizon: 8
  dt: 0.3
  num_vehicles: 5
  vehicle_range_m: 40.0
  steering_min: -0.1
  steering_max: 0.1
  accel_min: -0.5
  accel_max: 0.5
  temperature: 1.0
  eta: 1.0
  reference_speed: 2.5
  seed: 0
  device: auto
  report_predictions: true
  ego_length: 4.5
  ego_width: 2.0
  bicycle:
    l_f: 1.4
    l_r: 1.4
    min_speed: 0.0
  sampling:
    num_samples: 1500
    samples_per_spline: 300
    use_spline_prior: true
    sigma:
    - 0.1
    - 0.001
    sigma_spline:
    - 0.1
    - 0.0005
    sigma_order: acceleration_steering
    weighting: biased
  spline:
    lane_change_time_s: 8.0
    min_length_m: 15.0
    stanley_gain: 0.5
    stanley_softening: 1.0
    speed_kp: 0.5
    speed_ki: 0.05
    speed_kd: 0.0
  cost:
    weights:
      goal_x: 0.1
      goal_y: 1.0
      lane_centering: 0.2
      velocity: 0.5
      steering: 5.0
      acceleration: 0.5
      steering_rate: 20.0
      jerk: 1.0
      road_boundary: 1.0
      risk: 1000.0
      off_road: 50.0
      collision: 50.0
      lane_keeping: 10.0
    goal_epsilon_x: 4.0
    goal_epsilon_y: 6.25
    lane_centering: committed
    risk_beta_length: 0.25
    risk_beta_width: 0.25
    collision_margin_m: 0.5
    lane_keeping_preview_s: 1.0
  risk:
    samples: 1
    aggregate: expectation
    cvar_alpha: 0.9
  modes:
    enabled: false
    safety: expectation
    chance_epsilon: 0.1
    no_yield_steps: 0
sim_params: /work/main/params/sim.yaml
sim_overrides: {}
weights: shipped
