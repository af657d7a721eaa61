"""predictor_node over ROS: service == in-process predictions, payload checks, plan predictions."""

from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
msgs = pytest.importorskip("iann_mppi_msgs.msg")

import torch  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from iann_mppi_msgs.srv import PredictBatch  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from ros_helpers import BackgroundSpin, Peer, parameters, spin_until  # noqa: E402

from iann_mppi_ros.core.bicycle_model import bicycle_rollout  # noqa: E402
from iann_mppi_ros.core.fallback_predictor import PredictorUnavailable  # noqa: E402
from iann_mppi_ros.core.planner import IannMppiPlanner  # noqa: E402
from iann_mppi_ros.core.planner_config import PlannerConfig, SamplingConfig  # noqa: E402
from iann_mppi_ros.nodes.predictor_node import PredictorNode, prediction_context  # noqa: E402
from iann_mppi_ros.predictors import available_predictors, make_predictor  # noqa: E402
from iann_mppi_ros.ros import inputs as ros_in  # noqa: E402
from iann_mppi_ros.ros import outputs as ros_out  # noqa: E402
from iann_mppi_ros.ros.predict_batch import encode_request, encode_response  # noqa: E402
from iann_mppi_ros.ros.service_predictor import (  # noqa: E402
    ServicePolicy,
    ServicePredictor,
)
from sim_node.config import SimConfig  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

# The registry's models, the SGAN teacher left out for time (it rolls out step by step).
MODELS = [m for m in ("cv", "idm", "student") if m in available_predictors()]


@pytest.fixture
def served(ros_context):
    """``make(**params) -> (predictor_node, peer, peer executor, world obs)``."""
    made = []

    def make(**overrides):
        node = PredictorNode(context=ros_context, use_global_arguments=False,
                             parameter_overrides=parameters(overrides))
        spin = BackgroundSpin(SingleThreadedExecutor(context=ros_context))
        spin.executor.add_node(node)
        peer = Peer(ros_context)
        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(peer)
        made.append((node, spin, peer, executor))
        peer.wait_for_subscribers(executor)
        world = TrafficWorld(SimConfig())
        obs = world.reset(1, "probabilistic")
        peer.publish_road(world.road, obs.reference_speed)
        for _ in range(3):  # a few steps of real history, every one observed
            peer.publish_state(obs)
            obs, _ = world.step((0.03, 0.2))
        peer.publish_state(obs)
        assert spin_until(executor, lambda: obs.step in node._observations, 5.0)
        return node, peer, executor, obs

    yield make
    for node, spin, peer, executor in made:
        spin.stop()
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


def _candidates(obs, k: int, config: PlannerConfig):
    planner = IannMppiPlanner(config)
    selected = planner.select_vehicles(obs)
    ctx = prediction_context(obs, np.asarray(obs.vehicle_ids)[selected], torch.device("cpu"),
                             config.dt)
    controls = 0.05 * torch.randn(k, config.horizon, 2, generator=torch.Generator().manual_seed(1))
    ego = bicycle_rollout(ctx.ego_history[-1], controls, config.dt, config.bicycle)
    return ctx, ego[:, : config.prediction_horizon]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("broadcast", [True, False])
def test_service_predictions_equal_in_process(served, ros_context, model: str,
                                              broadcast: bool) -> None:
    node, _, _, obs = served(model=model, broadcast_non_interactive=broadcast)
    config = PlannerConfig(device="cpu", sampling=SamplingConfig(num_samples=300,
                                                                 samples_per_spline=50))
    ctx, ego = _candidates(obs, 300, config)
    assert ctx.num_vehicles >= 2
    client = ServicePredictor("predict_batch", context=ros_context,
                              policy=ServicePolicy("wait", 5.0))
    try:
        assert client.wait_for_service(10.0)
        remote = client.predict(ctx, ego)
    finally:
        client.close()
    local = make_predictor(model).predict(ctx, ego)
    assert remote.shape == local.shape == (300, ctx.num_vehicles, 8, 4)
    torch.testing.assert_close(remote, local, rtol=0, atol=1e-5)
    assert node.requests == 1 and node.failed_requests == 0 and node.last_inference_ms > 0


def test_next_steps_encoding_is_ready_before_its_request(served, ros_context) -> None:
    """A new state is encoded for the vehicles of the previous request as soon as it is in
    (issue 12: off the lockstep step's critical path): the next request for them finds the
    encoding, its answer is the in-process one, and a request for other vehicles still gets
    its own."""
    node, peer, executor, obs = served(model="student")
    config = PlannerConfig(device="cpu", sampling=SamplingConfig(num_samples=64,
                                                                 samples_per_spline=8))
    client = ServicePredictor("predict_batch", context=ros_context,
                              policy=ServicePolicy("wait", 5.0))
    net = node.model.net
    encodes = []
    original = net.encode
    net.encode = lambda *a, **k: encodes.append(1) or original(*a, **k)
    try:
        ctx, ego = _candidates(obs, 64, config)
        assert client.wait_for_service(10.0)
        client.predict(ctx, ego)  # the node learns which vehicles the planner asks about
        assert node.encoded_ahead == 0 and len(encodes) == 1
        world = TrafficWorld(SimConfig())
        world.reset(1, "probabilistic")
        for _ in range(4):  # the served fixture's episode, one step further
            following, _ = world.step((0.03, 0.2))
        assert following.step == obs.step + 1
        peer.publish_state(following)
        assert spin_until(executor, lambda: following.step in node._observations, 5.0)
        assert spin_until(executor, lambda: node.encoded_ahead == 1, 5.0)
        assert len(encodes) == 2  # the new state, encoded before any request for it
        ctx, ego = _candidates(following, 64, config)
        remote = client.predict(ctx, ego)
        assert len(encodes) == 2  # the request used it
        local = make_predictor("student").predict(ctx, ego)
        torch.testing.assert_close(remote, local, rtol=0, atol=1e-5)
        others = ctx.vehicle_ids[:1]
        ctx_other = type(ctx)(**{**ctx.__dict__, "vehicle_ids": others,
                                 "vehicle_history": ctx.vehicle_history[:1],
                                 "vehicle_size": ctx.vehicle_size[:1]})
        remote = client.predict(ctx_other, ego)
        assert len(encodes) == 3  # other vehicles: encoded for this request
        torch.testing.assert_close(remote, make_predictor("student").predict(ctx_other, ego),
                                   rtol=0, atol=1e-5)
    finally:
        net.encode = original
        client.close()


def test_an_answer_given_up_on_is_not_taken_for_the_next_call(ros_context) -> None:
    """Realtime deadline: the first call's answer comes after the client gave up; when it
    arrives it must be dropped, and the next calls get their own answers (told apart by the
    values: each answer is filled with its call's number)."""
    import threading

    server = rclpy.create_node("slow_predict_server", context=ros_context)
    calls = []
    release = threading.Event()

    def answer(request, response):
        calls.append(request.step)
        if len(calls) == 1:
            release.wait(10.0)  # answers only after the client has given up
        k, h = int(request.ego_futures_shape[0]), int(request.ego_futures_shape[1])
        predictions = np.full((k, len(request.vehicle_ids), h, 4), float(len(calls)),
                              dtype=np.float32)
        return encode_response(response, predictions, np.asarray(request.vehicle_ids), 1.0)

    server.create_service(PredictBatch, "predict_batch_slow", answer)
    spin = BackgroundSpin(SingleThreadedExecutor(context=ros_context))
    spin.executor.add_node(server)
    client = ServicePredictor("predict_batch_slow", context=ros_context,
                              policy=ServicePolicy("deadline", 0.1, retry_period_s=0.0))
    obs = TrafficWorld(SimConfig()).reset(0, "probabilistic")
    ctx = prediction_context(obs, np.asarray(obs.vehicle_ids[:2]), torch.device("cpu"), 0.3)
    try:
        assert client.wait_for_service(10.0)
        with pytest.raises(PredictorUnavailable, match="did not answer within 100 ms"):
            client.predict(ctx, torch.zeros(3, 8, 4))
        release.set()
        time.sleep(1.0)  # the late answer is on its way or here
        # A generous deadline from here on (a loaded machine must not fail the test): what is
        # tested is which answer each call takes.
        client.policy = ServicePolicy("deadline", 10.0, retry_period_s=0.0)
        second = client.predict(ctx, torch.zeros(3, 8, 4))
        third = client.predict(ctx, torch.zeros(3, 8, 4))
        assert len(calls) == 3
        assert float(second.min()) == float(second.max()) == 2.0
        assert float(third.min()) == float(third.max()) == 3.0
        assert client.failures == 1 and client.calls == 3
    finally:
        release.set()
        client.close()
        spin.stop()
        server.destroy_node()


def _call(ros_context, request, timeout_s: float = 5.0) -> PredictBatch.Response:
    client_node = rclpy.create_node("payload_client", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(client_node)
    try:
        client = client_node.create_client(PredictBatch, "predict_batch")
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(request)
        executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        assert future.done(), "no answer"
        return future.result()
    finally:
        executor.shutdown()
        client_node.destroy_node()


def test_bad_payloads_get_success_false_and_the_node_keeps_serving(served, ros_context) -> None:
    node, _, _, obs = served(max_candidates=100, warmup_candidates=100, history_wait_s=0.05)
    ids = list(obs.vehicle_ids[:2])
    good = np.zeros((4, 8, 4))
    cases = {
        "K=": encode_request(obs.step, ids, np.zeros((101, 8, 4))),  # oversized
        "NaN": encode_request(obs.step, ids, np.full((4, 8, 4), np.nan)),
        "ego_futures_shape": encode_request(obs.step, ids, np.zeros((4, 8, 3))),
        "not in the observation": encode_request(obs.step, [999], good),
        "no observation for step": encode_request(obs.step + 50, ids, good),
        "duplicates": encode_request(obs.step, [ids[0], ids[0]], good),
    }
    lying = encode_request(obs.step, ids, good)
    lying.ego_futures_shape = [5, 8, 4]  # claims more than it carries
    cases["values, shape"] = lying
    for expected, request in cases.items():
        response = _call(ros_context, request)
        assert not response.success and expected in response.message, response.message
        assert len(response.predictions) == 0
    response = _call(ros_context, encode_request(obs.step, ids, good))
    assert response.success and list(response.predictions_shape)[1:] == [2, 8, 4]
    assert node.failed_requests == len(cases)


def test_executed_plan_gets_predicted_and_published(served) -> None:
    node, peer, executor, obs = served(model="cv")  # the check below is the CV extrapolation
    config = PlannerConfig(device="cpu", sampling=SamplingConfig(num_samples=64,
                                                                 samples_per_spline=8))
    result = IannMppiPlanner(config).plan(obs)
    stamp = ros_in.seconds_to_stamp(0.3 * obs.step)  # the state's stamp, as planner_node sends
    path_pub = peer.create_publisher(type(ros_out.planned_path(result, obs.ego_state, Time(), 0.3,
                                                               "map")), "planned_path", 10)
    assert spin_until(executor, lambda: path_pub.get_subscription_count() > 0, 5.0)
    path_pub.publish(ros_out.planned_path(result, obs.ego_state, stamp, 0.3, "map"))
    assert spin_until(executor, lambda: peer.predictions, 5.0)
    predicted = peer.predictions[0]
    assert predicted.step == obs.step and predicted.horizon == 8
    assert list(predicted.vehicle_ids) == list(obs.vehicle_ids)  # nobody asked: all of them
    states = np.asarray(predicted.states, dtype=np.float32).reshape(len(obs.vehicle_ids), 8, 4)
    assert np.isfinite(states).all()
    # Constant velocity: each vehicle's first predicted x is x + v * dt.
    now = obs.vehicle_states
    np.testing.assert_allclose(states[:, 0, 0], now[:, 0] + now[:, 3] * 0.3, atol=1e-4)


def test_service_predictor_without_ids_refuses(ros_context) -> None:
    client = ServicePredictor("predict_batch_nobody", context=ros_context)
    try:
        ctx = prediction_context(
            TrafficWorld(SimConfig()).reset(0, "probabilistic"), np.array([1, 2]),
            torch.device("cpu"), 0.3)
        ctx = type(ctx)(**{**ctx.__dict__, "vehicle_ids": ()})
        with pytest.raises(PredictorUnavailable, match="no vehicle ids"):
            client.predict(ctx, torch.zeros(3, 8, 4))
    finally:
        client.close()


def test_request_takes_a_state_the_executor_has_not_dispatched_yet(ros_context) -> None:
    node = PredictorNode(context=ros_context, use_global_arguments=False)  # never spun
    peer = Peer(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(peer)
    try:
        peer.wait_for_subscribers(executor)
        world = TrafficWorld(SimConfig())
        obs = world.reset(2, "probabilistic")
        peer.publish_road(world.road, obs.reference_speed)
        peer.publish_state(obs)
        time.sleep(0.2)  # delivered to the node's subscription queue, not dispatched
        assert node.history.last_step is None
        ids = list(obs.vehicle_ids[:3])
        response = node._on_request(encode_request(obs.step, ids, np.zeros((2, 8, 4))),
                                    PredictBatch.Response())
        assert response.success, response.message
        assert node.history.last_step == obs.step and list(response.vehicle_ids) == ids
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


@pytest.mark.parametrize("model", [m for m in ("cv", "student") if m in MODELS])
def test_warm_before_serving_and_warm_up_probes_need_no_traffic(ros_context, model: str) -> None:
    """Before its service exists the node has run full-size requests (K, N, H as configured);
    a warm-up probe through the service is answered from its own scene, with no traffic_state
    ever published, at the probe's size."""
    node = PredictorNode(context=ros_context, use_global_arguments=False,
                         parameter_overrides=parameters({"model": model,
                                                         "warmup_candidates": 600,
                                                         "warmup_vehicles": 4}))
    spin = BackgroundSpin(SingleThreadedExecutor(context=ros_context))
    spin.executor.add_node(node)
    client = ServicePredictor("predict_batch", context=ros_context,
                              policy=ServicePolicy("wait", 10.0))
    try:
        assert len(node.warm_up_times_ms) == 2 and node.requests == 0
        assert node.last_inference_ms > 0  # the warm-up went through the request path
        probe = client.probe(700, 3, 8)
        assert probe.round_trip_ms >= probe.inference_ms > 0
        assert node.requests == 1 and node.failed_requests == 0
        assert node.history.last_step is None  # no traffic was needed
        request = encode_request(0, [5, 9], np.zeros((20, 8, 4)))
        request.warm_up = True
        response = client.call(request)
        shape = list(response.predictions_shape)
        assert response.success and shape[1:] == [2, 8, 4] and shape[0] in (1, 20)
        assert list(response.vehicle_ids) == [5, 9]
        assert shape[0] == (20 if node.model.capabilities.interactive else 1)
    finally:
        client.close()
        spin.stop()
        node.destroy_node()


def test_predictor_probe_exits_0_once_warm_and_1_without_a_predictor(ros_context,
                                                                     tmp_path) -> None:
    """What launch/merge.launch.py waits for before sim_node: a full-size answer (the planner
    params' K, N, H_pred) within the realtime deadline."""
    import yaml

    from iann_mppi_ros.nodes.predictor_probe import PredictorProbe

    planner_params = tmp_path / "planner.yaml"
    planner_params.write_text(yaml.safe_dump({"planner_node": {"ros__parameters": {
        "planner": {"sampling": {"num_samples": 400, "samples_per_spline": 50},
                    "num_vehicles": 3},
        "predictor": {"service_timeout_s": 5.0}}}}))
    alone = PredictorProbe(context=ros_context, use_global_arguments=False,
                           parameter_overrides=parameters({"planner_params": str(planner_params),
                                                           "service_name": "probe_nobody",
                                                           "timeout_s": 0.5}))
    assert alone.finished and alone.exit_code == 1
    alone.destroy_node()

    node = PredictorNode(context=ros_context, use_global_arguments=False,
                         parameter_overrides=parameters({"model": "cv",
                                                         "service_name": "probe_me"}))
    spin = BackgroundSpin(SingleThreadedExecutor(context=ros_context))
    spin.executor.add_node(node)
    try:
        probe = PredictorProbe(context=ros_context, use_global_arguments=False,
                               parameter_overrides=parameters({
                                   "planner_params": str(planner_params),
                                   "service_name": "probe_me", "timeout_s": 20.0}))
        assert probe.finished and probe.exit_code == 0
        assert probe.planner_config.planner.sampling.num_samples == 400
        probe.destroy_node()
        assert node.requests >= 1 and node.failed_requests == 0
    finally:
        spin.stop()
        node.destroy_node()


def test_predictor_node_exits_soon_after_sigint(tmp_path) -> None:
    """The console script stops within a second of SIGINT (launch's default grace period
    before SIGTERM is 5 s). A liveness bound with wide margin, not a benchmark: it stops in
    about 0.1 s here, while the interpreter's teardown of torch's modules, which it now skips,
    took 1.4-1.8 s on its own on this machine and longer under a launch's shutdown."""
    import signal
    import subprocess

    from iann_mppi_ros.tools.stack.processes import (
        Stack,
        executable,
        fastdds_profile,
        shipped_params,
    )

    if executable("predictor_node") is None:
        pytest.skip("the console scripts are not installed (run `make setup`)")
    stack = Stack(log_dir=tmp_path, fastdds_profile=fastdds_profile())
    node = stack.start("predictor_node", "predictor_node", {"model": "cv"},
                       params_file=shipped_params("predictor_node"))
    try:
        deadline = time.monotonic() + 120.0
        while "service=" not in node.log_path.read_text() and node.returncode is None:
            assert time.monotonic() < deadline, node.log_tail()
            time.sleep(0.05)
        assert node.returncode is None, node.log_tail()
        start = time.monotonic()
        node.process.send_signal(signal.SIGINT)
        try:
            code = node.process.wait(timeout=30.0)
        except subprocess.TimeoutExpired:
            code = None
        elapsed = time.monotonic() - start
    finally:
        stack.stop_all(grace_s=5.0)
    assert code == 0, node.log_tail()
    assert elapsed < 1.0, f"{elapsed:.2f} s from SIGINT to exit"


def test_predictor_node_takes_the_planners_shared_values_from_planner_params(ros_context,
                                                                            tmp_path) -> None:
    """What the launch file does: the node's history, horizon, frame and warm-up size come
    from planner_node's params file; one of them set here too stops configure naming it."""
    import yaml

    from iann_mppi_ros.core.config import ConfigError

    planner_params = tmp_path / "planner.yaml"
    planner_params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        "planner": {"sampling": {"num_samples": 300, "samples_per_spline": 50},
                    "num_vehicles": 3, "prediction_horizon": 6},
        "node": {"history_steps": 5, "frame_id": "world"}}}}))
    node = PredictorNode(context=ros_context, use_global_arguments=False,
                         parameter_overrides=parameters({
                             "model": "cv", "warmup_requests": 1, "service_name": "shared",
                             "planner_params": str(planner_params)}))
    try:
        config = node.config
        assert (config.warmup_candidates, config.warmup_vehicles, config.prediction_horizon,
                config.history_steps, config.frame_id) == (300, 3, 6, 5, "world")
        assert node.get_parameter("warmup_candidates").value == 300  # declared as built
    finally:
        node.destroy_node()
    with pytest.raises(ConfigError) as caught:
        PredictorNode(context=ros_context, use_global_arguments=False,
                      parameter_overrides=parameters({
                          "model": "cv", "service_name": "shared2", "history_steps": 8,
                          "planner_params": str(planner_params)}))
    assert caught.value.key == "history_steps"
