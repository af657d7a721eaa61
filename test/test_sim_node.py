"""sim_node over ROS: lockstep stepping, timeout fallback, rejected commands, realtime, params."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
msgs = pytest.importorskip("iann_mppi_msgs.msg")
if not hasattr(msgs, "TrafficState"):
    pytest.skip("iann_mppi_msgs is not built", allow_module_level=True)

from iann_mppi_msgs.msg import (  # noqa: E402
    ControlCommand,
    EpisodeStatus,
    RoadGeometry,
    TrafficState,
)
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from sim_node.node import EXIT_INVALID_PARAMS, SimNode  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


class Planner(Node):
    """Records what the simulator publishes; answers each TrafficState via ``policy``.

    ``policy(step) -> (steering, acceleration[, status]) | None``; None = do not answer this
    step; ``status`` (default ok) is the ControlCommand status the answer carries.
    """

    def __init__(self, context, policy: Callable[[int], tuple | None],
                 namespace: str | None = None) -> None:
        super().__init__("fake_planner", context=context, namespace=namespace)
        self.policy = policy
        self.states: list[tuple[float, int]] = []  # (wall time, step)
        self.state_msgs: list[TrafficState] = []
        self.tf: list[TFMessage] = []
        self.odom: list[Odometry] = []
        self.markers: list[MarkerArray] = []
        self.create_subscription(TFMessage, "/tf", self.tf.append, RELIABLE)
        self.create_subscription(Odometry, "ego_odom", self.odom.append, RELIABLE)
        self.create_subscription(MarkerArray, "sim_markers", self.markers.append, RELIABLE)
        self.statuses: list[EpisodeStatus] = []
        self.applied: list[ControlCommand] = []
        self.clock: list[float] = []
        self.roads: list[RoadGeometry] = []
        self.answers: list[tuple[float, int]] = []
        self.pub = self.create_publisher(ControlCommand, "control_command", RELIABLE)
        self.create_subscription(TrafficState, "traffic_state", self._on_state, RELIABLE)
        self.create_subscription(EpisodeStatus, "episode_status", self.statuses.append, RELIABLE)
        self.create_subscription(ControlCommand, "applied_command", self.applied.append, RELIABLE)
        self.create_subscription(
            Clock,
            "/clock",
            lambda m: self.clock.append(m.clock.sec + 1e-9 * m.clock.nanosec),
            RELIABLE,
        )
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.create_subscription(RoadGeometry, "road_geometry", self.roads.append, latched)

    def _on_state(self, msg: TrafficState) -> None:
        self.states.append((time.monotonic(), msg.step))
        self.state_msgs.append(msg)
        command = self.policy(msg.step)
        if command is not None:
            self.answer(msg.step, *command)

    def answer(self, step: int, steering: float, acceleration: float, status: int = 0) -> None:
        self.answers.append((time.monotonic(), step))
        self.pub.publish(ControlCommand(step=step, steering_angle=steering,
                                        acceleration=acceleration, status=status,
                                        status_text=f"status {status}" if status else ""))


def sim_parameters(**overrides) -> list[Parameter]:
    values = {
        "wait_for_peers_s": 5.0,
        "scenario.episode.time_limit": 3.0,  # 10 steps
        "num_episodes": 1,
        **overrides,
    }
    return [Parameter(name, value=value) for name, value in values.items()]


def spin_until(executor, done: Callable[[], bool], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)


def make(ros_context, policy, namespace: str | None = None, **overrides):
    planner = Planner(ros_context, policy, namespace)
    sim = SimNode(
        context=ros_context,
        parameter_overrides=sim_parameters(**overrides),
        use_global_arguments=False,
        namespace=namespace,
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(sim)
    executor.add_node(planner)
    return sim, planner, executor


def teardown(sim, planner, executor) -> None:
    executor.shutdown()
    sim.destroy_node()
    planner.destroy_node()


def test_lockstep_one_state_per_step_and_advances_only_on_answers(ros_context) -> None:
    held: dict[str, int] = {}

    def policy(step: int):
        if step == 4 and "held" not in held:
            held["held"] = step  # answered later, by hand
            return None
        return (0.01 * step, 0.1)

    sim, planner, executor = make(ros_context, policy, lockstep_timeout_s=10.0)
    try:
        spin_until(executor, lambda: "held" in held, 15.0)
        assert "held" in held
        # While step 4 is unanswered the simulator must not move on.
        spin_until(executor, lambda: False, 0.5)
        assert [s for _, s in planner.states] == [0, 1, 2, 3, 4]
        assert sim.world.status.step == 4
        planner.answer(4, 0.04, 0.1)
        spin_until(executor, lambda: sim.finished, 15.0)
        spin_until(executor, lambda: min(len(planner.statuses), len(planner.clock)) >= 11, 2.0)
    finally:
        teardown(sim, planner, executor)

    assert sim.finished
    assert [s for _, s in planner.states] == list(range(11))  # exactly one per step, 0..10
    assert sim.fallback_steps == 0 and sim.rejected_commands == 0
    applied = sim.world.log.command_array()
    assert applied[:, 0].tolist() == pytest.approx([0.01 * k for k in range(10)])
    assert not any(sim.world.log.fallback)
    # Each state (after the first) came only after the answer to the previous step.
    answers = dict((s, t) for t, s in planner.answers)
    for t_state, step in planner.states[1:]:
        assert t_state >= answers[step - 1]
    final = planner.statuses[-1]
    assert final.done and final.termination_reason == "time_limit" and final.step == 10
    assert final.behavior_model == "probabilistic" and final.seed == 0
    assert len(planner.roads) == 1 and list(planner.roads[0].lane_centers_y) == [0.0, 4.0]
    assert planner.clock[0] == 0.0 and planner.clock[-1] == pytest.approx(3.0)
    assert all(c.status == ControlCommand.STATUS_OK for c in planner.applied)


def test_missing_answer_triggers_fallback_after_timeout(ros_context) -> None:
    timeout = 0.3
    sim, planner, executor = make(
        ros_context, lambda step: None if step == 2 else (0.02, 0.3), lockstep_timeout_s=timeout
    )
    try:
        spin_until(executor, lambda: sim.finished, 20.0)
        spin_until(executor, lambda: len(planner.applied) >= 10, 2.0)
    finally:
        teardown(sim, planner, executor)

    assert sim.finished and sim.fallback_steps == 1
    log = sim.world.log
    assert log.fallback == [k == 2 for k in range(10)]
    assert log.commands[2].tolist() == [0.0, -0.5]
    assert log.commands[1].tolist() == [0.02, 0.3]
    times = dict((s, t) for t, s in planner.states)
    # Measured where the states arrive, not where the simulator's deadline runs: state 2's
    # delivery may lag state 3's by some ms on a loaded machine (seen: 0.295 s), hence 50 ms.
    waited = times[3] - times[2]
    assert timeout - 0.05 <= waited < timeout + 0.5
    fallback = [c for c in planner.applied if c.step == 2]
    assert len(fallback) == 1 and fallback[0].status == ControlCommand.STATUS_FALLBACK_TIMEOUT
    assert fallback[0].acceleration == -0.5 and fallback[0].steering_angle == 0.0
    assert sim.world.metrics().fallback_steps == 1


def test_a_slow_planner_is_waited_for_not_replaced(ros_context) -> None:
    """Lockstep: an answer 1.3 s late (beyond the realtime command_timeout_s of 1 s) is still
    applied: only lockstep_timeout_s (a dead planner) brings the simulator's fallback."""
    held: dict[str, bool] = {}

    def policy(step: int):
        if step == 2 and not held:
            held["step 2"] = True
            return None
        return (0.01, 0.2)

    sim, planner, executor = make(ros_context, policy)  # the defaults
    try:
        spin_until(executor, lambda: held, 10.0)
        spin_until(executor, lambda: False, 1.3)
        assert sim.world.status.step == 2 and sim.fallback_steps == 0
        planner.answer(2, 0.02, 0.1)
        spin_until(executor, lambda: sim.finished, 15.0)
    finally:
        teardown(sim, planner, executor)
    assert sim.finished and sim.config.command_timeout_s < 1.3
    assert not any(sim.world.log.fallback) and sim.world.log.commands[2].tolist() == [0.02, 0.1]


def test_planner_fallbacks_reach_the_log_metrics_and_status(ros_context) -> None:
    """The planner's own fallback statuses are applied as its commands but counted everywhere
    the episode is reported: log, metrics, applied_command, episode_status."""
    statuses = {3: ControlCommand.STATUS_FALLBACK_PREDICTOR,
                4: ControlCommand.STATUS_FALLBACK_PREDICTOR,
                7: ControlCommand.STATUS_FALLBACK_STALE_STATE}
    sim, planner, executor = make(
        ros_context, lambda step: (0.0, 0.1 * step, statuses.get(step, 0)),
        lockstep_timeout_s=10.0)
    try:
        spin_until(executor, lambda: sim.finished, 20.0)
        spin_until(executor, lambda: planner.statuses and planner.statuses[-1].done
                   and len(planner.applied) >= 10, 2.0)
    finally:
        teardown(sim, planner, executor)
    assert sim.finished
    assert sim.world.log.command_status == [statuses.get(k, 0) for k in range(10)]
    metrics = sim.world.metrics()
    assert (metrics.fallback_steps, metrics.planner_fallback_steps,
            metrics.predictor_fallback_steps) == (0, 3, 2)
    assert metrics.any_fallback
    assert sim.episode_metrics[0]["planner_fallback_steps"] == 3
    assert sim.episode_metrics[0]["predictor_fallback_steps"] == 2
    assert [c.status for c in planner.applied] == [statuses.get(k, 0) for k in range(10)]
    assert planner.applied[3].status_text == "status 3"
    assert sim.world.log.commands[4].tolist() == pytest.approx([0.0, 0.4])  # still applied
    final = planner.statuses[-1]
    assert (final.sim_fallback_steps, final.planner_fallback_steps,
            final.predictor_fallback_steps) == (0, 3, 2)
    # Each status message counts the commands applied so far.
    by_step = {int(m.step): m for m in planner.statuses}
    assert by_step[4].predictor_fallback_steps == 1 and by_step[5].predictor_fallback_steps == 2


def test_non_finite_and_stale_commands_are_rejected(ros_context) -> None:
    def policy(step: int):
        return (math.nan, 0.0) if step == 1 else (0.0, 0.2)

    sim, planner, executor = make(ros_context, policy, lockstep_timeout_s=0.2)
    try:
        spin_until(executor, lambda: len(planner.states) >= 3, 10.0)
        planner.answer(0, 0.0, 0.5)  # stale: step 0 is long done
        spin_until(executor, lambda: sim.finished, 10.0)
    finally:
        teardown(sim, planner, executor)
    assert sim.finished and sim.rejected_commands == 1 and sim.fallback_steps == 1
    assert sim.stale_commands >= 1
    assert sim.world.log.fallback[1] and sim.world.log.commands[1].tolist() == [0.0, -0.5]
    assert all(math.isfinite(v) for c in sim.world.log.commands for v in c)


def test_realtime_mode_advances_on_the_wall_clock(ros_context) -> None:
    # Two episodes of 10 steps of 0.3 s at 10x: about 0.6 s of wall time.
    sim, planner, executor = make(
        ros_context,
        lambda step: (0.0, 0.25),
        mode="realtime",
        realtime_factor=10.0,
        command_timeout_s=0.5,
        num_episodes=2,
    )
    start = time.monotonic()
    try:
        spin_until(executor, lambda: sim.finished, 20.0)
        elapsed = time.monotonic() - start
        spin_until(executor, lambda: len(planner.clock) >= 22, 2.0)  # 11 per episode
    finally:
        teardown(sim, planner, executor)
    assert sim.finished and sim.episode == 1 and len(sim.episode_metrics) == 2
    assert 0.5 <= elapsed < 10.0
    accelerations = sim.world.log.command_array()[:, 1]
    assert (accelerations == 0.25).sum() >= 5  # the planner's command was applied
    assert sim.episode_metrics[1]["seed"] == 1
    # /clock keeps running across episodes.
    assert planner.clock == sorted(planner.clock) and planner.clock[-1] == pytest.approx(6.0)


def run_node(params: dict, tmp_path: Path, timeout: float = 60.0) -> subprocess.CompletedProcess:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({"sim_node": {"ros__parameters": params}}))
    return subprocess.run(
        [sys.executable, "-m", "sim_node.node", "--ros-args", "--params-file", str(path)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize(
    ("params", "key"),
    [
        ({"scenario": {"road": {"lane_widht": 4.0}}}, "scenario.road.lane_widht"),
        ({"scenario": {"traffic": {"num_vehicles": 2.5}}}, "scenario.traffic.num_vehicles"),
        ({"mode": "turbo"}, "mode"),
    ],
)
def test_invalid_params_exit_non_zero_naming_the_key(
    params: dict, key: str, tmp_path: Path, ros_domain
) -> None:
    result = run_node(params, tmp_path)
    assert result.returncode == EXIT_INVALID_PARAMS
    assert key in result.stderr + result.stdout


def test_node_process_runs_an_episode_and_exits_zero(tmp_path: Path, ros_domain) -> None:
    params = {
        "wait_for_peers_s": 0.0,
        "lockstep_timeout_s": 0.01,
        "scenario": {"episode": {"time_limit": 1.5}},
    }
    result = run_node(params, tmp_path)
    assert result.returncode == 0, result.stderr
    assert '"reason": "time_limit"' in result.stderr + result.stdout
    # The end-of-episode line's metrics are strict JSON: no merge in 1.5 s, so merge_time is
    # undefined, and that is null, not NaN.
    line = next(line for line in (result.stderr + result.stdout).splitlines()
                if "episode 0 ended" in line)

    def no_constants(name: str) -> None:
        raise ValueError(f"{name} is not JSON")

    metrics = json.loads(line[line.index("{"):], parse_constant=no_constants)
    assert metrics["merge_time"] is None and metrics["steps"] == 5
    assert metrics["success"] is False and metrics["reason"] == "time_limit"


def test_use_sim_time_under_a_namespace_and_another_name_runs_an_episode(ros_domain) -> None:
    """sim_node publishes /clock itself: with use_sim_time its timers must not wait for it
    (they once did, for good). The shipped params file applies as /car1/renamed too."""
    result = subprocess.run(
        [sys.executable, "-m", "sim_node.node", "--ros-args", "--params-file",
         "params/sim.yaml", "-r", "__ns:=/car1", "-r", "__node:=renamed",
         "-p", "use_sim_time:=true", "-p", "wait_for_peers_s:=0.0",
         "-p", "lockstep_timeout_s:=0.01", "-p", "scenario.episode.time_limit:=1.5"],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
        timeout=30)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    assert "[car1.renamed]" in output and '"steps": 5' in output, output


@pytest.mark.parametrize(("namespace", "ego_frame", "prefix"),
                         [(None, "ego", ""), ("/car1", "car1/ego", "car1/")])
def test_tf_odometry_and_markers_carry_the_namespaced_ego_frame(
        ros_context, namespace, ego_frame, prefix) -> None:
    """Every step: /tf has map -> <ns>/ego at the TrafficState's ego pose and stamp, ego_odom
    names the same child frame, and the markers' namespaces are prefixed per stack."""
    sim, planner, executor = make(ros_context, lambda step: (0.0, 0.0), namespace=namespace,
                                  lockstep_timeout_s=5.0)
    try:
        spin_until(executor, lambda: sim.finished and len(planner.tf) >= 10, 20.0)
        assert sim.finished
        assert len(planner.state_msgs) >= 10  # the episode's 10 steps (0 may race discovery)
        # One transform and one odometry per published step, paired by stamp.
        stamp = lambda m: (m.header.stamp.sec, m.header.stamp.nanosec)  # noqa: E731
        tf_by_stamp = {stamp(m.transforms[0]): m for m in planner.tf}
        odom_by_stamp = {stamp(m): m for m in planner.odom}
        for state in planner.state_msgs:
            tf, odom = tf_by_stamp[stamp(state)], odom_by_stamp[stamp(state)]
            (transform,) = tf.transforms
            assert transform.header.frame_id == "map"
            assert transform.child_frame_id == ego_frame == odom.child_frame_id
            assert transform.header.stamp == state.header.stamp == odom.header.stamp
            assert transform.transform.translation.x == pytest.approx(state.ego.x)
            assert transform.transform.translation.y == pytest.approx(state.ego.y)
            q = transform.transform.rotation
            yaw = math.atan2(2.0 * q.w * q.z, 1.0 - 2.0 * q.z * q.z)
            assert yaw == pytest.approx(state.ego.yaw, abs=1e-9)
        # The ego moves: the transform follows it (not a constant).
        first, last = planner.tf[0].transforms[0], planner.tf[-1].transforms[0]
        assert last.transform.translation.x > first.transform.translation.x + 1.0
        namespaces = {m.ns for m in planner.markers[-1].markers if m.action != Marker.DELETEALL}
        assert namespaces == {f"{prefix}ego", f"{prefix}vehicles", f"{prefix}road"}
    finally:
        teardown(sim, planner, executor)
