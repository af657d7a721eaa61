"""Fuzz: random, NaN, oversized TrafficState / RoadGeometry / PredictBatch payloads at the nodes.

The messages go straight into the nodes' callbacks (what rclpy calls for each received message),
so hypothesis can try hundreds of them quickly (the DDS path itself is covered by the node
tests). Invariants: nothing raises, every TrafficState gets exactly one command for its step, no
command is ever non-finite, a sane state after the garbage still plans normally, and a
PredictBatch answer is either success=false with a message or finite and of the documented
shape.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
msgs = pytest.importorskip("iann_mppi_msgs.msg")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from iann_mppi_msgs.msg import ControlCommand, TrafficState, VehicleState  # noqa: E402
from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg  # noqa: E402
from iann_mppi_msgs.srv import PredictBatch  # noqa: E402
from ros_helpers import (  # noqa: E402
    MAX_SCENARIO_VEHICLES,
    parameters,
    spied_planner,
)

from iann_mppi_ros.nodes.predictor_node import PredictorNode  # noqa: E402
from iann_mppi_ros.ros.arrays import array_to_msg_field  # noqa: E402
from sim_node import messages  # noqa: E402
from sim_node.config import SimConfig  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

MAX_VEHICLES = MAX_SCENARIO_VEHICLES
FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
plausible = st.floats(-60.0, 60.0)
size = st.one_of(st.floats(0.5, 6.0), any_float)


ids = st.integers(-2, 12)  # small range: duplicates and the ego's id happen


@st.composite
def vehicle(draw) -> VehicleState:
    value = st.one_of(plausible, plausible, any_float)  # mostly sane, often not
    lateral = st.one_of(st.floats(-3, 7), any_float)
    return VehicleState(id=draw(ids), x=draw(value), y=draw(lateral),
                        yaw=draw(value), speed=draw(value), length=draw(size), width=draw(size),
                        lane_index=draw(st.integers(-3, 3)))


@st.composite
def traffic_state(draw) -> TrafficState:
    msg = TrafficState(step=draw(st.integers(0, 2**64 - 1)), ego=draw(vehicle()),
                       vehicles=draw(st.lists(vehicle(), max_size=MAX_VEHICLES + 3)))
    # Mostly the node's frame, so the content checks behind the frame check are reached.
    msg.header.frame_id = draw(st.sampled_from(["map", "map", "map", "odom", ""]))
    msg.header.stamp.sec = draw(st.integers(0, 2**31 - 1))
    msg.header.stamp.nanosec = draw(st.sampled_from([0, 999_999_999, 2**32 - 1]))
    return msg


@st.composite
def road(draw) -> RoadGeometryMsg:
    centres = draw(st.lists(st.one_of(st.floats(-10, 10), any_float), max_size=4))
    return RoadGeometryMsg(lane_centers_y=centres, lane_width=draw(size),
                           boundary_low_y=draw(any_float), boundary_high_y=draw(any_float),
                           source_lane=draw(st.integers(-2, 4)),
                           target_lane=draw(st.integers(-2, 4)),
                           reference_speed=draw(st.one_of(st.floats(0, 5), any_float)))


@pytest.fixture
def planner(ros_context):
    yield from spied_planner(ros_context)


def _finite(command: ControlCommand) -> bool:
    return math.isfinite(command.steering_angle) and math.isfinite(command.acceleration)


@FUZZ
@given(states=st.lists(traffic_state(), min_size=1, max_size=4), roads=st.lists(road(),
                                                                                max_size=1))
def test_random_traffic_states_never_crash_or_emit_nan(planner, states, roads) -> None:
    node, world, obs = planner
    for bad_road in roads:
        node._on_road(bad_road)  # rejected or accepted, never raises
    for msg in states:
        before = len(node.command_pub.messages)
        node._on_state(msg)
        sent = node.command_pub.messages[before:]
        assert len(sent) == 1 and sent[0].step == msg.step and _finite(sent[0])
    # A sane state afterwards still plans (after restoring a sane road).
    node._on_road(messages.road_geometry(world.road, 0.0, "map", obs.reference_speed))
    good = messages.traffic_state(obs, 0.0, "map")
    node._on_state(good)
    last = node.command_pub.messages[-1]
    assert last.step == obs.step and last.status == ControlCommand.STATUS_OK and _finite(last)


@pytest.fixture
def predictor(ros_context):
    node = PredictorNode(context=ros_context, use_global_arguments=False,
                         parameter_overrides=parameters({"max_candidates": 64, "max_horizon": 12,
                                                         "warmup_candidates": 64,
                                                         "max_vehicles": MAX_VEHICLES,
                                                         "history_wait_s": 0.0}))
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    node._on_road(messages.road_geometry(world.road, 0.0, "map", obs.reference_speed))
    node._on_state(messages.traffic_state(obs, 0.0, "map"))
    yield node, obs
    node.destroy_node()


@st.composite
def predict_request(draw, known_ids: list[int]) -> PredictBatch.Request:
    shape = draw(st.one_of(
        st.lists(st.integers(0, 2**32 - 1), max_size=5),
        st.tuples(st.integers(0, 80), st.integers(0, 14), st.integers(2, 5)).map(list)))
    count = draw(st.one_of(st.just(math.prod(shape) if shape else 0), st.integers(0, 3000)))
    count = min(count, 20_000)
    fill = draw(st.one_of(st.floats(-50, 50, width=32), st.floats(width=32)))
    values = np.full(count, fill, dtype=np.float32)
    if count and draw(st.booleans()):
        values[draw(st.integers(0, count - 1))] = np.nan
    ids = draw(st.lists(st.one_of(st.sampled_from(known_ids), st.integers(-2**31, 2**31 - 1)),
                        max_size=MAX_VEHICLES + 2))
    request = PredictBatch.Request(step=draw(st.sampled_from([0, 0, 1, 2**64 - 1])),
                                   ego_futures_shape=shape, vehicle_ids=ids,
                                   warm_up=draw(st.booleans()))
    if count < 50:  # both ways a caller may fill the field
        request.ego_futures = values.tolist()
    else:
        array_to_msg_field(request, "ego_futures", values)
    return request


def test_random_predict_batch_payloads_never_crash(predictor) -> None:
    node, obs = predictor

    @FUZZ
    @given(request=predict_request([int(i) for i in obs.vehicle_ids]))
    def check(request) -> None:
        response = node._on_request(request, PredictBatch.Response())
        assert isinstance(response, PredictBatch.Response)
        if response.success:
            shape = list(response.predictions_shape)
            k, h = request.ego_futures_shape[0], request.ego_futures_shape[1]
            assert shape in ([k, len(request.vehicle_ids), h, 4],
                             [1, len(request.vehicle_ids), h, 4])
            predictions = np.asarray(response.predictions)
            assert predictions.size == math.prod(shape) and np.isfinite(predictions).all()
        else:
            assert response.message

    check()
    assert node.requests > 0
