"""planner_node in an AV stack (issue 14 item 6): the ego from nav_msgs/Odometry (``ego_odom``),
the road from ``road.*`` parameters, commands also as ackermann_msgs/AckermannDriveStamped.

The real ``planner_node`` executable runs as its own process; this test is the "plain rclpy
script" around it: it publishes only ``ego_odom`` and ``traffic_state`` (no road_geometry, no
sim_node) and checks the commands it gets back by value: equal to the same planner's headless
commands on the simulator's observations, while the TrafficState's own ego field holds a
different, wrong vehicle (so the commands can only be right if the odometry was used).
Predictions: constant velocity in process, K = 64 (a plumbing test; ``SMALL_PLANNER``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("iann_mppi_msgs.msg")
pytest.importorskip("ackermann_msgs.msg")

from ackermann_msgs.msg import AckermannDriveStamped  # noqa: E402
from iann_mppi_msgs.msg import (  # noqa: E402
    ControlCommand,
    PlannerDiagnostics,
    TrafficState,
    VehicleState,  # noqa: E402
)
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_helpers import SMALL_PLANNER, spin_until  # noqa: E402

from iann_mppi_ros.core.config import ConfigError  # noqa: E402
from iann_mppi_ros.nodes.planner_node import planner_node_config  # noqa: E402
from iann_mppi_ros.nodes.predictor_probe import load_planner_node_config  # noqa: E402
from iann_mppi_ros.tools.stack.processes import Stack, executable, shipped_params  # noqa: E402
from sim_node import messages  # noqa: E402
from sim_node.config import SimConfig  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
OK = ControlCommand.STATUS_OK
STEPS = 12
DOMAIN_OFFSET = 29  # away from the session's domain and the other process tests
SEED = 0

pytestmark = pytest.mark.skipif(executable("planner_node") is None,
                                reason="the planner_node console script is not installed")


def road_parameters(world: TrafficWorld, reference_speed: float) -> dict[str, Any]:
    road = world.road
    return {"road.lane_centers_y": [float(y) for y in road.lane_centers_y],
            "road.lane_width": float(road.lane_width),
            "road.boundary_low_y": float(road.boundary_low_y),
            "road.boundary_high_y": float(road.boundary_high_y),
            "road.source_lane": int(road.source_lane),
            "road.target_lane": int(road.target_lane),
            "road.reference_speed": float(reference_speed)}


@dataclass
class Run:
    observations: list[Any]
    commands: list[ControlCommand]
    diagnostics: list[PlannerDiagnostics]
    ackermann: list[AckermannDriveStamped]
    overrides: dict[str, Any]
    fallback: ControlCommand | None = None
    recovered: ControlCommand | None = None
    log: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def wrong_ego() -> VehicleState:
    """A TrafficState ego that is not the ego: in odometry input its fields must be ignored."""
    return VehicleState(id=0, x=-40.0, y=4.0, yaw=0.08, speed=7.0, length=1.0, width=1.0,
                        lane_index=1)


class Localization(Node):
    """The plain script's node: a localization module and a perception module in one."""

    def __init__(self, context) -> None:
        super().__init__("av_stack_script", context=context)
        self.odom_pub = self.create_publisher(Odometry, "ego_odom", RELIABLE)
        self.state_pub = self.create_publisher(TrafficState, "traffic_state", RELIABLE)
        self.commands: list[ControlCommand] = []
        self.diagnostics: list[PlannerDiagnostics] = []
        self.ackermann: list[AckermannDriveStamped] = []
        self.create_subscription(ControlCommand, "control_command", self.commands.append, RELIABLE)
        self.create_subscription(PlannerDiagnostics, "planner_diagnostics",
                                 self.diagnostics.append, RELIABLE)
        self.create_subscription(AckermannDriveStamped, "ackermann_cmd", self.ackermann.append,
                                 RELIABLE)

    def publish(self, obs, clock_s: float, odometry: Odometry | None = None) -> None:
        self.odom_pub.publish(odometry or messages.odometry(obs, 0.0, clock_s, "map"))
        state = messages.traffic_state(obs, clock_s, "map")
        state.ego = wrong_ego()
        self.state_pub.publish(state)

    def command(self, step: int) -> ControlCommand | None:
        return next((c for c in self.commands if c.step == step), None)


@pytest.fixture(scope="module")
def run(tmp_path_factory, ros_domain) -> Run:
    from rclpy.context import Context

    world = TrafficWorld(SimConfig())
    obs = world.reset(SEED, "probabilistic")
    overrides = {**SMALL_PLANNER, "node.torch_threads": 1, "node.input": "odometry",
                 "node.publish_ackermann": True, "node.lockstep_input_timeout_s": 0.5,
                 "planner.seed": SEED, **road_parameters(world, obs.reference_speed)}
    stack = Stack(log_dir=tmp_path_factory.mktemp("odometry") / "logs",
                  domain_id=ros_domain + DOMAIN_OFFSET)
    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    script = Localization(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(script)
    result = Run([], [], [], [], overrides)
    try:
        planner = stack.start("planner_node", "planner_node", overrides,
                              params_file=shipped_params("planner_node"))
        assert spin_until(executor, lambda: script.odom_pub.get_subscription_count() > 0
                          and script.state_pub.get_subscription_count() > 0
                          and script.count_publishers("/control_command") > 0, 60.0), \
            planner.log_tail()
        spin_until(executor, lambda: False, 0.5)  # the other endpoints match a moment later
        dt = world.config.episode.dt
        for _ in range(STEPS):
            result.observations.append(obs)
            script.publish(obs, dt * obs.step)
            assert spin_until(executor, lambda s=obs.step: script.command(s), 20.0), \
                planner.log_tail()
            command = script.command(obs.step)
            obs, _ = world.step((command.steering_angle, command.acceleration))
        # A NaN odometry for the next state: rejected, counted, and the state, whose odometry
        # it was, answered at once by the fallback with the reason.
        bad = messages.odometry(obs, 0.0, dt * obs.step, "map")
        bad.pose.pose.position.x = math.nan
        script.publish(obs, dt * obs.step, odometry=bad)
        assert spin_until(executor, lambda s=obs.step: script.command(s), 10.0)
        result.fallback = script.command(obs.step)
        # The next step with a valid odometry is planned again.
        obs, _ = world.step((0.0, 0.0))
        script.publish(obs, dt * obs.step)
        assert spin_until(executor, lambda s=obs.step: script.command(s), 10.0)
        result.recovered = script.command(obs.step)
        result.extra["recovered_obs"] = obs
        spin_until(executor, lambda: len(script.diagnostics) >= STEPS + 2
                   and len(script.ackermann) >= STEPS + 2, 5.0)
    finally:
        stack.stop_all()
        result.log = planner.log_tail(60)
        executor.shutdown()
        script.destroy_node()
        context.try_shutdown()
    result.commands = list(script.commands)
    result.diagnostics = list(script.diagnostics)
    result.ackermann = list(script.ackermann)
    return result


def test_commands_equal_the_headless_planner_on_the_odometry_ego(run: Run) -> None:
    import torch

    from iann_mppi_ros.core.planner import IannMppiPlanner

    planned = run.commands[:STEPS]
    assert [c.step for c in planned] == list(range(STEPS)), run.log
    assert all(c.status == OK for c in planned), [c.status_text for c in planned]
    config = load_planner_node_config(shipped_params("planner_node"), run.overrides)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        headless = IannMppiPlanner(config.planner)  # constant velocity, as predictor.model cv
        expected = [headless.plan(obs) for obs in run.observations]
    finally:
        torch.set_num_threads(threads)
    for command, result in zip(planned, expected, strict=True):
        assert command.steering_angle == pytest.approx(result.steering, abs=1e-6)
        assert command.acceleration == pytest.approx(result.acceleration, abs=1e-6)
    # Not a trivial constant: the merge planner steers and changes speed over these steps.
    assert len({round(c.acceleration, 6) for c in planned}) > 1


def test_ackermann_commands_mirror_the_control_commands(run: Run) -> None:
    by_stamp = {(a.header.stamp.sec, a.header.stamp.nanosec): a for a in run.ackermann}
    dt = 0.3
    for command, obs in zip(run.commands[:STEPS], run.observations, strict=True):
        drive = by_stamp[(command.header.stamp.sec, command.header.stamp.nanosec)]
        assert drive.header.frame_id == "base_link"
        assert drive.drive.steering_angle == np.float32(command.steering_angle)
        assert drive.drive.acceleration == np.float32(command.acceleration)
        speed = max(0.0, float(obs.ego_state[3]) + command.acceleration * dt)
        assert drive.drive.speed == np.float32(speed)
        assert drive.drive.jerk == 0.0 and drive.drive.steering_angle_velocity == 0.0


def test_nan_odometry_is_rejected_counted_and_never_propagated(run: Run) -> None:
    fallback, recovered = run.fallback, run.recovered
    assert fallback is not None and recovered is not None
    assert fallback.status == ControlCommand.STATUS_FALLBACK_INVALID_INPUT
    assert fallback.status_text == ("rejected ego_odom for this state's stamp: Odometry pose or "
                                    "twist has NaN or inf")
    assert (fallback.steering_angle, fallback.acceleration) == (0.0, -0.5)
    assert recovered.status == OK and math.isfinite(recovered.acceleration)
    last = {d.step: d for d in run.diagnostics}
    assert last[STEPS - 1].rejected_messages == 0
    assert last[fallback.step].rejected_messages == 1
    assert last[recovered.step].rejected_messages == 1
    assert all(math.isfinite(c.steering_angle) and math.isfinite(c.acceleration)
               for c in run.commands)


@pytest.mark.parametrize(
    ("values", "key"),
    [
        ({"node": {"input": "odometry"}}, "road.lane_centers_y"),  # no road: refused
        ({"road": {"lane_centers_y": [0.0, 4.0]}}, "road.lane_centers_y"),  # ignored: refused
        ({"node": {"input": "odometry"}, "road": {"lane_centers_y": [4.0, 0.0]}},
         "road.lane_centers_y"),
        ({"node": {"input": "odometry"}, "road": {"lane_centers_y": [0.0, 4.0],
                                                   "target_lane": 2}}, "road.target_lane"),
        ({"node": {"input": "odometry"}, "road": {"lane_centers_y": [0.0, 4.0],
                                                   "boundary_high_y": 3.0}},
         "road.boundary_high_y"),
        ({"node": {"input": "lidar"}}, "node.input"),
        ({"node": {"odometry_max_age_s": 0.0}}, "node.odometry_max_age_s"),
    ],
)
def test_invalid_input_parameters_name_the_key(values: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        planner_node_config(values)
    assert err.value.key == key


def test_road_parameters_give_the_simulators_road() -> None:
    world = TrafficWorld(SimConfig())
    values = {"node": {"input": "odometry"}, "road": {"lane_centers_y": [0.0, 4.0]}}
    assert planner_node_config(values).road.geometry() == world.road


def test_odometry_without_a_road_stops_the_process_naming_the_key(tmp_path: Path,
                                                                  ros_domain) -> None:
    stack = Stack(log_dir=tmp_path, domain_id=ros_domain + DOMAIN_OFFSET + 1)
    node = stack.start("planner_node", "planner_node", {"node.input": "odometry"},
                       params_file=shipped_params("planner_node"))
    deadline = time.monotonic() + 60.0
    while node.returncode is None and time.monotonic() < deadline:
        time.sleep(0.1)
    stack.stop_all()
    assert node.returncode == 2
    assert "parameter 'road.lane_centers_y'" in node.log_tail(40)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda m: setattr(m.header, "frame_id", "odom"), "frame_id 'odom' is not 'map'"),
        (lambda m: setattr(m.pose.pose.orientation, "w", 0.5), "not a unit quaternion"),
        (lambda m: setattr(m.twist.twist.linear, "x", math.inf), "NaN or inf"),
        (lambda m: setattr(m.twist.twist.linear, "x", 250.0), "out of range"),
        (lambda m: setattr(m.pose.pose.position, "y", -2e6), "out of range"),
        (lambda m: setattr(m.header.stamp, "nanosec", 1_000_000_000), "stamp"),
    ],
)
def test_odometry_validation_rejects_with_a_reason(change, reason: str) -> None:
    from iann_mppi_ros.ros import inputs as ros_in

    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    good = messages.odometry(obs, 0.0, 1.5, "map")
    ego = ros_in.ego_from_odometry(good, "map")
    assert (ego.stamp_s, ego.x, ego.y, ego.speed) == pytest.approx(
        (1.5, *obs.ego_state[[0, 1, 3]]))
    assert ego.yaw == pytest.approx(obs.ego_state[2], abs=1e-12)
    change(good)
    with pytest.raises(ros_in.MessageRejected, match=reason):
        ros_in.ego_from_odometry(good, "map")


# -- stamp order, future stamps and reversing (issue 26 item 1), on the node in process --------
@pytest.fixture(params=["lockstep", "realtime"])
def odometry_planner(request, ros_context):
    """An odometry-input planner_node (``node.mode`` from the param), its command publisher a
    Spy: ``(node, world, obs)``. Payloads go straight to its raw-data callbacks."""
    from ros_helpers import Spy, parameters

    from iann_mppi_ros.nodes.planner_node import PlannerNode

    world = TrafficWorld(SimConfig())
    obs = world.reset(SEED, "probabilistic")
    values = {**SMALL_PLANNER, "node.input": "odometry", "node.mode": request.param,
              **road_parameters(world, obs.reference_speed)}
    node = PlannerNode(context=ros_context, use_global_arguments=False,
                       parameter_overrides=parameters(values))
    node.command_pub = Spy()
    yield node, world, obs
    node.close()
    node.destroy_node()


def _feed(node, obs, clock_s: float, odometry: Odometry | None = None) -> ControlCommand:
    """Odometry (default: the true one at ``clock_s``), then the TrafficState; the command
    answering it (realtime: after one planning tick)."""
    from rclpy.serialization import serialize_message

    sent = len(node.command_pub.messages)
    odometry = odometry or messages.odometry(obs, 0.0, clock_s, "map")
    node._on_odometry_data(serialize_message(odometry))
    state = messages.traffic_state(obs, clock_s, "map")
    state.ego = wrong_ego()
    node._on_state_data(serialize_message(state))
    if node.config.node.mode == "realtime":
        node._on_realtime_tick()
    answers = [c for c in node.command_pub.messages[sent:] if c.step == obs.step]
    assert len(answers) == 1, [(c.step, c.status_text) for c in node.command_pub.messages]
    return answers[0]


def _shifted(obs, clock_s: float, dx: float = 0.0, speed: float | None = None) -> Odometry:
    odometry = messages.odometry(obs, 0.0, clock_s, "map")
    odometry.pose.pose.position.x += dx
    if speed is not None:
        odometry.twist.twist.linear.x = speed
    return odometry


def test_future_odometry_is_rejected_and_never_planned_on(odometry_planner) -> None:
    node, world, obs = odometry_planner
    dt = world.config.episode.dt
    assert _feed(node, obs, 0.0).status == OK
    # Stamped 100 s ahead, 30 m off, then the localization stops.
    obs, _ = world.step((0.0, 0.0))
    answer = _feed(node, obs, dt, odometry=_shifted(obs, dt + 100.0, dx=30.0))
    assert answer.status == ControlCommand.STATUS_FALLBACK_INVALID_INPUT
    assert "100.000 s ahead" in answer.status_text and "odometry_max_future_s" in answer.status_text
    assert node.rejected_messages == 1
    assert node.odometry.latest is None  # dropped: the next states cannot use it
    # The following states have no odometry of their own: none of them is planned (lockstep:
    # they wait, each superseded one is answered by the fallback; realtime: stale).
    from rclpy.serialization import serialize_message

    answers = []
    for k in range(2, 10):
        obs, _ = world.step((0.0, 0.0))
        sent = len(node.command_pub.messages)
        state = messages.traffic_state(obs, k * dt, "map")
        node._on_state_data(serialize_message(state))
        if node.config.node.mode == "realtime":
            node._on_realtime_tick()
        answers += node.command_pub.messages[sent:]
    assert answers and all(c.status != OK for c in answers), [c.status_text for c in answers]
    # A valid odometry again: planned again.
    obs, _ = world.step((0.0, 0.0))
    assert _feed(node, obs, 10 * dt).status == OK


def test_an_older_odometry_never_replaces_the_held_one(odometry_planner) -> None:
    node, world, obs = odometry_planner
    dt = world.config.episode.dt
    assert _feed(node, obs, 0.0).status == OK
    obs, _ = world.step((0.0, 0.0))
    right = messages.odometry(obs, 0.0, dt, "map")
    from rclpy.serialization import serialize_message

    node._on_odometry_data(serialize_message(right))
    stale = _shifted(obs, dt - 10.0, dx=30.0)  # 10 s older, sent after the right one
    node._on_odometry_data(serialize_message(stale))
    assert node.rejected_messages == 1
    assert node.odometry.latest.stamp_s == pytest.approx(dt)
    assert node.odometry.latest.x == pytest.approx(obs.ego_state[0])
    state = messages.traffic_state(obs, dt, "map")
    state.ego = wrong_ego()
    node._on_state_data(serialize_message(state))
    if node.config.node.mode == "realtime":
        node._on_realtime_tick()
    answer = node.command_pub.messages[-1]
    assert (answer.step, answer.status) == (1, OK)
    assert node.history.observation(node.road, None).ego_state[0] == pytest.approx(
        obs.ego_state[0])


def test_a_state_whose_odometry_never_comes_falls_back_after_the_timeout(ros_context) -> None:
    from rclpy.serialization import serialize_message
    from ros_helpers import Spy, parameters

    from iann_mppi_ros.nodes.planner_node import PlannerNode

    world = TrafficWorld(SimConfig())
    obs = world.reset(SEED, "probabilistic")
    values = {**SMALL_PLANNER, "node.input": "odometry", "node.lockstep_input_timeout_s": 0.2,
              **road_parameters(world, obs.reference_speed)}
    node = PlannerNode(context=ros_context, use_global_arguments=False,
                       parameter_overrides=parameters(values))
    node.command_pub = Spy()
    try:
        node._on_state_data(serialize_message(messages.traffic_state(obs, 0.0, "map")))
        node._on_watchdog()
        assert node.command_pub.messages == []  # waiting for its odometry
        time.sleep(0.3)
        node._on_watchdog()
        (answer,) = node.command_pub.messages
        assert answer.status == ControlCommand.STATUS_FALLBACK_INVALID_INPUT
        assert "no ego_odom for this state's stamp within 0.2 s" in answer.status_text
    finally:
        node.close()
        node.destroy_node()


def test_odometry_track_restarts_after_older_ones_in_a_row() -> None:
    from iann_mppi_ros.ros import inputs as ros_in

    track = ros_in.OdometryTrack()
    assert track.add(ros_in.EgoOdometry(100.0, 0.0, 0.0, 0.0, 1.0)) is False
    for k in range(1, ros_in.RESTART_AFTER_DISORDERED):
        with pytest.raises(ros_in.MessageRejected, match=f"older than the one held.*{k} in a row"):
            track.add(ros_in.EgoOdometry(float(k), 0.0, 0.0, 0.0, 1.0))
        assert track.latest.stamp_s == 100.0
    # A restarted localization: the third older one in a row starts the track again.
    assert track.add(ros_in.EgoOdometry(5.0, 0.0, 0.0, 0.0, 1.0)) is True
    assert track.latest.stamp_s == 5.0
    assert track.add(ros_in.EgoOdometry(5.0, 1.0, 0.0, 0.0, 1.0)) is False  # equal: re-sent


def test_reversing_odometry_is_refused_and_answered(odometry_planner) -> None:
    node, world, obs = odometry_planner
    dt = world.config.episode.dt
    assert _feed(node, obs, 0.0).status == OK
    obs, _ = world.step((0.0, 0.0))
    held = node.odometry.latest
    answer = _feed(node, obs, dt, odometry=_shifted(obs, dt, speed=-50.0))
    assert node.rejected_messages == 1
    assert node.odometry.latest == held  # never used
    if node.config.node.mode == "lockstep":  # its state is answered at once, with the reason
        assert answer.status == ControlCommand.STATUS_FALLBACK_INVALID_INPUT
        assert "reversing" in answer.status_text and "-50" in answer.status_text
    else:  # realtime plans on the latest valid odometry, 0.3 s old (< odometry_max_age_s)
        assert answer.status == OK
        assert node.history.observation(node.road, None).ego_state[3] == pytest.approx(
            held.speed)
    # Sensor noise around standstill is accepted as it is.
    obs, _ = world.step((0.0, 0.0))
    assert _feed(node, obs, 2 * dt, odometry=_shifted(obs, 2 * dt, speed=-0.2)).status == OK


@pytest.mark.parametrize("speed", [-50.0, -0.51])
def test_reversing_speed_is_rejected_with_its_minimum(speed: float) -> None:
    from iann_mppi_ros.ros import inputs as ros_in

    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    odometry = messages.odometry(obs, 0.0, 0.3, "map")
    odometry.twist.twist.linear.x = speed
    with pytest.raises(ros_in.MessageRejected, match=r"reversing.*from -0\.5 m/s"):
        ros_in.ego_from_odometry(odometry, "map")
    odometry.twist.twist.linear.x = ros_in.MIN_ODOMETRY_SPEED_MPS
    assert ros_in.ego_from_odometry(odometry, "map").speed == ros_in.MIN_ODOMETRY_SPEED_MPS
