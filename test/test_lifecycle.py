"""planner_node, predictor_node and autoware_adapter as managed (lifecycle) nodes: every
transition, a failed configure (bad weights; for the adapter a bad planner params file) that
leaves the node unconfigured with the reason, the transitions over the nodes' lifecycle
services, and the lifecycle_manager executable."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from iann_mppi_msgs.msg import ControlCommand  # noqa: E402
from iann_mppi_msgs.srv import PredictBatch  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from ros_helpers import SMALL_PLANNER, Peer, parameters, spin_until  # noqa: E402

from iann_mppi_ros.core.config import ConfigError  # noqa: E402
from iann_mppi_ros.core.health import WARN  # noqa: E402
from iann_mppi_ros.nodes.planner_node import PlannerNode  # noqa: E402
from iann_mppi_ros.nodes.predictor_node import PredictorNode  # noqa: E402
from iann_mppi_ros.predictors import weights  # noqa: E402
from iann_mppi_ros.ros.lifecycle import (  # noqa: E402
    SUCCESS,
    LifecycleClient,
    LifecycleError,
    bring_up,
)
from iann_mppi_ros.ros.predict_batch import encode_request  # noqa: E402
from sim_node.config import SimConfig  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

BIN = Path(sys.executable).parent
STALE = ControlCommand.STATUS_FALLBACK_STALE_STATE
OK = ControlCommand.STATUS_OK
ACCEL_MIN = -0.5  # planner.accel_min's default
SMALL_PREDICTOR = {"model": "cv", "warmup_candidates": 16, "warmup_requests": 1,
                   "torch_threads": 0}


@pytest.fixture
def graph(ros_context):
    """``(executor, peer, add)``: ``add(node)`` puts a node in the executor; all torn down."""
    executor = SingleThreadedExecutor(context=ros_context)
    peer = Peer(ros_context)
    executor.add_node(peer)
    nodes: list = []

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        return node

    yield executor, peer, add
    executor.shutdown()
    for node in nodes:
        node.close()
        node.destroy_node()
    peer.destroy_node()


@pytest.fixture
def bad_weights(tmp_path, monkeypatch) -> Path:
    """The shipped weights with student.pt corrupted: its sha256 no longer matches the
    manifest. Installed as the shipped directory for the test."""
    directory = tmp_path / "weights"
    shutil.copytree(weights.SHIPPED_WEIGHTS, directory)
    (directory / "student.pt").write_bytes(b"not a torch file")
    monkeypatch.setattr(weights, "SHIPPED_WEIGHTS", directory)
    return directory


def managed_planner(ros_context, namespace: str = "", **overrides) -> PlannerNode:
    return PlannerNode(context=ros_context, use_global_arguments=False, namespace=namespace,
                       parameter_overrides=parameters(
                           {**SMALL_PLANNER, "node.autostart": False, **overrides}))


def managed_predictor(ros_context, namespace: str = "", **overrides) -> PredictorNode:
    return PredictorNode(context=ros_context, use_global_arguments=False, namespace=namespace,
                         parameter_overrides=parameters(
                             {**SMALL_PREDICTOR, "autostart": False, **overrides}))


def lockstep(world, peer, executor, obs, steps: int):
    """Publish ``steps`` states from ``obs`` on, each answered before the next (lockstep)."""
    for _ in range(steps):
        peer.publish_state(obs)
        assert spin_until(executor, lambda s=obs.step: peer.commands_for(s), 10.0), obs.step
        command = peer.commands_for(obs.step)[-1]
        obs, _ = world.step((command.steering_angle, command.acceleration))
    return obs


def test_planner_every_transition(ros_context, graph) -> None:
    executor, peer, add = graph
    planner = add(managed_planner(ros_context))
    # Unconfigured: nothing built, nothing published or subscribed.
    assert planner.lifecycle_state == "unconfigured"
    assert not hasattr(planner, "planner")
    spin_until(executor, lambda: False, 0.2)
    assert peer.count_publishers("control_command") == 0
    assert peer.state_pub.get_subscription_count() == 0

    # configure: the planner is built and the publishers exist, but nothing is commanded.
    assert planner.trigger_configure() == SUCCESS
    assert planner.lifecycle_state == "inactive"
    assert planner.planner.config.sampling.num_samples == 64
    assert spin_until(executor, lambda: peer.count_publishers("control_command") == 1, 5.0)
    assert peer.state_pub.get_subscription_count() == 0

    # activate: states are answered.
    assert planner.trigger_activate() == SUCCESS
    assert planner.lifecycle_state == "active"
    peer.wait_for_subscribers(executor)
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    peer.publish_road(world.road, obs.reference_speed)
    obs = lockstep(world, peer, executor, obs, 3)
    assert [(c.step, c.status) for c in peer.commands] == [(0, OK), (1, OK), (2, OK)]

    # deactivate: one last command, the braking fallback for the latest step; then silence.
    assert planner.trigger_deactivate() == SUCCESS
    assert planner.lifecycle_state == "inactive"
    assert spin_until(executor, lambda: len(peer.commands) == 4, 5.0)
    final = peer.commands[-1]
    assert (final.step, final.status) == (2, STALE)
    assert final.steering_angle == 0.0 and final.acceleration == ACCEL_MIN
    assert "deactivated" in final.status_text
    assert planner.fallbacks[STALE] == 1
    assert spin_until(executor, lambda: peer.state_pub.get_subscription_count() == 0, 5.0)
    peer.publish_state(obs)
    spin_until(executor, lambda: False, 0.3)
    assert len(peer.commands) == 4  # nothing answers while inactive

    # activate again: planning resumes with the next state.
    assert planner.trigger_activate() == SUCCESS
    peer.wait_for_subscribers(executor)
    obs = lockstep(world, peer, executor, obs, 1)
    assert (peer.commands[-1].step, peer.commands[-1].status) == (3, OK)

    # deactivate, cleanup: everything configure made is released.
    assert planner.trigger_deactivate() == SUCCESS
    assert planner.trigger_cleanup() == SUCCESS
    assert planner.lifecycle_state == "unconfigured"
    assert planner.planner is None and planner.command_pub is None
    assert spin_until(executor, lambda: peer.count_publishers("control_command") == 0, 5.0)

    # configure again (the same read-only parameters), then shutdown from inactive.
    assert planner.trigger_configure() == SUCCESS
    assert planner.planner is not None and planner.lifecycle_state == "inactive"
    assert planner.trigger_shutdown() == SUCCESS
    assert planner.lifecycle_state == "finalized" and planner.planner is None


def test_planner_shutdown_from_active_commands_the_fallback_once(ros_context, graph) -> None:
    executor, peer, add = graph
    planner = add(managed_planner(ros_context, **{"node.mode": "realtime"}))
    assert planner.trigger_configure() == SUCCESS and planner.trigger_activate() == SUCCESS
    peer.wait_for_subscribers(executor)
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    peer.publish_road(world.road, obs.reference_speed)
    peer.publish_state(obs)
    assert spin_until(executor, lambda: peer.commands_for(0), 5.0)
    assert planner.trigger_shutdown() == SUCCESS
    assert planner.lifecycle_state == "finalized"
    assert spin_until(executor, lambda: peer.commands[-1].status == STALE, 5.0)
    assert peer.commands[-1].step == 0 and "deactivated" in peer.commands[-1].status_text
    count = len(peer.commands)
    spin_until(executor, lambda: False, 1.2)  # past state_timeout_s: no stale stream follows
    assert len(peer.commands) == count


def test_close_ends_the_lifecycle_without_a_last_command(ros_context, graph) -> None:
    """The process ends (close): released, finalized, nothing more sent."""
    executor, peer, add = graph
    planner = add(managed_planner(ros_context, **{"node.autostart": True}))
    assert planner.lifecycle_state == "active"
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    peer.wait_for_subscribers(executor)
    peer.publish_road(world.road, obs.reference_speed)
    lockstep(world, peer, executor, obs, 1)
    planner.close()
    assert planner.lifecycle_state == "finalized" and planner.planner is None
    spin_until(executor, lambda: False, 0.3)
    assert [c.status for c in peer.commands] == [OK]


def test_failed_configure_bad_weights_leaves_the_planner_unconfigured_with_the_reason(
        ros_context, graph, bad_weights, monkeypatch, caplog) -> None:
    executor, peer, add = graph
    planner = add(managed_planner(ros_context, **{"predictor.model": "student"}))
    assert planner.trigger_configure() != SUCCESS
    assert planner.lifecycle_state == "unconfigured"
    assert planner.configure_error is not None
    assert planner.configure_error.key == "predictor.model"
    assert "sha256" in planner.transition_error and "student.pt" in planner.transition_error
    with pytest.raises(Exception, match="not registered"):  # no activate from unconfigured
        planner.trigger_activate()
    assert planner.lifecycle_state == "unconfigured"
    assert peer.count_publishers("control_command") == 0
    # The weights fixed, the same node configures.
    monkeypatch.setattr(weights, "SHIPPED_WEIGHTS", weights.Path(weights.__file__).parent
                        / "weights")
    assert planner.trigger_configure() == SUCCESS
    assert planner.predictor.name.startswith("student")
    assert planner.trigger_activate() == SUCCESS


def test_failed_configure_with_autostart_raises_its_config_error(ros_context,
                                                                  bad_weights) -> None:
    with pytest.raises(ConfigError) as err:
        PlannerNode(context=ros_context, use_global_arguments=False,
                    parameter_overrides=parameters({**SMALL_PLANNER,
                                                    "predictor.model": "student"}))
    assert err.value.key == "predictor.model" and "sha256" in str(err.value)
    with pytest.raises(ConfigError) as err:
        PlannerNode(context=ros_context, use_global_arguments=False,
                    parameter_overrides=parameters({**SMALL_PLANNER, "node.autostart": "yes"}))
    assert err.value.key == "node.autostart"


def test_predictor_every_transition(ros_context, graph) -> None:
    executor, peer, add = graph
    predictor = add(managed_predictor(ros_context))
    assert predictor.lifecycle_state == "unconfigured"
    client = peer.create_client(PredictBatch, "predict_batch")
    assert predictor.trigger_configure() == SUCCESS
    assert predictor.warm_up_times_ms and predictor.model is not None  # warmed up at configure
    spin_until(executor, lambda: False, 0.3)
    assert not client.service_is_ready()  # inactive: no service
    # /diagnostics from configure on: inactive, every check a WARN saying so
    inactive = predictor.diagnostics.current_checks()
    assert {c.name for c in inactive} == {"service", "queue", "inputs"}
    assert all(c.level == WARN and c.value("lifecycle_state") == "inactive" for c in inactive)
    assert peer.count_publishers("/diagnostics") == 1
    assert predictor.trigger_activate() == SUCCESS
    assert all("lifecycle_state" not in dict(c.values)
               for c in predictor.diagnostics.current_checks())
    assert spin_until(executor, client.service_is_ready, 5.0)
    request = encode_request(0, np.arange(2), np.zeros((4, 8, 4), dtype=np.float32))
    request.warm_up = True
    future = client.call_async(request)
    assert spin_until(executor, future.done, 5.0)
    response = future.result()
    assert response.success and list(response.predictions_shape) == [1, 2, 8, 4]
    assert predictor.trigger_deactivate() == SUCCESS
    assert spin_until(executor, lambda: not client.service_is_ready(), 5.0)
    assert peer.state_pub.get_subscription_count() == 0
    service = {c.name: c for c in predictor.diagnostics.current_checks()}["service"]
    assert service.level == WARN and service.value("requests") == "1"  # its last values kept
    assert predictor.trigger_cleanup() == SUCCESS
    assert predictor.lifecycle_state == "unconfigured" and predictor.model is None
    assert predictor.diagnostics is None
    assert spin_until(executor, lambda: peer.count_publishers("/diagnostics") == 0, 5.0)
    assert predictor.trigger_configure() == SUCCESS
    assert predictor.trigger_shutdown() == SUCCESS
    assert predictor.lifecycle_state == "finalized"


def test_failed_configure_bad_weights_leaves_the_predictor_unconfigured(
        ros_context, graph, bad_weights) -> None:
    _, _, add = graph
    predictor = add(managed_predictor(ros_context, model="student"))
    assert predictor.trigger_configure() != SUCCESS
    assert predictor.lifecycle_state == "unconfigured"
    assert predictor.configure_error is not None and predictor.configure_error.key == "model"
    assert "sha256" in predictor.transition_error


def test_bring_up_over_the_lifecycle_services(ros_context, graph, bad_weights) -> None:
    """What the tools and lifecycle_manager do: configure each, then activate each, through
    change_state; a refused configure is a LifecycleError naming the node and its state."""
    executor, peer, add = graph
    predictor = add(managed_predictor(ros_context))
    planner = add(managed_planner(ros_context, **{"predictor.mode": "service"}))

    def spin_once(timeout_s: float) -> None:
        executor.spin_once(timeout_sec=timeout_s)

    bring_up(peer, ["/predictor_node", "/planner_node"], spin_once, discovery_timeout_s=10.0,
             transition_timeout_s=30.0)
    assert predictor.lifecycle_state == planner.lifecycle_state == "active"
    client = LifecycleClient(peer, "/planner_node", spin_once)
    assert client.state() == "active"
    client.change("deactivate", 10.0)
    assert client.state() == "inactive"
    with pytest.raises(LifecycleError, match="configure failed; the node is inactive"):
        client.change("configure", 10.0)  # not a transition of inactive
    client.change("cleanup", 10.0)
    assert planner.lifecycle_state == "unconfigured"
    client.close()

    broken = add(managed_predictor(ros_context, "/broken", model="student"))
    broken_name = broken.get_fully_qualified_name()
    with pytest.raises(LifecycleError, match="configure failed; the node is unconfigured"):
        bring_up(peer, [broken_name], spin_once, discovery_timeout_s=10.0,
                 transition_timeout_s=30.0)
    with pytest.raises(LifecycleError, match="no lifecycle services"):
        bring_up(peer, ["/nobody_here"], spin_once, discovery_timeout_s=0.5)


def _manager(tmp_path: Path, domain: int, names: list[str]) -> subprocess.Popen:
    params = tmp_path / "manager.yaml"
    params.write_text(json.dumps({"lifecycle_manager": {"ros__parameters": {
        "node_names": names, "discovery_timeout_s": 10.0, "transition_timeout_s": 60.0}}}))
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain)}
    return subprocess.Popen([str(BIN / "lifecycle_manager"), "--ros-args", "--params-file",
                             str(params)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_lifecycle_manager_brings_the_nodes_up_and_exits_0_or_1(ros_context, ros_domain, graph,
                                                                 tmp_path) -> None:
    executor, _, add = graph
    # Their own namespace: no name of another test's nodes (a graph's discovery lags).
    predictor = add(managed_predictor(ros_context, "/managed"))
    planner = add(managed_planner(ros_context, "/managed", **{"predictor.mode": "service"}))
    process = _manager(tmp_path, ros_domain, ["/managed/predictor_node",
                                              "/managed/planner_node"])
    assert spin_until(executor, lambda: process.poll() is not None, 90.0)
    output = process.stdout.read()
    assert process.returncode == 0, output
    assert predictor.lifecycle_state == planner.lifecycle_state == "active"
    assert "/managed/predictor_node: configured" in output
    assert "/managed/planner_node: activated" in output

    missing = _manager(tmp_path, ros_domain, ["not_started"])
    assert spin_until(executor, lambda: missing.poll() is not None, 60.0)
    output = missing.stdout.read()
    assert missing.returncode == 1 and "/not_started: no lifecycle services" in output


def test_lifecycle_manager_resolves_relative_names_in_its_namespace(ros_context) -> None:
    from iann_mppi_ros.nodes.lifecycle_manager import lifecycle_manager_config, resolve

    node = rclpy.create_node("lifecycle_manager", namespace="/car2", context=ros_context)
    root = rclpy.create_node("lifecycle_manager", context=ros_context)
    try:
        assert resolve(node, "planner_node") == "/car2/planner_node"
        assert resolve(node, "/car1/planner_node") == "/car1/planner_node"
        assert resolve(root, "planner_node") == "/planner_node"
    finally:
        node.destroy_node()
        root.destroy_node()
    assert lifecycle_manager_config({}).node_names == ("predictor_node", "planner_node")
    with pytest.raises(ConfigError, match="node_names"):
        lifecycle_manager_config({"node_names": []})


def managed_adapter(ros_context, planner_params: Path, **overrides):
    from iann_mppi_ros.nodes.autoware_adapter import AutowareAdapter

    return AutowareAdapter(context=ros_context, use_global_arguments=False,
                           parameter_overrides=parameters({
                               "autostart": False, "planner_params": str(planner_params),
                               **overrides}))


def test_autoware_adapter_every_transition_and_a_failed_configure(ros_context, graph,
                                                                  tmp_path) -> None:
    """autoware_adapter, managed: unconfigured until configure (no endpoints), its outputs and
    /diagnostics (WARN, inactive) after it, its inputs only while active; a configure that
    fails (the planner's params file lacks planner.dt) leaves it unconfigured naming
    planner_params, and succeeds once the file is right."""
    pytest.importorskip("autoware_planning_msgs.msg")
    executor, peer, add = graph
    planner_params = tmp_path / "planner.yaml"
    planner_params.write_text("/**:\n  ros__parameters:\n    planner: {ego_length: 4.5}\n")
    adapter = add(managed_adapter(ros_context, planner_params))
    assert adapter.lifecycle_state == "unconfigured"
    assert adapter.trigger_configure() != SUCCESS
    assert adapter.lifecycle_state == "unconfigured"
    assert adapter.configure_error is not None and adapter.configure_error.key == "planner_params"
    assert "does not set planner.dt" in adapter.transition_error
    shutil.copy(Path(__file__).resolve().parents[1] / "params/planner.yaml", planner_params)
    assert adapter.trigger_configure() == SUCCESS
    spin_until(executor, lambda: False, 0.3)
    assert peer.count_publishers("/control_cmd") == 1 and peer.count_subscribers("/ego_odom") == 0
    inactive = adapter.diagnostics.current_checks()
    assert {c.name for c in inactive} == {"inputs", "outputs"}
    assert all(c.level == WARN and c.value("lifecycle_state") == "inactive" for c in inactive)
    assert adapter.trigger_activate() == SUCCESS
    assert spin_until(executor, lambda: peer.count_subscribers("/ego_odom") == 1
                      and peer.count_subscribers("/tracked_objects") == 1, 5.0)
    assert adapter.trigger_deactivate() == SUCCESS
    assert spin_until(executor, lambda: peer.count_subscribers("/tracked_objects") == 0, 5.0)
    assert adapter.trigger_cleanup() == SUCCESS
    assert adapter.diagnostics is None and adapter.control_pub is None
    assert spin_until(executor, lambda: peer.count_publishers("/control_cmd") == 0, 5.0)
    assert adapter.trigger_configure() == SUCCESS
    assert adapter.trigger_shutdown() == SUCCESS
    assert adapter.lifecycle_state == "finalized"
