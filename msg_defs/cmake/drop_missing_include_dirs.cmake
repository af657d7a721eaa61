# Included by msg_defs/CMakeLists.txt; a no-op wherever every exported include directory
# exists (a regular ROS 2 install).
#
# The ROS 2 PyPI wheels were built in a manylinux container, and some of their exported CMake
# targets (e.g. std_msgs::std_msgs__rosidl_generator_py) still name that container's Python
# include directory (/opt/python/cp311-cp311/include/python3.11). CMake refuses to generate
# with an imported target that lists a non-existent include path. After the rest of the
# CMakeLists.txt has run (deferred call), drop such paths from every imported target of this
# directory; the Python headers themselves come from this machine's FindPython3.
function(_iann_drop_missing_include_dirs)
  get_directory_property(_targets DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}" IMPORTED_TARGETS)
  foreach(_t IN LISTS _targets)
    get_target_property(_dirs ${_t} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_kept "")
    set(_dropped "")
    foreach(_d IN LISTS _dirs)
      # Generator expressions are evaluated later; only literal paths can be checked here.
      if(_d MATCHES "^\\$<" OR EXISTS "${_d}")
        list(APPEND _kept "${_d}")
      else()
        list(APPEND _dropped "${_d}")
      endif()
    endforeach()
    if(_dropped)
      message(STATUS "${_t}: dropping missing include directories ${_dropped}")
      set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
    endif()
  endforeach()
endfunction()

cmake_language(DEFER DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}"
  CALL _iann_drop_missing_include_dirs)
