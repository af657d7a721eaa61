# autoware_adapter parameters (ROS 2 params file): planner_node on Autoware's and Nav2's
# interfaces (iann_mppi_ros/nodes/autoware_adapter.py; docs/integration.md, "Autoware and Nav2
# adapters"). Every key is validated at start-up: an unknown key, a wrong type or an
# out-of-range value stops the node with the key named. Run beside a planner_node with
# node.input: odometry, remapping the topics to the stack's names, e.g.
#   autoware_adapter --ros-args --params-file params/autoware_adapter.yaml \
#     -p planner_params:=params/planner.yaml \
#     -r tracked_objects:=/perception/object_recognition/tracking/objects \
#     -r ego_odom:=/localization/kinematic_state -r control_cmd:=/control/command/control_cmd
# '/**': applies to autoware_adapter under any namespace and node name.
/**:
  ros__parameters:
    planner_params: ""          # required: planner_node's params file, the one the planner runs
                                # with (planner.dt, planner.bicycle, the ego's box are read
                                # from it), e.g. -p planner_params:=params/planner.yaml
    autostart: true             # configure + activate at start-up; false: start unconfigured
                                # for a lifecycle manager (a managed node, as planner_node)
    frame_id: map               # frame of tracked_objects and ego_odom (planner node.frame_id)
    ego_id: 0                   # TrafficState.ego.id; the objects get the ids after it
    publish_control: true       # control_cmd: autoware_control_msgs/Control
    publish_trajectory: true    # trajectory: autoware_planning_msgs/Trajectory (from planned_path)
    publish_cmd_vel: true       # cmd_vel: geometry_msgs/TwistStamped (Nav2)
    cmd_vel_frame_id: base_link # header.frame_id of cmd_vel
    route_requests: false       # true: route (autoware_planning_msgs/LaneletRoute) -> the
                                # planner's lane goal (set_lane_goal): the lane of the route's
                                # last preferred lanelet on the planner's road; needs the
                                # planner's road_frame.reference_line: lanelet2 in planner_params
    diagnostics_period_s: 1.0   # [s] /diagnostics period (and at once on a level change)
    diagnostics_window_s: 5.0   # [s] how long a fault keeps its check WARN / ERROR
    objects:
      # the labels taken as vehicles (the most probable classification decides); the others
      # (unknown, bicycle, pedestrian, animal, hazard, over_drivable, under_drivable) are refused
      vehicle_labels: [car, truck, bus, trailer, motorcycle]
      min_existence_probability: 0.0  # objects less likely than this are refused
      max_vehicles: 64          # the nearest this many to the ego (planner node.max_vehicles)
      forget_after_s: 10.0      # [s] an object unseen this long loses its id
    qos:                        # every topic: reliability, durability, history, depth
      tracked_objects: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      ego_odom: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      route: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}
      control_command: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      planned_path: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      traffic_state: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      control_cmd: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      trajectory: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      cmd_vel: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
      diagnostics: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
