"""Goals at run time through planner_node (a managed node, lockstep), driven by a plain rclpy
peer that plays the simulator (``lane_keeping_scene.Scene``: the ego's bicycle model and a
slower car in the target lane, going on after the merge, which sim_node does not):

- ``set_lane_goal`` refused while inactive, and for a lane the road does not have (the goal
  unchanged); keep lane holds the source lane; a lane change merges and becomes keep lane;
- the ego within 0.2 m of the target lane's centre from 5 s after the merge on;
- ``speed_limit`` clamps the speed (a NaN limit is rejected and the limit stays);
- ``ros2 param set`` (the parameter services): a cost weight changes, a bad weight and a
  read-only parameter are refused with the reason;
- the goal on ``/diagnostics`` (``planner_node: goal``).

The student predictor in process at the shipped K = 1500: the closed loop users run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("iann_mppi_msgs.srv")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from iann_mppi_msgs.msg import ControlCommand, SpeedLimit  # noqa: E402
from iann_mppi_msgs.srv import SetLaneGoal  # noqa: E402
from lane_keeping_scene import REFERENCE_SPEED, ROAD, Scene, merge_index  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from ros_helpers import RELIABLE, Peer, parameters, spin_until  # noqa: E402

from iann_mppi_ros.nodes.planner_node import PlannerNode  # noqa: E402
from iann_mppi_ros.ros.lifecycle import SUCCESS  # noqa: E402

OK = ControlCommand.STATUS_OK
CHANGE, KEEP = SetLaneGoal.Request.CHANGE_LANE, SetLaneGoal.Request.KEEP_LANE


class Driver:
    """The peer's side of the loop: states out, commands back, the scene advanced."""

    def __init__(self, ros_context, executor: SingleThreadedExecutor) -> None:
        self.executor = executor
        self.peer = Peer(ros_context, "goal_test_peer")
        executor.add_node(self.peer)
        self.goal_client = self.peer.create_client(SetLaneGoal, "set_lane_goal")
        self.limit_pub = self.peer.create_publisher(SpeedLimit, "speed_limit", RELIABLE)
        self.diagnostics: list[DiagnosticArray] = []
        self.peer.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append,
                                      RELIABLE)
        self.params = AsyncParameterClient(self.peer, "planner_node")
        self.scene = Scene()

    def ask(self, kind: int, lane: int = -1) -> SetLaneGoal.Response:
        assert self.goal_client.wait_for_service(timeout_sec=10.0)
        future = self.goal_client.call_async(
            SetLaneGoal.Request(request=kind, target_lane=lane, source="goal_test"))
        assert spin_until(self.executor, future.done, 10.0)
        return future.result()

    def set_parameter(self, name: str, value) -> tuple[bool, str]:
        future = self.params.set_parameters([Parameter(name, value=value)])
        assert spin_until(self.executor, future.done, 10.0)
        result = future.result().results[0]
        return result.successful, result.reason

    def limit(self, value: float) -> None:
        self.limit_pub.publish(SpeedLimit(percentage=False, speed_limit=value))

    def drive(self, steps: int) -> None:
        for _ in range(steps):
            obs = self.scene.observation()
            self.peer.publish_state(obs)
            step = obs.step
            assert spin_until(self.executor, lambda s=step: self.peer.commands_for(s), 30.0), step
            command = self.peer.commands_for(step)[-1]
            assert command.status == OK, command.status_text
            assert math.isfinite(command.steering_angle) and math.isfinite(command.acceleration)
            self.scene.advance(command.steering_angle, command.acceleration)

    def goal_status(self, expected: str):
        """The first ``planner_node: goal`` status on /diagnostics whose message starts with
        ``expected`` (published at once on a request, else every second): (status, values)."""
        def latest():
            for array in reversed(self.diagnostics):
                for status in array.status:
                    if status.name == "planner_node: goal":
                        return status
            return None

        spin_until(self.executor, lambda: (s := latest()) is not None
                   and s.message.startswith(expected), 5.0)
        status = latest()
        assert status is not None and status.message.startswith(expected), status
        return status, {kv.key: kv.value for kv in status.values}


def test_lane_change_keep_lane_speed_limit_and_weights_at_run_time(ros_context) -> None:
    executor = SingleThreadedExecutor(context=ros_context)
    planner = PlannerNode(context=ros_context, use_global_arguments=False,
                          parameter_overrides=parameters({
                              "planner.device": "cpu", "node.autostart": False,
                              "node.torch_threads": 0, "predictor.model": "student"}))
    executor.add_node(planner)
    driver = Driver(ros_context, executor)
    try:
        _run(planner, driver)
    finally:
        executor.shutdown()
        planner.close()
        planner.destroy_node()
        driver.peer.destroy_node()


def _run(planner: PlannerNode, driver: Driver) -> None:
    scene = driver.scene
    assert planner.trigger_configure() == SUCCESS
    refused = driver.ask(CHANGE, 1)
    assert not refused.accepted and "inactive, not active" in refused.reason
    assert planner.trigger_activate() == SUCCESS
    driver.peer.wait_for_subscribers(driver.executor)
    driver.peer.publish_road(ROAD, REFERENCE_SPEED)
    driver.drive(2)
    assert (planner.goals.goal.kind, planner.goals.goal.lane) == ("merge", 1)

    # A lane the road does not have: refused with the reason, the goal as it was.
    before = planner.goals.goal
    refused = driver.ask(CHANGE, 5)
    assert not refused.accepted and "lane 5 does not exist on this road" in refused.reason
    assert (refused.goal, refused.goal_lane) == ("merge", 1) and planner.goals.goal == before

    # Keep lane: the ego stays centred in lane 0 instead of merging.
    kept = driver.ask(KEEP)
    assert kept.accepted and (kept.goal, kept.goal_lane) == ("keep_lane", 0)
    driver.drive(8)
    assert np.abs(scene.trace()[-5:, 1]).max() < 0.2
    status, values = driver.goal_status("keep lane 0")
    assert values["source"] == "goal_test"

    # A lane change at run time: merge into lane 1, keep lane once in it, centred 5 s later.
    assert driver.ask(CHANGE, 1).accepted
    while planner.goals.goal.kind == "merge":
        assert scene.step < 100, "no merge"
        driver.drive(1)
    completed = scene.step - 1  # the state the goal changed on
    assert planner.goals.goal.source == "merge completed"
    merged = merge_index(scene.trace(), completed, ROAD.lane_centers_y[1])
    driver.drive(max(0, merged + 17 + 8 - scene.step))  # to 5 s (17 steps) after, 8 more
    offsets = np.abs(scene.trace()[merged + 17:, 1] - ROAD.lane_centers_y[1])
    assert len(offsets) >= 8
    assert offsets.max() < 0.2, offsets
    status, values = driver.goal_status("keep lane 1")
    assert values["goal"] == "keep_lane" and values["target_lane"] == "1"
    assert values["requests_refused"] == "2" and "lane 5" in values["last_refusal"]

    # Parameters: a cost weight is settable, a bad one and a read-only one are refused.
    assert driver.set_parameter("planner.cost.weights.lane_keeping", 6.0) == (True, "")
    assert planner.planner.objective.weights.lane_keeping == 6.0
    ok, reason = driver.set_parameter("planner.cost.weights.velocity", -1.0)  # its range
    assert not ok and "planner.cost.weights.velocity out of range" in reason
    ok, reason = driver.set_parameter("planner.cost.weights.velocity", "heavy")  # the config
    assert not ok and "parameter 'planner.cost.weights.velocity'" in reason
    assert planner.planner.objective.weights.velocity == 0.5
    assert driver.set_parameter("planner.cost.weights.velocity", 1) == (True, "")  # an int
    assert planner.planner.objective.weights.velocity == 1.0
    assert driver.set_parameter("planner.cost.weights.velocity", 0.5) == (True, "")
    ok, reason = driver.set_parameter("planner.horizon", 5)
    assert not ok and "read-only" in reason
    assert planner.planner.config.horizon == 17

    # A speed limit below the lead car's 1.5 m/s: the ego slows to it; a NaN one is rejected.
    rejected_before = planner.rejected_messages
    driver.limit(1.0)
    driver.limit(math.nan)
    driver.drive(30)
    assert planner.rejected_messages == rejected_before + 1
    assert planner.goals.speed_limit is not None and planner.goals.speed_limit.value == 1.0
    speeds = scene.trace()[-8:, 3]
    assert speeds.max() < 1.1 and speeds.min() > 0.8, speeds
    status, values = driver.goal_status("keep lane 1; speed limit 1 m/s")
    assert values["speed_limit"] == "1 m/s" and values["reference_speed_mps"] == "1.00"
