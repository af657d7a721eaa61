"""Episode metrics from hand-built logs, where every value is known exactly."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from iann_mppi_ros.core.observation import RoadGeometry
from sim_node.metrics import EpisodeLog, MergeRule, episode_metrics, merge_start_time

ROAD = RoadGeometry((0.0, 4.0), 4.0, -2.0, 6.0, 0, 1)
RULE = MergeRule(target_y=4.0, tolerance_y=0.5, tolerance_yaw=0.05, hold_s=1.0)
DT = 0.5


def hand_log(
    ego_y: list[float],
    yaw: list[float],
    commands: list[tuple[float, float]],
    vehicle_x: float = 100.0,
) -> EpisodeLog:
    steps = len(ego_y) - 1
    assert len(commands) == steps
    log = EpisodeLog(
        road=ROAD,
        dt=DT,
        merge_rule=RULE,
        ego_size=(4.5, 2.0),
        vehicle_ids=np.array([1]),
        vehicle_sizes=np.array([[4.5, 2.0]]),
    )
    for k in range(steps + 1):
        log.times.append(k * DT)
        log.ego_states.append(np.array([k * 1.0, ego_y[k], yaw[k], 2.0]))
        log.vehicle_states.append(np.array([[vehicle_x, 4.0, 0.0, 2.0]]))
    log.commands = [np.array(c) for c in commands]
    log.fallback = [False] * (steps - 1) + [True] if steps else []
    return log


# y reaches the band at t = 1.5 (k = 3), leaves it at k = 4 (yaw too big), is back from
# k = 5 (t = 2.5) and stays: the first held stretch of 1.0 s starts at t = 2.5.
Y = [0.0, 1.0, 3.0, 3.8, 4.0, 4.1, 4.0, 3.9, 4.0]
YAW = [0.0, 0.1, 0.1, 0.0, 0.08, 0.01, 0.0, -0.01, 0.0]
COMMANDS = [
    (0.0, 0.5),
    (0.1, -0.5),
    (0.05, 0.25),
    (0.05, 0.0),
    (-0.1, 0.0),
    (0.0, 0.5),
    (0.0, -0.25),
    (0.0, 0.0),
]


def test_hand_built_log_metrics_are_exact() -> None:
    m = episode_metrics(hand_log(Y, YAW, COMMANDS))
    assert m.merge_time == 2.5
    assert m.success and not m.collision
    assert m.steps == 8 and m.fallback_steps == 1
    assert m.mean_abs_acceleration == pytest.approx((0.5 + 0.5 + 0.25 + 0.5 + 0.25) / 8)
    steering = [c[0] for c in COMMANDS]
    rate = sum(abs(b - a) for a, b in itertools.pairwise(steering)) / 7 / DT
    assert m.mean_abs_steering_rate == pytest.approx(rate)
    assert math.isnan(m.planning_cost)


def test_planner_fallbacks_are_counted_from_the_command_status() -> None:
    log = hand_log(Y, YAW, COMMANDS)
    headless = episode_metrics(log)  # no node ran: no statuses, nothing the planner flagged
    assert (headless.planner_fallback_steps, headless.predictor_fallback_steps) == (0, 0)
    assert headless.any_fallback  # the hand log has one simulator fallback
    log.command_status = [0, 3, 3, 1, 2, 0, 0, 4]  # 4: the simulator's own, not the planner's
    m = episode_metrics(log)
    assert (m.fallback_steps, m.planner_fallback_steps, m.predictor_fallback_steps) == (1, 4, 2)
    assert m.as_dict()["planner_fallback_steps"] == 4
    assert m.as_dict()["predictor_fallback_steps"] == 2
    log.fallback = [False] * 8
    log.command_status = [0] * 8
    assert not episode_metrics(log).any_fallback


def test_a_stretch_shorter_than_the_hold_is_not_a_merge() -> None:
    # In the band at k = 6, 7 only (0.5 s), then out again.
    y = [0.0, 1.0, 2.0, 3.0, 3.0, 3.0, 4.0, 4.0, 3.0]
    m = episode_metrics(hand_log(y, [0.0] * 9, [(0.0, 0.0)] * 8))
    assert math.isnan(m.merge_time) and not m.success
    assert m.mean_abs_acceleration == 0.0 and m.mean_abs_steering_rate == 0.0


def test_collision_in_log_is_found_and_means_no_success() -> None:
    log = hand_log(Y, YAW, COMMANDS)
    log.vehicle_states[2] = np.array([[2.0, 3.0, 0.0, 2.0]])  # ego at (2, 3.0) at k = 2
    m = episode_metrics(log)
    assert m.collision and not m.success and m.merge_time == 2.5


def test_planning_cost_is_the_mean_of_recorded_costs() -> None:
    log = hand_log(Y, YAW, COMMANDS)
    log.planning_costs = [1.0, 2.0, 6.0]
    assert episode_metrics(log).planning_cost == pytest.approx(3.0)


def test_merge_start_time_boundary() -> None:
    times = np.array([0.0, 0.5, 1.0, 1.5])
    states = np.zeros((4, 4))
    states[:, 1] = [0.0, 4.0, 4.0, 4.0]
    assert merge_start_time(times, states, RULE) == 0.5  # held exactly 1.0 s at t = 1.5
    assert math.isnan(merge_start_time(times[:3], states[:3], RULE))


def test_empty_episode() -> None:
    m = episode_metrics(hand_log([0.0], [0.0], []))
    assert m.steps == 0 and math.isnan(m.mean_abs_acceleration)
    assert math.isnan(m.mean_abs_steering_rate) and not m.success
