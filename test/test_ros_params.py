"""iann_mppi_ros.ros.params: the one way nodes gather and validate their overrides."""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from iann_mppi_ros.core.config import ConfigError  # noqa: E402
from iann_mppi_ros.nodes.planner_node import PlannerNodeConfig, planner_node_config  # noqa: E402
from iann_mppi_ros.ros.params import collect_parameters, read_node_config  # noqa: E402


def _node(ros_context, values: dict) -> Node:
    return Node("params_test", context=ros_context, use_global_arguments=False,
                automatically_declare_parameters_from_overrides=True,
                parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


def test_overrides_are_nested_and_ros_builtins_left_out(ros_context) -> None:
    node = _node(ros_context, {"node.mode": "realtime", "planner.sampling.num_samples": 99,
                               "lanes": [0.0, 4.0], "use_sim_time": True})
    try:
        assert collect_parameters(node) == {"node": {"mode": "realtime"},
                                            "planner": {"sampling": {"num_samples": 99}},
                                            "lanes": [0.0, 4.0]}
    finally:
        node.destroy_node()


def test_read_node_config_builds_the_typed_config_or_names_the_key(ros_context) -> None:
    node = _node(ros_context, {"node.mode": "realtime"})
    try:
        config = read_node_config(node, planner_node_config)
        assert config == PlannerNodeConfig(node=config.node) and config.node.mode == "realtime"
    finally:
        node.destroy_node()
    node = _node(ros_context, {"node.state_timeout_s": -1.0})
    try:
        with pytest.raises(ConfigError) as err:
            read_node_config(node, PlannerNodeConfig)
        assert err.value.key == "node.state_timeout_s"
    finally:
        node.destroy_node()


def test_nodes_answer_help_without_starting(capsys) -> None:
    from iann_mppi_ros.nodes import planner_node, predictor_node
    from sim_node import node as sim

    for main, name in ((planner_node.main, "planner_node"), (predictor_node.main,
                                                            "predictor_node"),
                       (sim.main, "sim_node")):
        assert main(["--help"]) == 0
        out = capsys.readouterr().out
        assert out.startswith(f"usage: {name} [--ros-args --params-file FILE")


def test_planner_node_on_a_missing_gpu_exits_2_naming_the_device(ros_domain) -> None:
    import subprocess
    import sys
    from pathlib import Path

    import torch

    if torch.cuda.is_available():
        pytest.skip("a GPU is present: device cuda is valid here")
    script = Path(sys.executable).parent / "planner_node"
    done = subprocess.run([str(script), "--ros-args", "-p", "planner.device:=cuda", "-p",
                           "predictor.model:=cv"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "planner.device" in done.stderr + done.stdout


def _shipped_file_under(ros_context, make_node, params: str):
    args = ["--ros-args", "--params-file", params, "-r", "__ns:=/car1", "-r", "__node:=renamed"]
    return make_node(context=ros_context, cli_args=args, use_global_arguments=False)


def test_shipped_params_files_apply_under_a_namespace_and_another_node_name(
        ros_context, tmp_path) -> None:
    """What the node gets from its shipped file as /car1/renamed is what the headless tools
    read from it; and a changed value in such a file reaches the node (not its default)."""
    import yaml

    from iann_mppi_ros.core.config import build_config, read_ros_params
    from iann_mppi_ros.nodes.planner_node import PlannerNode
    from sim_node.config import load_sim_node_config
    from sim_node.node import SimNode

    cases = [(SimNode, "params/sim.yaml", load_sim_node_config),
             (PlannerNode, "params/planner.yaml",
              lambda path: planner_node_config(read_ros_params(path, "planner_node")))]
    for make_node, params, headless in cases:
        node = _shipped_file_under(ros_context, make_node, params)
        try:
            assert node.get_fully_qualified_name() == "/car1/renamed"
            assert node.config == headless(params)
        finally:
            node.destroy_node()
    changed = yaml.safe_load(open("params/sim.yaml"))
    changed["/**"]["ros__parameters"]["seed"] = 17
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump(changed))
    node = _shipped_file_under(ros_context, SimNode, str(path))
    try:
        assert node.config.seed == 17
        assert node.config == build_config(type(node.config), read_ros_params(path, "x", "/y"))
    finally:
        node.destroy_node()


def _planner(ros_context):
    from iann_mppi_ros.nodes.planner_node import PlannerNode

    return PlannerNode(context=ros_context, use_global_arguments=False, cli_args=[
        "--ros-args", "--params-file", "params/planner.yaml", "-p", "predictor.model:=cv",
        "-p", "planner.sampling.num_samples:=64", "-p", "planner.sampling.samples_per_spline:=8"])


def test_every_config_field_is_declared_with_its_descriptor(ros_context) -> None:
    from rcl_interfaces.msg import ParameterType

    from iann_mppi_ros.core.config import config_to_dict, flatten

    node = _planner(ros_context)
    try:
        fields = {k for k, v in flatten(config_to_dict(node.config)).items()
                  if v is not None and v != []}
        declared = set(node._parameters) - {"use_sim_time", "start_type_description_service"}
        assert declared == fields and len(fields) > 60
        temperature = node.describe_parameter("planner.temperature")
        assert temperature.read_only and temperature.description.startswith("lambda; ")
        assert temperature.floating_point_range[0].from_value == 0.0
        assert temperature.additional_constraints == "must be > 0"  # open bound: said in words
        horizon = node.describe_parameter("planner.horizon")
        assert (horizon.integer_range[0].from_value, horizon.integer_range[0].to_value) == (2, 1000)
        assert node.get_parameter("planner.horizon").value == 17  # from the file, not set by -p
        samples = node.describe_parameter("planner.sampling.num_samples")
        assert samples.type == ParameterType.PARAMETER_INTEGER and samples.read_only
        assert node.get_parameter("planner.sampling.num_samples").value == 64
        mode = node.describe_parameter("node.mode")
        assert "one of ['lockstep', 'realtime']" in mode.description
        # The cost weights, and only they, are settable at run time (planner_node).
        writable = {name for name in declared if not node.describe_parameter(name).read_only}
        assert writable == {n for n in fields if n.startswith("planner.cost.weights.")}
        weight = node.describe_parameter("planner.cost.weights.lane_keeping")
        assert "settable at run time" in weight.description
        assert "read-only at run time" in temperature.description
    finally:
        node.destroy_node()


def test_run_time_sets_that_cannot_take_effect_are_refused(ros_context) -> None:
    """Through the parameter services, as ``ros2 param set`` does: refused (valid value or
    not), and neither the parameter nor the planner's config changes."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter_client import AsyncParameterClient

    node = _planner(ros_context)
    caller = Node("param_caller", context=ros_context, use_global_arguments=False)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(caller)
    try:
        client = AsyncParameterClient(caller, node.get_fully_qualified_name())
        assert client.wait_for_services(10.0)
        for value in (-5.0, 2.0):
            future = client.set_parameters([Parameter("planner.temperature", value=value)])
            executor.spin_until_future_complete(future, 10.0)
            (result,) = future.result().results
            assert not result.successful and "read-only" in result.reason
        future = client.set_parameters([Parameter("planner.temprature", value=2.0)])
        executor.spin_until_future_complete(future, 10.0)
        assert not future.result().results[0].successful  # an unknown name is refused too
        assert node.get_parameter("planner.temperature").value == 1.0
        assert node.config.planner.temperature == 1.0
        assert node.planner.config.temperature == 1.0
        # rclpy's own parameter does take effect at run time and stays settable.
        future = client.set_parameters([Parameter("use_sim_time", value=True)])
        executor.spin_until_future_complete(future, 10.0)
        assert future.result().results[0].successful
    finally:
        executor.shutdown()
        caller.destroy_node()
        node.destroy_node()


def test_bounds_validate_and_describe_one_range() -> None:
    from iann_mppi_ros.core.config import Bounds, field_bounds, field_comments
    from iann_mppi_ros.core.planner_config import MAX_DT_S, PlannerConfig

    PlannerConfig()
    assert field_bounds(PlannerConfig, "dt") == Bounds(0, MAX_DT_S, low_open=True)
    for value, ok in ((0.0, False), (1e-9, True), (MAX_DT_S, True), (MAX_DT_S + 1e-9, False)):
        assert field_bounds(PlannerConfig, "dt").contains(value) is ok
        if ok:
            assert PlannerConfig(dt=value).dt == value
        else:
            with pytest.raises(ConfigError, match=r"must be in \(0, 10.0\]"):
                PlannerConfig(dt=value)
    assert field_comments(PlannerConfig)["reference_speed"] == (
        "used when the observation carries none")


def test_every_declared_range_reaches_its_parameter_descriptor() -> None:
    """Each node's bounded fields (predictor_node's, sim_node's, the bag nodes' too, not only
    the planner's) get their range as the ROS descriptor's integer or floating-point range."""
    import dataclasses
    from typing import get_type_hints

    from iann_mppi_ros.bag.config import RecorderConfig, ReplayConfig
    from iann_mppi_ros.core.config import field_bounds
    from iann_mppi_ros.node_config.predictor_node import PredictorNodeConfig
    from iann_mppi_ros.ros.params import parameter_descriptor
    from sim_node.config import SimNodeConfig

    def leaves(config):
        hints = get_type_hints(type(config))
        for f in dataclasses.fields(config):
            value = getattr(config, f.name)
            if dataclasses.is_dataclass(value):
                yield from leaves(value)
            else:
                yield type(config), f.name, hints[f.name]

    counts = {}
    for root in (PlannerNodeConfig(), PredictorNodeConfig(), SimNodeConfig(), RecorderConfig(),
                 ReplayConfig()):
        counts[type(root).__name__] = 0
        for cls, name, annotation in leaves(root):
            bounds = field_bounds(cls, name)
            if bounds is None or annotation not in (int, float):
                continue
            descriptor = parameter_descriptor(cls, name, annotation)
            ranges = (descriptor.integer_range if annotation is int
                      else descriptor.floating_point_range)
            assert len(ranges) == 1, f"{cls.__name__}.{name}"
            if bounds.low is not None:
                assert ranges[0].from_value >= bounds.low, f"{cls.__name__}.{name}"
            if bounds.high is not None:
                assert ranges[0].to_value <= bounds.high, f"{cls.__name__}.{name}"
            assert f"must be {bounds.describe()}" in descriptor.description
            counts[type(root).__name__] += 1
    assert counts["PredictorNodeConfig"] >= 15 and counts["SimNodeConfig"] >= 40, counts
    assert min(counts.values()) >= 3, counts
    history = parameter_descriptor(PredictorNodeConfig, "history_steps", int)
    assert (history.integer_range[0].from_value, history.integer_range[0].to_value) == (2, 1000)
