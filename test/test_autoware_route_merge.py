"""A lane change on a curved Lanelet2 road, requested at run time through an Autoware route:
examples/autoware_lanelet2_merge.py run as a user runs it (planner_node and autoware_adapter as
real processes, the Student-SGAN predictor at the shipped K), its report checked by value; and
the route's reading (core/av_interfaces.py: route_lane, RouteRequests) and the adapter's
route settings, ROS-free."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from iann_mppi_ros.core.av_interfaces import RouteRefused, RouteRequests, route_lane
from iann_mppi_ros.core.config import ConfigError
from iann_mppi_ros.core.health import OK, WARN

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples/autoware_lanelet2_merge.py"
DOMAIN_OFFSET = 73  # away from the session's domain and the other process tests
LANES = {1673: 0, 1674: 0, 1675: 0, 1676: 1, 1677: 1, 1678: 1}  # the test map's


# -- the route's reading ------------------------------------------------------------------------
def test_the_route_asks_for_the_lane_of_its_last_preferred_lanelet_on_the_road():
    assert route_lane([1673, 1674, 1675], LANES.get) == (0, 1675)
    assert route_lane([1673, 1677, 1678], LANES.get) == (1, 1678)
    # A mission runs on beyond the planner's road: its last lanelet on the road decides.
    assert route_lane([1673, 1677, 5001, 5002], LANES.get) == (1, 1677)
    with pytest.raises(RouteRefused, match="no segments"):
        route_lane([], LANES.get)
    with pytest.raises(RouteRefused, match=r"no preferred lanelet of the route \(5001, 5002\)"):
        route_lane([5001, 5002], LANES.get)


def test_route_requests_wait_for_the_planner_send_once_and_report_refusals():
    routes = RouteRequests()
    check = routes.check()
    assert (check.level, check.message) == (OK, "no route yet")
    routes.route(1, 1678)
    assert routes.to_send(planner_planning=False) is None  # the first state's road would win
    assert routes.check().level == OK and "waiting for the planner" in routes.check().message
    assert routes.to_send(planner_planning=True) == (1, 1678)
    assert routes.to_send(planner_planning=True) is None  # once per route
    routes.answered((1, 1678), True, "planner goal merge lane 1")
    assert routes.check().message == "lane 1 (lanelet 1678): planner goal merge lane 1"
    # The planner refuses: WARN (it is not following the mission) until a route is accepted.
    routes.route(0, 1675)
    assert routes.to_send(True) == (0, 1675)
    routes.answered((0, 1675), False, "planner_node is inactive, not active")
    check = routes.check()
    assert check.level == WARN and check.message == (
        "lane 0 (lanelet 1675): refused by the planner: planner_node is inactive, not active")
    routes.route_refused("route refused: frame 'odom', not 'map'")
    assert routes.check().level == WARN and routes.check().message == (
        "lane 0 (lanelet 1675): refused by the planner: planner_node is inactive, not active")
    fresh = RouteRequests()
    fresh.route_refused("route refused: frame 'odom', not 'map'")
    assert (fresh.check().level, fresh.check().message) == (
        WARN, "route refused: frame 'odom', not 'map'")
    assert (routes.routes, routes.refused) == (3, 2)
    routes.route(1, 1677)
    routes.to_send(True)
    routes.answered((0, 1675), True, "an answer to an older route")  # replaced: dropped
    assert routes.answer is None and routes.check().level == WARN
    routes.answered((1, 1677), True, "planner goal merge lane 1")
    assert routes.check().level == OK
    values = dict(routes.check().values)
    assert (values["lane"], values["lanelet"], values["routes_refused"]) == ("1", "1677", "2")


def test_route_requests_need_the_planners_lanelet2_road(tmp_path):
    from iann_mppi_ros.node_config.autoware_adapter import planner_road_frame

    straight = tmp_path / "straight.yaml"
    straight.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"planner": {"dt": 0.3}}}}))
    with pytest.raises(ConfigError) as err:
        planner_road_frame(str(straight))
    assert err.value.key == "route_requests" and "has none" in str(err.value)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"road_frame": {
        "reference_line": "lanelet2", "lanelet2_map": "m.osm"}}}}))
    with pytest.raises(ConfigError) as err:
        planner_road_frame(str(bad))
    assert err.value.key == "planner_params" and "lanelet2_route" in str(err.value)
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"road_frame": {
        "reference_line": "lanelet2", "lanelet2_map": "m.osm", "lanelet2_route": [1, 2]}}}}))
    assert planner_road_frame(str(good)).lanelet2_route == (1, 2)


# -- the whole stack ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def report(tmp_path_factory, ros_domain) -> dict:
    pytest.importorskip("rclpy")
    pytest.importorskip("autoware_planning_msgs.msg")
    pytest.importorskip("lanelet2")
    out = tmp_path_factory.mktemp("autoware_route")
    env = {**os.environ, "ROS_DOMAIN_ID": str(1 + (ros_domain + DOMAIN_OFFSET) % 230),
           "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, str(SCRIPT), "--launch", "--log-dir", str(out),
                           "--out", str(out / "report.json")], capture_output=True, text=True,
                          timeout=900, cwd=ROOT, env=env)
    logs = "".join(p.read_text()[-3000:] for p in out.glob("*.log"))
    assert done.returncode in (0, 1), done.stderr[-3000:] + logs
    result = json.loads((out / "report.json").read_text())
    result["returncode"], result["logs"] = done.returncode, logs
    return result


def test_the_planner_comes_up_through_its_lifecycle_and_goes_down_braking(report):
    assert report["lifecycle_states"] == ["unconfigured", "inactive", "active", "inactive"]
    assert report["adapter_state"] == "active"  # brought up through its lifecycle too
    assert report["checks"]["deactivated"], report["final_control"]
    # The last Control, sent on deactivation: no steering, the planner's accel_min (-0.5).
    steering, _, acceleration = report["final_control"]
    assert steering == 0.0 and acceleration == pytest.approx(-0.5)


def test_the_lane_change_is_asked_for_at_run_time_and_the_merge_completes(report):
    assert report["lane_change_requested_s"] == pytest.approx(3.0)
    assert report["planner_goals"] == ["keep lane 0", "merge into lane 1", "keep lane 1"]
    assert report["termination"] == "merged", report["logs"]
    assert 3.0 < report["merge_time_s"] < 40.0
    assert report["checks"]["commands_finite"] and report["checks"]["one_trajectory_per_step"]
    # The ego followed the bend: the planner's steering plus the curvature feedforward.
    assert report["max_abs_steering_rad"] > 0.05


def test_the_ego_is_centred_in_its_new_lane_from_5_s_after_the_merge(report):
    assert report["offset_checked_steps"] >= 9  # 8 s driven after the merge, checked from 5 s
    assert report["max_offset_from_5s_after_merge_m"] <= 0.2


def test_diagnostics_are_ok_throughout_and_everything_held(report):
    assert report["diagnostics_statuses"] >= 20
    assert report["diagnostics_not_ok"] == [], report["logs"]
    assert report["ok"] and report["returncode"] == 0, report["checks"]
    # After the deactivation the planner says so (WARN), it does not go quiet.
    assert any("inactive (deactivated)" in s and "[1]" in s
               for s in report["diagnostics_after_deactivation"])


def test_the_adapter_refuses_routes_its_road_cannot_serve_on_diagnostics(tmp_path, ros_domain):
    """autoware_adapter alone (no planner): a route in another frame and one with no lanelet
    on the planner's road are refused, WARN on the ``route`` check with the reason; a usable
    route waits for the planner (OK)."""
    rclpy = pytest.importorskip("rclpy")
    pytest.importorskip("autoware_planning_msgs.msg")
    pytest.importorskip("lanelet2")
    from autoware_planning_msgs.msg import LaneletPrimitive, LaneletRoute, LaneletSegment
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from iann_mppi_ros.tools.stack.processes import Stack, shipped_params

    planner = tmp_path / "planner.yaml"
    shipped = yaml.safe_load(shipped_params("planner_node").read_text())
    shipped["/**"]["ros__parameters"]["road_frame"] = {
        "reference_line": "lanelet2", "lanelet2_map": str(ROOT / "test/data/curved_two_lanes.osm"),
        "lanelet2_route": [1673, 1674, 1675], "lanelet2_origin_lat": 49.0,
        "lanelet2_origin_lon": 8.4}
    planner.write_text(yaml.safe_dump(shipped))
    stack = Stack(log_dir=tmp_path / "logs", domain_id=1 + (ros_domain + DOMAIN_OFFSET + 1) % 230)
    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    node = rclpy.create_node("route_test", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    route_pub = node.create_publisher(LaneletRoute, "route", latched)
    statuses: list = []
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.extend(
        s for s in m.status if s.name == "autoware_adapter: route"), 10)

    def route(frame: str, *lanelets: int) -> LaneletRoute:
        msg = LaneletRoute()
        msg.header.frame_id = frame
        msg.segments = [LaneletSegment(preferred_primitive=LaneletPrimitive(id=i))
                        for i in lanelets]
        return msg

    def after(msg: LaneletRoute, text: str):
        statuses.clear()
        route_pub.publish(msg)
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not any(text in s.message for s in statuses):
            executor.spin_once(timeout_sec=0.05)
        return next((s for s in statuses if text in s.message), None)

    try:
        adapter = stack.start("autoware_adapter", "autoware_adapter",
                              {"planner_params": str(planner), "route_requests": True},
                              params_file=shipped_params("autoware_adapter"))
        end = time.monotonic() + 60.0
        while time.monotonic() < end and route_pub.get_subscription_count() == 0:
            executor.spin_once(timeout_sec=0.05)
        assert route_pub.get_subscription_count() == 1, adapter.log_tail()
        def level(s):
            return (s.level[0] if isinstance(s.level, bytes) else int(s.level))
        refused = after(route("odom", 1676), "frame 'odom', not 'map'")
        assert refused is not None and level(refused) == 1, adapter.log_tail()
        refused = after(route("map", 999, 998), "no preferred lanelet of the route (999, 998)")
        assert refused is not None and level(refused) == 1, adapter.log_tail()
        waiting = after(route("map", 1673, 1677), "lane 1 (lanelet 1677): waiting for the "
                        "planner; last refusal: route refused: no preferred lanelet")
        # Still WARN: the planner has not accepted a route since the refusals.
        assert waiting is not None and level(waiting) == 1
        values = {kv.key: kv.value for kv in waiting.values}
        assert (values["routes"], values["routes_refused"], values["lane"]) == ("3", "2", "1")
    finally:
        stack.stop_all()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
