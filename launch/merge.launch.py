"""One merge scenario on a real ROS 2 install: the simulator, the predictor, the planner and a bag.

    ros2 launch iann_mppi_ros merge.launch.py [record:=false] [bag:=bags/run1]
        [namespace:=car1] [use_sim_time:=true] [params_dir:=/path/to/params]
        [clock_topic:=/car2/clock]

The same four nodes with the same params files as ``iann-mppi demo`` (which starts them as plain
processes where there is no ``ros2 launch``). The planner gets ``predictor.mode: service`` on
top of params/planner.yaml, so it asks predictor_node (PredictBatch); the Fast DDS profile
params/fastdds_shm.xml (large shared-memory segment) is set for every node.

``namespace`` puts every node (and so every relative topic and the predict_batch service) under
it; the shipped params files are keyed ``/**`` and apply there unchanged. ``use_sim_time``
goes to every node (sim_node publishes ``/clock``; its own timers run on the steady clock).
``params_dir`` replaces the installed params folder (it must hold the same file names).
``clock_topic`` remaps ``/clock`` on every node of the stack: several stacks on one graph
(``namespace:=car1``, ``namespace:=car2 clock_topic:=/car2/clock``, one launch each) keep one
``/clock`` (car1's) that never runs backwards, while each stack's simulator publishes, and its
``use_sim_time`` follows, its own clock (``iann-mppi multi`` does the same with processes).
Frames: the ego is ``<namespace>/ego`` in the shared ``map`` (``/tf``, ``ego_odom``).

planner_node and predictor_node are managed (lifecycle) nodes started with autostart off, so they
come up unconfigured; ``lifecycle_manager`` then configures both and activates them
(predictor first) and exits 0. If it fails (a node missing, a configure refused: bad weights,
say), the launch shuts down with the reason in that node's log. ``predictor_probe`` starts once
the manager has exited 0. An integrator's own lifecycle manager can replace this one: drop it
and start the probe by hand, or let the manager's exit start nothing.

sim_node starts only after ``predictor_probe`` exits 0: it has had a full-size PredictBatch
answer (the planner's K, N, H_pred) within the planner's realtime deadline through the real
service, so step 0 never meets a cold predictor. If the probe fails, the launch shuts down.
sim_node then waits for its three traffic_state subscribers (planner, predictor, recorder)
before step 0; with record:=false it starts after wait_for_peers_s (params/sim.yaml) instead.
When sim_node exits (its ``num_episodes`` are done, or it failed), the whole launch shuts down.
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
    Shutdown,
)
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown as ShutdownEvent
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = "iann_mppi_ros"
# At shutdown launch sends SIGINT, then SIGTERM after this many seconds, then SIGKILL (after
# sigkill_timeout, 5 s). It allows an orderly stop on a loaded machine: the recorder writing
# its bag's summary, index and metadata.yaml, each node leaving the DDS graph. The nodes need
# far less (predictor_node skips the interpreter's slow teardown of torch's modules); the
# margin is for the machine's load. A SIGTERM or SIGKILL would cut the bag short.
SIGTERM_TIMEOUT_S = "10"


def generate_launch_description() -> LaunchDescription:
    namespace = LaunchConfiguration("namespace")
    sim_time = {"use_sim_time": ParameterValue(LaunchConfiguration("use_sim_time"),
                                               value_type=bool)}

    def params_file(name: str) -> PathJoinSubstitution:
        return PathJoinSubstitution([LaunchConfiguration("params_dir"), name])

    def node(executable: str, parameters: list, **kwargs) -> Node:
        return Node(package=PACKAGE, executable=executable, name=executable, output="screen",
                    namespace=namespace, parameters=[*parameters, sim_time],
                    remappings=[("/clock", LaunchConfiguration("clock_topic"))],
                    sigterm_timeout=SIGTERM_TIMEOUT_S, **kwargs)

    manager = node("lifecycle_manager",
                   [{"node_names": ["predictor_node", "planner_node"]}])
    probe = node("predictor_probe", [{"planner_params": params_file("planner.yaml")}])
    # Its exit ends the launch: the episodes are over (or the simulator failed).
    sim = node("sim_node", [params_file("sim.yaml"), {"min_subscribers": 3}],
               on_exit=[Shutdown(reason="sim_node exited: episodes done")])

    def after_manager(event, context):
        if event.returncode == 0:
            return [probe]
        return [LogInfo(msg="lifecycle_manager failed: planner_node or predictor_node did not "
                            "become active (see their logs); stopping"),
                EmitEvent(event=ShutdownEvent(reason="managed nodes not active"))]

    def after_probe(event, context):
        if event.returncode == 0:
            return [sim]
        return [LogInfo(msg="predictor_probe failed: the predictor never answered; stopping"),
                EmitEvent(event=ShutdownEvent(reason="predictor not warm"))]

    return LaunchDescription([
        DeclareLaunchArgument("record", default_value="true", description="record a bag"),
        DeclareLaunchArgument("bag", default_value="", description="bag directory"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of every node and topic (e.g. car1)"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="every node on sim_node's /clock"),
        DeclareLaunchArgument("clock_topic", default_value="/clock",
                              description="where this stack's /clock goes (several stacks: "
                              "one keeps /clock, the others e.g. /car2/clock)"),
        DeclareLaunchArgument(
            "params_dir", default_value=os.path.join(get_package_share_directory(PACKAGE),
                                                     "params"),
            description="params folder (the installed one's file names)"),
        SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", params_file("fastdds_shm.xml")),
        node("bag_recorder", [params_file("bag_recorder.yaml"),
                              {"output": LaunchConfiguration("bag")}],
             condition=IfCondition(LaunchConfiguration("record"))),
        # Its history, horizon, frame and warm-up size: the planner's (stated once, there).
        node("predictor_node", [params_file("predictor.yaml"),
                                {"autostart": False,
                                 "planner_params": params_file("planner.yaml")}]),
        node("planner_node", [params_file("planner.yaml"),
                              {"predictor.mode": "service", "node.autostart": False}]),
        manager,
        RegisterEventHandler(OnProcessExit(target_action=manager, on_exit=after_manager)),
        RegisterEventHandler(OnProcessExit(target_action=probe, on_exit=after_probe)),
    ])
