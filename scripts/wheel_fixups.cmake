# Injected with -DCMAKE_PROJECT_INCLUDE=... by scripts/setup.sh only (never by colcon).
#
# The ROS 2 PyPI wheels were built in a manylinux container, and their exported CMake targets
# (e.g. std_msgs::std_msgs__rosidl_generator_py) still name that container's Python include
# directory (/opt/python/cp311-cp311/include/python3.11). CMake refuses to generate with an
# imported target that lists a non-existent include path. After the project's CMakeLists.txt
# has been processed (deferred call), drop such paths from every imported target; the correct
# Python include directory comes from this machine's FindPython3 anyway.
function(_iann_wheel_drop_missing_include_dirs)
  get_directory_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" IMPORTED_TARGETS)
  foreach(_t IN LISTS _targets)
    get_target_property(_dirs ${_t} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_kept "")
    set(_changed FALSE)
    foreach(_d IN LISTS _dirs)
      if(_d MATCHES "^\\$<" OR EXISTS "${_d}")
        list(APPEND _kept "${_d}")
      else()
        set(_changed TRUE)
      endif()
    endforeach()
    if(_changed)
      set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
    endif()
  endforeach()
endfunction()

cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _iann_wheel_drop_missing_include_dirs)
