# Built by scripts/setup.sh into .venv only where no autoware_planning_msgs is installed (see ../README.md).
cmake_minimum_required(VERSION 3.16)
project(autoware_planning_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(std_msgs REQUIRED)
find_package(unique_identifier_msgs REQUIRED)
# Against the ROS 2 PyPI wheels (setup.sh passes the folder); see msg_defs/cmake.
if(DEFINED IANN_MPPI_CMAKE_DIR)
  include(${IANN_MPPI_CMAKE_DIR}/drop_missing_include_dirs.cmake)
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/LaneletPrimitive.msg"
  "msg/LaneletRoute.msg"
  "msg/LaneletSegment.msg"
  "msg/Trajectory.msg"
  "msg/TrajectoryPoint.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs std_msgs unique_identifier_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
