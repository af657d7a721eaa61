cmake_minimum_required(VERSION 3.16)
project(iann_mppi_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
# Lets the package build against the ROS 2 PyPI wheels as well (a no-op elsewhere).
include(cmake/drop_missing_include_dirs.cmake)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/VehicleState.msg"
  "msg/TrafficState.msg"
  "msg/RoadGeometry.msg"
  "msg/ControlCommand.msg"
  "msg/PlannerDiagnostics.msg"
  "msg/PredictedTrajectories.msg"
  "msg/EpisodeStatus.msg"
  "msg/SpeedLimit.msg"
  "srv/PredictBatch.srv"
  "srv/SetLaneGoal.srv"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
