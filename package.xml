<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>iann_mppi_ros</name>
  <version>0.1.0</version>
  <description>
    IANN-MPPI: an interaction-aware, neural-network-enhanced MPPI planner for merging into
    dense traffic, as ROS 2 nodes (planner, predictor, traffic simulator, bag tools).
  </description>
  <maintainer email="iann-mppi@example.com">iann_mppi_ros maintainers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>iann_mppi_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>ackermann_msgs</exec_depend>
  <!-- autoware_adapter: Autoware's perception, control and planning messages -->
  <exec_depend>autoware_perception_msgs</exec_depend>
  <exec_depend>autoware_control_msgs</exec_depend>
  <exec_depend>autoware_planning_msgs</exec_depend>
  <!-- planner_node's road_frame: inputs in other frames (optional: no PyPI wheel) -->
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- the managed nodes' change_state / get_state (rclpy.lifecycle) -->
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- launch/merge.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- Python libraries, by their rosdep keys (requirements.txt pins them for the venv). -->
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- the lanelet2 Python module (road_frame.reference_line: lanelet2) -->
  <exec_depend>lanelet2_python</exec_depend>
  <!-- bags: the mcap package (its ROS 2 support package's key pulls it in) and rosbags -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- Not declared, having no rosdep key: the optional tool extras pytorch-mppi (the peer
       of the bench tool) and ray (the eval tool's ray backend); pip install them if wanted.
       XML forbids two hyphens in a row inside a comment: write none here. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- test/test_colcon.py parses this file as rosdep does -->
  <test_depend>python3-catkin-pkg</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
