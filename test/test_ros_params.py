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
