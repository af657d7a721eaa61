"""An Autoware-style stack around planner_node, in one plain rclpy script: a lane change on a
curved Lanelet2 road, requested at run time.

    .venv/bin/python examples/autoware_lanelet2_merge.py --launch [--out report.json]

What goes over the wire is only standard and Autoware message types: this script publishes
``nav_msgs/Odometry`` (the ego's ``base_link``, the rear axle, in ``map``, as Autoware's
localization does), ``autoware_perception_msgs/TrackedObjects`` (perception) and
``autoware_planning_msgs/LaneletRoute`` (the mission planner's route, latched), drives the
planner's lifecycle with ``lifecycle_msgs`` services, and reads ``autoware_control_msgs/
Control``, ``autoware_planning_msgs/Trajectory`` and ``diagnostic_msgs/DiagnosticArray`` back.
Between ``autoware_adapter`` and ``planner_node`` run the project's own messages.

The sequence: planner_node (``node.input: odometry``, ``node.autostart: false``, the road from
the Lanelet2 map ``--map`` and the route of its right lane, ``node.initial_goal: keep_lane``)
and autoware_adapter (``autostart: false``, ``route_requests: true``) are configured and
activated through their lifecycle services; the route keeps the right lane; at
``--change-at-s`` a new route ends in the left lane's lanelet, which the adapter turns into a
lane-change request; the planner merges into the dense left lane and keeps its centre
afterwards. The "vehicle" and the traffic are the project's simulator (``sim_node.world``, in
process) bent along the map's shape: each Control's steering and acceleration drive it one 0.3
s step. The episode goes on ``--after-merge-s`` past the merge, then the planner is
deactivated.

With ``--launch`` the script starts ``planner_node`` and ``autoware_adapter`` itself (their
logs in ``--log-dir``); without it, start them yourself with the params files it writes
(``--log-dir``) and it waits for them. It prints a report (JSON, also to ``--out``) and exits 0
when every check held: lifecycle unconfigured -> inactive -> active, every Control finite,
one Trajectory per step, the merge completed, the ego within ``--centre-tolerance-m`` of the
target lane's centre from 5 s after the merge on, /diagnostics OK throughout (from the first
command on), and the final deactivation; 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import yaml
from autoware_control_msgs.msg import Control
from autoware_perception_msgs.msg import (
    ObjectClassification,
    Shape,
    TrackedObject,
    TrackedObjectKinematics,
    TrackedObjects,
)
from autoware_planning_msgs.msg import LaneletPrimitive, LaneletRoute, LaneletSegment, Trajectory
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from iann_mppi_ros.tools.stack.processes import executable as console_script
from sim_node.config import EpisodeConfig, SimConfig
from sim_node.curved_road import CurvedRoadConfig, reference_line
from sim_node.world import TrafficWorld

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "test/data/curved_two_lanes.osm"  # scripts/make_lanelet2_test_map.py
ORIGIN = (49.0, 8.4)  # the map's projection origin (lat, lon)
RIGHT_LANE = [1673, 1674, 1675]  # lanelet ids in driving order (the planner's route)
LEFT_LANE = [1676, 1677, 1678]
MAP_SHAPE = CurvedRoadConfig(enabled=True, straight_before_m=20.0)  # the map's line
PLANNER = yaml.safe_load((ROOT / "params/planner.yaml").read_text())["/**"]["ros__parameters"]
DT = float(PLANNER["planner"]["dt"])  # [s] the control period
L_R = float(PLANNER["planner"]["bicycle"]["l_r"])  # [m] base_link (rear axle) to the box centre
CENTRE_CHECK_AFTER_S = 5.0  # [s] the ego is centred from this long after the merge on
STREAM = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
NODES = ("planner_node", "autoware_adapter")


def stamp(seconds: float) -> Time:
    nanoseconds = round(seconds * 1e9)
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def quaternion_z(yaw: float) -> tuple[float, float]:
    return math.sin(0.5 * yaw), math.cos(0.5 * yaw)


# -- what the stack publishes ---------------------------------------------------------------------
def ego_odometry(ego_map: np.ndarray, clock_s: float) -> Odometry:
    """The ego as localization reports it: base_link (the rear axle) in map, speed along it."""
    x, y, yaw, speed = (float(v) for v in ego_map)
    msg = Odometry(child_frame_id="base_link")
    msg.header.stamp, msg.header.frame_id = stamp(clock_s), "map"
    pose = msg.pose.pose
    pose.position.x, pose.position.y = x - L_R * math.cos(yaw), y - L_R * math.sin(yaw)
    pose.orientation.z, pose.orientation.w = quaternion_z(yaw)
    msg.twist.twist.linear.x = speed
    return msg


def tracked_objects(vehicles_map: np.ndarray, sizes: np.ndarray, ids: np.ndarray,
                    clock_s: float) -> TrackedObjects:
    """The traffic as a tracker reports it: cars with a UUID, a box, a pose and a speed."""
    msg = TrackedObjects()
    msg.header.stamp, msg.header.frame_id = stamp(clock_s), "map"
    for number, state, size in zip(ids, vehicles_map, sizes, strict=True):
        x, y, yaw, speed = (float(v) for v in state)
        obj = TrackedObject(existence_probability=0.99)
        obj.object_id.uuid = np.frombuffer(int(number).to_bytes(16, "big"), np.uint8).copy()
        obj.classification = [ObjectClassification(label=ObjectClassification.CAR,
                                                   probability=1.0)]
        pose = obj.kinematics.pose_with_covariance.pose
        pose.position.x, pose.position.y = x, y
        pose.orientation.z, pose.orientation.w = quaternion_z(yaw)
        obj.kinematics.twist_with_covariance.twist.linear.x = speed
        obj.kinematics.orientation_availability = TrackedObjectKinematics.AVAILABLE
        obj.shape.type = Shape.BOUNDING_BOX
        obj.shape.dimensions.x, obj.shape.dimensions.y = float(size[0]), float(size[1])
        obj.shape.dimensions.z = 1.5
        msg.objects.append(obj)
    return msg


def lanelet_route(lanes: list[list[int]], clock_s: float) -> LaneletRoute:
    """A mission planner's route: one segment per lanelet position along the road, both lanes
    as its primitives, the lanelet to drive in preferred (``lanes[i]``: segment i's lanes)."""
    msg = LaneletRoute(allow_modification=True)
    msg.header.stamp, msg.header.frame_id = stamp(clock_s), "map"
    for i, preferred in enumerate(lanes):
        msg.segments.append(LaneletSegment(
            preferred_primitive=LaneletPrimitive(id=preferred, primitive_type="lane"),
            primitives=[LaneletPrimitive(id=lane[i], primitive_type="lane")
                        for lane in (RIGHT_LANE, LEFT_LANE)]))
    return msg


# -- the script's node ----------------------------------------------------------------------------
class StackScript(Node):
    """Localization, perception, mission planner, controller and a diagnostics monitor."""

    def __init__(self) -> None:
        super().__init__("autoware_stack_script")
        self.odom_pub = self.create_publisher(Odometry, "ego_odom", STREAM)
        self.objects_pub = self.create_publisher(TrackedObjects, "tracked_objects", STREAM)
        self.route_pub = self.create_publisher(LaneletRoute, "route", LATCHED)
        self.controls: list[Control] = []
        self.trajectories: list[Trajectory] = []
        self.diagnostics: list[tuple[float, str, int, str]] = []  # (time, name, level, message)
        self.create_subscription(Control, "control_cmd", self.controls.append, STREAM)
        self.create_subscription(Trajectory, "trajectory", self.trajectories.append, STREAM)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, STREAM)
        # Both nodes are managed: each has its lifecycle services under its name.
        self.get_state = {n: self.create_client(GetState, f"/{n}/get_state") for n in NODES}
        self.change_state = {n: self.create_client(ChangeState, f"/{n}/change_state")
                             for n in NODES}
        self.executor_ = SingleThreadedExecutor()
        self.executor_.add_node(self)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        self.diagnostics.extend((now, s.name, int.from_bytes(s.level, "little")
                                 if isinstance(s.level, bytes) else int(s.level), s.message)
                                for s in msg.status if s.name.split(":")[0] in NODES)

    def spin_until(self, done: Any, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > end:
                return False
            self.executor_.spin_once(timeout_sec=0.01)
        return True

    def call(self, client: Any, request: Any, timeout_s: float) -> Any:
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise RuntimeError(f"{client.srv_name}: no service after {timeout_s} s")
        future = client.call_async(request)
        if not self.spin_until(future.done, timeout_s):
            raise RuntimeError(f"{client.srv_name}: no answer after {timeout_s} s")
        return future.result()

    def lifecycle_state(self, node: str = "planner_node") -> str:
        return self.call(self.get_state[node], GetState.Request(), 30.0).current_state.label

    def transition(self, transition_id: int, node: str = "planner_node",
                   timeout_s: float = 120.0) -> bool:
        request = ChangeState.Request(transition=Transition(id=transition_id))
        return bool(self.call(self.change_state[node], request, timeout_s).success)


# -- the nodes and their params -------------------------------------------------------------------
def write_params(out: Path, args: argparse.Namespace, reference_speed: float) -> tuple[Path, Path]:
    """planner_node's params file (the shipped one with the integration settings) and the
    adapter's overlay; both written to ``out``."""
    shipped = {"/**": {"ros__parameters": json.loads(json.dumps(PLANNER))}}  # a copy
    params = shipped["/**"]["ros__parameters"]
    params["node"].update(input="odometry", autostart=False, initial_goal="keep_lane",
                          frame_id="map")
    params["predictor"]["model"] = args.predictor
    params["planner"]["seed"] = args.seed
    params["road"] = {"source_lane": 0, "target_lane": 1, "reference_speed": reference_speed}
    params["road_frame"] = {"reference_line": "lanelet2", "lanelet2_map": str(args.map),
                            "lanelet2_route": RIGHT_LANE, "lanelet2_origin_lat": ORIGIN[0],
                            "lanelet2_origin_lon": ORIGIN[1], "ego_reference": "rear_axle"}
    planner_file, adapter_file = out / "planner_node.yaml", out / "autoware_adapter.yaml"
    planner_file.write_text(yaml.safe_dump(shipped, sort_keys=False))
    adapter_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        "planner_params": str(planner_file), "route_requests": True, "autostart": False}}}))
    return planner_file, adapter_file


def launch(log_dir: Path, planner_file: Path, adapter_file: Path) -> list[subprocess.Popen]:
    processes = []
    for name, files in (("planner_node", [planner_file]),
                        ("autoware_adapter", [ROOT / "params/autoware_adapter.yaml",
                                              adapter_file])):
        executable = console_script(name)
        if executable is None:
            raise RuntimeError(f"{name}: console script not found (make setup)")
        command = [str(executable), "--ros-args"]
        for params_file in files:
            command += ["--params-file", str(params_file)]
        log = (log_dir / f"{name}.log").open("w")
        processes.append(subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                          start_new_session=True))
    return processes


def stop(processes: list[subprocess.Popen]) -> None:
    for process in processes:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGINT)
    for process in processes:
        try:
            process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


# -- the drive ------------------------------------------------------------------------------------
@dataclass
class Drive:
    states: list[str] = field(default_factory=list)  # lifecycle states seen
    ego_frenet: list[list[float]] = field(default_factory=list)  # (s, d, psi, v) per step
    controls: list[list[float]] = field(default_factory=list)  # (steering, velocity, accel)
    trajectory_points: list[int] = field(default_factory=list)
    first_command_time: float = math.nan  # monotonic
    change_requested_s: float = math.nan
    merge_time_s: float = math.nan
    termination: str = ""
    adapter_state: str = ""  # autoware_adapter's, after the bring-up
    deactivate_time: float = math.nan  # monotonic, when the deactivation was asked for
    deactivated: bool = False
    final_control: list[float] = field(default_factory=list)  # the one sent on deactivation


def drive(script: StackScript, world: TrafficWorld, line: Any, args: argparse.Namespace,
          result: Drive) -> None:
    obs = world.reset(args.seed, args.behavior)
    script.route_pub.publish(lanelet_route([RIGHT_LANE[i] for i in range(3)], 0.0))
    while True:
        clock_s = DT * obs.step
        if obs.time >= args.change_at_s and math.isnan(result.change_requested_s):
            script.route_pub.publish(lanelet_route([RIGHT_LANE[0], LEFT_LANE[1], LEFT_LANE[2]],
                                                   clock_s))
            result.change_requested_s = obs.time
        ego_map = line.to_map(obs.ego_state[None])[0]
        script.odom_pub.publish(ego_odometry(ego_map, clock_s))
        script.objects_pub.publish(tracked_objects(line.to_map(obs.vehicle_states),
                                                   obs.vehicle_size, obs.vehicle_ids, clock_s))
        k = len(result.controls)
        if not script.spin_until(lambda k=k: len(script.controls) > k
                                 and len(script.trajectories) > k, args.step_timeout_s):
            raise RuntimeError(f"no Control / Trajectory for step {obs.step} in "
                               f"{args.step_timeout_s} s")
        if k == 0:
            result.first_command_time = time.monotonic()
        control = script.controls[k]
        values = [float(control.lateral.steering_tire_angle),
                  float(control.longitudinal.velocity), float(control.longitudinal.acceleration)]
        result.controls.append(values)
        result.trajectory_points.append(len(script.trajectories[k].points))
        result.ego_frenet.append([float(v) for v in obs.ego_state])
        if not all(math.isfinite(v) for v in values):
            raise RuntimeError(f"step {obs.step}: Control not finite: {values}")
        obs, status = world.step((values[0], values[2]))
        if status.done:
            result.ego_frenet.append([float(v) for v in obs.ego_state])
            result.merge_time_s, result.termination = status.merge_time, status.termination_reason
            return


def report(result: Drive, script: StackScript, world: TrafficWorld,
           args: argparse.Namespace) -> dict[str, Any]:
    target_centre = float(world.road.lane_centers_y[world.road.target_lane])
    ego = np.array(result.ego_frenet)
    times = DT * np.arange(len(ego))
    after = times >= result.merge_time_s + CENTRE_CHECK_AFTER_S
    offsets = np.abs(ego[after, 1] - target_centre) if after.any() else np.array([math.inf])
    during = [d for d in script.diagnostics
              if result.first_command_time <= d[0] < result.deactivate_time]
    not_ok = sorted({f"{name} [{level}]: {message}" for _, name, level, message in during
                     if level != 0})
    # The goals as planner_node reported them (it publishes each change at once), activation
    # to deactivation.
    goals = list(dict.fromkeys(
        m for t, name, _, m in script.diagnostics if name == "planner_node: goal"
        and t < result.deactivate_time and m.startswith(("keep lane", "merge into"))))
    after_deactivation = sorted({f"{name} [{level}]: {message}" for t, name, level, message
                                 in script.diagnostics if t >= result.deactivate_time})
    checks = {
        "lifecycle": result.states[:3] == ["unconfigured", "inactive", "active"]
        and result.adapter_state == "active",
        "commands_finite": bool(np.isfinite(np.array(result.controls)).all()),
        "one_trajectory_per_step": min(result.trajectory_points, default=0) > 0,
        "merge_completed": result.termination == "merged",
        "centred_after_merge": bool(offsets.max() <= args.centre_tolerance_m),
        "diagnostics_ok": bool(during) and not not_ok,
        # the goal changed at run time: keep the right lane, merge on the route, keep the left
        "goals_at_run_time": goals == ["keep lane 0", "merge into lane 1", "keep lane 1"],
        # deactivation: inactive, with a final braking command (the planner's safe stop)
        "deactivated": result.deactivated and result.states[-1:] == ["inactive"]
        and len(result.final_control) == 3 and result.final_control[2] < 0.0,
    }
    return {
        "checks": checks, "ok": all(checks.values()),
        "lifecycle_states": result.states, "adapter_state": result.adapter_state,
        "steps": len(result.controls),
        "lane_change_requested_s": result.change_requested_s,
        "merge_time_s": result.merge_time_s, "termination": result.termination,
        "target_lane_centre_m": target_centre,
        "max_offset_from_5s_after_merge_m": float(offsets.max()),
        "offset_checked_steps": int(after.sum()),
        "max_abs_steering_rad": float(np.abs(np.array(result.controls)[:, 0]).max()),
        "diagnostics_statuses": len(during), "diagnostics_not_ok": not_ok,
        "planner_goals": goals, "final_control": result.final_control,
        "diagnostics_after_deactivation": after_deactivation,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    config = SimConfig(episode=EpisodeConfig(drive_after_merge_s=args.after_merge_s))
    line = reference_line(MAP_SHAPE)
    world = TrafficWorld(config, line)
    reference_speed = world.reset(args.seed, args.behavior).reference_speed
    args.log_dir.mkdir(parents=True, exist_ok=True)
    planner_file, adapter_file = write_params(args.log_dir, args, float(reference_speed))
    processes = launch(args.log_dir, planner_file, adapter_file) if args.launch else []
    rclpy.init()
    script = StackScript()
    result = Drive()
    try:
        # A lifecycle manager's order: configure each, then activate each.
        result.states.append(script.lifecycle_state())
        for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            for node in reversed(NODES):  # the adapter first: it is up when the planner is
                if not script.transition(transition, node):
                    raise RuntimeError(f"{node}: lifecycle transition {transition} failed")
            result.states.append(script.lifecycle_state())
        result.adapter_state = script.lifecycle_state("autoware_adapter")
        # The adapter's and the planner's subscriptions matched before the first step.
        if not script.spin_until(lambda: script.odom_pub.get_subscription_count() >= 2
                                 and script.objects_pub.get_subscription_count() >= 1
                                 and script.route_pub.get_subscription_count() >= 1
                                 and script.count_publishers("/control_cmd") >= 1, 60.0):
            raise RuntimeError("planner_node / autoware_adapter not on the graph after 60 s")
        script.spin_until(lambda: False, 2.0)
        drive(script, world, line, args, result)
        script.spin_until(lambda: False, 1.5)  # the periodic /diagnostics after the last step
        result.deactivate_time = time.monotonic()
        steps = len(script.controls)
        result.deactivated = script.transition(Transition.TRANSITION_DEACTIVATE)
        result.states.append(script.lifecycle_state())
        if script.spin_until(lambda: len(script.controls) > steps, 5.0):
            final = script.controls[steps]
            result.final_control = [float(final.lateral.steering_tire_angle),
                                    float(final.longitudinal.velocity),
                                    float(final.longitudinal.acceleration)]
        script.spin_until(lambda: False, 1.5)
        return report(result, script, world, args)
    finally:
        script.destroy_node()
        rclpy.try_shutdown()
        stop(processes)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--launch", action="store_true",
                        help="start planner_node and autoware_adapter (else wait for them)")
    parser.add_argument("--predictor", default="student", help="planner predictor.model")
    parser.add_argument("--map", type=Path, default=MAP, help="the Lanelet2 map (OSM)")
    parser.add_argument("--seed", type=int, default=0, help="traffic and planner seed")
    parser.add_argument("--behavior", default="probabilistic",
                        choices=("probabilistic", "uncooperative", "cooperative"))
    parser.add_argument("--change-at-s", type=float, default=3.0,
                        help="when the route changes to the left lane [s]")
    parser.add_argument("--after-merge-s", type=float, default=8.0,
                        help="how long to drive on after the merge [s]")
    parser.add_argument("--centre-tolerance-m", type=float, default=0.2)
    parser.add_argument("--step-timeout-s", type=float, default=30.0)
    parser.add_argument("--log-dir", type=Path, default=Path("build/autoware_lanelet2_merge"))
    parser.add_argument("--out", type=Path, help="also write the report here (JSON)")
    args = parser.parse_args(argv)
    summary = run(args)
    text = json.dumps(summary, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
