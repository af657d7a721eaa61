"""Message conversions: TrafficHistory == the simulator's observation, round trips, rejections."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

msgs = pytest.importorskip("iann_mppi_msgs.msg")

from builtin_interfaces.msg import Time  # noqa: E402
from iann_mppi_msgs.msg import ControlCommand, TrafficState, VehicleState  # noqa: E402
from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg  # noqa: E402
from iann_mppi_msgs.srv import PredictBatch  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from iann_mppi_ros.core.planner import IannMppiPlanner  # noqa: E402
from iann_mppi_ros.core.planner_config import PlannerConfig, SamplingConfig  # noqa: E402
from iann_mppi_ros.ros import inputs as ros_in  # noqa: E402
from iann_mppi_ros.ros import markers as ros_markers  # noqa: E402
from iann_mppi_ros.ros import outputs as ros_out  # noqa: E402
from iann_mppi_ros.ros import traffic_history as ros_history  # noqa: E402
from iann_mppi_ros.ros.predict_batch import (  # noqa: E402
    PayloadError,
    RequestLimits,
    decode_request,
    decode_response,
    encode_request,
    encode_response,
)
from sim_node import messages  # noqa: E402
from sim_node.config import SimConfig  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

SMALL = PlannerConfig(device="cpu", sampling=SamplingConfig(num_samples=64, samples_per_spline=8))


def assert_same_observation(a, b) -> None:
    assert a.step == b.step
    np.testing.assert_array_equal(a.vehicle_ids, b.vehicle_ids)
    np.testing.assert_allclose(a.ego_history, b.ego_history, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.vehicle_history, b.vehicle_history, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.vehicle_size, b.vehicle_size)
    assert a.ego_size == pytest.approx(b.ego_size)
    assert a.road == b.road and a.reference_speed == pytest.approx(b.reference_speed)


def episode_messages(steps: int, seed: int = 3):
    """(world observation, TrafficState) pairs of a simulated episode, plus the road message."""
    world = TrafficWorld(SimConfig())
    obs = world.reset(seed, "probabilistic")
    road = messages.road_geometry(world.road, 0.0, "map", obs.reference_speed)
    pairs = []
    for k in range(steps):
        pairs.append((obs, messages.traffic_state(obs, 0.3 * k, "map")))
        obs, _ = world.step((0.02, 0.1))
    return road, pairs


def test_history_reproduces_the_simulator_observation_while_padding_and_after() -> None:
    road_msg, pairs = episode_messages(12)  # history_steps = 8: padded, then full
    road, v_ref = ros_in.road_from_msg(road_msg)
    history = ros_history.TrafficHistory(history_steps=8, dt=0.3)
    for expected, msg in pairs:
        assert history.add(msg, road) is False
        assert_same_observation(history.observation(road, v_ref), expected)


def test_history_resets_on_a_new_episode_and_replaces_a_resent_step() -> None:
    road_msg, pairs = episode_messages(5)
    road, v_ref = ros_in.road_from_msg(road_msg)
    history = ros_history.TrafficHistory()
    for _, msg in pairs:
        history.add(msg, road)
    history.add(pairs[4][1], road)  # re-sent: replaces, does not append
    assert_same_observation(history.observation(road, v_ref), pairs[4][0])
    assert history.add(pairs[0][1], road) is True  # step 0 again: a new episode
    assert history.episodes == 1 and len(history) == 1
    assert_same_observation(history.observation(road, v_ref), pairs[0][0])


def test_vehicles_that_leave_lose_their_history() -> None:
    road_msg, pairs = episode_messages(3)
    road, v_ref = ros_in.road_from_msg(road_msg)
    history = ros_history.TrafficHistory()
    history.add(pairs[0][1], road)
    fewer = pairs[1][1]
    gone = fewer.vehicles[0].id
    fewer.vehicles = fewer.vehicles[1:]
    history.add(fewer, road)
    obs = history.observation(road, v_ref)
    assert gone not in obs.vehicle_ids and len(obs.vehicle_ids) == len(fewer.vehicles)


def test_simulator_stream_gives_exactly_its_observations_at_any_clock_offset() -> None:
    """One state per dt stamped with sim_node's clock (which keeps running across episodes,
    so stamps carry nanosecond rounding): the histories are the simulator's own, bit for bit
    (lockstep ROS episodes must equal headless ones command for command)."""
    world = TrafficWorld(SimConfig())
    history = ros_history.TrafficHistory(history_steps=8, dt=0.3)
    offset = 0.0
    for episode, seed in enumerate((3, 5)):
        obs = world.reset(seed, "probabilistic")
        road = world.road
        for _ in range(14 if episode == 0 else 10):
            clock_s = offset + world.status.time  # sim_node's clock_s
            assert history.add(messages.traffic_state(obs, clock_s, "map"), road) == (
                episode > 0 and obs.step == 0)
            got = history.observation(road, obs.reference_speed)
            np.testing.assert_array_equal(got.ego_history, obs.ego_history)
            np.testing.assert_array_equal(got.vehicle_history, obs.vehicle_history)
            np.testing.assert_array_equal(got.vehicle_ids, obs.vehicle_ids)
            obs, _ = world.step((0.02, 0.1))
        offset += 12345.6789 + world.status.time  # as if many episodes had run before
    assert len(history) == 8  # no more states kept than rows need


def _constant_speed_states(rate_hz: float, count: int, speed: float = 2.5,
                           yaw: float = 0.0) -> list[TrafficState]:
    """A stream of ``count`` states at ``rate_hz``: the ego and vehicle 1 drive straight at
    ``speed``; vehicle 2 appears halfway."""
    out = []
    for k in range(count):
        t = k / rate_hz
        dx, dy = speed * t * math.cos(yaw), speed * t * math.sin(yaw)
        msg = _state(vehicles=1 if k < count // 2 else 2)
        for v in (msg.ego, *msg.vehicles):
            v.x, v.y, v.yaw, v.speed = v.x + dx, v.y + dy, yaw, speed
        msg.step, msg.header.frame_id = k, "map"
        msg.header.stamp = ros_in.seconds_to_stamp(100.0 + t)
        out.append(msg)
    return out


@pytest.mark.parametrize("rate_hz", [10.0, 12.0, 30.0])
def test_a_faster_stream_is_resampled_to_the_period_by_its_stamps(rate_hz: float) -> None:
    """10 Hz perception for a 0.3 s planner: rows 0.3 s apart by the stamps, so the implied
    speed is the true one (appending every state gave 0.25 m rows at 2.5 m/s: 0.83 m/s)."""
    road = TrafficWorld(SimConfig()).road
    history = ros_history.TrafficHistory(history_steps=8, dt=0.3)
    states = _constant_speed_states(rate_hz, int(3.0 * rate_hz), yaw=0.05)
    for msg in states:
        assert history.add(msg, road) is False
    obs = history.observation(road, 2.5)
    assert obs.time == pytest.approx(ros_in.stamp_to_seconds(states[-1].header.stamp))
    for rows in (obs.ego_history, *obs.vehicle_history):
        steps = np.hypot(*np.diff(rows[:, :2], axis=0).T)
        # implied speed (to the stamps' nanosecond rounding of k / rate)
        np.testing.assert_allclose(steps / 0.3, 2.5, rtol=1e-6)
        np.testing.assert_allclose(rows[:, 2:], [[0.05, 2.5]] * 8, rtol=1e-12)
    # Each row is the state at its time, t - i dt (exactly: constant speed is linear).
    latest = states[-1].ego
    expected_x = latest.x - 2.5 * math.cos(0.05) * 0.3 * np.arange(7, -1, -1)
    np.testing.assert_allclose(obs.ego_history[:, 0], expected_x, rtol=0, atol=1e-6)
    # The vehicle that appeared halfway (1.5 s ago): its rows before that are padded at its
    # own speed, so the implied speed holds across the padding too (checked above).
    assert len(obs.vehicle_ids) == 2
    assert history.gaps == 0 and len(history) <= int(2.1 * rate_hz) + 2  # only what rows need


def test_interpolation_turns_the_short_way_round() -> None:
    a, b = np.array([0.0, 0.0, math.pi - 0.1, 2.0]), np.array([1.0, 2.0, -math.pi + 0.1, 3.0])
    row = ros_history.interpolated_row(a, b, 0.25)
    np.testing.assert_allclose(row, [0.25, 0.5, math.pi - 0.05, 2.25], rtol=1e-12)


@pytest.mark.parametrize(("rate_hz", "rejected"), [
    (2.0, True),  # 0.5 s apart
    (1 / 0.34, True),  # just over the 10 % allowed
    (1 / 0.32, False),  # jitter within it: resampled
])
def test_a_slower_stream_is_rejected_and_counted(rate_hz: float, rejected: bool) -> None:
    road = TrafficWorld(SimConfig()).road
    history = ros_history.TrafficHistory(history_steps=8, dt=0.3)
    states = _constant_speed_states(rate_hz, 6)
    assert history.add(states[0], road) is False
    for count, msg in enumerate(states[1:], 1):
        if not rejected:
            history.add(msg, road)
            continue
        with pytest.raises(ros_in.MessageRejected, match=r"after the previous state, more than "
                           r"the 0.3 s history period allows \(0.330 s\)"):
            history.add(msg, road)
        assert history.gaps == count
        # Not planned on, and the history restarts from it: one state, padded.
        assert history.last_step == msg.step and len(history) == 1
    obs = history.observation(road, 2.5)
    steps = np.hypot(*np.diff(obs.ego_history[:, :2], axis=0).T)
    np.testing.assert_allclose(steps / 0.3, 2.5, rtol=1e-9)  # a true history either way
    assert history.gaps == (len(states) - 1 if rejected else 0)


def test_a_dropped_state_restarts_the_history_and_the_stream_goes_on() -> None:
    road_msg, pairs = episode_messages(6)
    road, v_ref = ros_in.road_from_msg(road_msg)
    history = ros_history.TrafficHistory()
    for index, (_, msg) in enumerate(pairs):
        if index == 2:
            continue  # lost: step 3 comes 0.6 s after step 1
        if index == 3:
            with pytest.raises(ros_in.MessageRejected, match="comes 0.600 s after"):
                history.add(msg, road)
            continue
        history.add(msg, road)
    obs = history.observation(road, v_ref)
    assert obs.step == 5 and history.gaps == 1 and len(history) == 3  # steps 3, 4, 5
    expected = pairs[5][0]
    np.testing.assert_array_equal(obs.ego_history[-3:], expected.ego_history[-3:])


def test_a_hole_of_unusable_states_restarts_the_history_without_a_rejection() -> None:
    """States that came on time but could not be used (one rejected for NaN here, one a node
    could not use, e.g. no odometry for it: ``arrived``) are not a slower stream: the next
    usable state restarts the history (padded) and is accepted."""
    road_msg, pairs = episode_messages(8)
    road, v_ref = ros_in.road_from_msg(road_msg)
    history = ros_history.TrafficHistory()
    for _, msg in pairs[:3]:
        history.add(msg, road)
    broken = copy.deepcopy(pairs[3][1])
    broken.ego.x = math.nan
    with pytest.raises(ros_in.MessageRejected, match="NaN"):
        history.add(broken, road)
    assert history.add(pairs[4][1], road) is False  # 0.6 s after step 2, 0.3 s after step 3
    assert history.restarted and history.restarts == 1 and history.gaps == 0
    assert len(history) == 1
    history.add(pairs[5][1], road)
    assert not history.restarted
    history.arrived(pairs[6][1])  # came, not used
    history.add(pairs[7][1], road)
    assert history.restarted and history.restarts == 2 and history.gaps == 0
    obs = history.observation(road, v_ref)
    np.testing.assert_array_equal(obs.ego_history[-1], pairs[7][0].ego_history[-1])
    steps = np.diff(obs.ego_history[:, 0])
    np.testing.assert_allclose(steps, steps[-1])  # padded at its own speed: no made-up rows


def test_a_state_of_the_same_instant_replaces_the_latest() -> None:
    road = TrafficWorld(SimConfig()).road
    history = ros_history.TrafficHistory()
    states = _constant_speed_states(10.0, 4)
    for msg in states:
        history.add(msg, road)
    again = copy.deepcopy(states[-1])
    again.step, again.ego.x = 9, again.ego.x + 0.5
    history.add(again, road)
    obs = history.observation(road, 2.5)
    assert obs.step == 9 and len(history) == 4 and obs.ego_state[0] == again.ego.x
    # The same step re-sent with the stamp of the state before it: rows would share a time.
    again.header.stamp = states[-2].header.stamp
    with pytest.raises(ros_in.MessageRejected, match="not newer than the state before it"):
        history.add(again, road)
    assert len(history) == 4 and history.observation(road, 2.5).ego_state[0] == again.ego.x


def test_road_round_trip_and_unknown_reference_speed() -> None:
    road = TrafficWorld(SimConfig()).road
    msg = ros_in.road_geometry_to_msg(road, 2.25)
    assert ros_in.road_from_msg(msg) == (road, 2.25)
    msg.reference_speed = 0.0
    assert ros_in.road_from_msg(msg)[1] == 0.0  # 0 = unknown: the planner uses its own


@pytest.mark.parametrize(
    ("field", "value", "reason"),
    [
        ("lane_width", math.nan, "NaN"),
        ("boundary_high_y", math.inf, "NaN or inf"),
        ("lane_width", -1.0, "lane_width"),
        ("target_lane", 5, "target_lane"),
        ("reference_speed", -1.0, "reference_speed"),
    ],
)
def test_bad_road_is_rejected(field: str, value, reason: str) -> None:
    msg = ros_in.road_geometry_to_msg(TrafficWorld(SimConfig()).road, 2.5)
    setattr(msg, field, value)
    with pytest.raises(ros_in.MessageRejected, match=reason):
        ros_in.road_from_msg(msg)


def _state(vehicles: int = 2) -> TrafficState:
    ego = VehicleState(id=0, x=0.0, y=0.0, yaw=0.0, speed=2.5, length=4.5, width=2.0)
    others = [VehicleState(id=i + 1, x=8.0 * (i + 1), y=4.0, speed=2.5, length=4.5, width=2.0,
                           lane_index=1) for i in range(vehicles)]
    return TrafficState(step=0, ego=ego, vehicles=others)


def _set(msg: TrafficState, path: str, value) -> TrafficState:
    target, name = path.split(".")
    obj = msg.ego if target == "ego" else msg.vehicles[int(target)]
    setattr(obj, name, value)
    return msg


@pytest.mark.parametrize(
    ("path", "value", "reason"),
    [
        ("ego.x", math.nan, "NaN"),
        ("1.speed", math.inf, "NaN or inf"),
        ("0.yaw", -math.inf, "NaN or inf"),
        ("ego.length", 0.0, "length or width"),
        ("1.width", -2.0, "length or width"),
        ("0.lane_index", 2, "lane_index"),
        ("0.lane_index", -2, "lane_index"),
        ("1.id", 1, "duplicate"),
        ("1.id", 0, "ego id"),
        ("ego.x", 1e300, "out of range"),
    ],
)
def test_bad_traffic_state_is_rejected_and_history_unchanged(path, value, reason) -> None:
    road = TrafficWorld(SimConfig()).road
    history = ros_history.TrafficHistory()
    good = _state()
    history.add(good, road)
    before = history.observation(road, 2.5)
    bad = _set(_state(), path, value)
    bad.step = 1
    with pytest.raises(ros_in.MessageRejected, match=reason):
        history.add(bad, road)
    assert history.last_step == 0
    np.testing.assert_array_equal(history.observation(road, 2.5).ego_history, before.ego_history)


def test_too_many_vehicles_is_rejected() -> None:
    history = ros_history.TrafficHistory(max_vehicles=3)
    history.add(_state(3))
    with pytest.raises(ros_in.MessageRejected, match="max_vehicles"):
        history.add(_state(4))


def _plan():
    road_msg, pairs = episode_messages(2)
    road, v_ref = ros_in.road_from_msg(road_msg)
    obs = pairs[1][0]
    result = IannMppiPlanner(SMALL).plan(obs, keep_samples=10)
    return obs, result


def test_plan_result_to_command_diagnostics_path_and_markers() -> None:
    obs, result = _plan()
    stamp = Time(sec=3, nanosec=300_000_000)
    command = ros_out.control_command(obs.step, result.steering, result.acceleration, stamp=stamp)
    assert command.step == obs.step and command.status == ControlCommand.STATUS_OK
    assert command.steering_angle == result.steering and ros_out.is_finite_command(command)

    diagnostics = ros_out.planner_diagnostics(result, obs.step, 0, "", 7, stamp)
    assert diagnostics.rejected_messages == 7 and diagnostics.predictor_name == "cv"
    assert list(diagnostics.cost_term_names) == list(result.cost_breakdown)
    assert diagnostics.planning_cost == pytest.approx(result.planning_cost)
    fallback = ros_out.planner_diagnostics(None, 4, 2, "bad", 1)
    assert math.isnan(fallback.best_cost) and fallback.status == 2

    path = ros_out.planned_path(result, obs.ego_state, stamp, 0.3, "map")
    assert path.header.frame_id == "map" and len(path.poses) == SMALL.horizon + 1
    last = path.poses[-1].header.stamp
    assert ros_in.stamp_to_seconds(last) == pytest.approx(3.3 + 0.3 * SMALL.horizon)
    states = ros_out.path_to_states(path, 0.3)
    expected = ros_out.plan_states(result, obs.ego_state)
    np.testing.assert_allclose(states[:, :3], expected[:, :3], atol=1e-5)

    markers = ros_markers.plan_markers(result, obs.ego_state, stamp, "map", max_samples=6).markers
    assert markers[0].action == Marker.DELETEALL
    by_ns: dict[str, list[Marker]] = {}
    for m in markers[1:]:
        by_ns.setdefault(m.ns, []).append(m)
        assert m.header.frame_id == "map" and m.type == Marker.LINE_STRIP
        assert all(math.isfinite(p.x) and math.isfinite(p.y) for p in m.points)
    assert len(by_ns["plan"]) == 1 and len(by_ns["plan"][0].points) == SMALL.horizon + 1
    assert len(by_ns["samples"]) == 6
    assert sorted(m.id for m in by_ns["predictions"]) == sorted(result.vehicle_ids.tolist())


def test_sim_markers_clear_what_the_previous_array_drew() -> None:
    """A vehicle of an earlier episode (or any vehicle that is gone) must not stay drawn: the
    array starts with DELETEALL, then one box per vehicle now on the road, ids = vehicle ids."""
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    out = messages.markers(obs, 1.5, "map").markers
    assert out[0].action == Marker.DELETEALL and out[0].header.frame_id == "map"
    assert all(m.action == Marker.ADD for m in out[1:])
    boxes = {m.ns: [] for m in out[1:]}
    for m in out[1:]:
        boxes[m.ns].append(m.id)
    assert sorted(boxes["vehicles"]) == sorted(int(i) for i in obs.vehicle_ids)
    assert len(boxes["ego"]) == 1 and sorted(boxes["road"]) == [0, 1]


def test_cost_colours_go_from_green_to_red() -> None:
    colours = ros_markers.cost_colour(np.array([1.0, 3.0, 2.0, np.nan]))
    assert colours[0, 1] == 1.0 and colours[0, 0] == 0.0  # cheapest: green
    assert colours[1, 0] == 1.0 and colours[2, 0] == pytest.approx(0.5)
    assert colours[3, 0] == 1.0 and np.isfinite(colours).all()  # NaN cost: drawn as worst


def test_predict_batch_payload_round_trip_and_checks() -> None:
    rng = np.random.default_rng(0)
    ego = rng.normal(size=(6, 8, 4))
    request = encode_request(9, [4, 2], ego)
    step, ids, decoded = decode_request(request, RequestLimits())
    assert step == 9 and ids.tolist() == [4, 2] and decoded.dtype == np.float32
    np.testing.assert_allclose(decoded, ego.astype(np.float32))
    predictions = rng.normal(size=(6, 2, 8, 4)).astype(np.float32)
    response = encode_response(PredictBatch.Response(), predictions, ids, 1.5)
    np.testing.assert_array_equal(decode_response(response, 6, ids, 8), predictions)
    one = encode_response(PredictBatch.Response(), predictions[:1], ids, 1.0)
    assert decode_response(one, 6, ids, 8).shape == (1, 2, 8, 4)  # broadcast answer
    with pytest.raises(PayloadError, match="vehicle_ids"):
        decode_response(response, 6, np.array([2, 4]), 8)
    with pytest.raises(PayloadError, match="does not answer"):
        decode_response(response, 5, ids, 8)
    with pytest.raises(PayloadError, match="K=6"):
        decode_request(request, RequestLimits(max_candidates=5))
    request.ego_futures_shape = [6, 8, 3]
    with pytest.raises(PayloadError, match="ego_futures_shape"):
        decode_request(request, RequestLimits())
    nan = encode_request(1, [1], np.full((2, 3, 4), np.nan))
    with pytest.raises(PayloadError, match="NaN"):
        decode_request(nan, RequestLimits())


def test_road_message_keeps_reference_speed_end_to_end() -> None:
    msg = RoadGeometryMsg(lane_centers_y=[0.0, 4.0], lane_width=4.0, boundary_low_y=-2.0,
                          boundary_high_y=6.0, source_lane=0, target_lane=1,
                          reference_speed=1.75)
    assert ros_in.road_from_msg(msg)[1] == 1.75
