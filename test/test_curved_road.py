"""The curved road: sim_node's world on a bent reference line (sim_node/curved_road.py), the
planner's road frame (ros/road_frame.py: Frenet conversions, ego reference point, frames)
and a closed-loop merge through planner_node's Frenet path with sim_node publishing in map."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("iann_mppi_msgs.msg")

from iann_mppi_msgs.msg import ControlCommand, TrafficState  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from ros_helpers import LATCHED, RELIABLE, spin_until  # noqa: E402

from iann_mppi_ros.core.bicycle_model import BicycleParams  # noqa: E402
from iann_mppi_ros.core.config import ConfigError  # noqa: E402
from iann_mppi_ros.core.reference_line import ReferenceLine  # noqa: E402
from iann_mppi_ros.nodes.planner_node import planner_node_config  # noqa: E402
from iann_mppi_ros.ros.inputs import EgoOdometry, MessageRejected  # noqa: E402
from iann_mppi_ros.ros.road_frame import (  # noqa: E402
    RoadFrame,
    RoadFrameSettings,
    TransformLookup,
    path_line,
)
from iann_mppi_ros.tools.stack.processes import Stack, executable, shipped_params  # noqa: E402
from sim_node import messages  # noqa: E402
from sim_node.config import SimConfig  # noqa: E402
from sim_node.curved_road import CurvedRoadConfig, reference_line  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

DOMAIN_OFFSET = 61  # away from the session's domain and the other process tests
CURVED = CurvedRoadConfig(enabled=True)  # 10 m straight, 100 m left bend of 100 m radius
SEED, BEHAVIOR = 1, "cooperative"
LOOP_SEED = 0  # merges at 21.3 s, 60 m into the road (the headless run: 20.7 s straight)


# -- the simulator's world --------------------------------------------------------------------
def test_the_bend_acts_on_the_ego_and_not_on_the_traffic():
    line = reference_line(CURVED)
    assert line.curvature(np.array([60.0]))[0] == pytest.approx(0.01, rel=0.01)
    straight, curved = TrafficWorld(SimConfig()), TrafficWorld(SimConfig(), line)
    a, b = straight.reset(SEED, BEHAVIOR), curved.reset(SEED, BEHAVIOR)
    for _ in range(40):  # 12 s, into the bend, without steering
        a, _ = straight.step((0.0, 0.0))
        b, status = curved.step((0.0, 0.0))
    # Straight: the ego stays on its lane centre; bent: it leaves the bend on the outside
    # (to the right of a left bend), its heading behind the line's.
    assert a.ego_state[1] == pytest.approx(0.0, abs=1e-9)
    assert b.ego_state[1] < -1.0 and b.ego_state[2] < -0.05
    # The traffic follows its lanes as on the straight road: the same states.
    np.testing.assert_allclose(b.vehicle_states, a.vehicle_states, atol=1e-9)


def test_published_states_are_the_world_bent_along_the_line():
    line = reference_line(CURVED)
    world = TrafficWorld(SimConfig(), line)
    obs = world.reset(SEED, BEHAVIOR)
    for _ in range(60):
        obs, _ = world.step((0.02, 0.0))
    msg = messages.traffic_state_in_map(obs, line, 18.0, "map")
    rows = np.array([[v.x, v.y, v.yaw, v.speed] for v in [msg.ego, *msg.vehicles]])
    world_rows = np.concatenate([obs.ego_state[None], obs.vehicle_states])
    np.testing.assert_allclose(line.to_frenet(rows), world_rows, atol=1e-6)
    assert msg.vehicles[-1].y > 20.0  # the platoon's front car is well into the bend
    assert [v.lane_index for v in msg.vehicles] == [obs.road.lane_of(s[1])
                                                    for s in obs.vehicle_states]
    path = messages.reference_path(line, 0.0, "map", 1.0, 50.0)
    again = path_line(path, "map", 5.0)
    # The planner's spline through the path (5 m knots) is the simulator's line (2 m knots),
    # s shifted by the path's margin; their curvatures differ only where the bend starts and
    # ends (a curvature step, smoothed over a knot interval each), their points by < 1 cm.
    s = np.linspace(0.0, line.length, 60)
    np.testing.assert_allclose(again.point(s + 50.0), line.point(s), atol=1e-2)
    inside = np.linspace(30.0, 90.0, 30)  # the splines ring for a few knots after a step
    np.testing.assert_allclose(again.curvature(inside + 50.0), line.curvature(inside),
                               atol=1e-4)


# -- the planner's road frame -----------------------------------------------------------------
def test_road_frame_parameters_are_validated_naming_the_key():
    with pytest.raises(ConfigError, match="road_frame.reference_line.*inprocess"):
        planner_node_config({"road_frame": {"reference_line": "path_topic"},
                             "predictor": {"mode": "service"}})
    with pytest.raises(ConfigError, match="road_frame.points_x"):
        planner_node_config({"road_frame": {"reference_line": "points", "points_x": [0.0],
                                            "points_y": [0.0]}})
    with pytest.raises(ConfigError, match="road_frame.lanelet2_map.*required"):
        planner_node_config({"road_frame": {"reference_line": "lanelet2"}})
    with pytest.raises(ConfigError, match="road.lane_centers_y.*Lanelet2"):
        planner_node_config({"node": {"input": "odometry"}, "road": {"lane_centers_y": [0, 4]},
                             "road_frame": {"reference_line": "lanelet2", "lanelet2_map": "m",
                                            "lanelet2_route": [1]}})
    with pytest.raises(ConfigError, match="road_frame.ego_reference"):
        planner_node_config({"road_frame": {"ego_reference": "front_axle"}})
    config = planner_node_config({"road_frame": {"reference_line": "points",
                                                 "points_x": [0.0, 50.0],
                                                 "points_y": [0.0, 0.0]}})
    assert config.road_frame.frenet and config.road_frame.ego_reference == "center"
    assert not planner_node_config({}).road_frame.frenet


def test_rear_axle_odometry_is_the_box_centre_l_r_ahead_and_the_path_comes_back():
    params = BicycleParams(l_f=1.2, l_r=1.6)
    frame = RoadFrame(RoadFrameSettings(ego_reference="rear_axle"), "map", params)
    odometry = EgoOdometry(1.0, 10.0, 5.0, 0.5 * math.pi, 2.0)
    centre = frame.odometry_in_frame(odometry, "map")
    assert (centre.x, centre.y, centre.yaw) == pytest.approx((10.0, 6.6, 0.5 * math.pi))
    path = Path()
    path.header.frame_id = "map"
    path.poses = messages.reference_path(ReferenceLine([[10.0, 6.6], [10.0, 20.0]], 2.0),
                                         0.0, "map", 1.0, 0.0).poses[:1]
    frame.path_to_map(path)
    position = path.poses[0].pose.position
    assert (position.x, position.y) == pytest.approx((10.0, 5.0))
    explicit = RoadFrame(RoadFrameSettings(ego_reference="rear_axle", rear_axle_to_center_m=1.0),
                         "map", params)
    assert explicit.odometry_in_frame(odometry, "map").y == pytest.approx(6.0)


def test_inputs_in_another_frame_are_refused_naming_it_without_tf2():
    lookup = TransformLookup(None) if _no_tf2() else None
    frame = RoadFrame(RoadFrameSettings(reference_line="path_topic"), "map", BicycleParams(),
                      lookup)
    frame.set_line(reference_line(CURVED), None)
    world = TrafficWorld(SimConfig())
    msg = messages.traffic_state(world.reset(0, BEHAVIOR), 0.0, "odom")
    with pytest.raises(MessageRejected, match="frame_id 'odom' is not 'map'"):
        frame.state_to_frenet(msg, world.road)
    if lookup is not None:
        with pytest.raises(MessageRejected, match="tf2_ros is not importable"):
            frame.odometry_in_frame(EgoOdometry(0.0, 0.0, 0.0, 0.0, 1.0), "odom")


def _no_tf2() -> bool:
    try:
        import tf2_ros  # noqa: F401
    except ImportError:
        return True
    return False


def test_frenet_conversion_of_a_traffic_state_and_the_steering_feedforward():
    line = reference_line(CURVED)
    frame = RoadFrame(RoadFrameSettings(reference_line="path_topic"), "map", BicycleParams())
    frame.set_line(line, None)
    world = TrafficWorld(SimConfig(), line)
    obs = world.reset(SEED, BEHAVIOR)
    for _ in range(50):
        obs, _ = world.step((0.03, 0.0))
    frenet = frame.state_to_frenet(messages.traffic_state_in_map(obs, line, 15.0, "map"),
                                   obs.road)
    assert frenet.header.frame_id == "map"
    got = np.array([[v.x, v.y, v.yaw, v.speed] for v in [frenet.ego, *frenet.vehicles]])
    np.testing.assert_allclose(got, np.concatenate([obs.ego_state[None], obs.vehicle_states]),
                               atol=1e-6)
    # In the bend (curvature 0.01) the feedforward is about atan(L kappa) on top of the plan.
    ego = np.array([60.0, 0.0, 0.0, 2.5])
    assert frame.steering(0.0, ego) == pytest.approx(math.atan(2.8 * 0.01), rel=0.02)
    assert frame.steering(0.05, ego) == pytest.approx(0.05 + math.atan(2.8 * 0.01), abs=2e-3)
    assert frame.steering(0.05, np.array([-50.0, 0.0, 0.0, 2.5])) == pytest.approx(0.05)


# -- closed loop through planner_node ---------------------------------------------------------
def headless_curved_episode(seed: int) -> list[float]:
    """The steering commands of one episode on the curved road without ROS."""
    import torch

    from iann_mppi_ros.core.reference_line import curvature_steering
    from iann_mppi_ros.planning import planner_from_params

    torch.set_num_threads(1)
    line = reference_line(CURVED)
    planner = planner_from_params(shipped_params("planner_node"), {
        "predictor": {"model": "cv"}, "planner": {"device": "cpu", "seed": seed}})
    world = TrafficWorld(SimConfig(), line)
    obs = world.reset(seed, BEHAVIOR)
    planner.reset(seed)
    steering = []
    while not world.status.done:
        plan = planner.plan(obs)
        kappa = line.curvature(np.array(obs.ego_state[0]))
        steering.append(float(curvature_steering(plan.steering, obs.ego_state, kappa,
                                                 planner.config.bicycle)))
        obs, _ = world.step((steering[-1], plan.acceleration))
    return steering


class Listener(Node):
    def __init__(self, context) -> None:
        super().__init__("curved_listener", context=context)
        self.states: list[TrafficState] = []
        self.commands: list[ControlCommand] = []
        self.paths: list[Path] = []
        self.reference: list[Path] = []
        self.create_subscription(TrafficState, "traffic_state", self.states.append, RELIABLE)
        self.create_subscription(ControlCommand, "control_command", self.commands.append,
                                 RELIABLE)
        self.create_subscription(Path, "planned_path", self.paths.append, RELIABLE)
        self.create_subscription(Path, "reference_path", self.reference.append, LATCHED)


def run_loop(tmp_path, domain_id: int, planner_overrides: dict,
             sim_overrides: dict) -> tuple[dict, Listener]:
    """One lockstep episode of sim_node (curved road) and planner_node (cv, in process): the
    episode's metrics from sim_node's last line and what the listener heard."""
    from rclpy.context import Context

    stack = Stack(log_dir=tmp_path / "logs", domain_id=domain_id)
    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    listener = Listener(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(listener)
    try:
        planner = stack.start("planner_node", "planner_node", {
            "predictor.model": "cv", "planner.device": "cpu", "planner.seed": LOOP_SEED,
            "node.torch_threads": 1, **planner_overrides},
            params_file=shipped_params("planner_node"))
        # The listener must hear planner_node's outputs from the first step: wait until its
        # subscriptions have matched the planner's publishers (discovery can take seconds on
        # a loaded machine; sim_node only waits for its own subscribers).
        spin_until(executor, lambda: listener.count_publishers("control_command") >= 1
                   and listener.count_publishers("planned_path") >= 1, 60.0)
        assert listener.count_publishers("control_command") >= 1, planner.log_tail()
        sim = stack.start("sim_node", "sim_node", {
            "seed": LOOP_SEED, "behavior": BEHAVIOR, "wait_for_peers_s": 60.0,
            "min_subscribers": 2, "curved_road.enabled": True, **sim_overrides},
            params_file=shipped_params("sim_node"))
        deadline = time.monotonic() + 240.0
        while sim.returncode is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            assert planner.returncode is None, planner.log_tail()
        assert sim.returncode == 0, sim.log_tail()
        spin_until(executor, lambda: len(listener.paths) >= len(listener.commands), 2.0)
    finally:
        stack.stop_all()
        executor.shutdown()
        listener.destroy_node()
        context.try_shutdown()
    ended = [line for line in sim.log_path.read_text().splitlines() if "ended: {" in line]
    assert ended, sim.log_tail()
    metrics = json.loads(ended[-1].split("ended: ", 1)[1])
    metrics["logs"] = planner.log_tail(40)
    return metrics, listener


@pytest.mark.skipif(executable("sim_node") is None, reason="console scripts not installed")
def test_closed_loop_merge_on_the_curved_road(tmp_path, ros_domain):
    """sim_node on the bent road publishing in map, planner_node planning in the Frenet frame
    of sim_node's reference_path: the ego merges without a collision or fallback, following
    the bend with the curvature feedforward, and planned_path comes back in map."""
    metrics, listener = run_loop(tmp_path, ros_domain + DOMAIN_OFFSET,
                                 {"road_frame.reference_line": "path_topic"}, {})
    assert metrics["success"] and not metrics["collision"], json.dumps(metrics)
    assert metrics["planner_fallback_steps"] == 0 and metrics["fallback_steps"] == 0, metrics
    # The road turned under the episode: the ego's map heading follows the bend.
    line = reference_line(CURVED)
    last = listener.states[-1].ego
    s_end = line.to_frenet(np.array([last.x, last.y, last.yaw, last.speed]))[0]
    assert s_end > 20.0 and last.yaw > 0.1
    # The same episode without ROS, the planner's steering plus the feedforward on the
    # simulator's own line: planner_node's Frenet path (states through map and back, its own
    # spline through reference_path) gives the same commands up to float and fit noise.
    headless = headless_curved_episode(LOOP_SEED)
    commands = sorted(listener.commands, key=lambda c: c.step)
    assert abs(metrics["steps"] - len(headless)) <= 3, (metrics["steps"], len(headless))
    # Compared step by step (a command the listener missed must not shift the others).
    pairs = [(c.steering_angle, headless[c.step]) for c in commands if c.step < min(40, len(
        headless))]
    assert len(pairs) >= 30, (len(pairs), metrics["logs"])
    got, want = np.array(pairs).T
    # Usually within 0.01 rad RMS; on a loaded machine runs differed by up to 0.05 rad RMS
    # (they merged in the same number of steps), so the bound is loose; the step count above
    # and the feedforward check below catch a missing or wrong feedforward (without it the
    # merge takes twice as long).
    assert np.sqrt(np.mean((got - want) ** 2)) < 0.08, metrics["logs"]
    # The planner's steering is bounded by planner.steering_max (0.1 rad); the feedforward
    # on top of it is not (on this bend about atan(2.8 / 100) = 0.028 rad).
    assert max(c.steering_angle for c in commands) > 0.1
    # planned_path in map: its first pose is the ego of that step, in map.
    by_step = {int(m.step): m.ego for m in listener.states}
    assert listener.paths and listener.reference
    for path in listener.paths[-5:]:
        assert path.header.frame_id == "map"
        stamp = path.header.stamp.sec + 1e-9 * path.header.stamp.nanosec
        ego = by_step[round(stamp / 0.3)]
        first = path.poses[0].pose.position
        assert math.hypot(first.x - ego.x, first.y - ego.y) < 0.05


@pytest.mark.skipif(executable("sim_node") is None, reason="console scripts not installed")
def test_closed_loop_merge_on_a_lanelet2_road_with_odometry_input(tmp_path, ros_domain):
    """planner_node with its road from the committed Lanelet2 map and route (two 3.5 m lanes
    along an 80 m left bend), the ego from ego_odom (the rear axle, base_link) and the traffic
    from traffic_state, both in map; sim_node bends its world along the same line (3.5 m
    lanes). The ego merges; the road is the map's, not road_geometry (not subscribed)."""
    pytest.importorskip("lanelet2")
    from pathlib import Path

    lanelet_map = Path(__file__).resolve().parent / "data/curved_two_lanes.osm"
    route, origin = [1673, 1674, 1675], (49.0, 8.4)  # the right lane (test_lanelet2_road.py)
    v_ref = TrafficWorld(SimConfig()).reset(LOOP_SEED, BEHAVIOR).reference_speed
    metrics, listener = run_loop(tmp_path, ros_domain + DOMAIN_OFFSET + 1, {
        "node.input": "odometry", "road.source_lane": 0, "road.target_lane": 1,
        "road.reference_speed": float(v_ref),
        "road_frame.reference_line": "lanelet2", "road_frame.lanelet2_map": str(lanelet_map),
        "road_frame.lanelet2_route": route,
        "road_frame.lanelet2_origin_lat": origin[0], "road_frame.lanelet2_origin_lon": origin[1],
        "road_frame.ego_reference": "center"}, {
        "curved_road.straight_before_m": 20.0})  # the map's shape
    assert metrics["success"] and not metrics["collision"], json.dumps(metrics)
    assert metrics["planner_fallback_steps"] == 0 and metrics["fallback_steps"] == 0, metrics
    last = listener.states[-1].ego
    assert last.yaw > 0.2  # well into the bend


def test_planner_node_holds_a_state_until_the_reference_path_and_refuses_other_frames(
        ros_context):
    """In process: a state before reference_path waits for it (lockstep) and is planned when
    it comes, planned_path back in map at the ego; an unusable path is rejected and counted; a state
    in another frame is refused naming it (no tf2_ros here)."""
    from ros_helpers import SMALL_PLANNER, Peer, parameters

    from iann_mppi_ros.nodes.planner_node import PlannerNode

    line = reference_line(CURVED)
    planner = PlannerNode(context=ros_context, use_global_arguments=False,
                          parameter_overrides=parameters({
                              **SMALL_PLANNER, "road_frame.reference_line": "path_topic"}))
    peer = Peer(ros_context)
    path_pub = peer.create_publisher(Path, "reference_path", LATCHED)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(planner)
    executor.add_node(peer)
    try:
        peer.wait_for_subscribers(executor)
        world = TrafficWorld(SimConfig(), line)
        obs = world.reset(SEED, BEHAVIOR)
        for _ in range(20):  # into the bend
            obs, _ = world.step((0.0285, 0.0))
        peer.publish_road(obs.road, obs.reference_speed)
        state = messages.traffic_state_in_map(obs, line, 0.3 * obs.step, "map")
        peer.state_pub.publish(state)
        spin_until(executor, lambda: False, 0.5)
        assert not peer.commands_for(obs.step)  # held: no line yet
        bad = messages.reference_path(line, 0.0, "map", 1.0, 0.0)
        bad.poses = bad.poses[:1]
        path_pub.publish(bad)
        spin_until(executor, lambda: planner.rejected_messages > 0, 5.0)
        assert planner.rejected_messages == 1 and not peer.commands_for(obs.step)
        path_pub.publish(messages.reference_path(line, 0.0, "map", 1.0, 100.0))
        assert spin_until(executor, lambda: peer.commands_for(obs.step), 10.0)
        command = peer.commands_for(obs.step)[0]
        assert command.status == ControlCommand.STATUS_OK
        assert planner.road_frame.line is not None
        assert spin_until(executor, lambda: peer.paths, 5.0)
        first = peer.paths[-1].poses[0].pose.position
        assert math.hypot(first.x - state.ego.x, first.y - state.ego.y) < 0.05
        # The next state in another frame: refused, the frame named.
        obs, _ = world.step((command.steering_angle, command.acceleration))
        other = messages.traffic_state_in_map(obs, line, 0.3 * obs.step, "odom")
        peer.state_pub.publish(other)
        assert spin_until(executor, lambda: peer.commands_for(obs.step), 10.0)
        refused = peer.commands_for(obs.step)[0]
        assert refused.status == ControlCommand.STATUS_FALLBACK_INVALID_INPUT
        assert "frame_id 'odom' is not 'map'" in refused.status_text
    finally:
        executor.shutdown()
        peer.destroy_node()
        planner.close()
        planner.destroy_node()
