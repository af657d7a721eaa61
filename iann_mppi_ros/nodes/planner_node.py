"""``planner_node``: the IANN-MPPI planner as a ROS 2 node (a thin wrapper, no algorithm here).

    planner_node --ros-args --params-file params/planner.yaml

Subscribes ``traffic_state`` and ``road_geometry`` (transient local); publishes
``control_command``, ``planned_path`` (nav_msgs/Path), ``planner_diagnostics`` and
``planner_markers``, and with ``node.publish_ackermann`` the same commands as
ackermann_msgs/AckermannDriveStamped on ``ackermann_cmd``; its health checks on
``/diagnostics`` (``core/health.py``: planning, fallback, inputs, predictor, goal). Parameters:
``planner.*`` (the core :class:`PlannerConfig`), ``node.*``, ``predictor.*``, ``road.*``,
``qos.<topic>.*`` (every topic's QoS) and ``diagnostics.*`` (the checks' thresholds) (below,
and ``params/planner.yaml``). ``planner.cost.weights.*`` accept ``ros2 param set`` at run time
(validated as at start-up, in force from the next step); every other parameter is read-only.

Goals at run time (``core/goal.py``; docs/integration.md, "Goals at run time"): the
``set_lane_goal`` service (iann_mppi_msgs/SetLaneGoal) changes the target lane or asks to keep
the current one, answering accepted or refused with the reason; ``speed_limit``
(iann_mppi_msgs/SpeedLimit, nav2_msgs/SpeedLimit's fields) clamps v_ref. A merge becomes keep
lane (J's lane_keeping term) once complete by the simulator's merge rule. The goal and the
limit are the ``goal`` check on ``/diagnostics``; a new episode starts from the road's own
target lane.

Inputs (``node.input``): ``traffic_state`` takes the ego from ``TrafficState.ego`` and the road
from ``road_geometry`` (what sim_node publishes); ``odometry`` takes the ego from a
localization module's nav_msgs/Odometry on ``ego_odom`` (validated, stamps never going back and
at most ``odometry_max_future_s`` ahead of the state, no reversing; a rejected one is counted
and never used) and the road from the ``road.*`` parameters, so the node runs without sim_node.
The contract (topics, frames, units, QoS): ``docs/integration.md``, "What to publish" and
"What comes back".

Modes (``node.mode``):
- ``lockstep``: every accepted TrafficState is answered by exactly one ControlCommand carrying
  its ``step``, planned inside the subscription callback. A state that arrives before the road
  is held until the road comes; only a simulator that never sends one ends the wait
  (``lockstep_input_timeout_s``, a liveness limit like ``predictor.lockstep_timeout_s``: then the
  invalid-input fallback).
- ``realtime``: a timer at 1/dt plans on the latest state when a new one came since the last
  plan; when none came for ``state_timeout_s`` it publishes the stale-state fallback instead.

Managed (lifecycle) node (``ros/lifecycle.py``; docs/integration.md, "Managing the nodes"):
configure validates the parameters and builds the predictor and the planner, activate starts
the inputs and timers, deactivate stops them and sends the braking fallback once more
(``STATUS_FALLBACK_STALE_STATE``, "planner deactivated") for the state waiting or the latest
one; ``node.autostart`` (default true) configures and activates at start-up. When and what it
plans from its inputs is decided by :class:`~iann_mppi_ros.ros.input_gate.InputGate`.
``/diagnostics`` is published from configure to cleanup: while inactive every check is a WARN
saying so (``lifecycle_state`` inactive), so a monitor tells a deactivated planner from a dead
one (whose status goes stale).

Predictions (``predictor.mode``): ``inprocess`` runs ``predictor.model`` from the predictor
registry in this process; ``service`` asks ``predictor_node`` through PredictBatch, one request
per planning step (then ``planner.report_predictions`` is turned off: predictor_node reports
the predictions for the executed plan), sent before the part of the cost that needs no
predictions and taken after it, so the two processes work at the same time (same commands).
In lockstep the planner waits for the answer to step k
(``predictor.lockstep_timeout_s`` is only a liveness limit for a dead predictor, and the
back-off after it is ``predictor.lockstep_retry_steps`` steps), so the commands do not depend
on how fast either node is; in realtime an answer later than ``predictor.service_timeout_s``
is a failure, with a back-off of ``predictor.retry_period_s`` seconds. The service name is
resolved through this node, so its namespace and ``-r predict_batch:=...`` remaps apply. Either
way a failing predictor falls back to constant velocity for the step
(``STATUS_FALLBACK_PREDICTOR``) and recovers when it answers again.

No fallback is silent: every command carries its status (``ControlCommand.status``, which
sim_node counts into its episode log, metrics and ``episode_status``), and each stretch of
consecutive fallback commands of one kind (a "fallback episode") is logged when it starts, with
its reason, and when it ends, with its step range and count.

Faults never reach the simulator as NaN: a rejected input gives the fallback command (steering
0, ``planner.accel_min``) with ``STATUS_FALLBACK_INVALID_INPUT`` and counts in the diagnostics'
``rejected_messages``; a final guard replaces any non-finite command the same way. Invalid
parameters: logged with the key and the process exits with 2.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from ackermann_msgs.msg import AckermannDriveStamped
from builtin_interfaces.msg import Time
from iann_mppi_msgs.msg import ControlCommand, PlannerDiagnostics, SpeedLimit, TrafficState
from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg
from iann_mppi_msgs.srv import SetLaneGoal
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from rclpy.timer import Timer
from visualization_msgs.msg import MarkerArray

from iann_mppi_ros.core.config import ConfigError, build_config
from iann_mppi_ros.core.fallback_predictor import FallbackPredictor
from iann_mppi_ros.core.goal import GoalRefused, GoalRequest, GoalState
from iann_mppi_ros.core.health import PlannerHealth
from iann_mppi_ros.core.observation import Observation, RoadGeometry
from iann_mppi_ros.core.planner import IannMppiPlanner, InvalidObservation, PlanResult
from iann_mppi_ros.core.planner_config import (
    PLANNER_NODE_NAME,
    CostWeights,
    PlannerConfig,
)
from iann_mppi_ros.core.predictor import Predictor, history_mismatch
from iann_mppi_ros.node_config.planner_node import (  # noqa: F401 - the node's config, here too
    NodeSettings,
    PlannerNodeConfig,
    RoadSettings,
    load_planner_node_config,
    planner_node_config,
)
from iann_mppi_ros.planning import PredictorSettings, make_configured_predictor
from iann_mppi_ros.ros import input_gate as gate
from iann_mppi_ros.ros import inputs as ros_in
from iann_mppi_ros.ros import markers as ros_markers
from iann_mppi_ros.ros import outputs as ros_out
from iann_mppi_ros.ros import road_frame
from iann_mppi_ros.ros import traffic_history as ros_history
from iann_mppi_ros.ros.clock import steady_timer
from iann_mppi_ros.ros.diagnostics import DiagnosticsPublisher
from iann_mppi_ros.ros.lifecycle import ManagedNode
from iann_mppi_ros.ros.params import read_node_config, run_node
from iann_mppi_ros.ros.qos import publisher_events, qos_profile, subscription_events
from iann_mppi_ros.ros.service_predictor import ServicePolicy, ServicePredictor

OK = ControlCommand.STATUS_OK
STALE = ControlCommand.STATUS_FALLBACK_STALE_STATE
INVALID = ControlCommand.STATUS_FALLBACK_INVALID_INPUT
PREDICTOR_FALLBACK = ControlCommand.STATUS_FALLBACK_PREDICTOR
WATCHDOG_PERIOD_S = 0.05
MAX_SPEED_LIMIT_BYTES = 1024  # a header and two numbers; more is not a SpeedLimit
# Parameters that `ros2 param set` may change while the node runs: the cost weights only.
# They scale J's terms and are read at every step; nothing is sized, trained or connected
# by them. Everything else shapes buffers (K, H, N), the predictor (its horizon, dt and
# weights), the inputs' meaning or the ROS entities, and stays read-only.
RUNTIME_PREFIX = "planner.cost.weights."
FALLBACK_STATUS = {"stale": STALE, "invalid": INVALID}
STATUS_NAMES = {STALE: "stale state", INVALID: "invalid input",
                PREDICTOR_FALLBACK: "constant-velocity predictor fallback"}
# ControlCommand.status by the names the /diagnostics checks use (core/health.py)
STATUS_KINDS = {OK: "ok", STALE: "stale_state", INVALID: "invalid_input",
                PREDICTOR_FALLBACK: "predictor"}


@dataclass
class FallbackEpisode:
    """A stretch of consecutive fallback commands with one status."""

    status: int
    first_step: int
    last_step: int
    count: int
    reason: str  # the first command's status text

    def describe(self) -> str:
        return (f"{STATUS_NAMES.get(self.status, self.status)}: {self.count} commands "
                f"(steps {self.first_step}-{self.last_step}); first reason: {self.reason}")


class FallbackLog:
    """Logs each fallback episode once when it starts and once, with its count, when it ends
    (the next command of another status, a new simulator episode or shutdown): one line per
    event, never a throttled stream that hides how many commands fell back."""

    def __init__(self, logger: Any) -> None:
        self._logger = logger
        self.current: FallbackEpisode | None = None
        self.finished: list[FallbackEpisode] = []

    def record(self, step: int, status: int, text: str) -> None:
        current = self.current
        if current is not None and status == current.status:
            current.last_step, current.count = step, current.count + 1
            return
        self.close()
        if status != OK:
            self.current = FallbackEpisode(status, step, step, 1, text)
            self._logger.warning(f"step {step}: fallback episode started: "
                                 f"{STATUS_NAMES.get(status, status)}: {text}")

    def close(self) -> None:
        if self.current is not None:
            self.finished.append(self.current)
            self._logger.warning(f"fallback episode ended: {self.current.describe()}")
            self.current = None


def gate_settings(node: NodeSettings) -> gate.GateSettings:
    return gate.GateSettings(node.mode, node.input == "odometry", node.lockstep_input_timeout_s,
                             node.state_timeout_s, node.odometry_max_age_s,
                             node.odometry_max_future_s)


def service_policy(settings: PredictorSettings, mode: str) -> ServicePolicy:
    """The PredictBatch call policy of planner mode ``mode``: lockstep waits for the answer,
    realtime has a deadline."""
    if mode == "lockstep":
        return ServicePolicy("wait", settings.lockstep_timeout_s,
                             retry_steps=settings.lockstep_retry_steps)
    return ServicePolicy("deadline", settings.service_timeout_s,
                         retry_period_s=settings.retry_period_s)


class PlannerNode(ManagedNode):
    """See the module docstring. A managed node (``ros/lifecycle.py``): configure builds the
    predictor and the planner, activate starts the inputs, deactivate ends commanding with the
    braking fallback; with ``node.autostart`` (the default) the constructor does the first two.
    ``close()`` ends the node's lifecycle (shutdown)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(PLANNER_NODE_NAME, "node.autostart", **node_kwargs)
        self._service: ServicePredictor | None = None
        self._inputs: list[Any] = []  # subscriptions and timers, while active
        self.start()

    # -- lifecycle --------------------------------------------------------------------------------
    def configure(self) -> None:
        if not hasattr(self, "config"):  # read-only parameters: read once, the same each time
            self.config: PlannerNodeConfig = read_node_config(self, planner_node_config,
                                                              runtime_settable=(RUNTIME_PREFIX,))
            self.add_on_set_parameters_callback(self._on_set_parameters)
        planner_cfg = self._build_planner()
        cfg = self.config
        if cfg.node.torch_threads > 0:
            torch.set_num_threads(cfg.node.torch_threads)
        self.history = ros_history.TrafficHistory(cfg.node.history_steps, planner_cfg.dt,
                                                  cfg.node.max_vehicles, cfg.node.frame_id)
        self._max_state_bytes = ros_in.max_traffic_state_bytes(cfg.node.max_vehicles)
        self.road: RoadGeometry | None = None
        self.reference_speed = 0.0
        self.odometry = ros_in.OdometryTrack()  # the latest accepted ego odometry
        odometry_input = cfg.node.input == "odometry"
        if odometry_input:
            self.reference_speed = cfg.road.reference_speed
            if cfg.road_frame.reference_line != "lanelet2":  # else the map's lanes
                self.road = cfg.road.geometry()
        # The Frenet frame of a curved road and the ego reference point (ros/road_frame.py).
        self.road_frame = road_frame.RoadFrame(
            cfg.road_frame, cfg.node.frame_id, planner_cfg.bicycle,
            road_frame.TransformLookup(self) if cfg.road_frame.frenet else None)
        self._frame_pending: tuple[TrafficState, float] | None = None  # waits for the line
        if cfg.road_frame.reference_line in ("points", "lanelet2"):
            self._load_reference_line()
        self.gate = gate.InputGate(gate_settings(cfg.node), has_road=odometry_input)
        self.rejected_messages = 0
        self.commands_sent = 0
        self.fallbacks: dict[int, int] = {STALE: 0, INVALID: 0, PREDICTOR_FALLBACK: 0}
        self.fallback_log = FallbackLog(self.get_logger())
        self.episodes_started = 0  # episodes after the first one (the first uses planner.seed)
        # the goal and speed limit at run time (core/goal.py)
        self.goals = GoalState(self.config.node.initial_goal)
        self._goal_changed = False  # a step changed the goal: /diagnostics says so at once
        self.health = PlannerHealth(cfg.diagnostics, cfg.diagnostics.solve_budget_ms
                                    or 1e3 * planner_cfg.dt, self.predictor.primary.name,
                                    goal=self.goals.check)
        self._goal_service = self.create_service(SetLaneGoal, "set_lane_goal",
                                                 self._on_goal_request)
        self._create_publishers()
        # Inactive until activate: see activate / deactivate.
        self.diagnostics = DiagnosticsPublisher(self, self.health.checks,
                                                cfg.diagnostics.period_s, cfg.qos.diagnostics,
                                                active=False)
        self.get_logger().info(
            f"mode={cfg.node.mode} input={cfg.node.input} predictor={cfg.predictor.mode}:"
            f"{self._service.service_name if self._service else cfg.predictor.model} "
            f"K={planner_cfg.sampling.num_samples} H={planner_cfg.horizon} "
            f"device={self.planner.device}")

    def _load_reference_line(self) -> None:
        """The line of ``road_frame.reference_line: points | lanelet2`` (and with lanelet2 and
        odometry input the road); ConfigError naming the key where it gives none."""
        cfg = self.config
        try:
            if cfg.road_frame.reference_line == "points":
                line = road_frame.points_line(cfg.road_frame, cfg.node.frame_id)
            else:
                road = road_frame.lanelet2_road(cfg.road_frame)
                line = road.line
                if cfg.node.input == "odometry":
                    self.road = road.geometry(cfg.road.source_lane, cfg.road.target_lane)
            self.road_frame.set_line(line, self.road)
        except (ValueError, ros_in.MessageRejected) as err:
            key = ("road_frame.points_x" if cfg.road_frame.reference_line == "points"
                   else "road_frame.lanelet2_map")
            raise ConfigError(key, str(err)) from None

    def activate(self) -> None:
        self._create_inputs(self.planner.config.dt)
        self.diagnostics.set_active(True)

    def deactivate(self) -> None:
        """Inputs off, then the braking fallback for whatever was waiting or, if nothing was,
        for the latest step: the last command the node sends until it is active again (none
        when the process ends: ``close()``)."""
        for entity in self._inputs:
            if isinstance(entity, Timer):
                self.destroy_timer(entity)
            else:
                self.destroy_subscription(entity)
        self._inputs = []
        stop = self.gate.stop("planner deactivated: keep lane and brake "
                              "(planner.accel_min) until it is active again")
        if not self.closing:
            self._apply(stop)
        self.fallback_log.close()
        # /diagnostics goes on: every check a WARN saying the node is inactive.
        self.diagnostics.set_active(False, publish=not self.closing)

    def cleanup(self) -> None:
        log = getattr(self, "fallback_log", None)
        if log is not None:
            log.close()
        if self._service is not None:
            self._service.close()
            self._service = None
        goal_service = getattr(self, "_goal_service", None)
        if goal_service is not None:
            self.destroy_service(goal_service)
            self._goal_service = None
        self.release_outputs(("command_pub", "path_pub", "diagnostics_pub", "marker_pub",
                              "ackermann_pub"))
        self.planner = self.predictor = None  # type: ignore[assignment]

    def close(self) -> None:
        self.shut_down()

    def _build_planner(self) -> PlannerConfig:
        """The predictor (wrapped in its constant-velocity fallback) and the planner; returns
        the planner's config as run. ConfigError names the key that does not fit."""
        cfg = self.config
        primary = self._make_predictor()
        planner_cfg = cfg.planner
        if cfg.predictor.mode == "service" and planner_cfg.report_predictions:
            # One PredictBatch per step; predictor_node predicts for the executed plan.
            planner_cfg = dataclasses.replace(planner_cfg, report_predictions=False)
        self.predictor = FallbackPredictor(primary)
        try:
            self.planner = IannMppiPlanner(planner_cfg, self.predictor)
        except RuntimeError as err:  # e.g. device 'cuda' without a GPU
            raise ConfigError("planner.device", str(err)) from None
        except ConfigError as err:  # a predictor that cannot serve this horizon or dt
            raise err.within("planner") from None
        # Checked here too, not only per step: else every step would be a fallback.
        mismatch = history_mismatch(primary, cfg.node.history_steps)
        if mismatch is not None:
            raise ConfigError(f"node.{mismatch[0]}", mismatch[1])
        return planner_cfg

    def _create_publishers(self) -> None:
        """Lifecycle publishers (``qos.<topic>``): made here, so subscribers match them early;
        they publish only while the node is active (the last command of deactivate included)."""
        self.command_pub = self._publisher(ControlCommand, "control_command")
        self.path_pub = self._publisher(Path, "planned_path")
        self.diagnostics_pub = self._publisher(PlannerDiagnostics, "planner_diagnostics")
        self.marker_pub = self._publisher(MarkerArray, "planner_markers")
        self.ackermann_pub = (self._publisher(AckermannDriveStamped, "ackermann_cmd")
                              if self.config.node.publish_ackermann else None)

    def _create_inputs(self, dt: float) -> None:
        """Subscriptions and timers."""
        cfg = self.config
        inputs = self._inputs
        # The road (or the odometry) first: the executor serves ready subscriptions in creation
        # order, and a new episode's RoadGeometry (its reference speed) must be in before its
        # step 0 is planned. Raw (CDR bytes) and decoded here: an oversized or undecodable
        # payload is counted and answered instead of being dropped, or deserialized in full
        # first, inside rclpy.
        if cfg.node.input == "odometry":
            inputs.append(self._subscription(Odometry, "ego_odom", self._on_odometry_data))
        else:
            inputs.append(self._subscription(RoadGeometryMsg, "road_geometry",
                                             self._on_road_data))
        if cfg.road_frame.reference_line == "path_topic":
            inputs.append(self._subscription(Path, "reference_path",
                                             self._on_reference_path_data))
        inputs.append(self._subscription(TrafficState, "traffic_state", self._on_state_data))
        inputs.append(self._subscription(SpeedLimit, "speed_limit", self._on_speed_limit_data))
        inputs.append(steady_timer(self, WATCHDOG_PERIOD_S, self._on_watchdog))
        if cfg.node.mode == "realtime":
            inputs.append(steady_timer(self, dt, self._on_realtime_tick))

    def _publisher(self, msg_type: type, topic: str) -> Any:
        """A lifecycle publisher on ``topic`` with its ``qos.<topic>`` parameters."""
        settings = getattr(self.config.qos, topic)
        return self.create_lifecycle_publisher(
            msg_type, topic, qos_profile(settings),
            event_callbacks=publisher_events(topic, settings, f"qos.{topic}", self.get_logger()))

    def _subscription(self, msg_type: type, topic: str, callback: Any) -> Any:
        """A raw subscription with its ``qos.<topic>`` parameters; a publisher it cannot match
        is an ERROR of the ``inputs`` check."""
        settings = getattr(self.config.qos, topic)
        return self.create_subscription(msg_type, topic, callback, qos_profile(settings),
                                        raw=True, event_callbacks=subscription_events(
                                            topic, settings, f"qos.{topic}", self.get_logger(),
                                            self.health.incompatible_qos.__setitem__))

    def _make_predictor(self) -> Predictor:
        settings = self.config.predictor
        if settings.mode == "service":
            # Resolved here: the client node ignores the command line, this node does not.
            self._service = ServicePredictor(
                self.resolve_service_name(settings.service_name), context=self.context,
                namespace=self.get_namespace(), node_name=f"{self.get_name()}_predict_client",
                policy=service_policy(settings, self.config.node.mode))
            return self._service
        try:
            return make_configured_predictor(settings)
        except Exception as err:  # noqa: BLE001 - e.g. missing weights: a start-up error
            message = f"could not create predictor: {err}"
            self.get_logger().error(f"invalid parameters: parameter 'predictor.model': {message}")
            raise ConfigError("predictor.model", message) from err

    # -- inputs ---------------------------------------------------------------------------------
    def _reject(self, step: int, reason: str) -> None:
        self.rejected_messages += 1
        self.health.rejected_input(time.monotonic(), reason)
        self.get_logger().warning(f"rejected input (step {step}): {reason}; "
                                  f"{self.rejected_messages} rejected so far",
                                  throttle_duration_sec=1.0)
        self._publish_fallback(step, INVALID, f"rejected input: {reason}")

    def _on_state_data(self, data: bytes) -> None:
        try:
            msg = ros_in.decode_message(data, TrafficState, self._max_state_bytes)
        except ros_in.MessageRejected as err:
            # The step is unknown: answer the one a lockstep simulator waits for.
            last = self.history.last_step
            self._reject(0 if last is None else last + 1, err.reason)
            return
        self._on_state(msg)

    def _on_road_data(self, data: bytes) -> None:
        try:
            msg = ros_in.decode_message(data, RoadGeometryMsg, ros_in.MAX_ROAD_GEOMETRY_BYTES)
        except ros_in.MessageRejected as err:
            self._reject_road(err.reason)
            return
        self._on_road(msg)

    def _reject_road(self, reason: str) -> None:
        self.rejected_messages += 1
        self.health.rejected_input(time.monotonic(), f"road_geometry: {reason}")
        self.get_logger().warning(f"rejected road_geometry: {reason}")

    def _on_odometry_data(self, data: bytes) -> None:
        msg = None
        try:
            msg = ros_in.decode_message(data, Odometry, ros_in.MAX_ODOMETRY_BYTES)
            frenet = self.config.road_frame.frenet  # then road_frame checks the frame
            odometry = ros_in.ego_from_odometry(msg, None if frenet else self.config.node.frame_id)
            odometry = self.road_frame.odometry_in_frame(odometry, msg.header.frame_id)
            restarted = self.odometry.add(odometry)
        except ros_in.MessageRejected as err:
            # Counted (diagnostics' rejected_messages) and logged, never used. A lockstep state
            # waiting for an odometry of this one's stamp gets the fallback now; one whose
            # odometry was undecodable (no stamp) after lockstep_input_timeout_s.
            self.rejected_messages += 1
            self.health.rejected_input(time.monotonic(), f"ego_odom: {err.reason}")
            self.get_logger().warning(f"rejected ego_odom: {err.reason}; "
                                      f"{self.rejected_messages} rejected so far",
                                      throttle_duration_sec=1.0)
            if msg is not None:
                self._apply(self.gate.odometry_rejected(
                    ros_in.stamp_to_seconds(msg.header.stamp), err.reason))
            return
        if restarted:
            self.get_logger().warning(
                f"ego_odom restarted at stamp {odometry.stamp_s:.3f} s after "
                f"{ros_in.RESTART_AFTER_DISORDERED} older odometries in a row")
        self._apply(self.gate.odometry_accepted(odometry.stamp_s))

    def _on_state(self, msg: TrafficState) -> None:
        if self.config.road_frame.frenet and not self._reference_line_ready(msg):
            return
        step, stamp = int(msg.step), msg.header.stamp
        odometry = self.odometry.latest
        use, actions = self.gate.arrived(msg, step, ros_in.stamp_to_seconds(stamp),
                                         None if odometry is None else odometry.stamp_s,
                                         time.monotonic())
        self._apply(actions)
        if not use:
            self.history.arrived(msg)  # on time, unusable: a hole, not a slower stream
            return
        if self.config.node.input == "odometry":
            assert self.road is not None and odometry is not None  # road.*; checked by the gate
            size = (self.planner.config.ego_length, self.planner.config.ego_width)
            msg = ros_in.with_ego(msg, odometry, size, self.road)
        if self.config.road_frame.frenet:  # map -> Frenet, the odometry's ego included
            try:
                msg = self.road_frame.state_to_frenet(msg, self.road)
            except ros_in.MessageRejected as err:
                self._reject(step, err.reason)
                return
        try:
            new_episode = self.history.add(msg, self.road)
        except ros_in.MessageRejected as err:
            self._reject(step, err.reason)
            return
        if self.history.restarted:
            self.get_logger().warning(f"step {step}: history restarted (padded): the states "
                                      "since the last one planned on could not be used")
        if new_episode:
            # Episode e is reseeded with planner.seed + e: sim_node runs episode e with its
            # seed + e, and the headless tools reset the planner with the episode seed, so with
            # equal seeds (both 0 by default) a ROS run reproduces the headless episodes.
            self.episodes_started += 1
            self.fallback_log.close()  # a fallback episode does not span simulator episodes
            self.planner.reset(self.config.planner.seed + self.episodes_started)
            self.goals.start(self.road, self._clock_s())  # the new episode's road's goal
            self.get_logger().info(f"step {step} after {self.gate.last_step}: new episode")
        self._apply(self.gate.accepted(step, stamp, time.monotonic()))

    def _reference_line_ready(self, msg: TrafficState) -> bool:
        """Whether the Frenet frame's line is known; else ``msg`` is held (lockstep) until
        the reference_path comes, as a state waits for its road, or answered (realtime)."""
        if self.road_frame.line is not None:
            return True
        if self.config.node.mode == "lockstep":
            if self._frame_pending is not None:
                self._publish_fallback(int(self._frame_pending[0].step), INVALID,
                                       "no reference_path received")
            self._frame_pending = (msg, time.monotonic())
            self.get_logger().info(f"step {int(msg.step)} waits for reference_path")
        else:
            self._publish_fallback(int(msg.step), INVALID, "no reference_path received")
        return False

    def _on_reference_path_data(self, data: bytes) -> None:
        try:
            msg = ros_in.decode_message(data, Path, road_frame.MAX_PATH_BYTES)
            line = road_frame.path_line(msg, self.config.node.frame_id,
                                        self.config.road_frame.knot_spacing_m)
            self.road_frame.set_line(line, self.road)
        except ros_in.MessageRejected as err:
            self.rejected_messages += 1
            self.health.rejected_input(time.monotonic(), f"reference_path: {err.reason}")
            self.get_logger().warning(f"rejected reference_path: {err.reason}")
            return
        self.get_logger().info(f"reference line: {line.length:.1f} m, largest curvature "
                               f"{line.max_abs_curvature():.4f} 1/m")
        if self._frame_pending is not None:
            pending, self._frame_pending = self._frame_pending[0], None
            self._on_state(pending)

    def _on_road(self, msg: RoadGeometryMsg) -> None:
        try:
            self.road, self.reference_speed = ros_in.road_from_msg(msg)
        except ros_in.MessageRejected as err:
            self._reject_road(err.reason)
            return
        self._apply(self.gate.road_arrived())

    def _on_watchdog(self) -> None:
        if self._frame_pending is not None:
            msg, since = self._frame_pending
            if time.monotonic() - since > self.config.node.lockstep_input_timeout_s:
                self._frame_pending = None
                self._publish_fallback(int(msg.step), INVALID, "no reference_path received")
        self._apply(self.gate.watchdog(time.monotonic()))

    def _on_realtime_tick(self) -> None:
        self._apply(self.gate.tick(time.monotonic()))

    def _apply(self, actions: Sequence[gate.Action]) -> None:
        """Carry out the input gate's actions, in order."""
        for action in actions:
            if isinstance(action, gate.Plan):
                self._plan_and_publish(action.step, action.stamp)
            elif isinstance(action, gate.Fallback):
                if action.rejected:
                    self._reject(action.step, action.text)
                else:
                    self._publish_fallback(action.step, FALLBACK_STATUS[action.kind],
                                           action.text)
            elif isinstance(action, gate.DropOdometry):
                self.odometry.drop()  # counted once: the next states wait for a valid one
            else:
                self._on_state(action.state)

    # -- planning and outputs -------------------------------------------------------------------
    def _plan_and_publish(self, step: int, stamp: Time) -> None:
        assert self.road is not None
        # 0 in the road message: not known; the planner then uses planner.reference_speed.
        obs = self._with_goal(self.history.observation(self.road, self.reference_speed or None))
        node = self.config.node
        markers = node.publish_markers and self.marker_pub.get_subscription_count() > 0
        try:
            result = self.planner.plan(obs, keep_samples=node.marker_samples if markers else 0)
        except InvalidObservation as err:
            self._reject(step, str(err))
            return
        except Exception as err:  # noqa: BLE001 - a planning failure must still answer the step
            self.get_logger().error(f"step {step}: planning failed: {err!r}")
            self._publish_fallback(step, INVALID, f"planning failed: {err}")
            return
        if result.new_episode is not None:  # a jump the message history took for a step
            self.get_logger().warning(f"step {step}: the planner reset itself: "
                                      f"{result.new_episode}")
        reasons = self.predictor.take_reasons()
        status, text = (PREDICTOR_FALLBACK, "; ".join(reasons)) if reasons else (OK, "")
        self._record_health(result, text or None)
        # On a curved road the straight-road plan's steering plus the bend's feedforward.
        steering = self.road_frame.steering(result.steering, obs.ego_state)
        sent = self._publish_command(ros_out.control_command(
            step, steering, result.acceleration, status, text, self._now()))
        # Everything else after the command: it is what the simulator waits for. The executed
        # plan's evaluation (PlanResult.evaluation) runs here, on first use.
        try:
            self._publish_outputs(result, obs.ego_state, step, stamp, sent)
        except Exception as err:  # noqa: BLE001 - the command is out; report, keep running
            self.get_logger().error(f"step {step}: diagnostics failed: {err!r}")
        # within the step, before the next state; every goal change as it happens
        if self._goal_changed:
            self._goal_changed = False
            self.diagnostics.publish()
        else:
            self.diagnostics.publish_if_changed()

    def _with_goal(self, obs: Observation) -> Observation:
        """``obs`` for the goal in force: its lane as the target lane, lane keeping on or off,
        v_ref under the speed limit (untouched without a request or limit: the paper's
        merge)."""
        before = self.goals.goal
        goal = self.goals.update(obs.road, obs.ego_state, obs.time, self._clock_s())
        if before is None or (before.kind, before.lane) != (goal.kind, goal.lane):
            self._goal_changed = True  # a new road's goal, or a merge completed
        road = self.goals.road_for_planning(obs.road)
        speed = obs.reference_speed
        if self.goals.speed_limit is not None:
            speed = self.goals.reference_speed(self.planner.reference_speed(obs))
        if road is obs.road and goal.kind == "merge" and speed == obs.reference_speed:
            return obs
        return dataclasses.replace(obs, road=road, reference_speed=speed,
                                   lane_keeping=goal.kind == "keep_lane")

    # -- goals and parameters at run time ---------------------------------------------------------
    def _on_goal_request(self, request: SetLaneGoal.Request,
                         response: SetLaneGoal.Response) -> SetLaneGoal.Response:
        """``set_lane_goal``: served while active, on the road and ego the node has now; a
        refusal (with its reason) leaves the goal as it was."""
        source = request.source or "set_lane_goal"
        kinds = {SetLaneGoal.Request.KEEP_LANE: True, SetLaneGoal.Request.CHANGE_LANE: False}
        try:
            if self.lifecycle_state != "active":
                raise self.goals.refuse(source, f"planner_node is {self.lifecycle_state}, "
                                                "not active")
            if request.request not in kinds:
                raise self.goals.refuse(source, f"request {request.request} is neither "
                                                "KEEP_LANE (0) nor CHANGE_LANE (1)")
            goal = self.goals.request(
                GoalRequest(kinds[request.request], int(request.target_lane), source),
                self.road, self.history.ego_lateral_position, self._clock_s())
            response.accepted = True
            self.get_logger().info(f"goal from {goal.source}: {goal.describe()}")
        except GoalRefused as err:
            response.accepted, response.reason = False, str(err)
            self.get_logger().warning(f"goal request from {source} refused: {err}")
        goal = self.goals.goal
        response.goal = "" if goal is None else goal.kind
        response.goal_lane = -1 if goal is None else goal.lane
        self.diagnostics.publish()  # the goal (or the refusal) on /diagnostics at once
        return response

    def _on_speed_limit_data(self, data: bytes) -> None:
        try:
            msg = ros_in.decode_message(data, SpeedLimit, MAX_SPEED_LIMIT_BYTES)
            self.goals.set_speed_limit(msg.speed_limit, msg.percentage, "speed_limit",
                                       self._clock_s())
        except (ros_in.MessageRejected, GoalRefused) as err:
            reason = err.reason if isinstance(err, ros_in.MessageRejected) else str(err)
            self.rejected_messages += 1
            self.health.rejected_input(time.monotonic(), f"speed_limit: {reason}")
            self.get_logger().warning(f"rejected speed_limit: {reason}; the limit stays "
                                      f"{self._speed_limit_text()}")
            return
        self.get_logger().info(f"speed limit: {self._speed_limit_text()}")

    def _speed_limit_text(self) -> str:
        limit = self.goals.speed_limit
        return "none" if limit is None else limit.describe()

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """``ros2 param set`` of a cost weight: checked by CostWeights as at start-up (the key
        and the reason in the refusal), then in force from the next planning step. Other
        parameters are read-only (their descriptors); rclpy refuses them before this."""
        changed = {p.name[len(RUNTIME_PREFIX):]: p.value for p in parameters
                   if p.name.startswith(RUNTIME_PREFIX)}
        if not changed or not hasattr(self, "config"):
            return SetParametersResult(successful=True)
        weights = dataclasses.asdict(self.config.planner.cost.weights)
        weights.update(changed)
        try:
            new = build_config(CostWeights, weights, prefix=RUNTIME_PREFIX.rstrip("."))
        except ConfigError as err:
            self.get_logger().warning(f"parameter change refused: {err}")
            return SetParametersResult(successful=False, reason=str(err))
        planner_cfg = self.config.planner
        cost = dataclasses.replace(planner_cfg.cost, weights=new)
        self.config = dataclasses.replace(self.config,
                                          planner=dataclasses.replace(planner_cfg, cost=cost))
        if getattr(self, "planner", None) is not None:
            self.planner.set_cost_weights(new)
        self.get_logger().info(f"cost weights changed: {changed}")
        return SetParametersResult(successful=True)

    def _clock_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _publish_outputs(self, result: PlanResult, ego_state, step: int, stamp: Time,
                         sent: ControlCommand) -> None:
        # Built only when someone listens: in lockstep the next state may already be waiting,
        # the markers alone cost about a millisecond of Python, and the executed plan's
        # evaluation behind all three (PlanResult.evaluation) about 0.4 ms.
        frame = self.config.node.frame_id
        if self.diagnostics_pub.get_subscription_count() > 0:
            self.diagnostics_pub.publish(ros_out.planner_diagnostics(
                result, step, sent.status, sent.status_text, self.rejected_messages, self._now(),
                self.predictor.name))
        if self.path_pub.get_subscription_count() > 0:
            self.path_pub.publish(self.road_frame.path_to_map(ros_out.planned_path(
                result, ego_state, stamp, self.planner.config.dt, frame)))
        if self.config.node.publish_markers and self.marker_pub.get_subscription_count() > 0:
            self.marker_pub.publish(self.road_frame.markers_to_map(ros_markers.plan_markers(
                result, ego_state, stamp, frame, self.config.node.marker_samples)))

    def _record_health(self, result: PlanResult, failure: str | None) -> None:
        """The step's solve time and its prediction (answer time: the service's round trip,
        or the in-process prediction) for the /diagnostics checks."""
        now, service = time.monotonic(), self._service
        self.health.solved(now, result.solve_time_ms)
        answer_ms = service.last_round_trip_ms if service else result.prediction_time_ms
        self.health.predicted(now, failure, answer_ms, service.timeouts if service else 0)

    def _publish_fallback(self, step: int, status: int, text: str) -> None:
        sent = self._publish_command(self._fallback_command(step, status, text))
        self.diagnostics_pub.publish(ros_out.planner_diagnostics(
            None, step, sent.status, sent.status_text, self.rejected_messages, self._now(),
            self.predictor.name))
        self.diagnostics.publish_if_changed()

    def _fallback_command(self, step: int, status: int, text: str) -> ControlCommand:
        # Keep the lane and slow down: the one command that is safe without a plan.
        return ros_out.control_command(step, 0.0, self.planner.config.accel_min, status, text,
                                       self._now())

    def _publish_command(self, command: ControlCommand) -> ControlCommand:
        """The final guard: nothing non-finite leaves the node."""
        if not ros_out.is_finite_command(command):
            self.get_logger().error(f"step {command.step}: non-finite command replaced")
            command = self._fallback_command(command.step, INVALID,
                                             "non-finite command replaced by the fallback")
        if not ros_out.is_finite_command(command):
            # The replacement is checked too. Unreachable with a validated config (accel_min
            # is finite); should it happen, nothing is sent and the simulator applies its own
            # fallback after its command timeout.
            self.get_logger().error(f"step {command.step}: the fallback command is non-finite "
                                    f"(planner.accel_min={self.planner.config.accel_min}); "
                                    "nothing sent")
            return command
        if command.status != OK:
            self.fallbacks[command.status] = self.fallbacks.get(command.status, 0) + 1
        self.fallback_log.record(int(command.step), int(command.status), command.status_text)
        self.command_pub.publish(command)
        if self.ackermann_pub is not None:
            self.ackermann_pub.publish(ros_out.ackermann_command(
                command, self.history.ego_speed, self.planner.config.dt,
                self.config.node.ackermann_frame_id))
        self.commands_sent += 1
        self.health.command(int(command.step), STATUS_KINDS.get(command.status, "unknown"),
                            command.status_text)
        return command

    def _now(self) -> Time:
        return self.get_clock().now().to_msg()


def main(args: Sequence[str] | None = None) -> int:
    return run_node(PLANNER_NODE_NAME, PlannerNode, args)


if __name__ == "__main__":
    sys.exit(main())
