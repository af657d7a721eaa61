"""planner_node over ROS: lockstep answers, fallbacks (invalid input, predictor, stale), params."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
msgs = pytest.importorskip("iann_mppi_msgs.msg")

from iann_mppi_msgs.msg import ControlCommand  # noqa: E402
from iann_mppi_msgs.srv import PredictBatch  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from ros_helpers import (  # noqa: E402
    SMALL_PLANNER,
    BackgroundSpin,
    DelayedProxy,
    Peer,
    parameters,
    spin_until,
)

from iann_mppi_ros.core.config import ConfigError  # noqa: E402
from iann_mppi_ros.core.planner import IannMppiPlanner  # noqa: E402
from iann_mppi_ros.nodes.planner_node import PlannerNode  # noqa: E402
from iann_mppi_ros.nodes.predictor_node import PredictorNode  # noqa: E402
from iann_mppi_ros.ros.params import EXIT_INVALID_PARAMS  # noqa: E402
from sim_node import messages  # noqa: E402
from sim_node.config import SimConfig  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OK = ControlCommand.STATUS_OK
ACCEL_MIN = -0.5


@pytest.fixture
def stack(ros_context):
    """``make(**params) -> (planner, peer, executor)``; everything is torn down afterwards."""
    made: list = []

    def make(**overrides):
        planner = PlannerNode(context=ros_context, use_global_arguments=False,
                              parameter_overrides=parameters({**SMALL_PLANNER, **overrides}))
        peer = Peer(ros_context)
        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(planner)
        executor.add_node(peer)
        made.append((planner, peer, executor))
        peer.wait_for_subscribers(executor)
        return planner, peer, executor

    yield make
    for planner, peer, executor in made:
        executor.shutdown()
        planner.close()
        planner.destroy_node()
        peer.destroy_node()


def drive(world, peer, executor, steps: int, seed: int = 0):
    """Lockstep like sim_node: state k out, wait for command k, step the world with it."""
    obs = world.reset(seed, "probabilistic")
    peer.publish_road(world.road, obs.reference_speed)
    observations = []
    for _ in range(steps):
        observations.append(obs)
        peer.publish_state(obs)
        assert spin_until(executor, lambda s=obs.step: peer.commands_for(s), 10.0), obs.step
        command = peer.commands_for(obs.step)[0]
        obs, _ = world.step((command.steering_angle, command.acceleration))
    return observations


def test_lockstep_one_command_per_state_equal_to_the_headless_planner(stack) -> None:
    planner, peer, executor = stack()
    world = TrafficWorld(SimConfig())
    observations = drive(world, peer, executor, 12)
    spin_until(executor, lambda: len(peer.markers) >= 12, 3.0)
    spin_until(executor, lambda: False, 0.3)  # anything extra would arrive now
    assert [c.step for c in peer.commands] == list(range(12))
    assert all(c.status == OK and c.status_text == "" for c in peer.commands)
    assert [d.step for d in peer.diagnostics] == list(range(12))
    assert all(d.rejected_messages == 0 and d.solve_time_ms > 0 for d in peer.diagnostics)
    assert len(peer.paths) == 12 and len(peer.paths[0].poses) == 18
    assert len([m for m in peer.markers[0].markers if m.ns == "samples"]) == 5

    # The same planner, same seed, same observations, no ROS: the same commands.
    headless = IannMppiPlanner(planner.planner.config)
    for obs, command in zip(observations, peer.commands, strict=True):
        result = headless.plan(obs)
        assert command.steering_angle == pytest.approx(result.steering, abs=1e-9)
        assert command.acceleration == pytest.approx(result.acceleration, abs=1e-9)


@pytest.mark.parametrize("overrides,held_s", [
    ({}, 0.3),
    # Issue 12: lockstep outcomes must not depend on wall time. A road later than the realtime
    # state_timeout_s is still waited for; only lockstep_input_timeout_s (a dead simulator's
    # limit) gives the fallback.
    ({"node.state_timeout_s": 0.05}, 0.4),
])
def test_state_before_road_is_planned_when_the_road_arrives(stack, overrides, held_s) -> None:
    _, peer, executor = stack(**overrides)
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    peer.publish_state(obs)
    spin_until(executor, lambda: False, held_s)
    assert peer.commands == []
    peer.publish_road(world.road, obs.reference_speed)
    assert spin_until(executor, lambda: peer.commands, 5.0)
    assert peer.commands[0].status == OK and peer.commands[0].step == 0


def test_lockstep_state_without_any_road_gets_the_fallback_after_the_road_limit(stack) -> None:
    _, peer, executor = stack(**{"node.lockstep_input_timeout_s": 0.2})
    obs = TrafficWorld(SimConfig()).reset(0, "probabilistic")
    peer.publish_state(obs)
    assert spin_until(executor, lambda: peer.commands, 5.0)
    command = peer.commands[0]
    assert command.step == 0 and command.status == ControlCommand.STATUS_FALLBACK_INVALID_INPUT
    assert "no road_geometry" in command.status_text


def test_invalid_state_gives_a_counted_finite_fallback(stack) -> None:
    _, peer, executor = stack()
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    peer.publish_road(world.road, obs.reference_speed)
    peer.publish_state(obs)
    assert spin_until(executor, lambda: peer.commands_for(0), 5.0)
    obs, _ = world.step((0.0, 0.0))
    bad = peer.publish_state(obs)
    bad.step, bad.ego.x = 1, math.nan
    peer.state_pub.publish(bad)  # same step 1 again, now with NaN: rejected
    bad.ego.x, bad.vehicles[0].length = 0.0, 0.0
    bad.step = 2
    peer.state_pub.publish(bad)
    assert spin_until(executor, lambda: len(peer.commands) >= 4, 5.0)
    statuses = [(c.step, c.status) for c in peer.commands]
    assert statuses == [(0, OK), (1, OK), (1, ControlCommand.STATUS_FALLBACK_INVALID_INPUT),
                        (2, ControlCommand.STATUS_FALLBACK_INVALID_INPUT)]
    for fallback in peer.commands[2:]:
        assert fallback.steering_angle == 0.0 and fallback.acceleration == ACCEL_MIN
        assert "rejected input" in fallback.status_text
    assert all(math.isfinite(c.steering_angle) and math.isfinite(c.acceleration)
               for c in peer.commands)
    assert spin_until(executor, lambda: len(peer.diagnostics) >= 4, 2.0)
    assert [d.rejected_messages for d in peer.diagnostics] == [0, 0, 1, 2]
    obs, _ = world.step((0.0, 0.0))  # a good state afterwards plans normally again
    peer.publish_state(obs)
    assert spin_until(executor, lambda: len(peer.commands) >= 5, 5.0)
    assert (peer.commands[-1].step, peer.commands[-1].status) == (2, OK)


def test_realtime_stale_state_falls_back_then_recovers(stack) -> None:
    _, peer, executor = stack(**{"node.mode": "realtime", "node.state_timeout_s": 0.4,
                                 "planner.dt": 0.1})
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    peer.publish_road(world.road, obs.reference_speed)
    peer.publish_state(obs)
    assert spin_until(executor, lambda: peer.commands, 3.0)
    assert peer.commands[0].status == OK
    stale = ControlCommand.STATUS_FALLBACK_STALE_STATE
    assert spin_until(executor, lambda: peer.commands[-1].status == stale, 3.0)
    planned = [c for c in peer.commands if c.status == OK]
    assert len(planned) == 1  # no new state: no new plan, the same state is not re-planned
    command = peer.commands[-1]
    assert command.steering_angle == 0.0 and command.acceleration == ACCEL_MIN
    assert "no traffic_state" in command.status_text
    obs, _ = world.step((0.0, 0.0))
    # Stamped one planner.dt (0.1 s) after the first: the history's period.
    peer.state_pub.publish(messages.traffic_state(obs, 0.1 * obs.step, "map"))
    assert spin_until(executor, lambda: peer.commands[-1].status == OK, 3.0)


class SlowServer:
    """A PredictBatch server that answers after ``delay_s`` (constant-velocity-like zeros)."""

    def __init__(self, context, delay_s: float) -> None:
        self.node = rclpy.create_node("slow_predictor", context=context)
        self.delay_s = delay_s
        self.node.create_service(PredictBatch, "predict_batch", self._handle)
        self.spin = BackgroundSpin(SingleThreadedExecutor(context=context))
        self.spin.executor.add_node(self.node)

    def _handle(self, request, response):
        time.sleep(self.delay_s)
        response.success = False
        response.message = "too slow anyway"
        return response

    def close(self) -> None:
        self.spin.stop()
        self.node.destroy_node()


def _step_once(world, peer, executor, state: dict):
    """Publish ``state["obs"]``, wait for its command, step the world; the command."""
    obs = state["obs"]
    peer.publish_state(obs)
    assert spin_until(executor, lambda s=obs.step: peer.commands_for(s), 10.0)
    command = peer.commands_for(obs.step)[-1]
    state["obs"], _ = world.step((command.steering_angle, command.acceleration))
    return command


def test_realtime_predictor_service_down_late_then_up(stack, ros_context) -> None:
    """Realtime keeps its deadline: late is a failure, then a back-off in seconds."""
    planner, peer, executor = stack(**{"node.mode": "realtime",
                                       "predictor.mode": "service",
                                       "predictor.service_timeout_s": 0.15,
                                       # Long enough that the next step comes within it
                                       # on a loaded machine (0.3 s failed there once).
                                       "predictor.retry_period_s": 1.5})
    world = TrafficWorld(SimConfig())
    state = {"obs": world.reset(0, "probabilistic")}
    peer.publish_road(world.road, state["obs"].reference_speed)
    fallback = ControlCommand.STATUS_FALLBACK_PREDICTOR

    def step_once():
        return _step_once(world, peer, executor, state)

    down = step_once()  # nobody serves predict_batch
    assert down.status == fallback and "not available" in down.status_text
    assert math.isfinite(down.steering_angle) and math.isfinite(down.acceleration)

    slow = SlowServer(ros_context, delay_s=0.5)
    try:
        spin_until(executor, lambda: planner._service.service_is_ready(), 5.0)
        late = step_once()
        assert late.status == fallback and "did not answer" in late.status_text
        backing_off = step_once()  # within retry_period_s: not even tried
        assert backing_off.status == fallback and "retrying in" in backing_off.status_text
        assert " s" in backing_off.status_text.split("retrying in")[1]  # seconds, realtime
    finally:
        slow.close()

    predictor = PredictorNode(context=ros_context, use_global_arguments=False)
    spin = BackgroundSpin(SingleThreadedExecutor(context=ros_context))
    spin.executor.add_node(predictor)
    try:
        recovered = None
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            command = step_once()
            if command.status == OK:
                recovered = command
                break
            time.sleep(0.1)
        assert recovered is not None, peer.commands[-1].status_text
        assert step_once().status == OK  # and stays up
        # Its first request may find no state yet (it joined mid-episode): then cv, then ok.
        assert predictor.requests >= 2 and predictor.failed_requests < predictor.requests
    finally:
        spin.stop()
        predictor.destroy_node()
    spin_until(executor, lambda: len(peer.diagnostics) >= len(peer.commands), 2.0)
    diagnostics = [d for d in peer.diagnostics if d.status == OK]
    assert diagnostics and all(d.predictor_name == "service" for d in diagnostics)
    assert all("fallback" in d.predictor_name for d in peer.diagnostics[:3])


def test_lockstep_waits_for_a_slow_predictor_through_a_remap(ros_context) -> None:
    """Lockstep: a missing predictor costs the liveness limit once, then a back-off counted in
    steps; a predictor answering 150-400 ms late (beyond the realtime deadline) is waited for.
    The planner's ``-r predict_batch:=predict_slow`` reaches its service client."""
    planner = PlannerNode(
        context=ros_context, use_global_arguments=False,
        cli_args=["--ros-args", "-r", "predict_batch:=predict_slow"],
        parameter_overrides=parameters({**SMALL_PLANNER, "predictor.mode": "service",
                                        "predictor.lockstep_timeout_s": 1.0,
                                        "predictor.lockstep_retry_steps": 2}))
    peer = Peer(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(planner)
    executor.add_node(peer)
    predictor = spin = proxy = None
    try:
        assert planner._service.service_name == "/predict_slow"
        peer.wait_for_subscribers(executor)
        world = TrafficWorld(SimConfig())
        state = {"obs": world.reset(0, "probabilistic")}
        peer.publish_road(world.road, state["obs"].reference_speed)
        fallback = ControlCommand.STATUS_FALLBACK_PREDICTOR

        start = time.monotonic()
        down = _step_once(world, peer, executor, state)  # nobody serves it: waited for
        assert time.monotonic() - start >= 1.0
        assert down.status == fallback and "not available" in down.status_text
        skipped = [_step_once(world, peer, executor, state) for _ in range(2)]
        assert [c.status for c in skipped] == [fallback, fallback]
        assert [c.status_text.split(";")[-1].strip() for c in skipped] == [
            "retrying in 2 steps", "retrying in 1 steps"]

        predictor = PredictorNode(context=ros_context, use_global_arguments=False,
                                  parameter_overrides=parameters({"model": "cv",
                                                                  "service_name": "predict_real"}))
        spin = BackgroundSpin(SingleThreadedExecutor(context=ros_context))
        spin.executor.add_node(predictor)
        proxy = DelayedProxy(ros_context, "predict_slow", "predict_real", [0.4, 0.25, 0.15])
        # The predictor joins mid-episode: let discovery match it to the state and road topics
        # first (under load it took longer than the first step), as a real late start would.
        peer.wait_for_subscribers(executor, count=2)
        limit = time.monotonic() + 10.0  # and the latched road to reach it (a late joiner)
        while predictor.road is None and time.monotonic() < limit:
            time.sleep(0.01)
        assert predictor.road is not None
        late = []
        for _ in range(3):
            start = time.monotonic()
            late.append(_step_once(world, peer, executor, state))
            assert time.monotonic() - start >= 0.15
        assert [c.status for c in late] == [OK, OK, OK], [c.status_text for c in late]
        assert proxy.answered == 3
    finally:
        if proxy is not None:
            proxy.close()
        if spin is not None:
            spin.stop()
        executor.shutdown()
        planner.close()
        planner.destroy_node()
        peer.destroy_node()
        if predictor is not None:
            predictor.destroy_node()
    # One fallback episode, logged with its count when it ended (planner.close() ends none).
    episodes = planner.fallback_log.finished
    assert [(e.status, e.first_step, e.last_step, e.count) for e in episodes] == [
        (ControlCommand.STATUS_FALLBACK_PREDICTOR, 0, 2, 3)]
    assert planner.fallbacks[ControlCommand.STATUS_FALLBACK_PREDICTOR] == 3


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"planner.horizon": 1}, "planner.horizon"),
        ({"node.mode": "turbo"}, "node.mode"),
        ({"node.marker_sample": 3}, "node.marker_sample"),
        ({"predictor.model": "crystal_ball"}, "predictor.model"),
        ({"predictor.service_timeout_s": 0.0}, "predictor.service_timeout_s"),
        # The student was trained on 8 rows 0.3 s apart: refused at start-up, not per step.
        ({"node.history_steps": 6}, "node.history_steps"),
        ({"planner.dt": 0.2}, "planner.dt"),
        # The two-mode planner needs a predictor with predict_modes: the student (one future
        # per candidate) and the PredictBatch service (no modes in its answer) are refused.
        ({"planner.modes.enabled": True}, "planner.modes.enabled"),
        ({"planner.modes.enabled": True, "predictor.mode": "service"}, "planner.modes.enabled"),
        ({"planner.modes.enabled": True, "planner.risk.samples": 4,
          "predictor.model": "idm_modes"}, "planner.modes.enabled"),
    ],
)
def test_invalid_parameters_name_the_key(overrides: dict, key: str, ros_context) -> None:
    with pytest.raises(ConfigError) as err:
        PlannerNode(context=ros_context, use_global_arguments=False,
                    parameter_overrides=parameters(overrides))
    assert err.value.key == key


def test_two_mode_planner_starts_with_a_two_mode_predictor(ros_context) -> None:
    overrides = {"planner.modes.enabled": True, "planner.modes.safety": "chance",
                 "predictor.model": "idm_modes"}
    node = PlannerNode(context=ros_context, use_global_arguments=False,
                       parameter_overrides=parameters(overrides))
    try:
        assert node.planner.outcome_modes and node.predictor.capabilities.modes
        assert node.planner.objective.modes_config.safety == "chance"
    finally:
        node.close()
        node.destroy_node()


def _run(module: str, node: str, params: dict, tmp_path: Path) -> subprocess.CompletedProcess:
    path = tmp_path / f"{node}.yaml"
    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}))
    return subprocess.run(
        [sys.executable, "-m", module, "--ros-args", "--params-file", str(path)],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
        timeout=60)


@pytest.mark.parametrize(
    ("module", "node", "params", "key"),
    [
        ("iann_mppi_ros.nodes.planner_node", "planner_node",
         {"planner": {"sampling": {"num_samples": "many"}}}, "planner.sampling.num_samples"),
        ("iann_mppi_ros.nodes.predictor_node", "predictor_node",
         {"max_candidates": 0}, "max_candidates"),
    ],
)
def test_node_process_exits_2_naming_the_key(module, node, params, key, tmp_path,
                                             ros_domain) -> None:
    result = _run(module, node, params, tmp_path)
    assert result.returncode == EXIT_INVALID_PARAMS, result.stderr[-2000:]
    assert f"'{key}'" in result.stderr + result.stdout


def test_service_mode_turns_off_the_second_prediction(stack) -> None:
    planner, _, _ = stack(**{"predictor.mode": "service"})
    assert planner.config.planner.report_predictions is True
    assert planner.planner.config.report_predictions is False
    assert np.isclose(planner.planner.config.accel_min, ACCEL_MIN)


def test_final_guard_replaces_a_non_finite_plan(stack) -> None:
    planner, peer, executor = stack()
    real = planner.planner.plan

    def broken(obs, keep_samples=0):
        result = real(obs, keep_samples=keep_samples)
        result.steering = math.nan  # whatever goes wrong upstream, it must not leave the node
        return result

    planner.planner.plan = broken
    world = TrafficWorld(SimConfig())
    drive(world, peer, executor, 2)
    for command in peer.commands:
        assert command.status == ControlCommand.STATUS_FALLBACK_INVALID_INPUT
        assert "non-finite" in command.status_text
        assert command.steering_angle == 0.0 and command.acceleration == ACCEL_MIN


SCENARIO_STEPS = 6
SCENARIO_DOMAIN_OFFSET = 53  # away from the session's domain and the other process tests


def test_planner_node_process_plans_risk_scenarios_with_the_stochastic_student(
        tmp_path, ros_domain) -> None:
    """``planner.risk.samples: 4`` with ``student_stochastic`` in process, through the
    planner_node executable: the node wraps its predictor in FallbackPredictor, which must
    keep the scenarios protocol (it was refused with ``ConfigError('risk.samples')``). Every
    command is planned (status OK, the model's own name, not the fallback's) and equals the
    library planner's S = 4 commands on the same observations."""
    import torch
    from rclpy.context import Context

    from iann_mppi_ros.nodes.predictor_probe import load_planner_node_config
    from iann_mppi_ros.predictors import make_predictor
    from iann_mppi_ros.tools.stack.processes import Stack, executable, shipped_params

    if executable("planner_node") is None:
        pytest.skip("the planner_node console script is not installed")
    overrides = {**SMALL_PLANNER, "node.torch_threads": 1, "planner.risk.samples": 4,
                 "planner.risk.aggregate": "cvar", "predictor.model": "student_stochastic"}
    stack = Stack(log_dir=tmp_path / "logs", domain_id=ros_domain + SCENARIO_DOMAIN_OFFSET)
    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    peer = Peer(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(peer)
    world = TrafficWorld(SimConfig())
    observations = []
    try:
        planner = stack.start("planner_node", "planner_node", overrides,
                              params_file=shipped_params("planner_node"))
        assert spin_until(executor, lambda: peer.state_pub.get_subscription_count() > 0
                          and peer.road_pub.get_subscription_count() > 0
                          and peer.count_publishers("/planner_diagnostics") > 0, 60.0), \
            planner.log_tail()
        spin_until(executor, lambda: False, 0.5)  # the other endpoints match a moment later
        obs = world.reset(0, "probabilistic")
        peer.publish_road(world.road, obs.reference_speed)
        for _ in range(SCENARIO_STEPS):
            observations.append(obs)
            peer.publish_state(obs)
            assert spin_until(executor, lambda s=obs.step: peer.commands_for(s), 30.0), \
                planner.log_tail()
            command = peer.commands_for(obs.step)[0]
            obs, _ = world.step((command.steering_angle, command.acceleration))
        spin_until(executor, lambda: len(peer.diagnostics) >= SCENARIO_STEPS, 5.0)
    finally:
        stack.stop_all()
        executor.shutdown()
        peer.destroy_node()
        context.try_shutdown()
    commands = peer.commands
    assert [c.step for c in commands] == list(range(SCENARIO_STEPS))
    assert all(c.status == OK and c.status_text == "" for c in commands), \
        [c.status_text for c in commands]
    assert [d.predictor_name for d in peer.diagnostics] == ["student_stochastic"] * SCENARIO_STEPS
    config = load_planner_node_config(shipped_params("planner_node"), overrides).planner
    assert config.risk.samples == 4
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        headless = IannMppiPlanner(config, make_predictor("student_stochastic"))
        expected = [headless.plan(o) for o in observations]
    finally:
        torch.set_num_threads(threads)
    for command, result in zip(commands, expected, strict=True):
        assert command.steering_angle == pytest.approx(result.steering, abs=1e-6)
        assert command.acceleration == pytest.approx(result.acceleration, abs=1e-6)
