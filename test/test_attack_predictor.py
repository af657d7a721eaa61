"""Standing attack suite: predictor_node (issue 13, items 5, 11, 12).

The PredictBatch payload fuzz is in test_node_fuzz.py; here the review's findings: junk
requests for steps that will never come must not hold the single-threaded executor (the
mechanism, counted; the latency benchmark is in BENCHMARKS.md), an empty vehicle list is a
valid request, and a horizon the model cannot serve is refused up front.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
msgs = pytest.importorskip("iann_mppi_msgs.msg")

from iann_mppi_msgs.srv import PredictBatch  # noqa: E402
from ros_helpers import parameters  # noqa: E402

from iann_mppi_ros.core.config import ConfigError  # noqa: E402
from iann_mppi_ros.nodes.predictor_node import PredictorNode  # noqa: E402
from iann_mppi_ros.ros.predict_batch import encode_request  # noqa: E402
from sim_node import messages  # noqa: E402
from sim_node.config import SimConfig  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

WAIT_S = 0.2


@pytest.fixture
def predictor(ros_context):
    node = PredictorNode(context=ros_context, use_global_arguments=False,
                         parameter_overrides=parameters({"model": "cv",
                                                         "history_wait_s": WAIT_S}))
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    node._on_road(messages.road_geometry(world.road, 0.0, "map", obs.reference_speed))
    node._on_state(messages.traffic_state(obs, 0.0, "map"))
    yield node, world, obs
    node.destroy_node()


def _ask(node, step: int, ids, k: int = 4, horizon: int = 8) -> tuple[PredictBatch.Response,
                                                                      float]:
    futures = np.zeros((k, horizon, 4), dtype=np.float32)
    futures[..., 3] = 2.5
    start = time.perf_counter()
    response = node._on_request(encode_request(step, ids, futures), PredictBatch.Response())
    return response, time.perf_counter() - start


def test_junk_steps_do_not_hold_the_executor(predictor) -> None:
    node, world, obs = predictor
    ids = [int(obs.vehicle_ids[0])]
    # 20 requests for steps that will never come: refused without waiting (item 5).
    total = 0.0
    for step in range(100, 120):
        response, elapsed = _ask(node, step, ids)
        assert not response.success and "no observation for step" in response.message
        total += elapsed
    assert node.refused_waits == 20 and node.timed_out_waits == 0
    assert total < 20 * WAIT_S / 4  # the review's busy-wait: 20 x history_wait_s
    # The next step may be on its way: it waits once; after that timeout, no more waits.
    first, waited = _ask(node, 1, ids)
    again, _ = _ask(node, 1, ids)
    assert not first.success and not again.success
    assert waited >= WAIT_S and node.timed_out_waits == 1 and node.refused_waits == 21
    # Its state comes: the step is answered, and later steps may be waited for again.
    obs1, _ = world.step((0.0, 0.0))
    node._on_state(messages.traffic_state(obs1, 0.3, "map"))
    served, _ = _ask(node, 1, ids)
    assert served.success
    assert node._may_wait_for(2) and not node._may_wait_for(50)


def test_empty_vehicle_ids_get_an_empty_answer(predictor) -> None:
    node, _, obs = predictor
    response, _ = _ask(node, 0, [], k=3)  # item 11: once a reshape error
    assert response.success, response.message
    assert list(response.predictions_shape) == [3, 0, 8, 4]
    assert len(response.predictions) == 0 and math.isfinite(response.inference_time_ms)


@pytest.mark.parametrize(("overrides", "key", "text"), [
    ({"history_steps": 6}, "history_steps", "trained on 8-row histories, not 6"),
    ({"dt": 0.1}, "dt", "trained on histories 0.3 s apart, not 0.1 s"),
])
def test_a_history_the_model_was_not_trained_on_is_refused(overrides, key, text,
                                                            ros_context) -> None:
    with pytest.raises(ConfigError) as err:
        PredictorNode(context=ros_context, use_global_arguments=False,
                      parameter_overrides=parameters({"model": "student", **overrides}))
    assert err.value.key == key and text in str(err.value)


def test_a_horizon_the_model_cannot_serve_is_refused(ros_context) -> None:
    with pytest.raises(ConfigError) as err:  # item 12: once only a warm-up warning
        PredictorNode(context=ros_context, use_global_arguments=False,
                      parameter_overrides=parameters({"model": "student",
                                                      "prediction_horizon": 5}))
    assert err.value.key == "prediction_horizon" and "predicts 8 steps" in str(err.value)
    node = PredictorNode(context=ros_context, use_global_arguments=False,
                         parameter_overrides=parameters({"model": "student"}))
    try:
        world = TrafficWorld(SimConfig())
        obs = world.reset(0, "probabilistic")
        node._on_road(messages.road_geometry(world.road, 0.0, "map", obs.reference_speed))
        node._on_state(messages.traffic_state(obs, 0.0, "map"))
        response, _ = _ask(node, 0, [int(obs.vehicle_ids[0])], horizon=5)
        assert not response.success and "predicts 8 steps only" in response.message
    finally:
        node.destroy_node()


def test_the_planners_requests_come_before_another_clients(ros_context, monkeypatch) -> None:
    """Full-size requests for the latest step from another client (issue 26) pushed the
    realtime planner past its deadline on 18-60 % of steps: they queued ahead of its request.
    Now the node knows each request's client: while the planner is active, another client's
    request waits while the planner's answer to the latest state is due, each other client
    gets one answer per state, right after the planner's, and has one request waiting (older
    ones are refused as superseded, at once). The mechanism, counted and ordered; the latency
    is in BENCHMARKS.md ("Realtime service mode under full-size junk")."""
    from rclpy.executors import SingleThreadedExecutor
    from ros_helpers import BackgroundSpin

    from iann_mppi_ros.nodes import predictor_node
    from iann_mppi_ros.nodes.predictor_node import PredictorExecutor

    monkeypatch.setattr(predictor_node, "PLANNER_ACTIVE_S", 60.0)  # the order, not a race
    node = PredictorNode(context=ros_context, use_global_arguments=False,
                         parameter_overrides=parameters({
                             "model": "cv", "service_name": "planner_first",
                             "planner_due_s": 2.0}))
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    node._on_road(messages.road_geometry(world.road, 0.0, "map", obs.reference_speed))
    node._on_state(messages.traffic_state(obs, 0.0, "map"))
    served = BackgroundSpin(PredictorExecutor(context=ros_context))
    served.executor.add_node(node)
    planner = rclpy.create_node("planner_node_predict_client", context=ros_context)
    other = rclpy.create_node("other_client", context=ros_context)
    state_pub = other.create_publisher(msgs.TrafficState, "traffic_state", 10)
    clients = SingleThreadedExecutor(context=ros_context)
    for client_node in (planner, other):
        clients.add_node(client_node)
    spin = BackgroundSpin(clients)
    done: list[str] = []
    futures = np.zeros((4, 8, 4), dtype=np.float32)
    mine, theirs = [int(obs.vehicle_ids[0])], [int(obs.vehicle_ids[1])]

    def wait(condition, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.01)

    def ask(client, step: int, ids, label: str):
        call = client.call_async(encode_request(step, ids, futures))
        call.add_done_callback(lambda _: done.append(label))
        return call

    def next_state(step: int) -> None:
        nonlocal obs
        obs, _ = world.step((0.0, 0.0))
        state_pub.publish(messages.traffic_state(obs, 0.3 * step, "map"))
        wait(lambda: node.history.last_step == step)

    try:
        planner_client = planner.create_client(PredictBatch, "planner_first")
        other_client = other.create_client(PredictBatch, "planner_first")
        assert planner_client.wait_for_service(10.0) and other_client.wait_for_service(10.0)
        first = ask(planner_client, 0, mine, "planner")  # the planner is active from here on
        wait(first.done)
        assert first.result().success
        next_state(1)  # the planner's answer to step 1 is due
        others = []
        for i in range(3):
            others.append(ask(other_client, 1, theirs, f"other{i}"))
            time.sleep(0.1)
        wait(lambda: node.superseded_requests == 2)
        time.sleep(0.2)
        assert (node.other_requests, node.held_requests, node.superseded_requests) == (3, 3, 2)
        assert not others[2].done()
        for call in others[:2]:
            assert not call.result().success and "superseded" in call.result().message
        call = ask(planner_client, 1, mine, "planner")
        wait(lambda: call.done() and others[2].done())
        assert call.result().success and others[2].result().success
        assert done == ["planner", "other0", "other1", "planner", "other2"]
        # Only the planner's requests steer what is encoded ahead and published.
        assert list(node._last_request_ids) == mine and list(node._selection[1]) == mine

        # One answer per state for another client: its next request waits for the next state
        # and the planner's answer to it.
        late = ask(other_client, 1, theirs, "other3")
        time.sleep(0.3)
        assert not late.done() and node.held_requests == 4
        next_state(2)
        time.sleep(0.3)
        assert not late.done()  # the planner's answer to step 2 is due
        call = ask(planner_client, 2, mine, "planner")
        wait(lambda: call.done() and late.done())
        assert call.result().success and late.result().success
        assert done[5:] == ["planner", "other3"]
    finally:
        spin.stop()
        served.stop()
        planner.destroy_node()
        other.destroy_node()
        node.destroy_node()
