"""Standing attack suite: TrafficState payloads at the nodes (issue 13, items 1, 7, 8, 9).

Byte-level fuzzing goes through the raw-payload callbacks the subscriptions call (CDR bytes, as
DDS delivers them), so hypothesis tries hundreds of payloads quickly; one test sends garbage
over DDS itself. Invariants: every payload is answered by exactly one finite command, a bad one
is counted in ``rejected_messages``, and the planner keeps planning normally afterwards.
"""

from __future__ import annotations

import copy
import math
import time

import pytest

rclpy = pytest.importorskip("rclpy")
msgs = pytest.importorskip("iann_mppi_msgs.msg")

from builtin_interfaces.msg import Time  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from iann_mppi_msgs.msg import ControlCommand, TrafficState  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from ros_helpers import (  # noqa: E402
    MAX_SCENARIO_VEHICLES,
    RELIABLE,
    SMALL_PLANNER,
    Peer,
    Spy,
    parameters,
    spied_planner,
    spin_until,
)

from iann_mppi_ros.nodes.planner_node import PlannerNode  # noqa: E402
from iann_mppi_ros.ros import inputs as ros_in  # noqa: E402
from sim_node import messages  # noqa: E402
from sim_node.config import SimConfig  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

MAX_VEHICLES = MAX_SCENARIO_VEHICLES
OK = ControlCommand.STATUS_OK
INVALID = ControlCommand.STATUS_FALLBACK_INVALID_INPUT
BYTES = settings(max_examples=150, deadline=None, derandomize=True,
                 suppress_health_check=[HealthCheck.function_scoped_fixture,
                                        HealthCheck.too_slow])


def _finite(command: ControlCommand) -> bool:
    return math.isfinite(command.steering_angle) and math.isfinite(command.acceleration)


@pytest.fixture
def planner(ros_context):
    yield from spied_planner(ros_context)


def _state_bytes(obs, stamp_s: float = 0.0, frame: str = "map") -> bytes:
    return serialize_message(messages.traffic_state(obs, stamp_s, frame))


@st.composite
def damaged(draw, valid: bytes) -> bytes:
    """A valid payload with flipped bits, cut, extended or replaced by noise."""
    data = bytearray(valid)
    how = draw(st.sampled_from(["flip", "cut", "extend", "noise", "splice"]))
    if how == "flip":
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif how == "cut":
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif how == "extend":
        data += draw(st.binary(min_size=1, max_size=64))
    elif how == "noise":
        data = bytearray(draw(st.binary(max_size=400)))
    else:  # a 32-bit field (a length, a count, a step) set to something extreme
        at = 4 * draw(st.integers(1, len(data) // 4 - 1))
        data[at: at + 4] = draw(st.sampled_from([b"\xff\xff\xff\xff", b"\x00\x00\x00\x80",
                                                 b"\x00\x00\x00\x00"]))
    return bytes(data)


def test_byte_fuzzed_states_are_answered_finite_and_counted(planner) -> None:
    node, world, obs = planner
    valid = _state_bytes(obs)
    tried = []

    @BYTES
    @given(data=damaged(valid))
    def attack(data: bytes) -> None:
        before, rejected = len(node.command_pub.messages), node.rejected_messages
        node._on_state_data(data)
        sent = node.command_pub.messages[before:]
        assert len(sent) == 1 and _finite(sent[0])
        assert (sent[0].status == INVALID) == (node.rejected_messages == rejected + 1)
        tried.append(data)

    attack()
    assert len(tried) == 150  # every example ran (docs/reliability.md counts them)
    # Still planning: a sane state of a new episode (step 0) gets a real plan.
    node._on_state_data(valid)
    last = node.command_pub.messages[-1]
    assert last.step == 0 and last.status == OK and _finite(last)


def test_undecodable_payload_is_answered_for_the_awaited_step(planner) -> None:
    node, world, obs = planner
    node._on_state_data(_state_bytes(obs))
    node._on_state_data(b"\x00\x01garbage")  # item 7: once dropped inside rclpy, unanswered
    command = node.command_pub.messages[-1]
    assert command.step == obs.step + 1 and command.status == INVALID
    assert "undecodable TrafficState" in command.status_text
    assert node.rejected_messages == 1


def test_oversized_state_is_refused_before_deserializing(planner) -> None:
    node, world, obs = planner
    # 300k vehicles' worth of bytes (item 9): the size alone refuses it, nothing is decoded.
    data = _state_bytes(obs) + bytes(56 * 300_000)
    start = time.perf_counter()
    node._on_state_data(data)
    elapsed = time.perf_counter() - start
    command = node.command_pub.messages[-1]
    assert command.status == INVALID and "exceeds" in command.status_text
    assert len(data) > ros_in.max_traffic_state_bytes(MAX_VEHICLES)
    assert elapsed < 0.5  # deserializing it took 1.9 s in the review


def test_frame_stamp_and_backward_steps_are_rejected(planner) -> None:
    node, world, obs = planner
    node._on_state(messages.traffic_state(obs, 10.0, "map"))
    obs1, _ = world.step((0.0, 0.0))
    episodes = node.episodes_started
    cases = {
        "frame_id 'odom'": messages.traffic_state(obs1, 10.3, "odom"),
        "older than the last": messages.traffic_state(obs1, 9.0, "map"),
        "is invalid": messages.traffic_state(obs1, 10.3, "map"),
    }
    cases["is invalid"].header.stamp = Time(sec=10, nanosec=2_000_000_000)
    for reason, msg in cases.items():
        node._on_state(msg)
        command = node.command_pub.messages[-1]
        assert command.status == INVALID and reason in command.status_text, command.status_text
    node._on_state(messages.traffic_state(obs1, 10.3, "map"))
    assert node.command_pub.messages[-1].status == OK
    jump = messages.traffic_state(obs1, 10.6, "map")
    jump.step = 7  # forward past dropped messages: accepted
    node._on_state(jump)
    assert node.command_pub.messages[-1].status == OK
    back = messages.traffic_state(obs1, 10.9, "map")
    back.step = 3  # back, but not to 0
    node._on_state(back)
    command = node.command_pub.messages[-1]
    assert command.status == INVALID and "only go back to 0" in command.status_text
    assert node.episodes_started == episodes  # no silent new episode, no reseed
    for step in (4, 5):  # a stream that keeps disagreeing: the third in a row restarts
        back.step = step
        node._on_state(back)
    assert node.command_pub.messages[-1].status == OK
    assert node.episodes_started == episodes + 1
    episodes += 1
    node._on_state(messages.traffic_state(world.reset(1, "probabilistic"), 11.0, "map"))
    assert node.episodes_started == episodes + 1  # step 0: a new episode, as before


def test_a_stream_slower_than_the_history_period_is_rejected_and_counted(planner,
                                                                        ros_context) -> None:
    """States 0.5 s apart for a 0.3 s history: each one after the first would make up the
    rows in between, so both nodes reject it, counted (planner_node: in the diagnostics'
    rejected_messages, with the fallback command; predictor_node: its rejected_messages),
    and neither plans or predicts on it. A state at the period afterwards is planned."""
    from iann_mppi_ros.nodes.predictor_node import PredictorNode

    class Listened(Spy):
        def get_subscription_count(self) -> int:
            return 1

    node, world, obs = planner
    node.diagnostics_pub = Listened()
    predictor = PredictorNode(context=ros_context, use_global_arguments=False,
                              parameter_overrides=parameters({"model": "cv",
                                                              "warmup_candidates": 16}))
    try:
        predictor._on_road(messages.road_geometry(world.road, 0.0, "map", obs.reference_speed))
        for k in range(4):
            msg = messages.traffic_state(obs, 20.0 + 0.5 * k, "map")
            node._on_state(msg)
            predictor._on_state(msg)
            command = node.command_pub.messages[-1]
            assert command.step == obs.step
            obs, _ = world.step((0.0, 0.0))
            if k == 0:
                assert command.status == OK
                continue
            assert command.status == INVALID and _finite(command)
            assert "comes 0.500 s after the previous state" in command.status_text
            assert "0.3 s history period" in command.status_text
            assert node.rejected_messages == k == predictor.rejected_messages
            assert node.diagnostics_pub.messages[-1].rejected_messages == k
            assert msg.step not in predictor._observations
        node._on_state(messages.traffic_state(obs, 21.8, "map"))  # 0.3 s after the last
        assert node.command_pub.messages[-1].status == OK
        assert node.rejected_messages == 3 and node.history.gaps == 3
    finally:
        predictor.destroy_node()


def test_fallback_is_never_non_finite_even_with_a_broken_config(planner) -> None:
    node, world, obs = planner
    # Item 1's chain: with accel_min = -inf (no longer accepted by the config), the guard
    # used to publish its own non-finite replacement. Force it past validation here.
    broken = copy.copy(node.planner.config)
    object.__setattr__(broken, "accel_min", -math.inf)
    node.planner.config = broken
    before = len(node.command_pub.messages)
    node._on_state_data(b"junk")
    node._on_state(messages.traffic_state(obs, 0.0, "map"))
    sent = node.command_pub.messages[before:]
    # The junk's fallback would be non-finite: not sent (the simulator's timeout covers it);
    # the good state's plan is.
    assert len(sent) == 1 and sent[0].status == OK and all(_finite(c) for c in sent)


def test_garbage_over_dds_is_counted_and_answered(ros_context) -> None:
    node = PlannerNode(context=ros_context, use_global_arguments=False,
                       parameter_overrides=parameters(SMALL_PLANNER))
    peer = Peer(ros_context)
    raw_pub = peer.create_publisher(TrafficState, "traffic_state", RELIABLE)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(peer)
    try:
        peer.wait_for_subscribers(executor)
        world = TrafficWorld(SimConfig())
        obs = world.reset(0, "probabilistic")
        peer.publish_road(world.road, obs.reference_speed)
        peer.publish_state(obs)
        assert spin_until(executor, lambda: peer.commands_for(0), 10.0)
        raw_pub.publish(b"\x00\x01\x00\x00not a TrafficState")  # serialized bytes, as is
        assert spin_until(executor, lambda: peer.commands_for(1), 10.0)
        command = peer.commands_for(1)[0]
        assert command.status == INVALID and _finite(command)
        assert node.rejected_messages == 1
    finally:
        executor.shutdown()
        node.close()
        node.destroy_node()
        peer.destroy_node()
