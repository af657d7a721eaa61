"""Every iann_mppi_msgs interface survives a real DDS round trip between two rclpy nodes."""

import array
import math
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from iann_mppi_msgs.msg import (
    ControlCommand,
    EpisodeStatus,
    PlannerDiagnostics,
    PredictedTrajectories,
    RoadGeometry,
    SpeedLimit,
    TrafficState,
    VehicleState,
)
from iann_mppi_msgs.srv import PredictBatch, SetLaneGoal
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header

from iann_mppi_ros.ros.arrays import array_to_msg_field, msg_field_to_array

TIMEOUT_S = 15.0
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def _header(seconds: int, frame: str = "world") -> Header:
    return Header(stamp=Time(sec=seconds, nanosec=250_000_000), frame_id=frame)


def _vehicle(vid: int, x: float) -> VehicleState:
    return VehicleState(
        id=vid, x=x, y=-1.75, yaw=0.03, speed=2.4, length=4.5, width=1.8, lane_index=1
    )


def _samples():
    ego = VehicleState(
        id=-7, x=-3.25, y=1.5, yaw=-0.02, speed=1.9, length=4.8, width=1.9, lane_index=-1
    )
    predicted = PredictedTrajectories(
        header=_header(11), step=42, vehicle_ids=[3, 9], dt=0.3, horizon=8
    )
    array_to_msg_field(predicted, "states", np.arange(2 * 8 * 4, dtype=np.float32) / 8 - 1.5)
    return [
        _vehicle(4, 12.5),
        TrafficState(
            header=_header(10),
            step=2**40 + 3,
            ego=ego,
            vehicles=[_vehicle(1, 5.0), _vehicle(2, 11.0)],
        ),
        RoadGeometry(
            header=_header(1, "map"),
            lane_centers_y=[-1.75, 1.75, 5.25],
            lane_width=3.5,
            boundary_low_y=-3.5,
            boundary_high_y=7.0,
            source_lane=2,
            target_lane=1,
            reference_speed=2.75,
        ),
        ControlCommand(
            header=_header(12),
            step=42,
            steering_angle=-0.0625,
            acceleration=0.375,
            status=ControlCommand.STATUS_FALLBACK_PREDICTOR,
            status_text="predictor timed out; constant velocity used",
        ),
        PlannerDiagnostics(
            header=_header(13),
            step=43,
            solve_time_ms=25.5,
            prediction_time_ms=9.75,
            cost_term_names=["goal", "lane", "risk"],
            cost_term_values=[1.5, 0.25, 3.0],
            best_cost=4.75,
            planning_cost=1.75,
            effective_sample_size=312.5,
            weight_share_left_spline=0.5,
            weight_share_right_spline=0.125,
            weight_share_nominal=0.375,
            predictor_name="student_sgan",
            status=ControlCommand.STATUS_FALLBACK_STALE_STATE,
            status_text="state 0.8 s old",
            rejected_messages=5,
        ),
        predicted,
        EpisodeStatus(
            header=_header(14),
            episode=3,
            step=120,
            time=36.0,
            seed=-123456789012,
            merged=True,
            collided=True,
            done=True,
            merge_time=21.3,
            behavior_model="probabilistic",
            termination_reason="collision",
            sim_fallback_steps=2,
            planner_fallback_steps=7,
            predictor_fallback_steps=5,
        ),
        SpeedLimit(header=_header(15), percentage=True, speed_limit=62.5),
    ]


def _leaves(msg, prefix=""):
    """Yield (dotted field path, value) for every leaf field of a message, nested ones too."""
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        path = f"{prefix}{name}"
        if hasattr(value, "get_fields_and_field_types"):
            yield from _leaves(value, path + ".")
        elif isinstance(value, list) and value and hasattr(value[0], "get_fields_and_field_types"):
            yield path + ".len", len(value)
            for i, item in enumerate(value):
                yield from _leaves(item, f"{path}[{i}].")
        else:
            yield path, value


def _same(a, b) -> bool:
    if isinstance(a, (array.array, np.ndarray, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return type(a) is type(b) and a == b


def assert_fields_equal(expected, actual):
    assert type(actual) is type(expected)
    got = dict(_leaves(actual))
    for path, value in _leaves(expected):
        assert path in got, f"{type(expected).__name__}.{path} missing"
        assert _same(value, got[path]), (
            f"{type(expected).__name__}.{path}: {value!r} != {got[path]!r}"
        )


def _spin_until(executor, predicate, timeout_s=TIMEOUT_S, on_idle=None):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out waiting for ROS traffic"
        if on_idle is not None:
            on_idle()
        executor.spin_once(timeout_sec=0.05)


@pytest.fixture
def two_nodes(ros_context):
    import rclpy

    server = rclpy.create_node("interfaces_test_server", context=ros_context)
    client = rclpy.create_node("interfaces_test_client", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(server)
    executor.add_node(client)
    yield server, client, executor
    executor.shutdown()
    server.destroy_node()
    client.destroy_node()


def _assert_non_default(msg, path):
    default = type(msg)()
    for name in msg.get_fields_and_field_types():
        value, where = getattr(msg, name), f"{path}.{name}"
        if hasattr(value, "get_fields_and_field_types"):
            _assert_non_default(value, where)
        elif isinstance(value, list) and value and hasattr(value[0], "get_fields_and_field_types"):
            for i, item in enumerate(value):
                _assert_non_default(item, f"{where}[{i}]")
        else:
            assert not _same(value, getattr(default, name)), (
                f"{where} is left at its default; the round trip would not notice it dropped"
            )


def test_samples_set_every_field_to_a_non_default_value():
    for sample in _samples():
        _assert_non_default(sample, type(sample).__name__)


def test_every_message_round_trips_between_two_nodes(two_nodes):
    sender, receiver, executor = two_nodes
    samples = _samples()
    assert {type(s) for s in samples} == {
        VehicleState,
        TrafficState,
        RoadGeometry,
        ControlCommand,
        PlannerDiagnostics,
        PredictedTrajectories,
        EpisodeStatus,
        SpeedLimit,
    }
    received = {}
    publishers = []
    for sample in samples:
        name = type(sample).__name__
        topic = f"/interfaces_test/{name.lower()}"
        publishers.append((sender.create_publisher(type(sample), topic, QOS), sample))
        receiver.create_subscription(
            type(sample), topic, lambda msg, n=name: received.setdefault(n, msg), QOS
        )

    def publish_missing():
        for pub, sample in publishers:
            if type(sample).__name__ not in received and pub.get_subscription_count() > 0:
                pub.publish(sample)

    _spin_until(executor, lambda: len(received) == len(samples), on_idle=publish_missing)
    for sample in samples:
        assert_fields_equal(sample, received[type(sample).__name__])


def _expected_predictions(ego: np.ndarray, n_vehicles: int) -> np.ndarray:
    """Reference for the test server: vehicle n sits 6*(n+1) m ahead of the ego candidate, one
    lane (3.5 m) to the left, half the ego's yaw, ego speed + 0.5*n. Written as loops, unlike
    the server, so a mistake in one does not hide in the other."""
    k, h, _ = ego.shape
    out = np.zeros((k, n_vehicles, h, 4), dtype=np.float32)
    for i in range(k):
        for n in range(n_vehicles):
            for t in range(h):
                x, y, yaw, v = (float(c) for c in ego[i, t])
                out[i, n, t] = (x + 6.0 * (n + 1), y + 3.5, 0.5 * yaw, v + 0.5 * n)
    return out


def test_predict_batch_service_round_trip(two_nodes):
    server_node, client_node, executor = two_nodes
    vehicle_ids = [5, 8]
    seen_steps = []
    seen_ids = []
    seen_warm_up = []

    def handle(request, response):
        seen_steps.append(request.step)
        seen_warm_up.append(request.warm_up)
        seen_ids.append(list(request.vehicle_ids))
        ego = msg_field_to_array(request, "ego_futures", request.ego_futures_shape)
        n = len(vehicle_ids)
        pred = np.repeat(ego[:, None], n, axis=1)
        pred[..., 0] += 6.0 * np.arange(1, n + 1, dtype=np.float32)[None, :, None]
        pred[..., 1] += 3.5
        pred[..., 2] *= 0.5
        pred[..., 3] += 0.5 * np.arange(n, dtype=np.float32)[None, :, None]
        response.predictions_shape = list(array_to_msg_field(response, "predictions", pred))
        response.vehicle_ids = vehicle_ids
        response.success = True
        response.message = "ok"
        response.inference_time_ms = 1.25
        return response

    server_node.create_service(PredictBatch, "/interfaces_test/predict_batch", handle)
    client = client_node.create_client(PredictBatch, "/interfaces_test/predict_batch")
    assert client.wait_for_service(timeout_sec=TIMEOUT_S)

    rng = np.random.default_rng(3)
    ego = rng.normal(size=(3, 8, 4)).astype(np.float32)
    request = PredictBatch.Request(step=77, vehicle_ids=[8, 5], warm_up=True)
    request.ego_futures_shape = list(array_to_msg_field(request, "ego_futures", ego))
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=TIMEOUT_S)
    assert future.done(), "no PredictBatch response"
    response = future.result()

    assert seen_steps == [77] and seen_ids == [[8, 5]] and seen_warm_up == [True]
    assert response.success and response.message == "ok"
    assert list(response.predictions_shape) == [3, 2, 8, 4]
    assert list(response.vehicle_ids) == vehicle_ids
    assert response.inference_time_ms == 1.25
    predictions = msg_field_to_array(response, "predictions", response.predictions_shape)
    assert predictions.dtype == np.float32
    np.testing.assert_allclose(predictions, _expected_predictions(ego, 2), rtol=0, atol=1e-6)


def test_set_lane_goal_service_round_trip(two_nodes):
    server_node, client_node, executor = two_nodes
    seen = []

    def handle(request, response):
        seen.append((request.request, request.target_lane, request.source))
        response.accepted, response.reason = False, "lane 7 does not exist on this road"
        response.goal, response.goal_lane = "keep_lane", 1
        return response

    server_node.create_service(SetLaneGoal, "/interfaces_test/set_lane_goal", handle)
    client = client_node.create_client(SetLaneGoal, "/interfaces_test/set_lane_goal")
    assert client.wait_for_service(timeout_sec=TIMEOUT_S)
    assert (SetLaneGoal.Request.KEEP_LANE, SetLaneGoal.Request.CHANGE_LANE) == (0, 1)
    future = client.call_async(SetLaneGoal.Request(
        request=SetLaneGoal.Request.CHANGE_LANE, target_lane=7, source="operator"))
    executor.spin_until_future_complete(future, timeout_sec=TIMEOUT_S)
    assert future.done(), "no SetLaneGoal response"
    response = future.result()
    assert seen == [(1, 7, "operator")]
    assert (response.accepted, response.reason, response.goal, response.goal_lane) == (
        False, "lane 7 does not exist on this road", "keep_lane", 1)


def test_metrics_status_codes_match_control_command():
    """sim_node.metrics is ROS-free and mirrors the ControlCommand status codes it counts."""
    from sim_node import metrics

    assert metrics.STATUS_OK == ControlCommand.STATUS_OK
    assert metrics.STATUS_FALLBACK_PREDICTOR == ControlCommand.STATUS_FALLBACK_PREDICTOR
    assert metrics.STATUS_FALLBACK_TIMEOUT == ControlCommand.STATUS_FALLBACK_TIMEOUT
    assert set(metrics.PLANNER_FALLBACK_STATUSES) == {
        ControlCommand.STATUS_FALLBACK_STALE_STATE, ControlCommand.STATUS_FALLBACK_INVALID_INPUT,
        ControlCommand.STATUS_FALLBACK_PREDICTOR}
