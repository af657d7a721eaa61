# Merge-scenario simulator (sim_node). Run:
#   sim_node --ros-args --params-file params/sim.yaml
# Every key is optional (defaults = the values below); an unknown key or a wrong type stops the
# node at start-up with the key named. Units: m, s, rad, m/s, m/s^2.
# '/**': applies to sim_node under any namespace and node name (-r __ns:=/car1, -r __node:=...);
# given to another node, its keys are unknown there and stop that node.
/**:
  ros__parameters:
    mode: lockstep            # lockstep: step k waits for ControlCommand.step == k; realtime: every dt
    seed: 0                   # episode e uses seed + e
    behavior: probabilistic   # probabilistic | uncooperative | cooperative
    num_episodes: 1           # stop after this many; 0 = until shut down
    lockstep_timeout_s: 30.0  # lockstep: step k waits for its command however long it takes;
                              # only after this long (a dead planner: keep it above the planner's
                              # predictor.lockstep_timeout_s) the fallback is applied
    command_timeout_s: 1.0    # realtime: a command older than this is not applied (fallback)
    fallback_acceleration: -0.5  # fallback command: zero steering, this acceleration
    realtime_factor: 1.0      # realtime: sim seconds per wall second
    wait_for_peers_s: 5.0     # wait this long at start for traffic_state subscribers (and, in
                              # lockstep, a control_command publisher), then start anyway
    min_subscribers: 1        # start as soon as this many traffic_state subscribers are matched
                              # (the demo sets 3: planner, predictor, bag recorder)
    peers_settle_s: 0.5       # then wait this long, so a bag recorder is subscribed to every
                              # other topic too before step 0
    frame_id: map
    plot_dir: ""              # when set, a PNG of each finished episode is written there
    scenario:
      road:
        num_lanes: 2
        lane_width: 4.0
        source_lane: 0        # ego starts here (y = 0)
        target_lane: 1        # dense platoon here (y = 4, to the left)
      ego:
        length: 4.5
        width: 2.0
        l_f: 1.4
        l_r: 1.4
        start_x: 0.0          # starts on the source-lane centre at speed v_ref
      traffic:                # a platoon in IDM steady state (sim_node/config.py TrafficConfig)
        num_vehicles: 24      # 12 behind and 12 ahead of the ego: even at the densest spacing
        vehicles_behind_ego: 12 # (7.1 m at 0.5 m/s) a lane-keeping ego that differs from the
                              # platoon speed by the most the draws allow (1 m/s) is still 20 m
                              # inside the platoon after 60 s, so its ends are out of reach
        vehicle_length: 4.5
        vehicle_width: 2.0
        desired_speed_ratio: 2.0  # drivers' IDM v0 = 2 x platoon speed: congested traffic, the
                              # density and not v0 sets the speed; equilibrium gaps within 3.3 %
                              # of s0 + v T, and a driver who falls back accelerates to close up
        lead_vehicle: false   # an extra IDM vehicle ahead of the ego in the source lane
        lead_vehicle_distance: 25.0
      randomization:          # paper: v_ref = 2.5 + U(-1,1), v_init + U(-1,1), x_init + U(-1,1)
        reference_speed: 2.5  # the ego's reference speed v_ref = 2.5 + U(-1,1) * 1.0
        reference_speed_jitter: 1.0
        position_jitter: 1.0  # the platoon's offset along x, one draw (not per vehicle: per-vehicle
                              # draws leave it out of steady state, and its transients open gaps)
        speed_jitter: 1.0     # platoon speed = v_ref + U(-1,1) * 1.0, one draw for the platoon
      zones:                  # see sim_node/behaviors.py for the sketch
        forced_range: 30.0
        forced_min_ahead: 0.0 # forced zone starts when the ego's centre is in the lane ahead of the
                              # driver's centre ("directly in its path", paper); 4.5: fully ahead
        probabilistic_ahead: 12.0
        probabilistic_behind_fraction: 0.5
        lateral_speed_threshold: 0.05
        boundary_margin: 0.5
      behaviors:              # paper: per-step decisions ("at each time step"); its text leaves
                              # the yield braking and gap closing open: chosen here, with reasons
        probabilistic:
          probabilistic_zone: true
          yield_model: sticky    # per_step | sticky. per_step: a fresh draw each step, no memory
                              # (a yield lasts 0.3 s; the previous scenario's tables and the
                              # stored plan traces use it).
                              # sticky: the probabilistic zone is entered by an active push only
                              # (lateral speed toward the lane > sticky.lateral_speed_threshold;
                              # no boundary margin, so hovering at the line draws nothing: a
                              # push is what a driver sees as a merge attempt), a driver there
                              # starts yielding with sticky.p_yield per step and keeps yielding
                              # while the ego stays in its zone (sim_node/behaviors.py)
          sticky: {p_yield: 0.3, lateral_speed_threshold: 0.2}  # CALIBRATED on the CV and IDM-
                              # oracle rows only (results/calibration/README.md): lowest loss
                              # of the grid; on seeds 0-99 CV 67 / 0 (paper 45 / 0, not met),
                              # IDM oracle 94 / 3 (paper 87.5 / 0) success / collision %
          p_yield: 0.125      # per 0.3 s step; the paper gives no value. CALIBRATED against the
                              # constant-velocity row only (paper Table I: CV 45 % success in
                              # probabilistic traffic): CV on seeds 0-39 gave 97.5 / 87.5 / 67.5 /
                              # 55 / 47.5 / 35 / 10 % at p = 0.5 / 0.3 / 0.2 / 0.15 / 0.125 / 0.1 /
                              # 0.05 (results/calibration/README.md). Chosen before any other
                              # predictor ran on the new traffic.
          yield_decel_limit: 1.5      # [m/s^2] a yield is a courtesy: at most b_comfort, except an
                                      # emergency (ego centre in the lane < s0 ahead: up to b_max)
          close_gap_time_headway: 0.0 # 0: drivers never close gaps (the paper does not say so)
          gap_draw_max: 0.0
          driver: {time_headway: 1.0, s0: 2.0, a_max: 1.0, b_comfort: 1.5, delta: 4.0, b_max: 4.0}
        uncooperative:
          probabilistic_zone: false
          yield_model: per_step     # no probabilistic zone: the model does not matter
          sticky: {p_yield: 0.0, lateral_speed_threshold: 0.2}
          p_yield: 0.0
          yield_decel_limit: 1.5
          close_gap_time_headway: 0.0
          gap_draw_max: 6.4   # [m] 0: every driver keeps the platoon's equilibrium gap (all gaps
                              # equal). > 0: each driver's gap drawn U(s_e, max(s_e, this)) once,
                              # its v0 the one that makes it its steady state (drivers content
                              # with the pace keep longer gaps); must stay below the 6.5 m the
                              # ego's footprint needs, so every gap stays shut without a yield.
                              # CALIBRATED for the sticky traffic on CV only: 6.4 (CV 12 / 0 on
                              # seeds 0-99, paper 10 / 0; results/calibration/README.md); 0 gives
                              # the previous scenario (results/old_scenario)
          driver: {time_headway: 1.0, s0: 2.0, a_max: 1.0, b_comfort: 1.5, delta: 4.0, b_max: 4.0}
        cooperative:
          probabilistic_zone: true
          yield_model: per_step
          sticky: {p_yield: 1.0, lateral_speed_threshold: 0.2}
          p_yield: 1.0
          yield_decel_limit: 1.5
          close_gap_time_headway: 0.0
          gap_draw_max: 0.0
          driver: {time_headway: 1.6, s0: 3.0, a_max: 1.0, b_comfort: 1.5, delta: 4.0, b_max: 4.0}
      episode:
        dt: 0.3
        substeps: 3
        time_limit: 60.0
        history_steps: 8
        merge_tolerance_y: 0.5
        merge_tolerance_yaw: 0.05
        merge_hold_s: 1.0
    # QoS of every topic (as in planner.yaml): tf is /tf, clock is /clock
    qos:
      control_command: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      clock: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      tf: {reliability: reliable, durability: volatile, history: keep_last, depth: 100}
      traffic_state: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      road_geometry: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}
      episode_status: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      ego_odom: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      sim_markers: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      applied_command: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      reference_path: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}
      diagnostics: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
    # /diagnostics: checks stepping, inputs (docs/integration.md, "/diagnostics")
    diagnostics:
      period_s: 1.0             # [s] published this often, and at once when a level changes
      window_s: 10.0            # [s] recent counts and rates cover this long
      command_wait_warn_s: 1.0  # [s] lockstep: the current step's wait for its command: WARN
      command_wait_error_s: 10.0  # [s] ... ERROR (lockstep_timeout_s applies the fallback)
      fallback_warn_steps: 1    # consecutive simulator fallback steps: WARN
      fallback_error_steps: 3   # ... ERROR
      rate_warn_fraction: 0.9   # realtime: step rate below this share of realtime_factor / dt: WARN
      rate_error_fraction: 0.5  # ... ERROR
      rejected_warn_count: 1    # rejected (non-finite) commands within window_s: WARN
      rejected_error_count: 10  # ... ERROR
    curved_road:              # the road bent along a reference line, published in frame_id
      enabled: false          # (sim_node/curved_road.py: the ego drives in the map plane, the
      straight_before_m: 10.0 # traffic follows its lanes); also publishes reference_path
      radius_m: 100.0         # [m] positive: a left bend, negative: right (|r| >= 20 m)
      arc_length_m: 100.0     # [m]
      straight_after_m: 100.0 # [m]
