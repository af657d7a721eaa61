"""rclpy wrapper around :class:`sim_node.world.TrafficWorld` (node ``sim_node``).

    sim_node --ros-args --params-file params/sim.yaml

Publishes ``/clock``, ``/tf`` (``map -> <ns>/ego``: ``ego`` at the root, ``car1/ego`` under
``/car1``), ``traffic_state``, ``road_geometry`` (transient local, once per
episode), ``episode_status``, ``ego_odom`` (child frame ``<ns>/ego``), ``sim_markers``
(marker namespaces prefixed ``<ns>/``), ``/diagnostics`` (checks stepping and inputs:
the lockstep wait for a command, the realtime step rate, its own fallbacks; thresholds
``diagnostics.*``; every topic's QoS a ``qos.<topic>.*`` parameter) and ``applied_command`` (the
command actually applied to step k, with the planner's status, or ``STATUS_FALLBACK_TIMEOUT``
when the simulator substituted its fallback); subscribes ``control_command``.

Fallbacks are counted wherever the episode is reported: each applied command's status goes into
the episode log (``EpisodeLog.command_status``), so the episode metrics (``fallback_steps``,
``planner_fallback_steps``, ``predictor_fallback_steps``), every ``episode_status`` message and
the end-of-episode log line (a warning naming the counts when there was any) all say whether the
commands were planned as configured. That line ends with the episode's metrics as one JSON
object (:func:`metrics_json`), ``null`` where a value is undefined: ``merge_time`` when the ego
did not merge, ``planning_cost`` when no step recorded one.

Modes:
- ``lockstep``: publish step k, wait for the ControlCommand whose ``step == k``, apply it and
  advance, however long the planner takes. Only after ``lockstep_timeout_s`` of wall time
  without it (a dead planner) apply the fallback (zero steering, ``fallback_acceleration`` =
  -0.5 m/s^2 by default), log a warning and continue.
- ``realtime``: advance every ``dt / realtime_factor`` wall seconds with the latest valid
  command; the fallback applies while there is none yet this episode or the latest one is
  older than ``command_timeout_s``.
Commands with non-finite values are rejected (counted, logged) and treated as missing;
commands for another step are ignored in lockstep (counted as stale).

At start-up the node waits up to ``wait_for_peers_s`` until ``min_subscribers`` subscribers
are matched on ``traffic_state`` (and, in lockstep, a ``control_command`` publisher), then
``peers_settle_s`` more (a recorder's other subscriptions match a moment later), so step 0
is not lost to DDS discovery. Episode ``e`` uses seed ``seed + e``; after ``num_episodes``
episodes the node exits with status 0. With ``plot_dir`` set, each finished episode is also
rendered to a PNG there (``sim_node.plot.render_episode`` of the exact episode log).
Invalid parameters: the ConfigError (naming the key) is logged and the process exits with 2
(the shared :mod:`iann_mppi_ros.ros.params` path every node of the package uses).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from iann_mppi_msgs.msg import ControlCommand, EpisodeStatus, RoadGeometry, TrafficState
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from iann_mppi_ros.core.config import ConfigError
from iann_mppi_ros.core.health import SimHealth
from iann_mppi_ros.ros.clock import steady_timer
from iann_mppi_ros.ros.diagnostics import DiagnosticsPublisher
from iann_mppi_ros.ros.params import EXIT_INVALID_PARAMS, read_node_config, run_node
from iann_mppi_ros.ros.qos import publisher_events, qos_profile, subscription_events
from sim_node import messages
from sim_node.config import NODE_NAME, SimNodeConfig, sim_node_config
from sim_node.curved_road import PATH_MARGIN_M, PATH_SPACING_M, reference_line
from sim_node.world import TrafficWorld

__all__ = ["EXIT_INVALID_PARAMS", "SimNode", "main"]

WATCHDOG_PERIOD_S = 0.005  # lockstep timeout resolution and start-up polling


def metrics_json(metrics: dict[str, Any]) -> str:
    """``metrics`` as strict JSON: a non-finite number (NaN: undefined) becomes ``null``."""
    return json.dumps({key: None if isinstance(value, float) and not math.isfinite(value)
                       else value for key, value in metrics.items()}, allow_nan=False)


class SimNode(Node):
    """The simulator node; ``finished`` turns true after the last episode."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(
            NODE_NAME, automatically_declare_parameters_from_overrides=True, **node_kwargs
        )
        try:
            self.config: SimNodeConfig = read_node_config(self, sim_node_config)
        except ConfigError:
            self.destroy_node()
            raise
        cfg = self.config
        self.line = reference_line(cfg.curved_road) if cfg.curved_road.enabled else None
        self.world = TrafficWorld(cfg.scenario, self.line)
        self.dt = cfg.scenario.episode.dt
        self.finished = False
        self.episode = -1
        self.rejected_commands = 0
        self.stale_commands = 0
        self.fallback_steps = 0
        self.episode_metrics: list[dict[str, Any]] = []
        self._clock_offset = 0.0  # /clock time at the start of the current episode
        self._started = False
        self._created = time.monotonic()
        self._ready_since: float | None = None
        self._deadline = math.inf  # lockstep: wall time by which step k's command is due
        self._latest: tuple[float, ControlCommand] | None = None  # realtime: (wall t, command)

        self.health = SimHealth(cfg.diagnostics, cfg.mode, cfg.realtime_factor / self.dt)
        # Frames of this stack: the ego is <namespace>/ego (car1/ego) in the shared map frame.
        self.frame_prefix = messages.frame_prefix(self.get_namespace())
        self.ego_frame = f"{self.frame_prefix}{messages.EGO_FRAME}"
        # /tf: tf2's dynamic broadcaster QoS by default (reliable, volatile, depth 100); it is
        # absolute, shared by every stack (the frames are prefixed).
        self.tf_pub = self._publisher(TFMessage, "/tf", "tf")
        # Absolute, as ROS time expects it; several stacks on one graph remap it
        # (-r /clock:=clock) so that one of them owns /clock (iann-mppi multi, README).
        self.clock_pub = self._publisher(Clock, "/clock", "clock")
        self.state_pub = self._publisher(TrafficState, "traffic_state")
        self.road_pub = self._publisher(RoadGeometry, "road_geometry")
        self.status_pub = self._publisher(EpisodeStatus, "episode_status")
        self.odom_pub = self._publisher(Odometry, "ego_odom")
        self.marker_pub = self._publisher(MarkerArray, "sim_markers")
        self.applied_pub = self._publisher(ControlCommand, "applied_command")
        self.path_pub = (self._publisher(PathMsg, "reference_path")
                         if self.line is not None else None)
        command_qos = cfg.qos.control_command
        self.command_sub = self.create_subscription(
            ControlCommand, "control_command", self._on_command, qos_profile(command_qos),
            event_callbacks=subscription_events(
                "control_command", command_qos, "qos.control_command", self.get_logger(),
                lambda topic, hint: self.health.rejected_command(
                    time.monotonic(), f"{topic}: incompatible QoS ({hint})")))
        self.diagnostics = DiagnosticsPublisher(self, self.health.checks,
                                                cfg.diagnostics.period_s, cfg.qos.diagnostics)
        self._watchdog = steady_timer(self, WATCHDOG_PERIOD_S, self._on_watchdog)
        self._realtime_timer = None
        self.get_logger().info(
            f"mode={cfg.mode} behavior={cfg.behavior} seed={cfg.seed} "
            f"episodes={cfg.num_episodes or 'unlimited'} timeout="
            f"{cfg.lockstep_timeout_s if cfg.mode == 'lockstep' else cfg.command_timeout_s}s"
        )

    def _publisher(self, msg_type: type, topic: str, key: str | None = None) -> Any:
        """A publisher on ``topic`` with its ``qos.<key>`` parameters (key: the topic)."""
        key = key or topic
        settings = getattr(self.config.qos, key)
        return self.create_publisher(msg_type, topic, qos_profile(settings),
                                     event_callbacks=publisher_events(
                                         topic, settings, f"qos.{key}", self.get_logger()))

    # -- clock and publishing --------------------------------------------------------------
    @property
    def clock_s(self) -> float:
        return self._clock_offset + self.world.status.time

    def _publish_step(self) -> None:
        """Everything a subscriber needs for the current step, /clock first."""
        clock_s, frame = self.clock_s, self.config.frame_id
        obs = self.world.observation()
        self.clock_pub.publish(Clock(clock=messages.stamp(clock_s)))
        line = self.line
        if line is None:
            self.state_pub.publish(messages.traffic_state(obs, clock_s, frame))
        else:
            self.state_pub.publish(messages.traffic_state_in_map(obs, line, clock_s, frame))
        self.status_pub.publish(
            messages.episode_status(
                self.world.status, self.episode, self._seed, self.config.behavior, clock_s,
                self.world.log,
            )
        )
        ego = self.world.log.ego_array()
        yaw_rate = (ego[-1, 2] - ego[-2, 2]) / self.dt if len(ego) > 1 else 0.0
        if line is not None:
            if len(ego) > 1:  # the map heading's change: the bend's turn included
                in_map = line.to_map(ego[-2:])
                yaw_rate = math.remainder(in_map[1, 2] - in_map[0, 2], math.tau) / self.dt
            obs_map = messages.map_observation(obs, line)
            markers = messages.markers_in_map(obs, line, clock_s, frame, self.frame_prefix)
        else:
            obs_map = obs
            markers = messages.markers(obs, clock_s, frame, self.frame_prefix)
        self.odom_pub.publish(messages.odometry(obs_map, yaw_rate, clock_s, frame,
                                                self.ego_frame))
        self.tf_pub.publish(messages.ego_transform(obs_map, clock_s, frame, self.ego_frame))
        self.marker_pub.publish(markers)
        self.health.published(time.monotonic())

    # -- episodes --------------------------------------------------------------------------
    def _start_episode(self) -> None:
        self.episode += 1
        self._seed = self.config.seed + self.episode
        obs = self.world.reset(self._seed, self.config.behavior)
        self._latest = None
        if self.path_pub is not None and self.line is not None:
            self.path_pub.publish(messages.reference_path(
                self.line, self.clock_s, self.config.frame_id, PATH_SPACING_M, PATH_MARGIN_M))
        self.road_pub.publish(
            messages.road_geometry(
                self.world.road, self.clock_s, self.config.frame_id, obs.reference_speed
            )
        )
        self.get_logger().info(f"episode {self.episode} (seed {self._seed}) started")
        self._publish_step()
        self._deadline = time.monotonic() + self.config.lockstep_timeout_s

    def _end_episode(self) -> None:
        status = self.world.status
        result = self.world.metrics()
        metrics = result.as_dict()
        metrics.update(episode=self.episode, seed=self._seed, reason=status.termination_reason)
        self.episode_metrics.append(metrics)
        if result.any_fallback:
            self.get_logger().warning(
                f"episode {self.episode} ended WITH FALLBACKS: {result.planner_fallback_steps} "
                f"of {result.steps} commands were the planner's fallback "
                f"({result.predictor_fallback_steps} planned with constant velocity instead of "
                f"the configured predictor), {result.fallback_steps} the simulator's: "
                f"{metrics_json(metrics)}")
        else:
            self.get_logger().info(f"episode {self.episode} ended: {metrics_json(metrics)}")
        if self.config.plot_dir:
            self._plot_episode()
        self._clock_offset += status.time
        if self.config.num_episodes and self.episode + 1 >= self.config.num_episodes:
            self.finished = True
            self.health.idle()
            self._deadline = math.inf
            if self._realtime_timer is not None:
                self._realtime_timer.cancel()
            return
        self._start_episode()

    def _plot_episode(self) -> None:
        # Imported here: matplotlib costs start-up time and only this option needs it.
        from sim_node.plot import render_episode

        folder = Path(self.config.plot_dir)
        name = f"episode{self.episode:03d}_{self.config.behavior}_seed{self._seed}.png"
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = render_episode(self.world.log, folder / name)
        except Exception as err:  # noqa: BLE001 - a plot must never take the simulator down
            self.get_logger().error(f"could not write the episode plot: {err}")
            return
        self.get_logger().info(f"episode plot: {path}")

    def _advance(self, steering: float, acceleration: float, status: int, text: str) -> None:
        """Apply a command with its status: the planner's (ok or its own fallback) or
        ``STATUS_FALLBACK_TIMEOUT`` for the simulator's fallback."""
        step = self.world.status.step
        fallback = status == ControlCommand.STATUS_FALLBACK_TIMEOUT
        if fallback:
            self.fallback_steps += 1
            self.get_logger().warning(
                f"step {step}: {text}; applying fallback (steering 0, "
                f"acceleration {acceleration} m/s^2)"
            )
        self.applied_pub.publish(
            messages.applied_command(step, steering, acceleration, status, text, self.clock_s)
        )
        _, world_status = self.world.step((steering, acceleration), fallback=fallback)
        self.world.log.command_status.append(int(status))
        self.health.stepped(time.monotonic(), text if fallback else None)
        self._publish_step()
        self._deadline = time.monotonic() + self.config.lockstep_timeout_s
        if world_status.done:
            self._end_episode()
        self.diagnostics.publish_if_changed()

    def _fallback(self, reason: str) -> None:
        self._advance(0.0, self.config.fallback_acceleration,
                      ControlCommand.STATUS_FALLBACK_TIMEOUT, reason)

    # -- callbacks -------------------------------------------------------------------------
    def _on_command(self, msg: ControlCommand) -> None:
        if not self._started or self.finished:
            return
        if not (math.isfinite(msg.steering_angle) and math.isfinite(msg.acceleration)):
            self.rejected_commands += 1
            self.health.rejected_command(time.monotonic(), f"non-finite command for step "
                                         f"{msg.step}")
            self.get_logger().warning(
                f"rejected non-finite command for step {msg.step} "
                f"({msg.steering_angle}, {msg.acceleration}); {self.rejected_commands} so far"
            )
            return
        if self.config.mode == "realtime":
            self._latest = (time.monotonic(), msg)
            return
        if msg.step != self.world.status.step:
            self.stale_commands += 1
            self.health.stale = self.stale_commands
            self.get_logger().debug(f"ignored command for step {msg.step}")
            return
        self._apply(msg)

    def _apply(self, msg: ControlCommand) -> None:
        self._advance(msg.steering_angle, msg.acceleration, int(msg.status), msg.status_text)

    def _peers_ready(self) -> bool:
        # Matched endpoints, not the graph cache: a subscriber that is in the graph but not yet
        # matched to this publisher would still miss step 0.
        if self.state_pub.get_subscription_count() < self.config.min_subscribers:
            return False
        return self.config.mode == "realtime" or self.command_sub.get_publisher_count() > 0

    def _on_watchdog(self) -> None:
        if self.finished:
            return
        now = time.monotonic()
        if not self._started:
            # Once the peers are matched, wait peers_settle_s more: a bag recorder creates its
            # subscriptions to all of this node's topics in one discovery pass, and the others
            # (applied_command, episode_status, ...) may match a moment after traffic_state.
            if self._ready_since is None and self._peers_ready():
                self._ready_since = now
            settled = (self._ready_since is not None
                       and now - self._ready_since >= self.config.peers_settle_s)
            if settled or now - self._created >= self.config.wait_for_peers_s:
                self._started = True
                self._start_episode()
                if self.config.mode == "realtime":
                    period = self.dt / self.config.realtime_factor
                    self._realtime_timer = steady_timer(self, period,
                                                       self._on_realtime_tick)
            return
        if self.config.mode == "lockstep" and now >= self._deadline:
            self._fallback(f"no command within {self.config.lockstep_timeout_s} s "
                           "(lockstep_timeout_s: the planner is not answering)")

    def _on_realtime_tick(self) -> None:
        if self.finished:
            return
        latest = self._latest
        if latest is None:
            self._fallback("no command received yet")
        elif time.monotonic() - latest[0] > self.config.command_timeout_s:
            self._fallback(f"latest command (step {latest[1].step}) is older than the timeout")
        else:
            self._apply(latest[1])


def main(args: Sequence[str] | None = None) -> int:
    return run_node(NODE_NAME, SimNode, args)


if __name__ == "__main__":
    sys.exit(main())
