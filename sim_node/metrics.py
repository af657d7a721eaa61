"""Episode log and the per-episode metrics of the paper's result table.

Metrics are computed from the log alone (states, sizes, commands, times), with the same merge
rule and collision check the world uses to end an episode, so a hand-built log can be checked
exactly and a recorded episode can be re-scored offline.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from iann_mppi_ros.core.bicycle_model import ACCEL, PSI, STEER, Y
from iann_mppi_ros.core.footprint import circle_radius, three_circle_collision
from iann_mppi_ros.core.observation import RoadGeometry

# Step times are k * dt; this absorbs their rounding when comparing a held stretch to hold_s.
_TIME_EPS = 1e-9

# ControlCommand.STATUS_* (test_interfaces checks they match the message): this module is ROS-free.
STATUS_OK = 0
STATUS_FALLBACK_PREDICTOR = 3
STATUS_FALLBACK_TIMEOUT = 4
# The planner's own fallbacks: stale state, invalid input, constant-velocity predictor.
PLANNER_FALLBACK_STATUSES = (1, 2, STATUS_FALLBACK_PREDICTOR)


@dataclass(frozen=True)
class MergeRule:
    """Merged once the ego is on the target centreline, straight, for ``hold_s`` seconds."""

    target_y: float
    tolerance_y: float = 0.5
    tolerance_yaw: float = 0.05
    hold_s: float = 1.0

    def holds(self, ego_states: np.ndarray) -> np.ndarray:
        """Merge condition per state ``[..., 4] -> [...]`` bool."""
        return (np.abs(ego_states[..., Y] - self.target_y) < self.tolerance_y) & (
            np.abs(ego_states[..., PSI]) < self.tolerance_yaw
        )


@dataclass
class EpisodeLog:
    """One episode: ``S`` applied commands, ``S + 1`` states (index 0 = after reset).

    ``vehicle_states[k]`` rows follow ``vehicle_ids``; ``fallback[k]`` marks commands the
    simulator substituted (e.g. a lockstep timeout); ``yielding[k]`` which vehicles yielded
    during step k. ``command_status[k]`` is the ControlCommand status the node applied command k
    with (the planner's own: ok, or its fallback: predictor, stale state, invalid input; or the
    simulator's timeout); it stays empty where no node ran (the headless loop).
    """

    road: RoadGeometry
    dt: float
    merge_rule: MergeRule
    ego_size: tuple[float, float]
    vehicle_ids: np.ndarray  # [N]
    vehicle_sizes: np.ndarray  # [N, 2]
    seed: int = 0
    behavior: str = ""
    reference_speed: float = float("nan")
    times: list[float] = field(default_factory=list)
    ego_states: list[np.ndarray] = field(default_factory=list)
    vehicle_states: list[np.ndarray] = field(default_factory=list)
    commands: list[np.ndarray] = field(default_factory=list)
    fallback: list[bool] = field(default_factory=list)
    yielding: list[np.ndarray] = field(default_factory=list)
    planning_costs: list[float] = field(default_factory=list)
    command_status: list[int] = field(default_factory=list)
    termination_reason: str = ""

    def ego_array(self) -> np.ndarray:
        return np.asarray(self.ego_states, dtype=float).reshape(-1, 4)

    def vehicle_array(self) -> np.ndarray:
        n = len(self.vehicle_ids)
        return np.asarray(self.vehicle_states, dtype=float).reshape(-1, n, 4)

    def command_array(self) -> np.ndarray:
        return np.asarray(self.commands, dtype=float).reshape(-1, 2)


@dataclass(frozen=True)
class EpisodeMetrics:
    success: bool
    collision: bool
    merge_time: float  # [s], NaN when not merged
    mean_abs_acceleration: float  # [m/s^2] over the applied commands
    mean_abs_steering_rate: float  # [rad/s], mean |delta_k - delta_{k-1}| / dt, k >= 1
    planning_cost: float  # mean of the recorded per-step planning costs, NaN if none
    steps: int
    fallback_steps: int  # commands the simulator substituted (no command in time)
    # Commands the planner flagged as its fallback (any of PLANNER_FALLBACK_STATUSES) and, of
    # them, those planned with constant velocity because the configured predictor failed: a
    # run labelled with a predictor used it for steps - predictor_fallback_steps commands.
    planner_fallback_steps: int = 0
    predictor_fallback_steps: int = 0

    @property
    def any_fallback(self) -> bool:
        return self.fallback_steps + self.planner_fallback_steps > 0

    def as_dict(self) -> dict[str, float | int | bool]:
        return asdict(self)


def merge_start_time(times: np.ndarray, ego_states: np.ndarray, rule: MergeRule) -> float:
    """Start of the first stretch of the merge condition that lasts ``hold_s``; NaN if none."""
    holds = rule.holds(ego_states)
    start: float | None = None
    for time, ok in zip(times, holds, strict=True):
        if not ok:
            start = None
            continue
        if start is None:
            start = float(time)
        if time - start >= rule.hold_s - _TIME_EPS:
            return start
    return math.nan


def scene_collisions(
    ego_states: np.ndarray,
    ego_size: tuple[float, float],
    vehicle_states: np.ndarray,
    vehicle_sizes: np.ndarray,
) -> np.ndarray:
    """Per scene: does any pair of vehicles (ego included) overlap? ``[..., 4], [..., N, 4]``.

    Only pairs whose centres are closer than their circles' reach (``L/3 + r`` each) can
    overlap; the 3 x 3 circle test runs on those alone (a dense platoon has ~25 vehicles and
    only a few close pairs per scene).
    """
    states = np.concatenate([ego_states[..., None, :], vehicle_states], axis=-2)  # [..., M, 4]
    sizes = np.concatenate([np.asarray(ego_size, float)[None], vehicle_sizes], axis=0)  # [M, 2]
    reach = sizes[:, 0] / 3.0 + circle_radius(sizes[:, 0], sizes[:, 1])  # [M]
    offset = states[..., :, None, :2] - states[..., None, :, :2]  # [..., M, M, 2]
    near = (offset**2).sum(-1) < (reach[:, None] + reach[None, :]) ** 2
    near &= np.triu(np.ones(near.shape[-2:], dtype=bool), k=1)
    hits = np.zeros(near.shape[:-2], dtype=bool)
    if not near.any():
        return hits if hits.ndim else np.bool_(False)
    *scene, a, b = np.nonzero(near)
    scene_index = tuple(scene)
    pair = three_circle_collision(states[scene_index + (a,)], sizes[a],
                                  states[scene_index + (b,)], sizes[b])
    if hits.ndim == 0:
        return np.bool_(pair.any())
    np.logical_or.at(hits, scene_index, pair)
    return hits


def fallback_counts(command_status: list[int]) -> tuple[int, int]:
    """``(planner_fallback_steps, predictor_fallback_steps)`` of a list of command statuses."""
    planner = sum(1 for s in command_status if s in PLANNER_FALLBACK_STATUSES)
    return planner, sum(1 for s in command_status if s == STATUS_FALLBACK_PREDICTOR)


def episode_metrics(log: EpisodeLog) -> EpisodeMetrics:
    times = np.asarray(log.times, dtype=float)
    ego = log.ego_array()
    commands = log.command_array()
    collision = bool(
        len(times)
        and scene_collisions(ego, log.ego_size, log.vehicle_array(), log.vehicle_sizes).any()
    )
    merge_time = merge_start_time(times, ego, log.merge_rule)
    steps = len(commands)
    mean_abs_accel = float(np.mean(np.abs(commands[:, ACCEL]))) if steps else math.nan
    steering = commands[:, STEER]
    mean_abs_rate = float(np.mean(np.abs(np.diff(steering)))) / log.dt if steps > 1 else math.nan
    costs = log.planning_costs
    planner_fallbacks, predictor_fallbacks = fallback_counts(log.command_status)
    return EpisodeMetrics(
        success=bool(not math.isnan(merge_time) and not collision),
        collision=collision,
        merge_time=merge_time,
        mean_abs_acceleration=mean_abs_accel,
        mean_abs_steering_rate=mean_abs_rate,
        planning_cost=float(np.mean(costs)) if costs else math.nan,
        steps=steps,
        fallback_steps=int(sum(log.fallback)),
        planner_fallback_steps=planner_fallbacks,
        predictor_fallback_steps=predictor_fallbacks,
    )
