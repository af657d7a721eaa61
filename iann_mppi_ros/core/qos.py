"""The QoS of one topic as plain, validated config data (``qos.<topic>.*`` parameters).

Kept free of rclpy so that every node's typed config (the simulator's included) can hold it;
``iann_mppi_ros.ros.qos`` turns it into an rclpy ``QoSProfile``. The four policies are the
ones that decide whether a publisher and a subscription match and what a late joiner gets:
reliability (a ``reliable`` subscription matches only reliable publishers; ``best_effort``
matches both, a sensor-data publisher too), durability (``transient_local``: a late joiner
gets the last ``depth`` messages; a transient-local subscription matches only
transient-local publishers), history and depth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from iann_mppi_ros.core.config import bounded, check_fields

MAX_QOS_DEPTH = 10_000  # a history deeper than this is a configuration error, not a need

Reliability = Literal["reliable", "best_effort"]
Durability = Literal["volatile", "transient_local"]
History = Literal["keep_last", "keep_all"]


@dataclass(frozen=True)
class TopicQos:
    """``qos.<topic>``: one topic's QoS policies."""

    reliability: Reliability = "reliable"  # reliable | best_effort (matches sensor-data publishers)
    durability: Durability = "volatile"  # volatile | transient_local (latched: late joiners get it)
    history: History = "keep_last"  # keep_last (depth messages) | keep_all
    depth: int = bounded(10, 1, MAX_QOS_DEPTH)  # messages kept with keep_last (ignored by keep_all)

    def __post_init__(self) -> None:
        check_fields(self)

    def describe(self) -> str:
        """``reliable, volatile, keep_last 10`` (for logs and diagnostics)."""
        history = f"keep_last {self.depth}" if self.history == "keep_last" else "keep_all"
        return f"{self.reliability}, {self.durability}, {history}"


def reliable(depth: int = 10) -> TopicQos:
    """Reliable, volatile, keep last ``depth``: the stack's default for streams."""
    return TopicQos(depth=depth)


def latched() -> TopicQos:
    """Reliable, transient local, keep last 1: a value a late joiner needs (the road)."""
    return TopicQos(durability="transient_local", depth=1)


def _reliable() -> TopicQos:
    return reliable()


@dataclass(frozen=True)
class PlannerQos:
    """``qos.*`` of planner_node: one entry per topic (inputs first)."""

    traffic_state: TopicQos = field(default_factory=_reliable)
    road_geometry: TopicQos = field(default_factory=latched)
    ego_odom: TopicQos = field(default_factory=_reliable)
    # road_frame.reference_line: path_topic (latched, as sim_node publishes it)
    reference_path: TopicQos = field(default_factory=latched)
    speed_limit: TopicQos = field(default_factory=_reliable)  # volatile: matches any publisher
    control_command: TopicQos = field(default_factory=_reliable)
    ackermann_cmd: TopicQos = field(default_factory=_reliable)
    # latched: a late joiner (a visualizer, a monitor) gets the latest plans at once
    planned_path: TopicQos = field(
        default_factory=lambda: TopicQos(durability="transient_local"))
    planner_diagnostics: TopicQos = field(default_factory=_reliable)
    planner_markers: TopicQos = field(default_factory=_reliable)
    diagnostics: TopicQos = field(default_factory=_reliable)


@dataclass(frozen=True)
class PredictorQos:
    """``qos.*`` of predictor_node (the PredictBatch service keeps the services' default)."""

    traffic_state: TopicQos = field(default_factory=_reliable)
    road_geometry: TopicQos = field(default_factory=latched)
    planned_path: TopicQos = field(default_factory=_reliable)
    predicted_trajectories: TopicQos = field(default_factory=_reliable)
    predictor_markers: TopicQos = field(default_factory=_reliable)
    diagnostics: TopicQos = field(default_factory=_reliable)


@dataclass(frozen=True)
class SimQos:
    """``qos.*`` of sim_node."""

    control_command: TopicQos = field(default_factory=_reliable)
    clock: TopicQos = field(default_factory=_reliable)
    tf: TopicQos = field(default_factory=lambda: reliable(100))  # tf2's broadcaster QoS
    traffic_state: TopicQos = field(default_factory=_reliable)
    road_geometry: TopicQos = field(default_factory=latched)
    episode_status: TopicQos = field(default_factory=_reliable)
    ego_odom: TopicQos = field(default_factory=_reliable)
    sim_markers: TopicQos = field(default_factory=_reliable)
    applied_command: TopicQos = field(default_factory=_reliable)
    reference_path: TopicQos = field(default_factory=latched)  # curved_road.enabled
    diagnostics: TopicQos = field(default_factory=_reliable)


@dataclass(frozen=True)
class AdapterQos:
    """``qos.*`` of autoware_adapter: one entry per topic (inputs first)."""

    tracked_objects: TopicQos = field(default_factory=_reliable)
    ego_odom: TopicQos = field(default_factory=_reliable)
    # route_requests: latched, as Autoware's mission planner publishes its route
    route: TopicQos = field(default_factory=latched)
    control_command: TopicQos = field(default_factory=_reliable)
    planned_path: TopicQos = field(default_factory=_reliable)
    traffic_state: TopicQos = field(default_factory=_reliable)
    control_cmd: TopicQos = field(default_factory=_reliable)
    trajectory: TopicQos = field(default_factory=_reliable)
    cmd_vel: TopicQos = field(default_factory=_reliable)
    diagnostics: TopicQos = field(default_factory=_reliable)
