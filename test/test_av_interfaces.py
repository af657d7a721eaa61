"""The Autoware / Nav2 adapter's conversions (core/av_interfaces.py, ros/autoware.py) by value:
which tracked objects become planner vehicles and how, the commands, the trajectory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from iann_mppi_ros.core import av_interfaces as av
from iann_mppi_ros.core.bicycle_model import BicycleParams, bicycle_rollout
from iann_mppi_ros.core.health import ERROR, OK, WARN

PARAMS = av.PlannerGeometry(dt=0.3, l_f=1.4, l_r=1.4)
BICYCLE = BicycleParams(l_f=1.4, l_r=1.4)


def reading(**changes) -> av.ObjectReading:
    values = dict(label="car", existence_probability=0.9, x=10.0, y=4.0,
                  quaternion=(0.0, 0.0, math.sin(0.05), math.cos(0.05)), forward_speed=3.0,
                  orientation_availability=av.ORIENTATION_AVAILABLE,
                  shape_type=av.SHAPE_BOUNDING_BOX, dimensions=(4.6, 1.9))
    values.update(changes)
    return av.ObjectReading(**values)


def test_a_car_becomes_a_vehicle_with_its_pose_speed_and_box() -> None:
    v = av.vehicle_from_object(reading(), av.VEHICLE_LABELS, 0.0)
    assert (v.x, v.y, v.speed, v.length, v.width) == (10.0, 4.0, 3.0, 4.6, 1.9)
    assert v.yaw == pytest.approx(0.1, abs=1e-12)


@pytest.mark.parametrize(("changes", "kind"), [
    ({"label": "pedestrian"}, "label"),
    ({"label": "unknown"}, "label"),
    ({"existence_probability": 0.2}, "existence"),
    ({"x": math.nan}, "invalid"),
    ({"forward_speed": math.inf}, "invalid"),
    ({"forward_speed": 150.0}, "invalid"),
    ({"quaternion": (0.0, 0.0, 0.0, 0.5)}, "invalid"),
    ({"orientation_availability": av.ORIENTATION_UNAVAILABLE}, "orientation"),
    ({"dimensions": (0.0, 1.9)}, "shape"),
    ({"shape_type": 7}, "shape"),
    ({"shape_type": av.SHAPE_POLYGON, "footprint": ((0.0, 0.0), (1.0, 0.0))}, "shape"),
])
def test_unusable_objects_are_refused_with_their_kind(changes, kind) -> None:
    with pytest.raises(av.ObjectRefused) as refused:
        av.vehicle_from_object(reading(**changes), av.VEHICLE_LABELS, 0.5)
    assert refused.value.kind == kind


def test_a_heading_known_up_to_its_sign_turns_to_the_direction_of_travel() -> None:
    v = av.vehicle_from_object(reading(orientation_availability=av.ORIENTATION_SIGN_UNKNOWN,
                                       forward_speed=-2.0), av.VEHICLE_LABELS, 0.0)
    assert v.speed == 2.0
    assert v.yaw == pytest.approx(0.1 - math.pi, abs=1e-12)
    # With the full orientation a negative speed stays what it is (the sign is known).
    v = av.vehicle_from_object(reading(forward_speed=-0.2), av.VEHICLE_LABELS, 0.0)
    assert (v.speed, v.yaw) == (-0.2, pytest.approx(0.1))


def test_shapes_give_length_and_width() -> None:
    assert av.footprint_size(av.SHAPE_CYLINDER, (0.8, 0.8), ()) == (0.8, 0.8)
    square = ((-2.5, -1.0), (2.0, -1.0), (2.0, 0.9), (-2.5, 0.9))
    assert av.footprint_size(av.SHAPE_POLYGON, (0.0, 0.0), square) == (4.5, pytest.approx(1.9))


def test_nearest_keeps_the_closest_to_the_ego() -> None:
    vehicles = [av.VehicleReading(x, 0.0, 0.0, 1.0, 4.0, 2.0) for x in (50.0, -3.0, 10.0, 1.0)]
    assert av.nearest(vehicles, 0.0, 0.0, 2) == [3, 1]
    assert av.nearest(vehicles, 0.0, 0.0, 9) == [0, 1, 2, 3]


def test_drive_command_velocity_rate_and_yaw_rate() -> None:
    command = av.drive_command(0.05, -0.5, 3.0, PARAMS, previous_steering=0.02)
    assert command.velocity == pytest.approx(2.85)
    assert command.steering_rate == pytest.approx(0.1)
    assert command.yaw_rate == pytest.approx(2.85 * math.tan(0.05) / 2.8)
    stop = av.drive_command(0.0, -0.5, 0.1, PARAMS, previous_steering=None)
    assert (stop.velocity, stop.steering_rate, stop.yaw_rate) == (0.0, None, 0.0)


def test_path_profile_recovers_the_rollout_speeds_accelerations_and_steering() -> None:
    """A planner rollout's states (as planned_path carries them): the profile gives back its
    controls and speeds, and speed[k+1] = speed[k] + accel[k] dt holds at every point."""
    dt, horizon = 0.3, 12
    steering = 0.06 * np.sin(np.linspace(0.0, 3.0, horizon))
    accel = np.linspace(0.5, -0.5, horizon)
    start = np.array([0.0, 1.0, 0.02, 3.0])
    rollout = bicycle_rollout(start, np.stack([steering, accel], -1), dt, BICYCLE)
    states = np.concatenate([start[None], rollout])
    # What path_to_states reads from the path: the distance to the next point over dt.
    from_path = states.copy()
    from_path[:-1, 3] = np.hypot(np.diff(states[:, 0]), np.diff(states[:, 1])) / dt
    from_path[-1, 3] = from_path[-2, 3]
    profile = av.path_profile(from_path, PARAMS)
    np.testing.assert_allclose(profile.speed[:-1], states[:-1, 3], atol=1e-12)
    np.testing.assert_allclose(profile.acceleration[:-2], accel[:-1], atol=1e-9)
    np.testing.assert_allclose(profile.steering[:-1], steering, atol=1e-9)
    np.testing.assert_allclose(profile.speed[1:], profile.speed[:-1] + profile.acceleration[:-1]
                               * dt, atol=1e-12)
    beta = np.arctan(PARAMS.l_r / (PARAMS.l_f + PARAMS.l_r) * np.tan(steering))
    np.testing.assert_allclose(profile.lateral_speed[:-1], states[:-1, 3] * np.sin(beta),
                               atol=1e-9)
    assert profile.acceleration[-1] == 0.0 and profile.yaw_rate[-1] == 0.0


def test_health_levels() -> None:
    health = av.AdapterHealth(window_s=5.0)
    inputs, outputs = health.checks(0.0)
    assert (inputs.level, outputs.level) == (WARN, WARN)  # nothing yet
    health.objects(1.0, 3, {"label": 2}, 0, "label 'pedestrian' is not a vehicle label")
    health.command("")
    inputs, outputs = health.checks(1.0)
    assert (inputs.level, outputs.level) == (OK, OK)
    assert inputs.value("objects_refused") == "label 2"
    health.objects(2.0, 3, {"invalid": 1}, 0, "pose, twist or shape has NaN or inf")
    assert health.checks(2.0)[0].level == WARN
    assert health.checks(7.5)[0].level == OK  # after the window
    health.input_rejected(8.0, "tracked_objects: frame_id 'odom' is not 'map'")
    assert health.checks(8.0)[0].level == ERROR
    health.command("stale state")
    assert health.checks(8.0)[1].level == WARN
    health.output_failed(9.0, "planned_path: stamped off")
    assert health.checks(9.0)[1].level == ERROR


# -- the message conversions ------------------------------------------------------------------
def needs_messages() -> None:
    pytest.importorskip("rclpy")
    pytest.importorskip("autoware_perception_msgs.msg")
    pytest.importorskip("autoware_planning_msgs.msg")


def tracked(uuid: int, label: int, x: float, speed: float = 2.0):
    from autoware_perception_msgs.msg import ObjectClassification, TrackedObject

    obj = TrackedObject(existence_probability=1.0)
    obj.object_id.uuid = np.full(16, uuid, dtype=np.uint8)
    obj.classification = [ObjectClassification(label=label, probability=1.0)]
    obj.kinematics.pose_with_covariance.pose.position.x = x
    obj.kinematics.pose_with_covariance.pose.orientation.w = 1.0
    obj.kinematics.twist_with_covariance.twist.linear.x = speed
    obj.kinematics.orientation_availability = av.ORIENTATION_AVAILABLE
    obj.shape.dimensions.x, obj.shape.dimensions.y = 4.5, 2.0
    return obj


def test_tracked_objects_to_traffic_state() -> None:
    needs_messages()
    from autoware_perception_msgs.msg import ObjectClassification as Label
    from autoware_perception_msgs.msg import TrackedObjects

    from iann_mppi_ros.ros import autoware as aw
    from iann_mppi_ros.ros.inputs import EgoOdometry, MessageRejected

    rules = aw.ObjectFilter("map", av.VEHICLE_LABELS, 0.0, 64)
    ids = aw.ObjectIds(ego_id=0, forget_after_s=10.0)
    msg = TrackedObjects()
    msg.header.frame_id = "map"
    msg.header.stamp.sec = 5
    msg.objects = [tracked(1, Label.CAR, 10.0), tracked(2, Label.PEDESTRIAN, 3.0),
                   tracked(3, Label.TRUCK, -8.0, speed=math.nan), tracked(4, Label.BUS, 20.0)]
    ego = EgoOdometry(5.0, 1.0, 2.0, 0.1, 3.0)
    out = aw.traffic_state(msg, 7, ids, rules, ego, 0, (4.5, 2.0))
    assert out.state.step == 7 and out.state.header.frame_id == "map"
    assert out.state.header.stamp.sec == 5
    assert [(v.id, v.x, v.speed) for v in out.state.vehicles] == [(1, 10.0, 2.0), (2, 20.0, 2.0)]
    assert dict(out.refused) == {"label": 1, "invalid": 1}
    assert (out.state.ego.id, out.state.ego.x, out.state.ego.speed) == (0, 1.0, 3.0)
    # The same UUIDs keep their ids; a new one gets the next.
    msg.objects = [tracked(4, Label.BUS, 21.0), tracked(9, Label.CAR, 30.0)]
    again = aw.traffic_state(msg, 8, ids, rules, ego, 0, (4.5, 2.0))
    assert [v.id for v in again.state.vehicles] == [2, 3]
    msg.header.frame_id = "odom"
    with pytest.raises(MessageRejected, match="'odom' is not 'map'"):
        aw.traffic_state(msg, 9, ids, rules, ego, 0, (4.5, 2.0))


def test_path_to_trajectory_and_wrong_stamps() -> None:
    needs_messages()
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path

    from iann_mppi_ros.ros import autoware as aw
    from iann_mppi_ros.ros.inputs import MessageRejected, seconds_to_stamp

    path = Path()
    path.header.frame_id, path.header.stamp = "map", seconds_to_stamp(2.0)
    for k in range(5):  # 3 m/s, then accelerating by 0.5 m/s^2 (speed k: to the next point)
        pose = PoseStamped()
        pose.header.stamp = seconds_to_stamp(2.0 + 0.3 * k)
        pose.pose.position.x = 0.3 * (3.0 * k + 0.5 * 0.3 * k * (k - 1) / 2.0)
        pose.pose.orientation.w = 1.0
        path.poses.append(pose)
    out = aw.trajectory(path, PARAMS)
    assert out.header.frame_id == "map" and out.header.stamp.sec == 2
    speeds = [p.longitudinal_velocity_mps for p in out.points]
    np.testing.assert_allclose(speeds, [3.0, 3.15, 3.3, 3.45, 3.45], atol=1e-5)
    np.testing.assert_allclose([p.acceleration_mps2 for p in out.points],
                               [0.5, 0.5, 0.5, 0.0, 0.0], atol=1e-4)
    assert [p.time_from_start.nanosec for p in out.points[:2]] == [0, 300_000_000]
    path.poses[3].header.stamp = seconds_to_stamp(2.0 + 0.3 * 3 + 0.01)
    with pytest.raises(MessageRejected, match="planner.dt"):
        aw.trajectory(path, PARAMS)


def test_planner_geometry_read_from_the_planner_params_file(tmp_path) -> None:
    pytest.importorskip("autoware_perception_msgs.msg")
    pytest.importorskip("autoware_control_msgs.msg")
    from iann_mppi_ros.core.config import ConfigError
    from iann_mppi_ros.nodes.autoware_adapter import planner_geometry

    geometry = planner_geometry("params/planner.yaml")
    assert geometry == av.PlannerGeometry(dt=0.3, l_f=1.4, l_r=1.4, ego_length=4.5,
                                          ego_width=2.0)
    partial = tmp_path / "planner.yaml"
    partial.write_text("/**:\n  ros__parameters:\n    planner: {dt: 0.2}\n")
    with pytest.raises(ConfigError, match="does not set planner.bicycle.l_f"):
        planner_geometry(str(partial))
    partial.write_text("/**:\n  ros__parameters:\n    planner: {dt: -1.0, ego_length: 4.0,"
                       " ego_width: 2.0, bicycle: {l_f: 1.0, l_r: 1.0}}\n")
    with pytest.raises(ConfigError, match="dt must be a finite number > 0"):
        planner_geometry(str(partial))
