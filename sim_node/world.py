"""The headless merge scenario: an ego driven by commands among IDM traffic.

``reset(seed, behavior)`` draws one episode from ``np.random.default_rng(seed)`` and
``step((steering, acceleration))`` advances it by one control step ``dt``: the command is held
(zero-order hold) over ``substeps`` integration steps of the ego's bicycle model, while the
surrounding vehicles follow IDM along their lane centres. The simulator applies any finite
command as given (bounds are the planner's job) and rejects non-finite ones.

Per-episode draws, in this order (paper): ``v_ref = 2.5 + U(-1, 1)`` (the traffic's IDM v0
and the ego's reference speed), then per platoon vehicle its x jitter, then its speed
jitter, then the lead vehicle's x and speed jitter (if enabled); after that one U(0, 1) per
vehicle per step for the probabilistic yield decisions. The ego starts at ``ego.start_x`` on
the source-lane centre with yaw 0 and speed ``v_ref``. Vehicle ids: ego 0, platoon 1..N from
the rear, the lead vehicle N + 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from iann_mppi_ros.core.bicycle_model import BicycleParams, V, X, bicycle_step
from iann_mppi_ros.core.idm import IdmParams, idm_desired_gap
from iann_mppi_ros.core.observation import Observation, RoadGeometry
from iann_mppi_ros.core.observation import padded_history as _padded_history
from sim_node.behaviors import decide_yield, surrounding_accelerations, yield_zones
from sim_node.config import BehaviorConfig, SimConfig
from sim_node.metrics import (
    EpisodeLog,
    EpisodeMetrics,
    MergeRule,
    episode_metrics,
    scene_collisions,
)

EGO_ID = 0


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

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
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
        cfg = self.config
        self._behavior = cfg.behaviors.get(behavior)
        self._rng = np.random.default_rng(seed)
        rnd = cfg.randomization
        v_ref = rnd.reference_speed + self._rng.uniform(-1.0, 1.0) * rnd.reference_speed_jitter
        self._v_ref = float(v_ref)
        self._idm: IdmParams = self._behavior.driver.idm_params(self._v_ref)

        traffic = cfg.traffic
        road = self._road
        n_platoon = traffic.num_vehicles
        spacing = float(idm_desired_gap(self._v_ref, 0.0, self._idm)) + traffic.vehicle_length
        slots = np.arange(n_platoon) - traffic.vehicles_behind_ego + 0.5
        x = (
            cfg.ego.start_x
            + slots * spacing
            + self._rng.uniform(-1.0, 1.0, n_platoon) * (rnd.position_jitter)
        )
        v = self._v_ref + self._rng.uniform(-1.0, 1.0, n_platoon) * rnd.speed_jitter
        lanes = np.full(n_platoon, road.target_lane)
        if traffic.lead_vehicle:
            lead_x = cfg.ego.start_x + traffic.lead_vehicle_distance
            lead_x += self._rng.uniform(-1.0, 1.0) * rnd.position_jitter
            lead_v = self._v_ref + self._rng.uniform(-1.0, 1.0) * rnd.speed_jitter
            x, v = np.append(x, lead_x), np.append(v, lead_v)
            lanes = np.append(lanes, road.source_lane)
        n = len(x)
        centres = np.asarray(road.lane_centers_y)
        self._vehicles = np.stack([x, centres[lanes], np.zeros(n), np.maximum(v, 0.0)], -1)
        self._lanes = lanes
        self._sizes = np.tile([traffic.vehicle_length, traffic.vehicle_width], (n, 1)).astype(float)
        self._ego = np.array([cfg.ego.start_x, centres[road.source_lane], 0.0, self._v_ref])
        ego_size = (cfg.ego.length, cfg.ego.width)

        if scene_collisions(self._ego, ego_size, self._vehicles, self._sizes):
            raise ValueError(
                "the initial scene already overlaps: increase the IDM gap (s0, time_headway) "
                "or reduce randomization.position_jitter"
            )
        self._step = 0
        self._merge_stretch_start: float | None = None
        self._log = EpisodeLog(
            road=road,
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
            self._ego, self._vehicles, self._sizes[:, 0], self._road.lane_width, cfg.zones
        )
        uniforms = self._rng.random(len(self._vehicles))
        yielding = decide_yield(zones, self._behavior, uniforms)

        h = ep.dt / ep.substeps
        for _ in range(ep.substeps):
            accel = surrounding_accelerations(
                self._ego,
                cfg.ego.length,
                self._vehicles,
                self._sizes[:, 0],
                self._lanes,
                yielding,
                self._idm,
            )
            # Both advance from the same substep-start state.
            self._vehicles = _advance_longitudinal(self._vehicles, accel, h)
            self._ego = bicycle_step(self._ego, control, h, self._ego_params)

        self._step += 1
        time = self._time()
        log = self.log
        log.commands.append(control)
        log.fallback.append(bool(fallback))
        log.yielding.append(yielding)
        self._record_state()

        collided = bool(scene_collisions(self._ego, log.ego_size, self._vehicles, self._sizes))
        if self._merge_rule.holds(self._ego):
            if self._merge_stretch_start is None:
                self._merge_stretch_start = time
        else:
            self._merge_stretch_start = None
        start = self._merge_stretch_start
        merged = start is not None and time - start >= self._merge_rule.hold_s - 1e-9
        if collided:
            reason = "collision"
        elif merged:
            reason = "merged"
        elif self._step >= ep.max_steps:
            reason = "time_limit"
        else:
            reason = ""
        merged = merged and not collided
        log.termination_reason = reason
        self._status = EpisodeStatus(
            step=self._step,
            time=time,
            merged=merged,
            collided=collided,
            done=bool(reason),
            merge_time=start if merged and start is not None else math.nan,
            termination_reason=reason,
        )
        return self.observation(), self._status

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
            ego_history=ego_hist,
            ego_size=log.ego_size,
            vehicle_ids=log.vehicle_ids.copy(),
            vehicle_history=np.moveaxis(veh_hist, 0, -2),  # [T, N, 4] -> [N, T, 4]
            vehicle_size=self._sizes.copy(),
            road=self._road,
            reference_speed=self._v_ref,
        )
