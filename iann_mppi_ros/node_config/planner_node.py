"""planner_node's parameters (``params/planner.yaml``): the planner, how the node runs, where
its inputs and road come from, its QoS and diagnostics. ROS-free, so the library and the tools
read planner_node's params file without importing the node (``nodes/planner_node.py``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from iann_mppi_ros.core.config import bounded, build_config, check, check_fields, load_config
from iann_mppi_ros.core.health import PlannerHealthConfig
from iann_mppi_ros.core.observation import MAX_ABS_POSITION_M, MAX_ABS_SPEED_MPS, RoadGeometry
from iann_mppi_ros.core.planner_config import (
    MAX_HORIZON,
    MAX_VEHICLES,
    PLANNER_NODE_NAME,
    PlannerConfig,
)
from iann_mppi_ros.core.qos import PlannerQos
from iann_mppi_ros.core.road_frame_settings import RoadFrameSettings
from iann_mppi_ros.planning import PredictorSettings


@dataclass(frozen=True)
class NodeSettings:
    """``node.*``: how the node runs (see the module docstring for the modes)."""

    mode: Literal["lockstep", "realtime"] = "lockstep"
    # Configure and activate at start-up (ros2 run, the tests); false: start unconfigured and
    # wait for a lifecycle manager's transitions (the launch file and the tools do so)
    autostart: bool = True
    # Where the ego state and the road come from: traffic_state (TrafficState.ego and the
    # road_geometry topic, as sim_node publishes them) or odometry (the ego from nav_msgs/
    # Odometry on ego_odom, as a localization module publishes it; the road from road.*).
    input: Literal["traffic_state", "odometry"] = "traffic_state"
    # The goal a new road (episode) starts with: merge into its target lane (the paper's
    # episode), or keep_lane: stay centred in its source lane until a set_lane_goal request
    # (an AV stack whose mission planner asks for the lane change; core/goal.py)
    initial_goal: Literal["merge", "keep_lane"] = "merge"
    # odometry input, realtime: a TrafficState whose latest odometry is older than this is
    # answered by the stale-state fallback (lockstep waits for the odometry of its stamp)
    odometry_max_age_s: float = bounded(0.5, 0, low_open=True)
    # odometry input: an odometry stamped more than this after the TrafficState it is matched
    # to is rejected (a clock or stamp fault; its pose is not that state's) and dropped; the
    # state gets the invalid-input fallback. Lockstep stamps them equal; in realtime the
    # latest odometry may lead the latest state by a state period and its latency.
    odometry_max_future_s: float = bounded(1.0, 0, 60.0)
    publish_ackermann: bool = False  # also ackermann_msgs/AckermannDriveStamped on ackermann_cmd
    ackermann_frame_id: str = "base_link"  # header.frame_id of the Ackermann commands
    state_timeout_s: float = bounded(  # realtime: a state older than this is stale
        1.0, 0, low_open=True)
    # Lockstep: how long a state waits for its road_geometry (or, with input: odometry, for an
    # odometry as new as it). A liveness limit for a peer that never sends one (the road is
    # latched and on its way), not a deadline: far above any delivery time, below sim_node's
    # lockstep_timeout_s (30 s).
    lockstep_input_timeout_s: float = bounded(10.0, 0, low_open=True)
    marker_samples: int = bounded(20, 0)  # sampled trajectories drawn in planner_markers (0 = none)
    publish_markers: bool = True
    max_vehicles: int = bounded(  # TrafficStates with more surrounding vehicles are rejected
        64, 0, MAX_VEHICLES)
    history_steps: int = bounded(  # observed history length T_hist (the simulator's history_steps)
        8, 2, MAX_HORIZON, note=" (the neural encoders need one displacement)")
    frame_id: str = "map"
    # CPU threads for torch (0 = torch's default, one per core). 1 by default: the stack runs
    # several processes on one machine, and torch's worker threads spin-wait, so two
    # processes with a thread per core each slow each other down by orders of magnitude.
    torch_threads: int = bounded(1, 0)

    def __post_init__(self) -> None:
        check_fields(self)
        check(bool(self.frame_id), "frame_id", "must not be empty")


@dataclass(frozen=True)
class RoadSettings:
    """``road.*``: the road with ``node.input: odometry`` (there is no road_geometry topic then).
    A straight road along +x in ``node.frame_id``, as :class:`RoadGeometry` describes it."""

    lane_centers_y: tuple[float, ...] = ()  # [m] lane centres, ascending y (odometry: required)
    lane_width: float = bounded(4.0, 0, 100.0, low_open=True)  # [m]
    boundary_low_y: float | None = None  # [m] road edge (unset: lowest centre - lane_width / 2)
    boundary_high_y: float | None = None  # [m] (unset: highest centre + lane_width / 2)
    source_lane: int = 0  # index into lane_centers_y of the lane the ego merges from
    target_lane: int = 1  # the lane it merges into
    reference_speed: float = bounded(  # [m/s] v_ref (0: planner.reference_speed)
        0.0, 0, MAX_ABS_SPEED_MPS)

    def __post_init__(self) -> None:
        check_fields(self)
        centres = self.lane_centers_y
        if not centres:
            return
        check(len(centres) >= 2, "lane_centers_y", f"needs at least 2 lanes, got {list(centres)}")
        check(all(b > a for a, b in zip(centres, centres[1:], strict=False)), "lane_centers_y",
              f"must be strictly ascending, got {list(centres)}")
        check(all(abs(y) <= MAX_ABS_POSITION_M for y in centres), "lane_centers_y",
              f"must be within +-{MAX_ABS_POSITION_M} m")
        low, high = self.boundaries()
        check(low <= centres[0], "boundary_low_y", f"{low} is above the lowest lane centre")
        check(high >= centres[-1], "boundary_high_y", f"{high} is below the highest lane centre")
        for key in ("source_lane", "target_lane"):
            check(0 <= getattr(self, key) < len(centres), key,
                  f"{getattr(self, key)} is not an index of lane_centers_y")
        check(self.source_lane != self.target_lane, "target_lane", "must differ from source_lane")

    def boundaries(self) -> tuple[float, float]:
        centres, half = self.lane_centers_y, 0.5 * self.lane_width
        low = centres[0] - half if self.boundary_low_y is None else self.boundary_low_y
        high = centres[-1] + half if self.boundary_high_y is None else self.boundary_high_y
        return low, high

    def geometry(self) -> RoadGeometry:
        low, high = self.boundaries()
        return RoadGeometry(lane_centers_y=self.lane_centers_y, lane_width=self.lane_width,
                            boundary_low_y=low, boundary_high_y=high,
                            source_lane=self.source_lane, target_lane=self.target_lane)


@dataclass(frozen=True)
class PlannerNodeConfig:
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    node: NodeSettings = field(default_factory=NodeSettings)
    predictor: PredictorSettings = field(default_factory=PredictorSettings)
    road: RoadSettings = field(default_factory=RoadSettings)
    road_frame: RoadFrameSettings = field(default_factory=RoadFrameSettings)
    qos: PlannerQos = field(default_factory=PlannerQos)
    diagnostics: PlannerHealthConfig = field(default_factory=PlannerHealthConfig)

    def __post_init__(self) -> None:
        check(not (self.road_frame.frenet and self.predictor.mode == "service"),
              "road_frame.reference_line", "needs predictor.mode: inprocess (predictor_node "
              "reads traffic_state in map, not in the planner's Frenet frame)")
        if self.node.input == "odometry":
            if self.road_frame.reference_line == "lanelet2":
                check(not self.road.lane_centers_y, "road.lane_centers_y", "comes from the "
                      "Lanelet2 map with road_frame.reference_line: lanelet2 (leave it unset)")
                return
            check(bool(self.road.lane_centers_y), "road.lane_centers_y",
                  "is required with node.input: odometry (the road comes from road.*)")
            return
        # traffic_state: the road comes from road_geometry; a road.* set here would be ignored.
        default = RoadSettings()
        given = [f.name for f in dataclasses.fields(RoadSettings)
                 if getattr(self.road, f.name) != getattr(default, f.name)]
        check(not given, f"road.{given[0] if given else ''}",
              "applies only with node.input: odometry (else the road is road_geometry's)")


def planner_node_config(values: Mapping[str, Any]) -> PlannerNodeConfig:
    """planner_node's config from its nested parameters."""
    return build_config(PlannerNodeConfig, values)


def load_planner_node_config(path: str | Path | None,
                             overrides: Mapping[str, Any] | None = None) -> PlannerNodeConfig:
    """planner_node's config from its params file (None or "": the defaults) and dotted
    overrides (``{"planner.sampling.num_samples": 400}``)."""
    return load_config(PlannerNodeConfig, path, PLANNER_NODE_NAME, overrides)
