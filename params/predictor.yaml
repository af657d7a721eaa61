# predictor_node parameters (ROS 2 params file). Run:
#   predictor_node --ros-args --params-file params/predictor.yaml
# Every key is optional (defaults = the values below); an unknown key or a wrong type stops the
# node at start-up with the key named.
# '/**': applies to predictor_node under any namespace and node name (-r __ns:=/car1, -r __node:=...);
# given to another node, its keys are unknown there and stop that node.
/**:
  ros__parameters:
    autostart: true             # configure + activate at start-up; false: start unconfigured
                                # for a lifecycle manager (launch file, demo, bag replan)
    model: student              # registry name: student, cv, idm, teacher
    device: cpu                 # auto | cpu | cuda
    # What it shares with the planner it serves comes from the planner's params file:
    #   dt, history_steps, prediction_horizon, frame_id  <- planner.dt, node.history_steps,
    #     planner.prediction_horizon, node.frame_id
    #   warmup_candidates, warmup_vehicles (the warm-up requests' K and N) <-
    #     planner.sampling.num_samples, planner.num_vehicles
    # The launch file and the demo set planner_params; setting one of these keys as well is an
    # error naming it. Without planner_params (ros2 run) they are this node's own parameters
    # (defaults: the shipped planner's values, 0.3 s, 8, 8, map, 1500, 5).
    planner_params: ""          # planner_node's params file ("" = none)
    ego_length: 4.5             # [m] warm-up scene only; requests use the TrafficState's sizes
    ego_width: 2.0
    service_name: predict_batch
    history_wait_s: 1.0         # [s] a request for a step not seen yet waits this long for it
                                # (a liveness limit: the state is on its way)
    warmup_requests: 2          # before serving: this many full-size requests (the planner's
                                # K, N, prediction_horizon; the first pays the one-time costs)
    observations_kept: 16       # recent steps a request may refer to
    max_candidates: 4096        # requests above these limits get success=false
    max_horizon: 64
    max_vehicles: 64
    broadcast_non_interactive: true  # non-interactive model: answer one future for all K
    publish_plan_predictions: true   # predicted_trajectories + predictor_markers for planned_path
    torch_threads: 1            # torch CPU threads (0 = one per core); see planner.yaml
    planner_client: planner_node_predict_client  # the configured planner's PredictBatch client
                                # (node name, this namespace): served first, others after it;
                                # "" = every client alike, in order
    planner_due_s: 0.2          # [s] another client's request waits at most this long after a
                                # TrafficState for the planner's request for it
    # QoS of every topic (as in planner.yaml; the PredictBatch service keeps the default)
    qos:
      traffic_state: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      road_geometry: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}
      planned_path: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      predicted_trajectories: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      predictor_markers: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      diagnostics: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
    # /diagnostics: checks service, queue, inputs (docs/integration.md, "/diagnostics")
    diagnostics:
      period_s: 1.0             # [s] published this often, and at once after a failed request
      window_s: 10.0            # [s] recent counts and maxima cover this long
      answer_warn_ms: 50.0      # [ms] the last PredictBatch answer's time: WARN
      answer_error_ms: 100.0    # [ms] ERROR (the planner's realtime deadline)
      failed_warn_count: 1      # failed requests within window_s: WARN
      failed_error_count: 10    # ... ERROR
      pending_warn: 2           # other clients' requests waiting behind the planner's: WARN
      pending_error: 8          # ... ERROR
      rejected_warn_count: 1    # rejected input messages within window_s: WARN
      rejected_error_count: 10  # ... ERROR
