"""The headless merge scenario: an ego driven by commands among IDM traffic.

``reset(seed, behavior)`` draws one episode from ``np.random.default_rng(seed)`` and
``step((steering, acceleration))`` advances it by one control step ``dt``: the command is held
(zero-order hold) over ``substeps`` integration steps of the ego's bicycle model, while the
surrounding vehicles follow IDM along their lane centres. The simulator applies any finite
command as given (bounds are the planner's job) and rejects non-finite ones.

Per-episode draws from ``np.random.default_rng(seed)``, in this order (paper: v_ref, v_init
and x_init each jittered U(-1, 1)): ``v_ref = 2.5 + U(-1, 1)`` (the ego's reference speed),
the platoon speed ``v_p = v_ref + U(-1, 1)``, the platoon's position offset U(-1, 1) m. The
platoon starts in IDM steady state at ``v_p`` (equilibrium gaps, drivers' ``v0 = 2 v_p``, a
downstream pace ahead of each lane's front vehicle: ``TrafficConfig``), so its gaps stay as
they are unless the ego makes a driver yield. With ``gap_draw_max`` (off by default) a fourth
draw, one U(0, 1) per platoon vehicle, gives each driver its own steady-state gap and ``v0``
(``BehaviorConfig``). The yield decisions draw one U(0, 1) per vehicle
per step from a second stream, ``episode_stream(seed, YIELD_STREAM)`` (either yield model;
the sticky one also remembers who yielded the step before). The ego starts at ``ego.start_x`` on
the source-lane centre with yaw 0 and speed ``v_ref``, beside the middle of a platoon gap.
Vehicle ids: ego 0, platoon 1..N from the rear, the lead vehicle N + 1.

A collision is checked after every integration substep (``episode.substeps`` per control
step): the episode ends at the first substep at which two footprints overlap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from iann_mppi_ros.core.bicycle_model import BicycleParams, V, X, bicycle_step
from iann_mppi_ros.core.idm import IdmParams, idm_desired_gap, idm_equilibrium_gap
from iann_mppi_ros.core.observation import Observation, RoadGeometry
from iann_mppi_ros.core.observation import padded_history as _padded_history
from iann_mppi_ros.core.reference_line import ReferenceLine
from sim_node.behaviors import (
    DownstreamPace,
    decide_yield,
    surrounding_accelerations,
    yield_zones,
)
from sim_node.config import BehaviorConfig, SimConfig
from sim_node.metrics import (
    EpisodeLog,
    EpisodeMetrics,
    MergeRule,
    episode_metrics,
    scene_collisions,
)

EGO_ID = 0
# Per-episode random streams: the scene draws from ``default_rng(seed)``, every other consumer
# from ``default_rng([seed, key])`` with a key of its own, so no two consume the same draws.
YIELD_STREAM = 1  # the drivers' yield decisions
DATA_POLICY_STREAM = 2  # the training data's scripted ego (tools.data.training_data)
EXPLORATION_STREAM = 3  # the planner-driven data's perturbations (tools.data.planner_episodes)


def episode_stream(seed: int, key: int) -> np.random.Generator:
    """Episode ``seed``'s random stream ``key`` (``YIELD_STREAM``, ``DATA_POLICY_STREAM``,
    ``EXPLORATION_STREAM``)."""
    return np.random.default_rng([seed, key])


@dataclass(frozen=True)
class EpisodeStatus:
    step: int
    time: float
    merged: bool
    collided: bool
    done: bool
    merge_time: float  # [s], NaN until merged
    termination_reason: str  # "" while running, else "merged", "collision" or "time_limit"


def road_geometry(config: SimConfig) -> RoadGeometry:
    road = config.road
    centres = tuple(i * road.lane_width for i in range(road.num_lanes))
    return RoadGeometry(
        lane_centers_y=centres,
        lane_width=road.lane_width,
        boundary_low_y=centres[0] - 0.5 * road.lane_width,
        boundary_high_y=centres[-1] + 0.5 * road.lane_width,
        source_lane=road.source_lane,
        target_lane=road.target_lane,
    )


def equilibrium_desired_speed(speed: float, gaps: np.ndarray, idm: IdmParams) -> np.ndarray:
    """The IDM ``v0`` [m/s] for which bumper gap ``gaps`` behind a leader at the same
    ``speed`` is the equilibrium: ``(v / v0)^delta = 1 - (s*(v) / s)^2``; needs ``s > s*``."""
    ratio = idm_desired_gap(speed, 0.0, idm) / np.asarray(gaps, dtype=float)
    return speed * (1.0 - ratio**2) ** (-1.0 / idm.delta)


def _advance_longitudinal(states: np.ndarray, accel: np.ndarray, h: float) -> np.ndarray:
    """Ballistic update along +x that stops at v = 0 instead of reversing."""
    v = states[:, V]
    v_next = v + accel * h
    stops = v_next < 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        stopping_distance = np.where(stops, -(v**2) / (2.0 * accel), 0.0)
    dx = np.where(stops, stopping_distance, v * h + 0.5 * accel * h * h)
    out = states.copy()
    out[:, X] += dx
    out[:, V] = np.maximum(v_next, 0.0)
    return out


class TrafficWorld:
    """One episode at a time; ``reset`` before the first ``step``."""

    def __init__(self, config: SimConfig | None = None,
                 reference_line: ReferenceLine | None = None) -> None:
        self.config = config or SimConfig()
        # A curved road (sim_node/curved_road.py): the world's x, y are the arc length along
        # this line and the offset from it; the ego drives in the map plane.
        self.reference_line = reference_line
        self._road = road_geometry(self.config)
        self._ego_params = BicycleParams(l_f=self.config.ego.l_f, l_r=self.config.ego.l_r)
        self._merge_rule = MergeRule(
            target_y=self._road.lane_centers_y[self._road.target_lane],
            tolerance_y=self.config.episode.merge_tolerance_y,
            tolerance_yaw=self.config.episode.merge_tolerance_yaw,
            hold_s=self.config.episode.merge_hold_s,
        )
        self._log: EpisodeLog | None = None

    # -- read-only views -------------------------------------------------------------------
    @property
    def road(self) -> RoadGeometry:
        return self._road

    @property
    def log(self) -> EpisodeLog:
        if self._log is None:
            raise RuntimeError("call reset() first")
        return self._log

    @property
    def status(self) -> EpisodeStatus:
        return self._status

    @property
    def behavior(self) -> BehaviorConfig:
        return self._behavior

    def metrics(self) -> EpisodeMetrics:
        return episode_metrics(self.log)

    def record_planning_cost(self, cost: float) -> None:
        """Planning cost (J without risk) of the step about to be applied; averaged in metrics."""
        self.log.planning_costs.append(float(cost))

    # -- episode ---------------------------------------------------------------------------
    def reset(self, seed: int, behavior: str = "probabilistic") -> Observation:
        """Draw episode ``seed``: a platoon in IDM steady state beside the ego (module doc)."""
        cfg = self.config
        behavior_cfg = cfg.behaviors.get(behavior)
        rng = np.random.default_rng(seed)
        rnd = cfg.randomization
        v_ref = rnd.reference_speed + rng.uniform(-1.0, 1.0) * rnd.reference_speed_jitter
        v_platoon = v_ref + rng.uniform(-1.0, 1.0) * rnd.speed_jitter
        offset = rng.uniform(-1.0, 1.0) * rnd.position_jitter
        traffic = cfg.traffic
        road = self._road
        v0 = traffic.desired_speed_ratio * v_platoon
        idm = behavior_cfg.driver.idm_params(v0)
        gap = idm_equilibrium_gap(v_platoon, idm)
        spacing = gap + traffic.vehicle_length
        n = traffic.num_vehicles
        desired: np.ndarray | None = None
        if behavior_cfg.gap_draw_max > 0.0 and n:
            # Each driver's own gap, U(s_e, max(s_e, gap_draw_max)), in steady state at the
            # platoon speed: its v0 is the one whose equilibrium gap that is.
            gaps = gap + rng.random(n) * max(0.0, behavior_cfg.gap_draw_max - gap)
            desired = equilibrium_desired_speed(v_platoon, gaps, idm)
            rear = np.concatenate([[0.0], np.cumsum(gaps[:-1] + traffic.vehicle_length)])
            b = traffic.vehicles_behind_ego
            ego_gap_centre = (rear[b - 1] + 0.5 * (gaps[b - 1] + traffic.vehicle_length) if b
                              else -0.5 * (gaps[0] + traffic.vehicle_length))
            x = cfg.ego.start_x + offset + rear - ego_gap_centre
            front_spacing = gaps[-1] + traffic.vehicle_length
        else:
            slots = np.arange(n) - traffic.vehicles_behind_ego + 0.5
            x = cfg.ego.start_x + offset + slots * spacing
            front_spacing = spacing
        lanes = np.full(n, road.target_lane)
        if traffic.lead_vehicle:
            x = np.append(x, cfg.ego.start_x + offset + traffic.lead_vehicle_distance)
            lanes = np.append(lanes, road.source_lane)
            if desired is not None:
                desired = np.append(desired, v0)
        centres = np.asarray(road.lane_centers_y)
        vehicles = np.stack([x, centres[lanes], np.zeros(len(x)), np.full(len(x), v_platoon)], -1)
        ego = np.array([cfg.ego.start_x, centres[road.source_lane], 0.0, v_ref])
        # Each lane's front vehicle starts at the equilibrium gap behind its downstream pace.
        pace_lanes = np.unique(lanes)
        front_x = np.array([x[lanes == lane].max() for lane in pace_lanes])
        ahead = np.where(pace_lanes == road.target_lane, front_spacing, spacing)
        pace = DownstreamPace(pace_lanes, front_x + ahead, v_platoon, traffic.vehicle_length)
        return self.start_scene(seed, behavior, ego, vehicles, lanes, v_ref, pace, desired)

    def start_scene(
        self, seed: int, behavior: str, ego_state: np.ndarray, vehicle_states: np.ndarray,
        vehicle_lanes: np.ndarray, reference_speed: float, pace: DownstreamPace | None = None,
        desired_speed: float | np.ndarray | None = None,
    ) -> Observation:
        """Start an episode from a given scene: the ego's state ``[4]``, the surrounding
        vehicles' states ``[N, 4]`` (sizes from ``traffic``) and lanes ``[N]``, the ego's
        reference speed, optionally a downstream pace and the drivers' IDM ``v0``, one for all
        or one per vehicle ``[N]`` (default: ``desired_speed_ratio`` times the pace's or else
        the mean vehicle speed). ``seed``
        drives the yield decisions. ``reset`` uses this after drawing its scene; tests and
        users start hand-built scenes with it.
        """
        cfg = self.config
        self._behavior = cfg.behaviors.get(behavior)
        self._rng = episode_stream(seed, YIELD_STREAM)
        self._yield_rule = self._behavior.yield_rule(cfg.zones)
        self._zone_geometry = self._yield_rule.zones
        self._v_ref = float(reference_speed)
        vehicles = np.array(vehicle_states, dtype=float).reshape(-1, 4)
        n = len(vehicles)
        if desired_speed is None:
            base = pace.speed if pace is not None else float(np.mean(vehicles[:, V])) if n else 1.0
            desired_speed = cfg.traffic.desired_speed_ratio * max(base, 1e-3)
        per_vehicle = np.ndim(desired_speed) > 0
        self._desired_speeds = (np.asarray(desired_speed, dtype=float).reshape(n) if per_vehicle
                                else None)
        # With per-vehicle v0 the params' own v0 is never used (every IDM call overrides it).
        v0 = float(np.max(desired_speed, initial=1.0)) if per_vehicle else float(desired_speed)
        self._idm: IdmParams = self._behavior.driver.idm_params(v0)
        self._pace = pace
        self._vehicles = vehicles
        self._yielding = np.zeros(n, dtype=bool)  # the previous step's decisions
        self._lanes = np.asarray(vehicle_lanes, dtype=int).reshape(n)
        traffic = cfg.traffic
        self._sizes = np.tile([traffic.vehicle_length, traffic.vehicle_width], (n, 1)).astype(float)
        self._ego = np.array(ego_state, dtype=float).reshape(4)
        ego_size = (cfg.ego.length, cfg.ego.width)

        if scene_collisions(self._ego, ego_size, self._vehicles, self._sizes):
            raise ValueError(
                "the initial scene already overlaps: increase the IDM gap (s0, time_headway) "
                "or move the vehicles apart"
            )
        self._step = 0
        self._merge_stretch_start: float | None = None
        self._merge_completed: tuple[float, float] | None = None
        self._log = EpisodeLog(
            road=self._road,
            dt=cfg.episode.dt,
            merge_rule=self._merge_rule,
            ego_size=ego_size,
            vehicle_ids=np.arange(1, n + 1),
            vehicle_sizes=self._sizes.copy(),
            seed=seed,
            behavior=behavior,
            reference_speed=self._v_ref,
        )
        self._record_state()
        self._status = EpisodeStatus(0, 0.0, False, False, False, math.nan, "")
        return self.observation()

    def step(self, command: Any, *, fallback: bool = False) -> tuple[Observation, EpisodeStatus]:
        """Apply ``(steering [rad], acceleration [m/s^2])`` for one control step.

        ``fallback`` only marks the command in the log (the node substitutes commands itself).
        Raises ValueError for a non-finite command, RuntimeError after the episode ended.
        """
        control = np.asarray(command, dtype=float).reshape(-1)
        if control.shape != (2,) or not np.all(np.isfinite(control)):
            raise ValueError(f"command must be two finite numbers, got {command!r}")
        if self.status.done:
            raise RuntimeError("the episode has ended; call reset()")
        cfg = self.config
        ep = cfg.episode

        zones = yield_zones(
            self._ego, self._vehicles, self._sizes[:, 0], self._road.lane_width,
            self._zone_geometry,
        )
        uniforms = self._rng.random(len(self._vehicles))
        yielding = decide_yield(zones, self._yield_rule, uniforms, self._yielding)
        self._yielding = yielding

        h = ep.dt / ep.substeps
        ego_size = self.log.ego_size
        collided = False
        for _ in range(ep.substeps):
            accel = surrounding_accelerations(
                self._ego,
                cfg.ego.length,
                self._vehicles,
                self._sizes[:, 0],
                self._lanes,
                yielding,
                self._idm,
                behavior=self._behavior,
                zones=zones,
                pace=self._pace,
                desired_speed=self._desired_speeds,
            )
            # Both advance from the same substep-start state.
            self._vehicles = _advance_longitudinal(self._vehicles, accel, h)
            self._ego = self._ego_step(control, h)
            if self._pace is not None:
                self._pace = self._pace.advanced(h)
            # Every substep is checked: a contact that is over by the end of the control step
            # is still a collision. The episode's last state is the colliding one.
            if scene_collisions(self._ego, ego_size, self._vehicles, self._sizes):
                collided = True
                break

        self._step += 1
        time = self._time()
        log = self.log
        log.commands.append(control)
        log.fallback.append(bool(fallback))
        log.yielding.append(yielding)
        self._record_state()

        if self._merge_rule.holds(self._ego):
            if self._merge_stretch_start is None:
                self._merge_stretch_start = time
        else:
            self._merge_stretch_start = None
        start = self._merge_stretch_start
        if self._merge_completed is None and start is not None \
                and time - start >= self._merge_rule.hold_s - 1e-9:
            self._merge_completed = (start, time)  # (merge time, when the rule completed)
        completed = self._merge_completed
        if collided:
            reason = "collision"
        elif completed is not None and (time - completed[1] >= ep.drive_after_merge_s - 1e-9
                                        or self._step >= ep.max_steps):
            reason = "merged"
        elif self._step >= ep.max_steps:
            reason = "time_limit"
        else:
            reason = ""
        merged = completed is not None and not collided
        log.termination_reason = reason
        self._status = EpisodeStatus(
            step=self._step,
            time=time,
            merged=merged,
            collided=collided,
            done=bool(reason),
            merge_time=completed[0] if merged and completed is not None else math.nan,
            termination_reason=reason,
        )
        return self.observation(), self._status

    def _ego_step(self, control: np.ndarray, h: float) -> np.ndarray:
        """The ego's bicycle model over ``h``: in the world frame on a straight road, in the
        map plane on a curved one (so the bend acts on it as on a real car)."""
        line = self.reference_line
        if line is None:
            return bicycle_step(self._ego, control, h, self._ego_params)
        in_map = bicycle_step(line.to_map(self._ego), control, h, self._ego_params)
        return line.to_frenet(in_map)

    # -- observation -----------------------------------------------------------------------
    def _time(self) -> float:
        return round(self._step * self.config.episode.dt, 9)  # k * dt without float fuzz

    def _record_state(self) -> None:
        log = self.log
        log.times.append(self._time())
        log.ego_states.append(self._ego.copy())
        log.vehicle_states.append(self._vehicles.copy())

    def observation(self) -> Observation:
        log = self.log
        length = self.config.episode.history_steps
        ego_hist = _padded_history(log.ego_states, length, self.config.episode.dt)
        veh_hist = _padded_history(log.vehicle_states, length, self.config.episode.dt)
        return Observation(
            time=log.times[-1],
            step=self._step,
            dt=self.config.episode.dt,
            ego_history=ego_hist,
            vehicle_ids=log.vehicle_ids.copy(),
            vehicle_history=np.moveaxis(veh_hist, 0, -2),  # [T, N, 4] -> [N, T, 4]
            vehicle_size=self._sizes.copy(),
            road=self._road,
            reference_speed=self._v_ref,
            ego_size=log.ego_size,
        )
