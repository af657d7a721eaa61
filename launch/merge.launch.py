"""One merge scenario on a real ROS 2 install: the simulator, the predictor, the planner and a bag.

    ros2 launch iann_mppi_ros merge.launch.py [record:=false] [bag:=bags/run1]

The same four nodes with the same params files as ``iann-mppi demo`` (which starts them as plain
processes where there is no ``ros2 launch``). The planner gets ``predictor.mode: service`` on
top of params/planner.yaml, so it asks predictor_node (PredictBatch); the Fast DDS profile
params/fastdds_shm.xml (large shared-memory segment) is set for every node.

sim_node starts only after ``predictor_probe`` exits 0: it has had a full-size PredictBatch
answer (the planner's K, N, H_pred) within the planner's realtime deadline through the real
service, so step 0 never meets a cold predictor. If the probe fails, the launch shuts down.
sim_node then waits for its three traffic_state subscribers (planner, predictor, recorder)
before step 0; with record:=false it starts after wait_for_peers_s (params/sim.yaml) instead.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    LogInfo,
    RegisterEventHandler,
    SetEnvironmentVariable,
)
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "iann_mppi_ros"


def generate_launch_description() -> LaunchDescription:
    params = os.path.join(get_package_share_directory(PACKAGE), "params")

    def params_file(name: str) -> str:
        return os.path.join(params, name)

    probe = Node(package=PACKAGE, executable="predictor_probe", name="predictor_probe",
                 output="screen", parameters=[{"planner_params": params_file("planner.yaml")}])
    sim = Node(package=PACKAGE, executable="sim_node", name="sim_node", output="screen",
               parameters=[params_file("sim.yaml"), {"min_subscribers": 3}])

    def after_probe(event, context):
        if event.returncode == 0:
            return [sim]
        return [LogInfo(msg="predictor_probe failed: the predictor never answered; stopping"),
                EmitEvent(event=Shutdown(reason="predictor not warm"))]

    return LaunchDescription([
        DeclareLaunchArgument("record", default_value="true", description="record a bag"),
        DeclareLaunchArgument("bag", default_value="", description="bag directory"),
        SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", params_file("fastdds_shm.xml")),
        Node(package=PACKAGE, executable="bag_recorder", name="bag_recorder", output="screen",
             parameters=[params_file("bag_recorder.yaml"), {"output": LaunchConfiguration("bag")}],
             condition=IfCondition(LaunchConfiguration("record"))),
        Node(package=PACKAGE, executable="predictor_node", name="predictor_node",
             output="screen", parameters=[params_file("predictor.yaml")]),
        Node(package=PACKAGE, executable="planner_node", name="planner_node", output="screen",
             parameters=[params_file("planner.yaml"), {"predictor.mode": "service"}]),
        probe,
        RegisterEventHandler(OnProcessExit(target_action=probe, on_exit=after_probe)),
    ])
