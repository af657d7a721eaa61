"""Typed configuration of the merge simulator and its node (``params/sim.yaml``).

Defaults are the paper's setup (Simulation Setup, Table simulation-params) where it gives one
and the project's documented choice elsewhere. Every value is checked once, here, so a bad
params file fails at start-up with the offending key named.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from iann_mppi_ros.core.config import bounded, build_config, check, check_fields, load_config
from iann_mppi_ros.core.footprint import fitting_gap
from iann_mppi_ros.core.goal import MERGE_HOLD_S, MERGE_TOLERANCE_Y, MERGE_TOLERANCE_YAW
from iann_mppi_ros.core.health import SimHealthConfig
from iann_mppi_ros.core.idm import IdmParams
from iann_mppi_ros.core.qos import SimQos
from iann_mppi_ros.core.yield_zones import YieldRule, YieldZoneGeometry
from sim_node.curved_road import CurvedRoadConfig

NODE_NAME = "sim_node"
Behavior = Literal["probabilistic", "uncooperative", "cooperative"]
BEHAVIORS: tuple[str, ...] = ("probabilistic", "uncooperative", "cooperative")
YieldModel = Literal["per_step", "sticky"]
# Upper bounds: finite but absurd sizes would exhaust memory or spin a zero-period timer.
MAX_REALTIME_FACTOR = 100.0
MAX_FALLBACK_DECELERATION = 10.0  # [m/s^2], about 1 g
MAX_LANES = 16
MAX_TRAFFIC = 1000
MAX_COUNT = 1000
MIN_DT_S, MAX_DT_S = 1e-3, 10.0


@dataclass(frozen=True)
class RoadConfig:
    """Straight road along +x; lane ``i`` is centred at ``y = i * lane_width``."""

    num_lanes: int = bounded(2, 2, MAX_LANES)
    lane_width: float = bounded(4.0, 0, low_open=True)
    source_lane: int = 0
    target_lane: int = 1

    def __post_init__(self) -> None:
        check_fields(self)
        for key in ("source_lane", "target_lane"):
            lane = getattr(self, key)
            check(0 <= lane < self.num_lanes, key, f"{lane} is not a lane index")
        check(
            abs(self.source_lane - self.target_lane) == 1,
            "target_lane",
            "must be adjacent to source_lane (the behaviors' zones assume one lane change)",
        )


@dataclass(frozen=True)
class EgoConfig:
    """The planned vehicle; it starts at ``start_x`` on the source-lane centre at ``v_ref``."""

    length: float = bounded(4.5, 0, low_open=True)
    width: float = bounded(2.0, 0, low_open=True)
    l_f: float = bounded(1.4, 0, low_open=True)
    l_r: float = bounded(1.4, 0, low_open=True)
    start_x: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class TrafficConfig:
    """The target-lane platoon, its downstream pace and the optional lead vehicle.

    The platoon starts in IDM steady state: every vehicle at the platoon speed ``v_p`` with the
    equilibrium bumper gap ``s_e(v_p) = s*(v_p) / sqrt(1 - (v_p / v0)^delta)`` to its leader,
    where the drivers' desired speed is ``v0 = desired_speed_ratio * v_p`` (congested traffic:
    the drivers would go faster, the density holds them back). The front vehicle of each lane
    follows a *downstream pace*: a virtual leader (not a vehicle: never observed, never collided
    with) that drives at ``v_p`` and starts ``s_e(v_p)`` ahead of it, standing for the queue
    beyond the simulated stretch. So without a merge attempt the gaps neither open nor close.
    Platoon vehicle ``j`` (0 = rearmost) starts at
    ``start_x + offset + (j - vehicles_behind_ego + 0.5) * (s_e(v_p) + vehicle_length)``: the
    ego starts beside the middle of a gap that is too small for it.
    """

    num_vehicles: int = bounded(24, 0, MAX_TRAFFIC)
    vehicles_behind_ego: int = 12
    vehicle_length: float = bounded(4.5, 0, low_open=True)
    vehicle_width: float = bounded(2.0, 0, low_open=True)
    desired_speed_ratio: float = bounded(  # drivers' IDM v0 / platoon speed [-]
        2.0, 1, low_open=True,
        note=" (no steady state when the drivers want the platoon speed)")
    lead_vehicle: bool = False
    lead_vehicle_distance: float = bounded(  # centre to centre, ahead of the ego [m]
        25.0, 0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)
        check(
            0 <= self.vehicles_behind_ego <= self.num_vehicles,
            "vehicles_behind_ego",
            f"must be in [0, num_vehicles], got {self.vehicles_behind_ego}",
        )


@dataclass(frozen=True)
class RandomizationConfig:
    """Per-episode draws (paper: ``v_ref``, ``x_init`` and ``v_init`` each jittered U(-1, 1)).

    ``v_ref = reference_speed + U(-1, 1) * reference_speed_jitter`` is the ego's reference
    speed; the platoon speed is ``v_ref + U(-1, 1) * speed_jitter`` and its position relative
    to the ego is shifted by ``U(-1, 1) * position_jitter``. The velocity and position draws are
    made once for the whole platoon, not per vehicle: per-vehicle draws would start it out of
    steady state, and its transients open and close gaps by themselves (the old scenario's
    flaw).
    """

    reference_speed: float = 2.5
    reference_speed_jitter: float = bounded(1.0, 0)
    position_jitter: float = bounded(1.0, 0)
    speed_jitter: float = bounded(1.0, 0)

    def __post_init__(self) -> None:
        check_fields(self)
        check(
            self.reference_speed - self.reference_speed_jitter > 0.0,
            "reference_speed",
            "reference_speed - reference_speed_jitter must be > 0",
        )
        check(
            self.reference_speed - self.reference_speed_jitter - self.speed_jitter > 0.0,
            "speed_jitter",
            "reference_speed - reference_speed_jitter - speed_jitter must be > 0 (the slowest "
            "platoon must move)",
        )


# The zone thresholds live in the core, shared with the IDM predictor.
ZoneConfig = YieldZoneGeometry


@dataclass(frozen=True)
class DriverConfig:
    """IDM parameters of the surrounding drivers; ``v0`` is the episode's ``v_ref``."""

    time_headway: float = 1.0
    s0: float = 2.0
    a_max: float = 1.0
    b_comfort: float = 1.5
    delta: float = 4.0
    b_max: float = 4.0

    def __post_init__(self) -> None:
        self.idm_params(1.0)  # IdmParams validates; its ConfigError names the same key

    def idm_params(self, v0: float) -> IdmParams:
        return IdmParams(
            v0=v0,
            time_headway=self.time_headway,
            s0=self.s0,
            a_max=self.a_max,
            b_comfort=self.b_comfort,
            delta=self.delta,
            b_max=self.b_max,
        )


@dataclass(frozen=True)
class StickyYieldConfig:
    """The sticky yield's values (``yield_model: sticky``): a driver with the ego in its
    probabilistic zone, entered only by an active push (lateral speed toward its lane above
    ``lateral_speed_threshold``, ``ZoneConfig.active_push``), starts yielding with probability
    ``p_yield`` per control step and keeps yielding while the ego stays in its zone."""

    p_yield: float = bounded(0.3, 0, 1)
    lateral_speed_threshold: float = bounded(0.2, 0)  # [m/s]

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class BehaviorConfig:
    """One behavior model: the forced zone always applies; the probabilistic one optionally.

    ``p_yield``: a fresh decision every control step while the ego is in the probabilistic
    zone (the paper's "at each time step"). ``yield_decel_limit``: a yielding driver brakes
    for the ego at most this hard (a courtesy, at the comfortable deceleration), except in an
    emergency: the ego's centre is in the driver's lane (forced zone) less than the jam gap
    ``s0`` ahead of its bumper, where it brakes up to ``b_max``. ``close_gap_time_headway``
    (0 = off): a driver who sees the ego in its probabilistic-zone geometry and does not yield
    closes up on its leader with this time headway instead of its own.
    ``yield_model``: ``per_step`` (the above, a fresh draw each step, no memory) or ``sticky``
    (``StickyYieldConfig``: started by a push, kept while the ego stays in the zone).
    ``gap_draw_max`` (0 = off): each driver's gap to its leader is drawn once per episode,
    uniform between the platoon's equilibrium gap ``s_e`` and ``max(s_e, gap_draw_max)``, and
    its IDM ``v0`` set so that gap is its equilibrium at the platoon speed (drivers content
    with the pace keep a longer gap); the platoon stays in steady state, and the ceiling must
    stay below the gap the ego fits in, so every gap is still shut without a yield.
    """

    probabilistic_zone: bool = True
    yield_model: YieldModel = "per_step"
    p_yield: float = bounded(  # calibrated against the CV row (params/sim.yaml says how)
        0.125, 0, 1)
    yield_decel_limit: float = bounded(1.5, 0, low_open=True)  # [m/s^2]
    close_gap_time_headway: float = bounded(0.0, 0)  # [s], 0 = drivers never close gaps
    driver: DriverConfig = field(default_factory=DriverConfig)
    sticky: StickyYieldConfig = field(default_factory=StickyYieldConfig)
    gap_draw_max: float = bounded(  # [m], 0 = every driver keeps the platoon's equilibrium gap
        0.0, 0)

    def zone_geometry(self, zones: ZoneConfig) -> ZoneConfig:
        """The zones this behavior's yield model decides in: the sticky yield's probabilistic
        zone is entered by an active push only."""
        if self.yield_model == "sticky":
            return zones.active_push(self.sticky.lateral_speed_threshold)
        return zones

    def yield_rule(self, zones: ZoneConfig) -> YieldRule:
        """``decide_yield``'s rule for this behavior, for ego futures never driven (the
        counterfactual yield labels of ``predictors.training``)."""
        sticky = self.yield_model == "sticky"
        return YieldRule(zones=self.zone_geometry(zones), probabilistic=self.probabilistic_zone,
                         p_start=self.sticky.p_yield if sticky else self.p_yield, holds=sticky)

    def __post_init__(self) -> None:
        check_fields(self)
        check(
            self.close_gap_time_headway < self.driver.time_headway
            or self.close_gap_time_headway == 0.0,
            "close_gap_time_headway",
            "must be below driver.time_headway (closing up means a shorter headway), or 0",
        )


@dataclass(frozen=True)
class BehaviorsConfig:
    # The interactive traffic (sticky yields; per-driver gaps in uncooperative traffic), as
    # calibrated in results/calibration/README.md; yield_model per_step and gap_draw_max 0
    # give the previous scenario (results/old_scenario, the per-step tables).
    probabilistic: BehaviorConfig = field(
        default_factory=lambda: BehaviorConfig(yield_model="sticky"))
    uncooperative: BehaviorConfig = field(
        default_factory=lambda: BehaviorConfig(probabilistic_zone=False, p_yield=0.0,
                                               sticky=StickyYieldConfig(p_yield=0.0),
                                               gap_draw_max=6.4)
    )
    cooperative: BehaviorConfig = field(
        default_factory=lambda: BehaviorConfig(
            p_yield=1.0, driver=DriverConfig(time_headway=1.6, s0=3.0),
            sticky=StickyYieldConfig(p_yield=1.0),
        )
    )

    def get(self, behavior: str) -> BehaviorConfig:
        if behavior not in BEHAVIORS:
            raise ValueError(f"unknown behavior {behavior!r}; known: {list(BEHAVIORS)}")
        return getattr(self, behavior)


@dataclass(frozen=True)
class EpisodeConfig:
    """Time stepping, observation history and the success rule.

    Merged = ego centre within ``merge_tolerance_y`` of the target centreline and
    ``|yaw| < merge_tolerance_yaw``, held for ``merge_hold_s``; the merge time is when the held
    stretch began.
    """

    dt: float = bounded(0.3, MIN_DT_S, MAX_DT_S)
    substeps: int = bounded(3, 1, MAX_COUNT)
    time_limit: float = bounded(60.0, 0, low_open=True)
    history_steps: int = bounded(8, 1, MAX_COUNT)
    # the merge rule's defaults are stated once, where lane keeping after a merge reads them
    merge_tolerance_y: float = bounded(MERGE_TOLERANCE_Y, 0, low_open=True)
    merge_tolerance_yaw: float = bounded(MERGE_TOLERANCE_YAW, 0, low_open=True)
    merge_hold_s: float = bounded(MERGE_HOLD_S, 0)
    # [s] the episode goes on this long after the merge completes (the ego driving on in its
    # new lane: lane keeping after a merge); 0 ends it there, as the paper's episodes do. A
    # collision in that time is the episode's outcome; the time limit ends it as merged.
    drive_after_merge_s: float = bounded(0.0, 0, 600.0)

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def max_steps(self) -> int:
        return round(self.time_limit / self.dt)


@dataclass(frozen=True)
class SimConfig:
    """Everything the headless :class:`sim_node.world.TrafficWorld` needs."""

    road: RoadConfig = field(default_factory=RoadConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    zones: ZoneConfig = field(default_factory=ZoneConfig)
    behaviors: BehaviorsConfig = field(default_factory=BehaviorsConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)

    def __post_init__(self) -> None:
        need = fitting_gap((self.ego.length, self.ego.width),
                           (self.traffic.vehicle_length, self.traffic.vehicle_width))
        for name in BEHAVIORS:
            ceiling = self.behaviors.get(name).gap_draw_max
            check(ceiling < need, f"behaviors.{name}.gap_draw_max",
                  f"must be below the {need:.2f} m gap the ego fits in (a drawn gap must stay "
                  f"shut without a yield), got {ceiling}")


def per_step_scenario(config: SimConfig | None = None) -> SimConfig:
    """``config`` (default: the defaults) as the previous scenario: per-step yield redraws in
    probabilistic traffic and equal gaps in uncooperative traffic (the tables in
    results/old_scenario and the stored plan traces were made in it)."""
    config = config or SimConfig()
    behaviors = config.behaviors
    return replace(config, behaviors=replace(
        behaviors, probabilistic=replace(behaviors.probabilistic, yield_model="per_step"),
        uncooperative=replace(behaviors.uncooperative, gap_draw_max=0.0)))


@dataclass(frozen=True)
class SimNodeConfig:
    """The node's parameters: how episodes are run, plus the scenario.

    Episode ``e`` (0-based) uses seed ``seed + e``. In lockstep mode a step waits for its
    command; only after ``lockstep_timeout_s`` of wall time without one (a dead planner, not a
    slow one: it must exceed the planner's own ``predictor.lockstep_timeout_s``) does it apply
    the fallback (zero steering, ``fallback_acceleration``). In realtime mode the fallback
    applies while the latest command is older than ``command_timeout_s``.
    ``num_episodes = 0`` runs until shut down. The first
    episode starts once ``min_subscribers`` subscribers are matched on ``traffic_state`` (and,
    in lockstep, a ``control_command`` publisher), or after ``wait_for_peers_s``.
    """

    mode: Literal["lockstep", "realtime"] = "lockstep"
    seed: int = 0
    behavior: Behavior = "probabilistic"
    num_episodes: int = bounded(1, 0)
    command_timeout_s: float = bounded(  # realtime: a command older than this is not applied
        1.0, 0, low_open=True)
    lockstep_timeout_s: float = bounded(  # lockstep: liveness limit for the planner's answer
        30.0, 0, low_open=True)
    fallback_acceleration: float = bounded(
        -0.5, -MAX_FALLBACK_DECELERATION, 0, note=" (the fallback keeps the lane and slows down)")
    realtime_factor: float = bounded(  # realtime mode: sim seconds per wall second
        1.0, 0, MAX_REALTIME_FACTOR, low_open=True,
        note=" (the step timer's period is dt / realtime_factor)")
    wait_for_peers_s: float = bounded(  # start-up wait for a planner to connect (0: at once)
        5.0, 0)
    min_subscribers: int = bounded(  # traffic_state subscribers to wait for (planner, ...)
        1, 0)  # predictor, bag
    peers_settle_s: float = bounded(  # then this long, so a recorder matches every other
        0.5, 0)  # topic too
    frame_id: str = "map"
    plot_dir: str = ""  # when set, write a PNG of each finished episode there
    scenario: SimConfig = field(default_factory=SimConfig)
    qos: SimQos = field(default_factory=SimQos)  # every topic's QoS (today's as defaults)
    diagnostics: SimHealthConfig = field(default_factory=SimHealthConfig)  # /diagnostics
    # The road bent along a reference line, published in frame_id (sim_node/curved_road.py)
    curved_road: CurvedRoadConfig = field(default_factory=CurvedRoadConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        check(bool(self.frame_id), "frame_id", "must not be empty")


def sim_node_config(values: Mapping[str, Any]) -> SimNodeConfig:
    """Validated node config from a nested ``ros__parameters`` mapping."""
    return build_config(SimNodeConfig, values)


def load_sim_node_config(path: str | Path | None,
                         overrides: Mapping[str, Any] | None = None) -> SimNodeConfig:
    """The ``sim_node`` parameters of a ROS 2 params file (e.g. ``params/sim.yaml``; None or
    "": the defaults) with dotted ``overrides`` (``{"scenario.episode.dt": 0.2}``) over them."""
    return load_config(SimNodeConfig, path, NODE_NAME, overrides)
