"""Behavior models of the surrounding drivers: IDM car following plus yielding to the ego.

Every surrounding vehicle ``i`` keeps its lane centre and follows its leader (the nearest
vehicle ahead in its lane) with the core IDM law. Whether it also treats the ego as a leader
("yields") depends on where the ego physically is, never on what the planner intends:

    y
    ^  adjacent lane   [ego]--> moving toward i's lane (v sin(psi) > lateral_speed_threshold)
    |                  or its centre within boundary_margin of the shared lane line
    |            |<-L_i/2->|<------- probabilistic_ahead (12 m) -------->|
    |            :         :                                              :
    |  - - - - - : - - - - : - - - - - - - - - - - - - - - - - - - - - - -: - - - -  lane line
    |                      :
    |  i's lane       [ i ]:==================== forced_range (30 m) ======>
    |                      : forced zone: ego centre in i's lane corridor, 0 < x_ego - x_i
    +---------------------------------------------------------------------------------> x

- Forced zone: the ego's centre is inside i's lane corridor (``|y_ego - y_i| < W_lane / 2``)
  and ahead of i within ``forced_range``. i must yield.
- Probabilistic zone: the ego's centre is inside the adjacent corridor on either side
  (``W_lane / 2 <= |y_ego - y_i| < 3 W_lane / 2``), ``x_ego - x_i`` lies in
  ``[-probabilistic_behind_fraction * L_i, probabilistic_ahead]``, and the ego is moving toward
  i's lane (lateral speed ``v sin(psi)`` toward it above ``lateral_speed_threshold``) or already
  encroaches (its centre within ``boundary_margin`` of the lane line). The yield model
  (``yield_model``) decides what i does there:

  - ``per_step`` (default): each control step i yields with probability ``p_yield``, one fresh
    uniform draw per vehicle per step, no memory: a yield lasts one step.
  - ``sticky``: the zone is entered by an active push only (lateral speed toward i's lane
    above ``sticky.lateral_speed_threshold``, no boundary margin: an ego hovering at the line
    is not attempting). Each step a driver in the zone that is not yielding starts with
    probability ``sticky.p_yield``; one that yields keeps yielding while the ego stays in its
    forced or probabilistic zone, and stops (it may start again by a later draw) once it
    leaves both. One uniform per vehicle per step is drawn in either model.

Yielding i treats the ego as a leader: gap ``x_ego - x_i - (L_ego + L_i) / 2`` (from the
longitudinal positions only, so it is negative when the ego is beside i), leader speed
``v_ego cos(psi_ego)``. If its real leader is closer the stricter acceleration wins. Yield
braking is a courtesy capped at ``yield_decel_limit`` (the comfortable deceleration), except
in an emergency (the ego's centre in i's lane, forced zone, less than the jam gap ``s0``
ahead of i's bumper), where i brakes up to ``b_max``. A non-yielding driver with
``close_gap_time_headway > 0`` that has the ego in its probabilistic-zone geometry closes up
on its leader with that shorter headway. The front vehicle of each lane follows the
downstream pace (a virtual leader at the platoon speed; ``sim_node.world``).
Behaviors: ``probabilistic`` = both zones; ``uncooperative`` = forced zone only;
``cooperative`` = both zones with ``p_yield = 1`` and larger IDM gaps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from iann_mppi_ros.core.bicycle_model import PSI, V, X
from iann_mppi_ros.core.idm import IdmParams, idm_acceleration, yield_braking_floor
from iann_mppi_ros.core.yield_zones import YieldRule, yield_zone_masks
from sim_node.config import BehaviorConfig, ZoneConfig


@dataclass(frozen=True)
class YieldZones:
    """Per surrounding vehicle: is the ego in its forced / probabilistic yield zone? ``[N]``."""

    forced: np.ndarray
    probabilistic: np.ndarray  # the geometry, whatever the behavior does with it


def yield_zones(
    ego_state: np.ndarray,
    vehicle_states: np.ndarray,
    vehicle_lengths: np.ndarray,
    lane_width: float,
    zones: ZoneConfig,
) -> YieldZones:
    """Which vehicles (rows of ``vehicle_states [N, 4]``) have the ego in which zone."""
    forced, probabilistic = yield_zone_masks(ego_state, vehicle_states, vehicle_lengths,
                                             lane_width, zones)
    return YieldZones(forced=forced, probabilistic=probabilistic)


def decide_yield(zones: YieldZones, rule: YieldRule, uniforms: np.ndarray,
                 previous: np.ndarray | None = None) -> np.ndarray:
    """Which vehicles yield this control step under ``rule`` (``BehaviorConfig.yield_rule``,
    the rule's one statement, which the counterfactual training labels apply too:
    ``core.yield_zones.yield_probability``); ``uniforms [N]`` are this step's U(0,1) draws,
    ``previous [N]`` who yielded the step before (the sticky model's memory; none: nobody).
    ``zones`` must come from ``rule.zones``."""
    if not rule.probabilistic:
        return zones.forced.copy()
    yields = uniforms < rule.p_start
    if rule.holds and previous is not None:
        yields = yields | previous
    return zones.forced | (zones.probabilistic & yields)


@dataclass(frozen=True)
class DownstreamPace:
    """Virtual leaders, one per lane that has one: positions ``x [L]`` (centre, a vehicle of
    ``length``), all moving at ``speed``. Not vehicles: never observed, never collided with."""

    lanes: np.ndarray  # [L] lane indices
    x: np.ndarray  # [L] at the current time
    speed: float
    length: float

    def advanced(self, h: float) -> DownstreamPace:
        return DownstreamPace(self.lanes, self.x + self.speed * h, self.speed, self.length)


def lane_leaders(
    vehicle_states: np.ndarray, vehicle_lengths: np.ndarray, vehicle_lanes: np.ndarray,
    pace: DownstreamPace | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Bumper-to-bumper gap and speed of each vehicle's leader in its lane: the nearest vehicle
    ahead, else the lane's downstream pace, else none (gap inf)."""
    x = vehicle_states[:, X]
    if len(x) == 0:
        return np.zeros(0), np.zeros(0)
    gaps = x[None, :] - x[:, None] - 0.5 * (vehicle_lengths[None, :] + vehicle_lengths[:, None])
    ahead = (x[None, :] > x[:, None]) & (vehicle_lanes[None, :] == vehicle_lanes[:, None])
    centre_distance = np.where(ahead, x[None, :] - x[:, None], np.inf)
    leader = np.argmin(centre_distance, axis=1)
    rows = np.arange(len(x))
    has_leader = np.isfinite(centre_distance[rows, leader])
    gap = np.where(has_leader, gaps[rows, leader], np.inf)
    leader_speed = np.where(has_leader, vehicle_states[leader, V], 0.0)
    if pace is not None:
        for lane, pace_x in zip(pace.lanes, pace.x, strict=True):
            front = ~has_leader & (vehicle_lanes == lane)
            gap[front] = pace_x - x[front] - 0.5 * (pace.length + vehicle_lengths[front])
            leader_speed[front] = pace.speed
    return gap, leader_speed


def surrounding_accelerations(
    ego_state: np.ndarray,
    ego_length: float,
    vehicle_states: np.ndarray,
    vehicle_lengths: np.ndarray,
    vehicle_lanes: np.ndarray,
    yielding: np.ndarray,
    idm: IdmParams,
    behavior: BehaviorConfig | None = None,
    zones: YieldZones | None = None,
    pace: DownstreamPace | None = None,
    desired_speed: np.ndarray | None = None,
) -> np.ndarray:
    """IDM accelerations ``[N]``: follow the lane leader and, where yielding, the ego too.
    ``desired_speed [N]``: per-driver ``v0`` instead of ``idm.v0``.

    Without ``behavior`` a yield is uncapped (``b_max``) and nobody closes gaps: the bare IDM
    law. With it (as the world always calls it), the behavior's yield cap and emergency rule
    (``core.idm.yield_braking_floor``, which the IDM predictor applies too) and its gap closing
    apply; ``zones`` is then required: they say who is in which zone.
    """
    speed = vehicle_states[:, V]
    gap, leader_speed = lane_leaders(vehicle_states, vehicle_lengths, vehicle_lanes, pace)
    accel = idm_acceleration(speed, gap, leader_speed, idm, desired_speed)
    ego_gap = ego_state[X] - vehicle_states[:, X] - 0.5 * (ego_length + vehicle_lengths)
    ego_speed = ego_state[V] * np.cos(ego_state[PSI])
    accel_behind_ego = idm_acceleration(speed, ego_gap, ego_speed, idm, desired_speed)
    if behavior is not None:
        if zones is None:
            raise ValueError("surrounding_accelerations: a behavior needs the yield zones")
        floor = yield_braking_floor(zones.forced, ego_gap, idm, behavior.yield_decel_limit)
        accel_behind_ego = np.maximum(accel_behind_ego, floor)
        if behavior.close_gap_time_headway > 0.0:
            closing = zones.probabilistic & ~yielding
            closer = replace(idm, time_headway=behavior.close_gap_time_headway)
            accel = np.where(closing, idm_acceleration(speed, gap, leader_speed, closer,
                                                       desired_speed), accel)
    return np.where(yielding, np.minimum(accel, accel_behind_ego), accel)
