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
