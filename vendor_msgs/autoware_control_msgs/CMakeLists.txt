# Built by scripts/setup.sh into .venv only where no autoware_control_msgs is installed (see ../README.md).
cmake_minimum_required(VERSION 3.16)
project(autoware_control_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
# Against the ROS 2 PyPI wheels (setup.sh passes the folder); see msg_defs/cmake.
if(DEFINED IANN_MPPI_CMAKE_DIR)
  include(${IANN_MPPI_CMAKE_DIR}/drop_missing_include_dirs.cmake)
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Control.msg"
  "msg/Lateral.msg"
  "msg/Longitudinal.msg"
  DEPENDENCIES builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
