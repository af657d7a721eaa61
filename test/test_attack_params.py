"""Standing attack suite: node parameters (issue 13, items 1, 4, 6, 10).

Property: for every node's config, any single parameter set to NaN, +-inf, a huge or absurd
number, the wrong type or an unknown name is either refused with a ConfigError naming that
parameter, or accepted with every number in the config finite. Then the start-up paths as a
user meets them: the process exits 2 naming the key or file, without a traceback.
"""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from iann_mppi_ros.bag.config import RecorderConfig, ReplayConfig
from iann_mppi_ros.core.config import (
    ConfigError,
    build_config,
    config_to_dict,
    flatten,
    section_applies,
    unflatten,
)
from iann_mppi_ros.core.planner_config import load_planner_config
from sim_node.config import sim_node_config

rclpy = pytest.importorskip("rclpy")

from iann_mppi_ros.nodes.planner_node import planner_node_config  # noqa: E402
from iann_mppi_ros.nodes.predictor_node import predictor_node_config  # noqa: E402

BIN = Path(sys.executable).parent
ATTACK = settings(max_examples=120, deadline=None, derandomize=True,
                  suppress_health_check=[HealthCheck.too_slow])

BUILDERS: dict[str, Callable[[dict[str, Any]], Any]] = {
    "planner_node": planner_node_config,
    "predictor_node": predictor_node_config,
    "sim_node": sim_node_config,
    "bag_recorder": lambda values: build_config(RecorderConfig, values),
    "bag_replay": lambda values: build_config(ReplayConfig, values),
}
KEYS = {name: sorted(flatten(config_to_dict(build({})))) for name, build in BUILDERS.items()}

bad_value = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-308, 0.0, -1.0,
                     10**30, -(10**30), 2**63, "fast", "", [1.0, 2.0], {"x": 1}, None, True]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
)


def _numbers(value: Any) -> list[float]:
    if isinstance(value, dict):
        return [n for v in value.values() for n in _numbers(v)]
    if isinstance(value, list | tuple):
        return [n for v in value for n in _numbers(v)]
    return [value] if isinstance(value, int | float) and not isinstance(value, bool) else []


@ATTACK
@given(node=st.sampled_from(sorted(BUILDERS)), data=st.data(), value=bad_value,
       typo=st.booleans())
def test_any_bad_parameter_is_refused_by_name_or_harmless(node, data, value, typo) -> None:
    key = data.draw(st.sampled_from(KEYS[node]))
    if typo:
        key += "_x"  # an unknown key next to a real one
    try:
        config = BUILDERS[node](unflatten({key: value}))
    except ConfigError as err:
        # The offending key, or (a cross-field check) its neighbour in the same section.
        assert err.key == key or err.key.rpartition(".")[0] == key.rpartition(".")[0], \
            (err.key, key)
        assert f"'{err.key}'" in str(err)
        return
    assert not typo
    assert all(math.isfinite(n) for n in _numbers(config_to_dict(config)))


@pytest.mark.parametrize(("overrides", "key"), [
    ({"accel_min": -math.inf}, "planner.accel_min"),  # item 1: the non-finite fallback
    ({"dt": math.inf}, "planner.dt"),
    ({"temperature": math.inf}, "planner.temperature"),
    ({"accel_min": 0.3}, "planner.accel_min"),  # a "fallback" that accelerates
    ({"sampling": {"num_samples": 10**9}}, "planner.sampling.num_samples"),
])
def test_planner_config_refuses_the_reviewed_values(overrides, key) -> None:
    with pytest.raises(ConfigError) as err:
        load_planner_config(Path(__file__).parents[1] / "params" / "planner.yaml", overrides)
    assert err.value.key == key


@pytest.mark.parametrize(("values", "key"), [
    ({"fallback_acceleration": math.nan}, "fallback_acceleration"),  # item 4
    ({"fallback_acceleration": 50.0}, "fallback_acceleration"),
    ({"realtime_factor": math.inf}, "realtime_factor"),
    ({"realtime_factor": 1e9}, "realtime_factor"),
    ({"scenario": {"episode": {"dt": 1e-300}}}, "scenario.episode.dt"),
])
def test_sim_config_refuses_the_reviewed_values(values, key) -> None:
    with pytest.raises(ConfigError) as err:
        sim_node_config(values)
    assert err.value.key == key


@pytest.mark.parametrize(("section", "fqn", "applies"), [
    ("planner_node", "/planner_node", True),
    ("/planner_node", "/planner_node", True),
    ("/**", "/robot/planner_node", True),
    ("/**/planner_node", "/a/b/planner_node", True),
    ("/*/planner_node", "/robot/planner_node", True),
    ("planer_node", "/planner_node", False),  # the typo of item 6
    ("/robot/planner_node", "/planner_node", False),  # another namespace
    ("/*/planner_node", "/planner_node", False),
])
def test_section_matching_follows_rcl(section, fqn, applies) -> None:
    assert section_applies(section, fqn) is applies


def _run(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=90)


def test_mismatched_params_section_stops_the_node_naming_the_file(tmp_path, ros_domain) -> None:
    params = tmp_path / "typo.yaml"
    params.write_text(yaml.safe_dump({"planer_node": {"ros__parameters": {
        "predictor": {"model": "cv"}}}}))
    done = _run([str(BIN / "planner_node"), "--ros-args", "--params-file", str(params),
                 "-p", "predictor.model:=cv"])
    assert done.returncode == 2, done.stderr[-2000:]
    assert f"params file '{params}'" in done.stderr and "planer_node" in done.stderr
    assert "Traceback" not in done.stderr


def test_infinite_accel_min_stops_planner_node_with_2(ros_domain) -> None:
    done = _run([str(BIN / "planner_node"), "--ros-args", "-p", "predictor.model:=cv",
                 "-p", "planner.accel_min:=-.inf"])
    assert done.returncode == 2, done.stderr[-2000:]
    assert "'planner.accel_min'" in done.stderr and "finite" in done.stderr


@pytest.mark.parametrize("script", ["bag_recorder", "bag_replay"])
def test_unparsable_ros_argument_exits_2_without_traceback(script, ros_domain) -> None:
    done = _run([str(BIN / script), "--ros-args", "-p", "a:=[1,"])  # item 10
    assert done.returncode == 2, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    assert "a:=[1," in done.stderr


# -- command-line overrides over a params file (issue 26 item 2) --------------------------------
PARAMS = Path(__file__).parents[1] / "params"


@pytest.mark.parametrize(("script", "params_file", "extra", "override", "key"), [
    ("sim_node", "sim.yaml", [], "seed:=abc", "seed"),
    ("sim_node", "sim.yaml", [], "num_episodes:=1.5", "num_episodes"),
    ("planner_node", "planner.yaml", ["-p", "predictor.model:=cv"], "planner.horizon:=abc",
     "planner.horizon"),
    ("planner_node", "planner.yaml", ["-p", "predictor.model:=cv"], "planner.horizon:=17.5",
     "planner.horizon"),
    ("predictor_node", "predictor.yaml", ["-p", "model:=cv"], "max_candidates:=abc",
     "max_candidates"),
    ("bag_recorder", "bag_recorder.yaml", [], "chunk_size:=abc", "chunk_size"),
])
def test_wrong_typed_override_over_a_params_file_stops_the_node(
        script, params_file, extra, override, key, ros_domain) -> None:
    # rcl keeps the file's value for an override of another type; the node must not run on it.
    flag = "--param" if script == "predictor_node" else "-p"
    done = _run([str(BIN / script), "--ros-args", "--params-file", str(PARAMS / params_file),
                 *extra, flag, override])
    assert done.returncode == 2, done.stderr[-2000:]
    assert f"parameter '{key}'" in done.stderr
    assert "Traceback" not in done.stderr


def test_node_prefixed_override_over_a_node_section_stops_the_node(tmp_path, ros_domain) -> None:
    # The section and the prefix name the same node: rcl keeps the section's integer.
    params = _params_file(tmp_path, {"seed": 0, "num_episodes": 1}, section="sim_node")
    done = _run([str(BIN / "sim_node"), "--ros-args", "--params-file", str(params),
                 "-p", "sim_node:seed:=abc"])
    assert done.returncode == 2, done.stderr[-2000:]
    assert "parameter 'seed'" in done.stderr and "Traceback" not in done.stderr


def _params_file(tmp_path: Path, values: dict, section: str = "/**") -> Path:
    path = tmp_path / f"{section.strip('/*') or 'all'}.yaml"
    path.write_text(yaml.safe_dump({section: {"ros__parameters": values}}))
    return path


def test_command_line_overrides_follow_rcl_order_and_node_prefix(tmp_path) -> None:
    from iann_mppi_ros.ros.params import command_line_overrides

    sim = str(_params_file(tmp_path, {"seed": 0, "scenario": {"episode": {"dt": 0.3}}}))
    other = str(_params_file(tmp_path, {"seed": 4}, section="planner_node"))
    fqn = "/sim_node"

    def overrides(*argv: str) -> dict:
        return {name: value for name, (_, value) in command_line_overrides(argv, fqn).items()}

    assert overrides("--ros-args", "--params-file", sim, "-p", "seed:=abc") == {"seed": "abc"}
    assert overrides("--ros-args", "-p", "seed:=abc", "--params-file", sim) == {}  # file last
    assert overrides("--ros-args", "-p", "seed:=abc", "--params-file", other) == {"seed": "abc"}
    assert overrides("--ros-args", "-p", "sim_node:seed:=abc") == {"seed": "abc"}
    assert overrides("--ros-args", "-p", "planner_node:seed:=abc") == {}
    assert overrides("--ros-args", "--param", "scenario.episode.dt:=x",
                     "-p", "seed:=1", "-p", "seed:=2") == {"scenario.episode.dt": "x", "seed": 2}
    assert overrides("--ros-args", "-r", "-p:=x", "--", "-p", "seed:=abc") == {}
    assert overrides("-p", "seed:=abc") == {}  # not a ROS argument


@pytest.mark.parametrize(("text", "value"), [
    ("abc", "abc"), ("17", 17), ("17.5", 17.5), ("-3", -3), ("0x10", 16), ("010", 8),
    ("08", 8.0), ("1e3", 1000.0), ("1e400", "1e400"), ("true", True), ("Off", False),
    ("'1'", "1"), ('"true"', "true"), (".inf", math.inf), ("-.inf", -math.inf),
    ("[1, 2]", [1, 2]), ("[0.5, 4.0]", [0.5, 4.0]), ("[a, 'b']", ["a", "b"]),
    ("[1, 2.5]", None), ("{a: 1}", None), ("", None),
])
def test_override_values_are_typed_as_rcl_types_them(text: str, value: Any) -> None:
    from iann_mppi_ros.ros.params import override_value

    got = override_value(text)
    assert got == value and type(got) is type(value)


def test_dropped_override_that_the_config_accepts_applies_and_is_declared(
        tmp_path, ros_domain) -> None:
    """rcl keeps the file's integer 2 for ``-p realtime_factor:=2.5``; a float field takes 2.5,
    so the node runs with it, and its declared parameter says so."""
    from rclpy.context import Context

    from iann_mppi_ros.ros.params import register_command_line
    from sim_node.node import SimNode

    params = _params_file(tmp_path, {"realtime_factor": 2, "seed": 1})
    argv = ["--ros-args", "--params-file", str(params), "-p", "realtime_factor:=2.5",
            "-p", "seed:=3"]
    context = Context()
    rclpy.init(args=["sim_node", *argv], context=context, domain_id=ros_domain)
    try:
        register_command_line(context, argv)
        node = SimNode(context=context)
        try:
            assert node.config.realtime_factor == 2.5 and node.config.seed == 3
            assert node.get_parameter("realtime_factor").value == 2.5
            assert node.get_parameter("seed").value == 3
        finally:
            node.destroy_node()
    finally:
        context.try_shutdown()


def test_demo_keeps_the_users_ros_domain_id() -> None:
    from iann_mppi_ros.tools.stack.demo import demo_domain_id
    from iann_mppi_ros.tools.stack.processes import MAX_DOMAIN_ID

    assert demo_domain_id({"ROS_DOMAIN_ID": "17"}) == (17, "yours, from ROS_DOMAIN_ID")
    assert demo_domain_id({"ROS_DOMAIN_ID": "0"})[0] == 0
    for unset in ({}, {"ROS_DOMAIN_ID": ""}):
        domain, source = demo_domain_id(unset)
        assert 1 <= domain <= MAX_DOMAIN_ID and "picked for this run" in source
    for bad in ("abc", "-1", str(MAX_DOMAIN_ID + 1)):
        with pytest.raises(ValueError, match="ROS_DOMAIN_ID"):
            demo_domain_id({"ROS_DOMAIN_ID": bad})


def test_dropped_overrides_compare_types_and_leave_rclpys_own_alone(tmp_path) -> None:
    from iann_mppi_ros.ros.params import dropped_overrides

    sim = str(_params_file(tmp_path, {"seed": 0, "realtime_factor": 2}))
    argv = ["--ros-args", "--params-file", sim, "-p", "seed:=abc", "-p", "realtime_factor:=2.0",
            "-p", "use_sim_time:=true", "-p", "mode:=lockstep"]
    got = {"seed": 0, "realtime_factor": 2, "mode": "lockstep"}  # what rcl gave the node
    assert dropped_overrides(argv, "/sim_node", got) == {"seed": "abc", "realtime_factor": 2.0}
    assert dropped_overrides(argv, "/sim_node", {**got, "seed": "abc",
                                                 "realtime_factor": 2.0}) == {}
