# Merge-scenario simulator (sim_node). Run:
#   sim_node --ros-args --params-file params/sim.yaml
# Every key is optional (defaults = the values below); an unknown key or a wrong type stops the
# node at start-up with the key named. Units: m, s, rad, m/s, m/s^2.
sim_node:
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
      traffic:
        num_vehicles: 8       # target-lane platoon, spacing = IDM desired gap at v_ref + length
        vehicles_behind_ego: 4
        vehicle_length: 4.5
        vehicle_width: 2.0
        lead_vehicle: false   # an extra IDM vehicle ahead of the ego in the source lane
        lead_vehicle_distance: 25.0
      randomization:          # paper: v_ref = 2.5 + U(-1,1), x + U(-1,1), v + U(-1,1)
        reference_speed: 2.5
        reference_speed_jitter: 1.0
        position_jitter: 1.0
        speed_jitter: 1.0
      zones:                  # see sim_node/behaviors.py for the sketch
        forced_range: 30.0
        probabilistic_ahead: 12.0
        probabilistic_behind_fraction: 0.5
        lateral_speed_threshold: 0.05
        boundary_margin: 0.5
      behaviors:
        probabilistic:
          probabilistic_zone: true
          p_yield: 0.5
          driver: {time_headway: 1.0, s0: 2.0, a_max: 1.0, b_comfort: 1.5, delta: 4.0, b_max: 4.0}
        uncooperative:
          probabilistic_zone: false
          p_yield: 0.0
          driver: {time_headway: 1.0, s0: 2.0, a_max: 1.0, b_comfort: 1.5, delta: 4.0, b_max: 4.0}
        cooperative:
          probabilistic_zone: true
          p_yield: 1.0
          driver: {time_headway: 1.6, s0: 3.0, a_max: 1.0, b_comfort: 1.5, delta: 4.0, b_max: 4.0}
      episode:
        dt: 0.3
        substeps: 3
        time_limit: 60.0
        history_steps: 8
        merge_tolerance_y: 0.5
        merge_tolerance_yaw: 0.05
        merge_hold_s: 1.0
