"""planner_node on Autoware's and Nav2's interfaces, driven from a plain rclpy script.

The script is an Autoware stack's perception and localization and its controller: it puts only
standard and Autoware message types on the wire (autoware_perception_msgs/TrackedObjects,
nav_msgs/Odometry) and reads only such types back (autoware_control_msgs/Control,
autoware_planning_msgs/Trajectory, Nav2's geometry_msgs/TwistStamped, /diagnostics). It brings
planner_node (``node.input: odometry``, ``node.autostart: false``) up through its lifecycle
services (ros/lifecycle.py's client) beside ``autoware_adapter`` (both real processes), drives
the simulator's merge episode with them and checks every output by value against the same
planner run headless on the simulator's observations. Every message also carries objects the
planner cannot use (a pedestrian; at one step a car with a NaN pose): refused, reported on
/diagnostics, never passed on (else the commands would differ from the headless ones).
Predictions: constant velocity in process, K = 64 (a plumbing test; ``SMALL_PLANNER``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("iann_mppi_msgs.msg")
pytest.importorskip("autoware_perception_msgs.msg")

from autoware_control_msgs.msg import Control  # noqa: E402
from autoware_perception_msgs.msg import (  # noqa: E402
    ObjectClassification,
    Shape,
    TrackedObject,
    TrackedObjectKinematics,
    TrackedObjects,
)
from autoware_planning_msgs.msg import Trajectory  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_helpers import SMALL_PLANNER, spin_until  # noqa: E402

from iann_mppi_ros.ros.lifecycle import LifecycleClient  # noqa: E402
from iann_mppi_ros.tools.stack.processes import Stack, executable, shipped_params  # noqa: E402
from sim_node import messages  # noqa: E402
from sim_node.config import SimConfig  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
STEPS = 10
NAN_STEP = 4  # this step's message also carries a car with a NaN position
DOMAIN_OFFSET = 7  # away from the session's domain and the other process tests
SEED = 0
DT = 0.3
WHEELBASE = 2.8  # planner.bicycle l_f + l_r
OUTPUTS = ("control_cmd", "trajectory", "cmd_vel")  # the adapter's, to the script
BETWEEN = ("traffic_state", "control_command", "planned_path")  # adapter <-> planner

pytestmark = pytest.mark.skipif(
    executable("planner_node") is None or executable("autoware_adapter") is None,
    reason="the planner_node / autoware_adapter console scripts are not installed")


def uuid(number: int) -> np.ndarray:
    return np.frombuffer(number.to_bytes(16, "big"), dtype=np.uint8).copy()


def tracked_object(number: int, state, size, label: int) -> TrackedObject:
    x, y, yaw, speed = (float(v) for v in state)
    obj = TrackedObject(existence_probability=0.95)
    obj.object_id.uuid = uuid(number)
    obj.classification = [ObjectClassification(label=ObjectClassification.UNKNOWN,
                                                probability=0.1),
                          ObjectClassification(label=label, probability=0.9)]
    pose = obj.kinematics.pose_with_covariance.pose
    pose.position.x, pose.position.y = x, y
    pose.orientation.z, pose.orientation.w = math.sin(0.5 * yaw), math.cos(0.5 * yaw)
    obj.kinematics.twist_with_covariance.twist.linear.x = speed
    obj.kinematics.orientation_availability = TrackedObjectKinematics.AVAILABLE
    obj.shape.type = Shape.BOUNDING_BOX
    obj.shape.dimensions.x, obj.shape.dimensions.y, obj.shape.dimensions.z = (*size, 1.5)
    return obj


def tracked_objects(obs, clock_s: float, nan_car: bool) -> TrackedObjects:
    """The world's vehicles as a tracker's output, plus a pedestrian (refused by its label)
    and, with ``nan_car``, a car whose position is NaN (refused as invalid)."""
    msg = TrackedObjects(header=messages.header(clock_s, "map"))
    for vehicle_id, state, size in zip(obs.vehicle_ids, obs.vehicle_states, obs.vehicle_size,
                                       strict=True):
        msg.objects.append(tracked_object(1000 + int(vehicle_id), state, size,
                                          ObjectClassification.CAR))
    ego = obs.ego_state
    msg.objects.append(tracked_object(7, (ego[0] + 6.0, ego[1] - 3.0, 1.5, 1.2), (0.5, 0.5),
                                      ObjectClassification.PEDESTRIAN))
    if nan_car:
        msg.objects.append(tracked_object(8, (math.nan, 0.0, 0.0, 2.0), (4.5, 2.0),
                                          ObjectClassification.CAR))
    return msg


class AutowareStack(Node):
    """The plain script: perception, localization, the controller and a diagnostics monitor."""

    def __init__(self, context) -> None:
        super().__init__("autoware_stack_script", context=context)
        self.odom_pub = self.create_publisher(Odometry, "ego_odom", RELIABLE)
        self.objects_pub = self.create_publisher(TrackedObjects, "tracked_objects", RELIABLE)
        self.controls: list[Control] = []
        self.trajectories: list[Trajectory] = []
        self.twists: list[TwistStamped] = []
        self.diagnostics: list[DiagnosticStatus] = []
        self.create_subscription(Control, "control_cmd", self.controls.append, RELIABLE)
        self.create_subscription(Trajectory, "trajectory", self.trajectories.append, RELIABLE)
        self.create_subscription(TwistStamped, "cmd_vel", self.twists.append, RELIABLE)
        self.create_subscription(DiagnosticArray, "/diagnostics",
                                 lambda m: self.diagnostics.extend(m.status), RELIABLE)


@dataclass
class Run:
    observations: list[Any]
    clock: list[float] = field(default_factory=list)
    controls: list[Control] = field(default_factory=list)
    trajectories: list[Trajectory] = field(default_factory=list)
    twists: list[TwistStamped] = field(default_factory=list)
    diagnostics: list[DiagnosticStatus] = field(default_factory=list)
    states: list[str] = field(default_factory=list)  # planner lifecycle states seen
    overrides: dict[str, Any] = field(default_factory=dict)
    log: str = ""


def road_parameters(world: TrafficWorld, reference_speed: float) -> dict[str, Any]:
    road = world.road
    return {"road.lane_centers_y": [float(y) for y in road.lane_centers_y],
            "road.lane_width": float(road.lane_width),
            "road.boundary_low_y": float(road.boundary_low_y),
            "road.boundary_high_y": float(road.boundary_high_y),
            "road.source_lane": int(road.source_lane),
            "road.target_lane": int(road.target_lane),
            "road.reference_speed": float(reference_speed)}


def bring_up_planner(script: AutowareStack, executor, run: Run) -> None:
    client = LifecycleClient(script, "/planner_node",
                             lambda s: executor.spin_once(timeout_sec=s))
    try:
        assert client.wait_for_services(60.0)
        run.states.append(client.state())
        for transition in ("configure", "activate"):
            client.change(transition, 120.0)
            run.states.append(client.state())
    finally:
        client.close()


def drive(log_dir, domain_id: int, world: TrafficWorld, line, overrides: dict[str, Any],
          steps: int, nan_step: int | None) -> Run:
    """Run ``steps`` lockstep steps of ``world`` through the adapter and planner_node; with a
    reference ``line`` (a curved world) the objects and odometry are published in its map."""
    from rclpy.context import Context

    obs = world.reset(SEED, "probabilistic")
    planner_params = shipped_params("planner_node")
    stack = Stack(log_dir=log_dir, domain_id=domain_id)
    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    script = AutowareStack(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(script)
    result = Run([], overrides=overrides)
    planner = adapter = None
    try:
        planner = stack.start("planner_node", "planner_node", overrides,
                              params_file=planner_params)
        adapter = stack.start("autoware_adapter", "autoware_adapter",
                              {"planner_params": str(planner_params)},
                              params_file=shipped_params("autoware_adapter"))
        bring_up_planner(script, executor, result)
        assert spin_until(executor, lambda: script.odom_pub.get_subscription_count() >= 2
                          and script.objects_pub.get_subscription_count() > 0
                          and all(script.count_publishers(f"/{t}") > 0 for t in OUTPUTS)
                          and all(script.count_publishers(f"/{t}") > 0
                                  and script.count_subscribers(f"/{t}") > 0 for t in BETWEEN),
                          60.0), planner.log_tail() + adapter.log_tail()
        # The graph shows the adapter's and the planner's endpoints; they match a moment later.
        spin_until(executor, lambda: False, 2.0)
        for k in range(steps):
            clock_s = DT * obs.step
            published = obs if line is None else messages.map_observation(obs, line)
            result.observations.append(published)
            result.clock.append(clock_s)
            script.odom_pub.publish(messages.odometry(published, 0.0, clock_s, "map"))
            script.objects_pub.publish(tracked_objects(published, clock_s,
                                                       nan_car=k == nan_step))
            assert spin_until(executor, lambda n=k + 1: len(script.controls) >= n
                              and len(script.trajectories) >= n, 30.0), \
                planner.log_tail() + adapter.log_tail()
            control = script.controls[k]
            obs, status = world.step((float(control.lateral.steering_tire_angle),
                                      float(control.longitudinal.acceleration)))
            if status.done:
                break
        spin_until(executor, lambda: len(script.twists) >= len(result.observations), 5.0)
        spin_until(executor, lambda: False, 1.5)  # a periodic /diagnostics after the last step
    finally:
        stack.stop_all()
        result.log = "".join(p.log_tail(60) for p in (planner, adapter) if p is not None)
        executor.shutdown()
        script.destroy_node()
        context.try_shutdown()
    result.controls, result.trajectories = list(script.controls), list(script.trajectories)
    result.twists, result.diagnostics = list(script.twists), list(script.diagnostics)
    return result


def odometry_overrides() -> dict[str, Any]:
    return {**SMALL_PLANNER, "node.torch_threads": 1, "node.input": "odometry",
            "node.autostart": False, "node.lockstep_input_timeout_s": 2.0, "planner.seed": SEED}


@pytest.fixture(scope="module")
def run(tmp_path_factory, ros_domain) -> Run:
    world = TrafficWorld(SimConfig())
    v_ref = world.reset(SEED, "probabilistic").reference_speed
    overrides = {**odometry_overrides(), **road_parameters(world, v_ref)}
    return drive(tmp_path_factory.mktemp("autoware") / "logs", ros_domain + DOMAIN_OFFSET,
                 world, None, overrides, STEPS, NAN_STEP)


@pytest.fixture(scope="module")
def headless(run: Run) -> list[Any]:
    """The same planner, headless, on the simulator's own observations."""
    import torch

    from iann_mppi_ros.core.planner import IannMppiPlanner
    from iann_mppi_ros.nodes.predictor_probe import load_planner_node_config

    config = load_planner_node_config(shipped_params("planner_node"), run.overrides)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        planner = IannMppiPlanner(config.planner)  # constant velocity, as predictor.model cv
        return [planner.plan(obs) for obs in run.observations]
    finally:
        torch.set_num_threads(threads)


def seconds(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def nanoseconds(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def test_planner_came_up_through_its_lifecycle(run: Run) -> None:
    assert run.states == ["unconfigured", "inactive", "active"], run.log


def test_control_equals_the_headless_planner(run: Run, headless) -> None:
    controls = run.controls[:STEPS]
    assert len(controls) == STEPS, run.log
    for k, (control, plan, obs) in enumerate(zip(controls, headless, run.observations,
                                                  strict=True)):
        lateral, longitudinal = control.lateral, control.longitudinal
        assert lateral.steering_tire_angle == pytest.approx(plan.steering, abs=1e-6)
        assert longitudinal.acceleration == pytest.approx(plan.acceleration, abs=1e-6)
        speed = float(obs.ego_state[3])
        assert longitudinal.velocity == pytest.approx(max(0.0, speed + plan.acceleration * DT),
                                                      abs=1e-5)
        values = (lateral.steering_tire_angle, lateral.steering_tire_rotation_rate,
                  longitudinal.velocity, longitudinal.acceleration)
        assert all(math.isfinite(v) for v in values)
        assert -0.1 - 1e-6 <= lateral.steering_tire_angle <= 0.1 + 1e-6
        assert -0.5 - 1e-6 <= longitudinal.acceleration <= 0.5 + 1e-6
        assert longitudinal.is_defined_acceleration and not longitudinal.is_defined_jerk
        # Stamps: the command's; the velocity is the one to reach one period later.
        assert seconds(lateral.stamp) == seconds(control.stamp) > 0.0
        assert nanoseconds(longitudinal.control_time) - nanoseconds(control.stamp) == \
            round(DT * 1e9)
        if k == 0:
            assert not lateral.is_defined_steering_tire_rotation_rate
        else:
            assert lateral.is_defined_steering_tire_rotation_rate
            rate = (plan.steering - headless[k - 1].steering) / DT
            assert lateral.steering_tire_rotation_rate == pytest.approx(rate, abs=1e-5)
    # Not a trivial constant: the merge planner steers and changes speed over these steps.
    assert len({round(c.longitudinal.acceleration, 5) for c in controls}) > 1
    assert any(abs(c.lateral.steering_tire_angle) > 1e-3 for c in controls)


def test_trajectory_follows_the_plan(run: Run, headless) -> None:
    assert len(run.trajectories) == STEPS, run.log
    for trajectory, plan, obs, clock_s in zip(run.trajectories, headless, run.observations,
                                              run.clock, strict=True):
        assert trajectory.header.frame_id == "map"
        assert seconds(trajectory.header.stamp) == pytest.approx(clock_s, abs=1e-9)
        points = trajectory.points
        expected = np.concatenate([np.asarray(obs.ego_state)[None, :4],
                                   np.asarray(plan.trajectory)])
        assert len(points) == len(expected) == 18
        xy = np.array([[p.pose.position.x, p.pose.position.y] for p in points])
        np.testing.assert_allclose(xy, expected[:, :2], atol=1e-6)
        speeds = np.array([p.longitudinal_velocity_mps for p in points])
        accels = np.array([p.acceleration_mps2 for p in points])
        np.testing.assert_allclose(speeds[:-1], expected[:-1, 3], atol=1e-4)
        # Consistent along the trajectory, and its first acceleration is the command's.
        np.testing.assert_allclose(speeds[1:], speeds[:-1] + accels[:-1] * DT, atol=1e-4)
        assert accels[0] == pytest.approx(plan.acceleration, abs=1e-4)
        assert np.all(np.abs(accels) <= 0.5 + 1e-4)
        times = [seconds(p.time_from_start) for p in points]
        np.testing.assert_allclose(times, DT * np.arange(len(points)), atol=1e-9)
        wheel = np.array([p.front_wheel_angle_rad for p in points])
        assert wheel[0] == pytest.approx(plan.steering, abs=1e-4)
        assert np.isfinite(np.array([[p.heading_rate_rps, p.lateral_velocity_mps]
                                     for p in points])).all()


def test_cmd_vel_is_the_bicycle_command(run: Run) -> None:
    assert len(run.twists) == STEPS, run.log
    for twist, control in zip(run.twists, run.controls, strict=True):
        assert twist.header.frame_id == "base_link"
        assert seconds(twist.header.stamp) == seconds(control.stamp)
        velocity = control.longitudinal.velocity
        assert twist.twist.linear.x == pytest.approx(velocity, abs=1e-6)
        expected = velocity * math.tan(control.lateral.steering_tire_angle) / WHEELBASE
        assert twist.twist.angular.z == pytest.approx(expected, abs=1e-6)
        assert (twist.twist.linear.y, twist.twist.linear.z) == (0.0, 0.0)


def level(status: DiagnosticStatus) -> int:
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


OK_LEVEL, WARN_LEVEL, ERROR_LEVEL = (level(DiagnosticStatus(level=v)) for v in (
    DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR))


def test_refused_objects_reported_on_diagnostics(run: Run) -> None:
    inputs = [s for s in run.diagnostics if s.name == "autoware_adapter: inputs"]
    assert inputs, run.log
    warned = [s for s in inputs if level(s) == WARN_LEVEL and "NaN" in s.message]
    assert warned, [(level(s), s.message) for s in inputs]
    refused = dict((kv.key, kv.value) for kv in inputs[-1].values)["objects_refused"]
    assert refused == f"invalid 1, label {STEPS}"
    assert ERROR_LEVEL not in [level(s) for s in inputs]
    outputs = [s for s in run.diagnostics if s.name == "autoware_adapter: outputs"]
    assert level(outputs[-1]) == OK_LEVEL, outputs[-1].message
    planner = [s for s in run.diagnostics if s.name == "planner_node: inputs"]
    assert planner and level(planner[-1]) == OK_LEVEL, planner[-1].message


@pytest.mark.parametrize(("override", "key"), [
    ("objects.min_existence_probability:=1.5", "objects.min_existence_probability"),
    ("objects.vehicle_labels:=[car, plane]", "objects.vehicle_labels"),
    ("planner_params:=/nonexistent/planner.yaml", "planner_params"),
    # routes name lanelets: the shipped planner params plan on a straight road, no map
    ("route_requests:=true", "route_requests"),
])
def test_invalid_parameters_stop_the_adapter_naming_the_key(override, key, ros_domain) -> None:
    import subprocess

    done = subprocess.run(
        [str(executable("autoware_adapter")), "--ros-args", "--params-file",
         str(shipped_params("autoware_adapter")), "-p",
         f"planner_params:={shipped_params('planner_node')}", "-p", override],
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr[-2000:]
    assert f"parameter '{key}'" in done.stderr
    assert "Traceback" not in done.stderr


CURVED_STEPS = 40


@pytest.fixture(scope="module")
def curved_run(tmp_path_factory, ros_domain) -> Run:
    """The Lanelet2 map's curved road (test_curved_road.py's map and route): the simulator's
    world bent along the same line, everything on the wire in map."""
    pytest.importorskip("lanelet2")
    from pathlib import Path

    from sim_node.curved_road import CurvedRoadConfig, reference_line

    curved = CurvedRoadConfig(enabled=True, straight_before_m=20.0)
    world = TrafficWorld(SimConfig(), reference_line(curved))
    v_ref = world.reset(SEED, "probabilistic").reference_speed
    lanelet_map = Path(__file__).resolve().parent / "data/curved_two_lanes.osm"
    overrides = {**odometry_overrides(), "road.source_lane": 0, "road.target_lane": 1,
                 "road.reference_speed": float(v_ref),
                 "road_frame.reference_line": "lanelet2",
                 "road_frame.lanelet2_map": str(lanelet_map),
                 "road_frame.lanelet2_route": [1673, 1674, 1675],
                 "road_frame.lanelet2_origin_lat": 49.0, "road_frame.lanelet2_origin_lon": 8.4,
                 "road_frame.ego_reference": "center"}
    return drive(tmp_path_factory.mktemp("autoware_curved") / "logs",
                 ros_domain + DOMAIN_OFFSET + 1, world, reference_line(curved), overrides,
                 CURVED_STEPS, None)


def test_curved_lanelet2_road_in_map(curved_run: Run) -> None:
    """On the bend: every command finite and forwarded, every trajectory in map starting at
    the ego's map pose with speeds consistent along it, the planner never falling back."""
    run = curved_run
    steps = len(run.observations)
    assert steps >= 20 and len(run.controls) == steps == len(run.trajectories), run.log
    for control in run.controls:
        values = (control.lateral.steering_tire_angle, control.longitudinal.velocity,
                  control.longitudinal.acceleration)
        assert all(math.isfinite(v) for v in values)
        assert -0.5 - 1e-6 <= control.longitudinal.acceleration <= 0.5 + 1e-6
    for trajectory, obs in zip(run.trajectories, run.observations, strict=True):
        assert trajectory.header.frame_id == "map"
        first = trajectory.points[0].pose.position
        ego = obs.ego_state
        assert math.hypot(first.x - ego[0], first.y - ego[1]) < 0.05
        speeds = np.array([p.longitudinal_velocity_mps for p in trajectory.points])
        accels = np.array([p.acceleration_mps2 for p in trajectory.points])
        np.testing.assert_allclose(speeds[1:], speeds[:-1] + accels[:-1] * DT, atol=1e-4)
        assert abs(speeds[0] - ego[3]) < 0.1  # the map-frame speed (1 - kappa d: a few %)
    # Into the bend: the headings along the way turned left.
    yaws = [math.atan2(2 * p.z * p.w, 1 - 2 * p.z * p.z) for p in
            (t.points[0].pose.orientation for t in run.trajectories)]
    assert max(yaws) > 0.1, yaws
    outputs = [s for s in run.diagnostics if s.name == "autoware_adapter: outputs"]
    assert outputs and level(outputs[-1]) == OK_LEVEL, run.log
    assert not [s.message for s in outputs if "planner fallback" in s.message]
