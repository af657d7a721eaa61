"""package.xml as a real ROS install's tools read it: catkin_pkg (what rosdep and colcon use)
parses and validates it, colcon identifies the package as ``ros.ament_python``, and every
package the code imports is declared by its rosdep key.

A manifest that is not well-formed XML is no error for pip, but catkin_pkg refuses it and colcon
then builds the folder as a plain Python package: not in the ament index, so ``ros2 launch`` and
``ros2 run`` cannot find it (test_colcon.py checks the index after a real build).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package
from colcon_core.package_identification import get_package_identification_extensions, identify

ROOT = Path(__file__).resolve().parents[1]
MANIFESTS = [ROOT / "package.xml", ROOT / "msg_defs" / "package.xml",
             *sorted((ROOT / "vendor_msgs").glob("*/package.xml"))]

# Imported top-level module -> its rosdep key (ROS packages are their own key).
ROSDEP_KEYS = {
    "torch": "python3-torch", "numpy": "python3-numpy", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm",
    "mcap": "mcap-ros2-support", "rosbags": "python3-rosbags-pip",
    "pytest": "python3-pytest", "hypothesis": "python3-hypothesis",
    "catkin_pkg": "python3-catkin-pkg", "lanelet2": "lanelet2_python",
}
ROS_PACKAGES = {
    "rclpy", "iann_mppi_msgs", "std_msgs", "geometry_msgs", "nav_msgs", "visualization_msgs",
    "diagnostic_msgs", "rosgraph_msgs", "tf2_msgs", "ackermann_msgs", "builtin_interfaces",
    "rcl_interfaces", "ament_index_python", "launch", "launch_ros", "lifecycle_msgs", "tf2_ros",
    "autoware_perception_msgs", "autoware_control_msgs", "autoware_planning_msgs",
    "unique_identifier_msgs",
}
# Optional extras without a rosdep key, imported only inside the tool that needs them (the
# manifest's comment says so); and the build tool the colcon tests drive.
UNDECLARED = {"ray", "pytorch_mppi", "colcon_core"}
OWN = {"iann_mppi_ros", "sim_node", "plan_reference", "planner_helpers", "ros_helpers",
       "foxglove_layout", "rviz_config", "test_bag_format", "test_commonroad",
       "lane_keeping_scene"}


@pytest.mark.parametrize("path", MANIFESTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_manifest_parses_and_validates_as_rosdep_reads_it(path: Path) -> None:
    package = parse_package(str(path))  # raises InvalidPackage on malformed XML
    package.validate()
    assert package.package_format == 3


def test_the_package_is_ament_python() -> None:
    package = parse_package(str(ROOT / "package.xml"))
    assert package.name == "iann_mppi_ros"
    assert [e.content for e in package.exports if e.tagname == "build_type"] == ["ament_python"]


def test_colcon_identifies_the_package_as_ros_ament_python() -> None:
    extensions = get_package_identification_extensions()
    assert identify(extensions, str(ROOT)).type == "ros.ament_python"
    assert identify(extensions, str(ROOT / "msg_defs")).type == "ros.ament_cmake"


def _imports(folder: Path) -> set[str]:
    """Top-level names of every module the Python files under ``folder`` import."""
    names: set[str] = set()
    for file in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(file.read_text(), str(file))):
            if isinstance(node, ast.Import):
                names |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - OWN - {"__future__"}


def _keys(names: set[str]) -> set[str]:
    unknown = names - ROS_PACKAGES - set(ROSDEP_KEYS) - UNDECLARED
    assert not unknown, (f"imported but not mapped to a rosdep key here: {sorted(unknown)}; "
                         "declare it in package.xml and add it to this test's table")
    return {ROSDEP_KEYS.get(n, n) for n in names - UNDECLARED}


def test_every_imported_package_is_declared() -> None:
    package = parse_package(str(ROOT / "package.xml"))
    run = {d.name for d in package.exec_depends}
    test = {d.name for d in package.test_depends}
    code = set().union(*(_imports(ROOT / d) for d in ("iann_mppi_ros", "sim_node", "launch")))
    missing = _keys(code) - run
    assert not missing, f"imported by the package, not an exec_depend: {sorted(missing)}"
    missing = _keys(_imports(ROOT / "test")) - run - test
    assert not missing, f"imported by the tests, not declared: {sorted(missing)}"
    # The check can fail: rcl_interfaces (ros/params.py) was once imported but not declared.
    assert "rcl_interfaces" in _keys(code)
