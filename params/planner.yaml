# planner_node parameters (ROS 2 params file). Every key is validated at start-up: an unknown key
# or a wrong type stops the node with the key named. Defaults = the paper's Table
# simulation-params; see iann_mppi_ros/core/planner_config.py for what each value means.
# '/**': applies to planner_node under any namespace and node name (-r __ns:=/car1, -r __node:=...);
# given to another node, its keys are unknown there and stop that node.
/**:
  ros__parameters:
    planner:
      horizon: 17               # H
      prediction_horizon: 8     # H_pred
      dt: 0.3                   # [s]
      num_vehicles: 5           # N_veh nearest vehicles in the ego's or an adjacent lane
      vehicle_range_m: 40.0     # [m] longitudinal range for "surrounding" vehicles
      steering_min: -0.1        # [rad]
      steering_max: 0.1
      accel_min: -0.5           # [m/s^2]
      accel_max: 0.5
      temperature: 1.0          # lambda
      eta: 1.0
      reference_speed: 2.5      # [m/s] v_ref when the observation carries none (road message: 0)
      seed: 0
      device: auto              # auto | cpu | cuda
      report_predictions: true  # predict once more for the executed plan (markers, diagnostics)
      ego_length: 4.5           # [m] the ego's box when the observation carries none
      ego_width: 2.0            # [m] (TrafficState and the simulator always do)
      bicycle:
        l_f: 1.4                # [m] centre of mass to front axle
        l_r: 1.4                # [m] centre of mass to rear axle
        min_speed: 0.0
      sampling:
        num_samples: 1500       # K
        samples_per_spline: 300 # M (per existing neighbouring lane)
        use_spline_prior: true
        # Sigma / Sigma_spline of the paper as printed (variances). sigma_order says which control
        # each entry is: acceleration_steering (default: each noise scaled with its bounds) or
        # steering_acceleration (the paper's literal order u = [delta, a]). See planner_config.py.
        sigma: [0.1, 0.001]
        sigma_spline: [0.1, 0.0005]
        sigma_order: acceleration_steering
        weighting: biased       # biased (Biased-MPPI) | importance (plain MPPI; no spline prior only)
      spline:
        lane_change_time_s: 8.0 # spline length = max(min_length_m, v * lane_change_time_s)
        min_length_m: 15.0
        stanley_gain: 0.5       # k
        stanley_softening: 1.0  # k_s [m/s]
        speed_kp: 0.5
        speed_ki: 0.05
        speed_kd: 0.0
      cost:
        goal_epsilon_x: 4.0     # [m^2] goal indicators charge while NOT within epsilon
        goal_epsilon_y: 6.25    # [m^2]
        lane_centering: committed # nearest (paper: centre of the occupied lane) | committed: the
                                # target lane's centre inside the goal band (else a stall 0.5 m
                                # short of the lane line; core/cost.py)
        risk_beta_length: 0.25  # beta_L
        risk_beta_width: 0.25   # beta_W
        collision_margin_m: 0.5 # [m] clearance below which the collision term starts
        lane_keeping_preview_s: 1.0 # [s] lane_keeping charges the offset of the point this
                                # far ahead along the heading (damps the approach; 0: the ego's)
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
          collision: 50.0        # three-circle clearance ramp (project addition; 0 = paper)
          lane_keeping: 10.0     # only while the goal is keep lane (after a merge, or on
                                 # request; core/goal.py): holds the lane centre; 0 in a merge
      risk:                     # beyond the paper (issue 15): risk over S sampled futures
        samples: 1              # S per candidate and vehicle; 1 = the paper (one prediction).
                                # > 1 needs predictor.model: student_stochastic (in process)
        aggregate: expectation  # expectation | cvar | worst, over the S scenarios' safety cost
        cvar_alpha: 0.9         # cvar: mean of the worst 1 - alpha (S <= 10: the worst one)
      modes:                    # beyond the paper: yield / no-yield outcomes per vehicle
        enabled: false          # true: needs a predictor with predict_modes (idm_modes) and
                                # risk.samples: 1; false = the paper's single-future planner
        safety: expectation     # expectation: p c(yield) + (1 - p) c(no yield) per vehicle;
                                # chance: the worst c over the modes at least chance_epsilon likely
        chance_epsilon: 0.1     # [0, 1]; the more likely mode always counts (0 = worst of both)
        no_yield_steps: 0       # > 0: the no-yield mode's safety over its first steps only (a
                                # contingency: re-planned before the rest is driven); 0 = all
    node:
      autostart: true           # configure + activate at start-up; false: start unconfigured for
                                # a lifecycle manager (launch file, demo, multi, bag replan)
      mode: lockstep            # lockstep: one command per TrafficState, for its step; realtime:
                                # plan at 1/dt on the latest state
      state_timeout_s: 1.0      # [s] realtime: no TrafficState this long -> stale-state fallback
      lockstep_input_timeout_s: 10.0  # [s] lockstep: a state waits this long for road_geometry
                                # (input: odometry: for an odometry as new as it); a liveness
                                # limit for a peer that sends none, then the invalid-input
                                # fallback; below sim_node's lockstep_timeout_s
      marker_samples: 20        # sampled trajectories drawn in planner_markers (cost-coloured)
      publish_markers: true
      max_vehicles: 64          # TrafficStates with more surrounding vehicles are rejected
      history_steps: 8          # observed history T_hist (match sim_node's history_steps)
      frame_id: map
      input: traffic_state      # traffic_state: ego from TrafficState, road from road_geometry;
                                # odometry: ego from nav_msgs/Odometry on ego_odom, road from
                                # road.* (required then; docs/integration.md "Two input modes")
      initial_goal: merge       # a new road's goal: merge (into its target lane, the paper's
                                # episode) | keep_lane (its source lane, until set_lane_goal)
      odometry_max_age_s: 0.5   # [s] odometry input, realtime: older -> stale-state fallback
      odometry_max_future_s: 1.0  # [s] odometry input: stamped later than its TrafficState by
                                # more -> rejected and dropped (a clock fault), fallback (0-60)
      publish_ackermann: false  # also ackermann_msgs/AckermannDriveStamped on ackermann_cmd
      ackermann_frame_id: base_link
      torch_threads: 1          # torch CPU threads (0 = one per core). 1: the stack's processes
                                # share the CPU and torch's spin-waiting threads oversubscribe it
    predictor:
      mode: inprocess           # inprocess | service (PredictBatch of predictor_node)
      model: student            # inprocess model from the registry (student, cv, idm, teacher)
      service_name: predict_batch
      # Lockstep waits for the answer to each step, whatever it takes: the outcome never
      # depends on how fast the nodes are. Only a dead predictor ends the wait:
      lockstep_timeout_s: 10.0  # [s] lockstep: no answer this long -> constant velocity this step
      lockstep_retry_steps: 10  # lockstep: then this many steps with constant velocity before
                                # calling again (counted in steps, not seconds)
      # Realtime has a deadline instead:
      service_timeout_s: 0.1    # [s] realtime: a later answer is a failure: constant velocity
      retry_period_s: 1.0       # [s] realtime: after a timeout, plan with constant velocity this
                                # long before calling the service again
    # QoS of every topic: reliability reliable | best_effort (a best_effort subscription also
    # matches sensor-data publishers), durability volatile | transient_local (latched: a late
    # joiner gets the last depth messages), history keep_last | keep_all, depth. A key left
    # out keeps that topic's default below. An input whose publisher cannot be matched is an
    # ERROR on /diagnostics naming the key to change.
    qos:
      traffic_state: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      road_geometry: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}
      ego_odom: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      reference_path: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}
      speed_limit: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      control_command: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      ackermann_cmd: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      planned_path: {reliability: reliable, durability: transient_local, history: keep_last, depth: 10}
      planner_diagnostics: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      planner_markers: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      diagnostics: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
    # /diagnostics (diagnostic_msgs/DiagnosticArray): checks planning, fallback, inputs,
    # predictor; OK / WARN / ERROR by these thresholds (docs/integration.md, "/diagnostics")
    diagnostics:
      period_s: 1.0             # [s] published this often, and at once when a level changes
      window_s: 10.0            # [s] recent counts and maxima cover this long
      solve_budget_ms: 0.0      # [ms] a planning step's budget (0: planner.dt)
      solve_warn_fraction: 0.5  # last solve time >= this share of the budget: WARN
      solve_error_fraction: 1.0 # >= this share: ERROR
      fallback_error_steps: 3   # consecutive braking fallbacks (invalid input, stale state):
                                # WARN from the first, ERROR from this many
      rejected_warn_count: 1    # rejected input messages within window_s: WARN
      rejected_error_count: 10  # ... ERROR
      predictor_answer_warn_ms: 50.0   # [ms] the last prediction's answer time: WARN
      predictor_answer_error_ms: 100.0 # [ms] ERROR (the realtime service deadline); a step
                                # whose prediction fell back to constant velocity: ERROR
    road_frame:                 # the road's frame (docs/integration.md "Curved roads")
      reference_line: none      # none: inputs in a road-aligned frame_id, lanes along +x;
                                # points (points_x/points_y) | path_topic (nav_msgs/Path on
                                # reference_path, transient local) | lanelet2 (lanelet2_map,
                                # lanelet2_route, lanelet2_origin_lat/lon): plan in its Frenet
                                # frame, inputs and outputs in frame_id (predictor.mode
                                # inprocess only)
      knot_spacing_m: 5.0       # [m] the reference line's spline knots (what smooths it)
      ego_reference: center     # ego_odom's pose: center (box centre) | rear_axle (REP 105
                                # base_link); planned_path is published for the same point
      rear_axle_to_center_m: 0.0  # [m] rear_axle: the centre this far ahead (0: planner l_r)
