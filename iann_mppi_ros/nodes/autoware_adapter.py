"""``autoware_adapter``: planner_node on Autoware's and Nav2's interfaces (a thin converter).

    autoware_adapter --ros-args --params-file params/autoware_adapter.yaml \\
        -r tracked_objects:=/perception/object_recognition/tracking/objects \\
        -r ego_odom:=/localization/kinematic_state -r control_cmd:=/control/command/control_cmd

Beside a planner_node with ``node.input: odometry`` (both read the ego's nav_msgs/Odometry on
``ego_odom``). In: ``tracked_objects`` (autoware_perception_msgs/TrackedObjects, in
``frame_id``, map) becomes the planner's ``traffic_state``, one TrafficState per message with
the next ``step``: each object with a vehicle label, a heading and a sane state a vehicle
(its UUID a stable id), the rest refused and counted (``/diagnostics``, ``inputs``), never
passed on. Out, from the planner's ``control_command``: ``control_cmd``
(autoware_control_msgs/Control: steering tyre angle and rate, velocity max(0, v + a dt) and
acceleration) and ``cmd_vel`` (geometry_msgs/TwistStamped for Nav2: that velocity and the
bicycle yaw rate v tan(delta) / L); from ``planned_path``: ``trajectory``
(autoware_planning_msgs/Trajectory with speeds and accelerations along the plan). dt, l_f,
l_r and the ego's box come from the planner's own params file (``planner_params``, required),
so they cannot disagree; a path not dt apart is refused. No torch (unless route_requests loads
the Lanelet2 road): the node reads those five numbers from the file rather than building the
planner's config. Fallback commands are
forwarded (they are the planner's safe braking) and reported as a WARN.

Routes (``route_requests: true``): ``route`` (autoware_planning_msgs/LaneletRoute, latched as
Autoware's mission planner publishes it) becomes a lane-change request to the planner's
``set_lane_goal`` service: the lane of the route's last preferred lanelet on the planner's road
(the Lanelet2 map and route of the planner's ``road_frame.*`` in ``planner_params``; the planner
answers "keep lane" when the ego is in that lane already). Sent once the planner plans (before,
the first state's road would replace it) and once per route; a route that names no lanelet of
the road is refused, and it and the planner's refusals are WARN on the ``route`` check.

A separate node, not a planner_node mode: the planner stays one message contract (its own
messages, tested against the simulator and bags), Autoware's and Nav2's types stay optional
(vendored where no install has them), and the conversions cannot slow the planning step.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from typing import Any

from autoware_control_msgs.msg import Control
from autoware_perception_msgs.msg import TrackedObjects
from autoware_planning_msgs.msg import LaneletRoute, Trajectory
from geometry_msgs.msg import TwistStamped
from iann_mppi_msgs.msg import ControlCommand, TrafficState
from iann_mppi_msgs.srv import SetLaneGoal
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg

from iann_mppi_ros.core import av_interfaces as av
from iann_mppi_ros.core.config import ConfigError
from iann_mppi_ros.node_config.autoware_adapter import (
    AdapterConfig,
    planner_geometry,
    planner_road_frame,
)
from iann_mppi_ros.ros import autoware as aw
from iann_mppi_ros.ros import inputs as ros_in
from iann_mppi_ros.ros.diagnostics import DiagnosticsPublisher
from iann_mppi_ros.ros.lifecycle import ManagedNode
from iann_mppi_ros.ros.params import read_node_config, run_node
from iann_mppi_ros.ros.qos import publisher_events, qos_profile, subscription_events

NODE_NAME = "autoware_adapter"
MAX_TRACKED_OBJECTS_BYTES = 16 * 1024 * 1024  # thousands of objects with polygon footprints
MAX_ROUTE_BYTES = 16 * 1024 * 1024  # a long mission: thousands of segments


def route_road(planner_params: str) -> Any:
    """The planner's Lanelet2 road (its map and route from ``planner_params``), for the lanes a
    route's lanelets name. Imported here: the Lanelet2 and reference-line code (torch) load only
    with route_requests."""
    from iann_mppi_ros.core import lanelet2_road  # noqa: PLC0415

    frame = planner_road_frame(planner_params)
    try:
        return lanelet2_road.route_road(
            frame.lanelet2_map, frame.lanelet2_route,
            (frame.lanelet2_origin_lat, frame.lanelet2_origin_lon), frame.knot_spacing_m)
    except lanelet2_road.Lanelet2RoadError as err:
        raise ConfigError("planner_params", f"road_frame's Lanelet2 road: {err}") from None


class AutowareAdapter(ManagedNode):
    """See the module docstring. A managed node (``ros/lifecycle.py``): configure reads and
    validates the parameters, the planner's geometry and (route_requests) its Lanelet2 road;
    activate subscribes; deactivate unsubscribes (``/diagnostics`` goes on, WARN saying so);
    with ``autostart`` (the default) the constructor does the first two."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, "autostart", **node_kwargs)
        self._inputs: list[Any] = []  # the subscriptions and the goal client, while active
        self.start()

    # -- lifecycle --------------------------------------------------------------------------------
    def configure(self) -> None:
        if not hasattr(self, "config"):  # read-only parameters: read once, the same each time
            self.config: AdapterConfig = read_node_config(self, AdapterConfig)
        cfg = self.config
        self.geometry = planner_geometry(cfg.planner_params)
        self.road = route_road(cfg.planner_params) if cfg.route_requests else None
        geometry = self.geometry
        self.ego_size = (geometry.ego_length, geometry.ego_width)
        self.rules = aw.ObjectFilter(cfg.frame_id, cfg.objects.vehicle_labels,
                                     cfg.objects.min_existence_probability,
                                     cfg.objects.max_vehicles)
        self.ids = aw.ObjectIds(cfg.ego_id, cfg.objects.forget_after_s)
        self.health = av.AdapterHealth(window_s=cfg.diagnostics_window_s)
        self.routes = av.RouteRequests() if self.road is not None else None
        self.odometry: ros_in.EgoOdometry | None = None
        self.step = 0
        self._previous: tuple[int, float] | None = None  # (step, steering) of the last command
        self.state_pub = self._publisher(TrafficState, "traffic_state")
        self.control_pub = self._publisher(Control, "control_cmd", cfg.publish_control)
        self.trajectory_pub = self._publisher(Trajectory, "trajectory", cfg.publish_trajectory)
        self.cmd_vel_pub = self._publisher(TwistStamped, "cmd_vel", cfg.publish_cmd_vel)
        self.goal_client = None
        self.diagnostics = DiagnosticsPublisher(self, self._checks, cfg.diagnostics_period_s,
                                                cfg.qos.diagnostics, active=False)
        self.get_logger().info(f"dt={geometry.dt} s, wheelbase {geometry.wheelbase} m, vehicles: "
                               f"{', '.join(cfg.objects.vehicle_labels)}")

    def activate(self) -> None:
        cfg = self.config
        self._inputs = [self._subscription(TrackedObjects, "tracked_objects", self._on_objects),
                        self._subscription(Odometry, "ego_odom", self._on_odometry),
                        self._subscription(ControlCommand, "control_command", self._on_command)]
        if cfg.publish_trajectory:
            self._inputs.append(self._subscription(PathMsg, "planned_path", self._on_path))
        if cfg.route_requests:
            self._inputs.append(self._subscription(LaneletRoute, "route", self._on_route))
            self.goal_client = self.create_client(SetLaneGoal, "set_lane_goal")
        self.diagnostics.set_active(True)

    def deactivate(self) -> None:
        for subscription in self._inputs:
            self.destroy_subscription(subscription)
        self._inputs = []
        if self.goal_client is not None:
            self.destroy_client(self.goal_client)
            self.goal_client = None
        self.diagnostics.set_active(False, publish=not self.closing)

    def cleanup(self) -> None:
        self.release_outputs(("state_pub", "control_pub", "trajectory_pub", "cmd_vel_pub"))

    def close(self) -> None:
        self.shut_down()

    def _publisher(self, msg_type: type, topic: str, enabled: bool = True) -> Any:
        if not enabled:
            return None
        settings = getattr(self.config.qos, topic)
        return self.create_lifecycle_publisher(
            msg_type, topic, qos_profile(settings),
            event_callbacks=publisher_events(topic, settings, f"qos.{topic}", self.get_logger()))

    def _subscription(self, msg_type: type, topic: str, callback: Any) -> Any:
        settings = getattr(self.config.qos, topic)
        return self.create_subscription(
            msg_type, topic, callback, qos_profile(settings), raw=True,
            event_callbacks=subscription_events(topic, settings, f"qos.{topic}",
                                                self.get_logger(), self._incompatible))

    def _checks(self, now: float) -> list:
        checks = self.health.checks(now)
        return checks if self.routes is None else [*checks, self.routes.check()]

    def _incompatible(self, topic: str, hint: str) -> None:
        self.health.input_rejected(time.monotonic(), f"{topic}: incompatible QoS ({hint})")

    def _reject(self, what: str, reason: str) -> None:
        self.health.input_rejected(time.monotonic(), f"{what}: {reason}")
        self.get_logger().warning(f"rejected {what}: {reason}", throttle_duration_sec=1.0)
        self.diagnostics.publish_if_changed()

    # -- inputs -------------------------------------------------------------------------------
    def _on_odometry(self, data: bytes) -> None:
        try:
            msg = ros_in.decode_message(data, Odometry, ros_in.MAX_ODOMETRY_BYTES)
            self.odometry = ros_in.ego_from_odometry(msg, self.config.frame_id)
        except ros_in.MessageRejected as err:
            self._reject("ego_odom", err.reason)

    def _on_objects(self, data: bytes) -> None:
        try:
            msg = ros_in.decode_message(data, TrackedObjects, MAX_TRACKED_OBJECTS_BYTES)
            converted = aw.traffic_state(msg, self.step, self.ids, self.rules, self.odometry,
                                         self.config.ego_id, self.ego_size)
        except ros_in.MessageRejected as err:
            self._reject("tracked_objects", err.reason)
            return
        refused = dict(converted.refused)
        self.health.objects(time.monotonic(), len(converted.state.vehicles), refused,
                            converted.dropped_far, "; ".join(converted.reasons))
        if any(kind != "label" for kind in refused):
            self.get_logger().warning(f"tracked_objects: refused {refused}: "
                                      f"{'; '.join(converted.reasons)}",
                                      throttle_duration_sec=1.0)
        if converted.dropped_far:
            self.get_logger().warning(f"tracked_objects: {converted.dropped_far} vehicles beyond"
                                      f" the nearest objects.max_vehicles left out",
                                      throttle_duration_sec=1.0)
        self.state_pub.publish(converted.state)
        self.step += 1
        self.diagnostics.publish_if_changed()

    def _on_route(self, data: bytes) -> None:
        assert self.routes is not None and self.road is not None
        try:
            msg = ros_in.decode_message(data, LaneletRoute, MAX_ROUTE_BYTES)
            if msg.header.frame_id not in ("", self.config.frame_id):
                raise av.RouteRefused(f"frame '{msg.header.frame_id}', not "
                                      f"'{self.config.frame_id}'")
            lane, lanelet = av.route_lane([int(s.preferred_primitive.id) for s in msg.segments],
                                          self.road.lane_of_lanelet)
        except (ros_in.MessageRejected, av.RouteRefused) as err:
            reason = err.reason if isinstance(err, ros_in.MessageRejected) else str(err)
            self.routes.route_refused(f"route refused: {reason}")
            self.get_logger().warning(f"route refused: {reason}")
            self.diagnostics.publish_if_changed()
            return
        self.routes.route(lane, lanelet)
        self.get_logger().info(f"route: lane {lane} (lanelet {lanelet})")
        self._request_route_lane()

    def _request_route_lane(self) -> None:
        """Send the latest route's lane to the planner once it plans (see the module doc)."""
        if self.routes is None or self.goal_client is None:
            return
        if not self.goal_client.service_is_ready():
            return  # tried again at the next command
        wanted = self.routes.to_send(self.health.commands > 0)
        if wanted is None:
            return
        lane, lanelet = wanted
        request = SetLaneGoal.Request(request=SetLaneGoal.Request.CHANGE_LANE, target_lane=lane,
                                      source=f"{NODE_NAME} route (lanelet {lanelet})")
        self.goal_client.call_async(request).add_done_callback(
            lambda future: self._on_goal_answer(future, wanted))

    def _on_goal_answer(self, future: Any, wanted: tuple[int, int]) -> None:
        assert self.routes is not None
        try:
            answer = future.result()
        except Exception as err:  # noqa: BLE001 - a failed call is reported, not raised
            self.routes.answered(wanted, False, f"set_lane_goal failed: {err}")
        else:
            text = (f"planner goal {answer.goal} lane {answer.goal_lane}" if answer.accepted
                    else answer.reason)
            self.routes.answered(wanted, bool(answer.accepted), text)
        self.get_logger().info(f"route: {self.routes.check().message}")
        self.diagnostics.publish_if_changed()

    # -- outputs ------------------------------------------------------------------------------
    def _on_command(self, data: bytes) -> None:
        try:
            msg = ros_in.decode_message(data, ControlCommand, 64 * 1024)
            steering, acceleration = float(msg.steering_angle), float(msg.acceleration)
            if not (math.isfinite(steering) and math.isfinite(acceleration)):
                raise ros_in.MessageRejected("control_command has NaN or inf")
        except ros_in.MessageRejected as err:
            self.health.output_failed(time.monotonic(), f"control_command: {err.reason}")
            self.get_logger().error(f"control_command not forwarded: {err.reason}")
            self.diagnostics.publish_if_changed()
            return
        step = int(msg.step)
        previous = self._previous[1] if self._previous and self._previous[0] == step - 1 \
            else None
        speed = self.odometry.speed if self.odometry is not None else 0.0
        command = av.drive_command(steering, acceleration, speed, self.geometry, previous)
        if self.odometry is None:  # as ackermann_cmd: no known speed, the velocity is a stop
            command = av.DriveCommand(command.steering, command.steering_rate, 0.0,
                                      command.acceleration, 0.0)
        self._previous = (step, steering)
        stamp = msg.header.stamp
        if self.control_pub is not None:
            self.control_pub.publish(aw.control(command, stamp, self.geometry.dt))
        if self.cmd_vel_pub is not None:
            self.cmd_vel_pub.publish(aw.twist(command, stamp, self.config.cmd_vel_frame_id))
        ok = msg.status == ControlCommand.STATUS_OK
        self.health.command("" if ok else (msg.status_text or f"status {msg.status}"))
        self._request_route_lane()
        self.diagnostics.publish_if_changed()

    def _on_path(self, data: bytes) -> None:
        try:
            path = ros_in.decode_message(data, PathMsg, 1024 * 1024)
            self.trajectory_pub.publish(aw.trajectory(path, self.geometry))
        except ros_in.MessageRejected as err:
            self.health.output_failed(time.monotonic(), f"planned_path: {err.reason}")
            self.get_logger().error(f"planned_path not converted: {err.reason}",
                                    throttle_duration_sec=1.0)
            self.diagnostics.publish_if_changed()
            return
        self.health.trajectories += 1


def main(args: Sequence[str] | None = None) -> int:
    return run_node(NODE_NAME, AutowareAdapter, args)


if __name__ == "__main__":
    sys.exit(main())
