"""Response probe: probe states, the re-simulated response to a push, and its summary."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from iann_mppi_ros.core.bicycle_model import X, Y
from iann_mppi_ros.tools.eval.response_probe import (
    ProbeRow,
    ProbeState,
    follower_of,
    resimulate,
    summarize,
)
from sim_node.config import SimConfig
from sim_node.world import TrafficWorld


def _world(p_yield: float) -> tuple[TrafficWorld, int]:
    """A sticky world with the ego placed in its source lane 4 m ahead of a target-lane car."""
    config = SimConfig()
    behaviors = config.behaviors
    sticky = replace(behaviors.probabilistic.sticky, p_yield=p_yield)
    config = replace(config, behaviors=replace(
        behaviors, probabilistic=replace(behaviors.probabilistic, sticky=sticky)))
    world = TrafficWorld(config)
    world.reset(11, "probabilistic")
    road = world.road
    target = road.lane_centers_y[road.target_lane]
    vehicles = world.log.vehicle_states[-1]
    in_target = np.flatnonzero(np.abs(vehicles[:, Y] - target) < 1.0)
    follower = int(in_target[len(in_target) // 2])
    ego = world._ego.copy()
    ego[X] = vehicles[follower, X] + 4.0
    ego[Y] = road.lane_centers_y[road.source_lane]
    ego[2:] = (0.12, 2.5)  # heading for the target lane already: a push from the first step
    world._ego = ego
    world.log.ego_states[-1] = ego.copy()
    return world, follower


def test_the_follower_is_the_target_lane_car_the_ego_is_just_ahead_of():
    world, follower = _world(0.3)
    assert follower_of(world) == follower
    world.log.ego_states[-1] = world.log.ego_states[-1] + np.array([0.0, 3.0, 0.0, 0.0])
    assert follower_of(world) is None  # the ego is no longer in its source lane


@pytest.mark.parametrize(("p_yield", "share"), [(1.0, 1.0), (0.0, 0.0)])
def test_the_push_draws_the_simulators_yield_and_its_deceleration(p_yield, share):
    world, follower = _world(p_yield)
    state = ProbeState(world, 11, 0, follower)
    decel, yielded, future = resimulate(state, 8, 6, 0, 0.1)
    assert yielded == share
    assert future.shape == (8, 4)
    assert future[-1, Y] != future[0, Y]  # the ego moves toward the target lane
    if share == 1.0:
        assert decel > 0.3  # a yield behind an ego 4 m ahead is a real deceleration
    else:
        assert abs(decel) < 0.2
    # The world the state holds is not advanced by its re-simulations.
    assert len(world.log.times) == 1


def test_summary_compares_means_correlation_and_brier():
    rows = [ProbeRow(0, i, sim, share, 0.5 * sim, p) for i, (sim, share, p) in
            enumerate([(0.2, 0.0, 0.1), (0.6, 0.5, 0.5), (1.0, 1.0, 0.9)])]
    out = summarize(rows)
    assert out["relative_difference"] == pytest.approx(-0.5)
    assert out["correlation"] == pytest.approx(1.0)
    assert out["brier"] == pytest.approx((0.01 + 0.0 + 0.01) / 3)
    assert out["brier_constant"] == pytest.approx(np.var([0.0, 0.5, 1.0]))
    single = summarize([ProbeRow(0, 0, 0.4, 0.2, 0.3, math.nan)])
    assert "brier" not in single and math.isnan(single["correlation"])
