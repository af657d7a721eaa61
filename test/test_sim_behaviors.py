"""Yield zones and decisions of the three behavior models, on hand-placed ego states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_node.behaviors import (
    decide_yield,
    lane_leaders,
    surrounding_accelerations,
    yield_zones,
)
from sim_node.config import BehaviorsConfig, SimConfig, ZoneConfig
from sim_node.world import TrafficWorld

ZONES = ZoneConfig()
BEHAVIORS = BehaviorsConfig()
LANE_WIDTH = 4.0
LENGTH = 4.5
# One target-lane vehicle at the origin of the target lane (y = 4).
VEHICLE = np.array([[0.0, 4.0, 0.0, 2.5]])
LENGTHS = np.array([LENGTH])


def ego(x: float, y: float, psi: float = 0.0, v: float = 2.5) -> np.ndarray:
    return np.array([x, y, psi, v])


def zones_of(ego_state: np.ndarray) -> tuple[bool, bool]:
    z = yield_zones(ego_state, VEHICLE, LENGTHS, LANE_WIDTH, ZONES)
    return bool(z.forced[0]), bool(z.probabilistic[0])


MERGING = ego(5.0, 1.0, psi=0.05)  # source lane, 5 m ahead of the vehicle, heading left


@pytest.mark.parametrize(
    ("ego_state", "forced", "probabilistic"),
    [
        (ego(10.0, 4.0), True, False),  # in its lane, ahead
        (ego(10.0, 2.1), True, False),  # centre just inside its corridor
        (ego(30.0, 4.0), True, False),  # at the forced range
        (ego(30.5, 4.0), False, False),  # beyond it
        (ego(-8.0, 4.0), False, False),  # behind it
        (MERGING, False, True),
        (ego(-2.25, 1.0, psi=0.05), False, True),  # rear edge of the zone (-L_i/2)
        (ego(-2.4, 1.0, psi=0.05), False, False),
        (ego(12.0, 1.0, psi=0.05), False, True),
        (ego(12.5, 1.0, psi=0.05), False, False),
        (ego(5.0, 1.0), False, False),  # beside but driving straight, not encroaching
        (ego(5.0, 1.0, psi=-0.05), False, False),  # moving away
        (ego(5.0, 1.6), False, True),  # straight but encroaching (0.4 m from the lane line)
        (ego(5.0, -2.5, psi=0.3), False, False),  # two lanes away
    ],
)
def test_zone_geometry(ego_state: np.ndarray, forced: bool, probabilistic: bool) -> None:
    assert zones_of(ego_state) == (forced, probabilistic)


def test_zones_work_from_either_side() -> None:
    # A vehicle in lane 0 with the ego in lane 1 moving right (toward it).
    vehicle = np.array([[0.0, 0.0, 0.0, 2.5]])
    z = yield_zones(ego(3.0, 3.0, psi=-0.05), vehicle, LENGTHS, LANE_WIDTH, ZONES)
    assert bool(z.probabilistic[0]) and not bool(z.forced[0])


def decisions(behavior: str, ego_state: np.ndarray, draws: np.ndarray) -> np.ndarray:
    z = yield_zones(ego_state, VEHICLE, LENGTHS, LANE_WIDTH, ZONES)
    behavior_config = BEHAVIORS.get(behavior)
    return np.array([bool(decide_yield(z, behavior_config, np.array([u]))[0]) for u in draws])


DRAWS = np.random.default_rng(1).random(500)


@pytest.mark.parametrize("behavior", ["probabilistic", "uncooperative", "cooperative"])
def test_forced_zone_always_yields(behavior: str) -> None:
    assert decisions(behavior, ego(10.0, 4.0), DRAWS).all()


def test_uncooperative_never_yields_in_probabilistic_zone() -> None:
    assert not decisions("uncooperative", MERGING, DRAWS).any()


def test_cooperative_always_yields_in_probabilistic_zone() -> None:
    assert decisions("cooperative", MERGING, DRAWS).all()


def test_no_one_yields_outside_the_zones() -> None:
    for behavior in ("probabilistic", "uncooperative", "cooperative"):
        assert not decisions(behavior, ego(-20.0, 0.0), DRAWS).any()


def test_yielding_vehicle_brakes_for_the_ego_and_the_closer_leader_wins() -> None:
    idm = BEHAVIORS.probabilistic.driver.idm_params(2.5)
    # Vehicle 0 behind, vehicle 1 far ahead in the same lane; ego 8 m ahead of vehicle 0.
    vehicles = np.array([[0.0, 4.0, 0.0, 2.5], [60.0, 4.0, 0.0, 2.5]])
    lengths = np.array([LENGTH, LENGTH])
    lanes = np.array([1, 1])
    ego_state = ego(8.0, 4.0, v=1.0)
    free = surrounding_accelerations(
        ego_state, LENGTH, vehicles, lengths, lanes, np.array([False, False]), idm
    )
    yielding = surrounding_accelerations(
        ego_state, LENGTH, vehicles, lengths, lanes, np.array([True, False]), idm
    )
    assert yielding[0] < free[0] - 1.0  # 3.5 m gap to a slower ego: strong braking
    assert yielding[1] == free[1]
    # A real leader closer than the ego: the yield changes nothing.
    vehicles_close = np.array([[0.0, 4.0, 0.0, 2.5], [6.0, 4.0, 0.0, 2.5]])
    a_close = surrounding_accelerations(
        ego(20.0, 4.0), LENGTH, vehicles_close, lengths, lanes, np.array([True, False]), idm
    )
    a_plain = surrounding_accelerations(
        ego(20.0, 4.0), LENGTH, vehicles_close, lengths, lanes, np.array([False, False]), idm
    )
    assert a_close[0] == a_plain[0]


def test_lane_leaders() -> None:
    vehicles = np.array([[0.0, 4, 0, 1.0], [10.0, 4, 0, 2.0], [5.0, 0, 0, 3.0], [30.0, 4, 0, 4.0]])
    gap, speed = lane_leaders(vehicles, np.full(4, LENGTH), np.array([1, 1, 0, 1]))
    np.testing.assert_allclose(gap[[0, 1]], [10.0 - LENGTH, 20.0 - LENGTH])
    np.testing.assert_allclose(speed[[0, 1]], [2.0, 4.0])
    assert math.isinf(gap[2]) and math.isinf(gap[3])


def _run_probabilistic_zone_frequency(steps: int) -> tuple[int, int]:
    """Step the world with the ego pinned in vehicle 0's probabilistic zone; count its yields."""
    world = TrafficWorld(SimConfig())
    episode = 0
    world.reset(seed=episode, behavior="probabilistic")
    hits = in_zone = 0
    for _ in range(steps):
        # Test probe: place the ego 4 m ahead of vehicle 0 in the source lane, heading left.
        world._ego = ego(world._vehicles[0, 0] + 4.0, 1.0, psi=0.05)
        z = yield_zones(world._ego, world._vehicles, world._sizes[:, 0], 4.0, world.config.zones)
        in_zone += int(z.probabilistic[0] and not z.forced[0])
        world.step((0.0, 0.0))
        hits += int(world.log.yielding[-1][0])
        if world.status.done:
            episode += 1
            world.reset(seed=episode, behavior="probabilistic")
    return hits, in_zone


def test_yield_frequency_matches_p_yield() -> None:
    steps, p = 2400, BehaviorsConfig().probabilistic.p_yield
    hits, in_zone = _run_probabilistic_zone_frequency(steps)
    assert in_zone == steps
    frequency = hits / steps
    sigma = math.sqrt(p * (1 - p) / steps)
    assert abs(frequency - p) < 4 * sigma


def test_idm_predictor_and_simulator_use_the_same_zones() -> None:
    import torch

    from iann_mppi_ros.predictors.idm_predictor import yielding_mask

    rng = np.random.default_rng(5)
    egos = np.column_stack([rng.uniform(-15, 35, 300), rng.uniform(-1, 5, 300),
                            rng.uniform(-0.2, 0.2, 300), rng.uniform(0, 4, 300)])
    vehicles = np.column_stack([rng.uniform(-10, 30, 6), np.full(6, 4.0), np.zeros(6),
                                rng.uniform(1, 3, 6)])
    lengths = np.full(6, 4.5)
    zones = [yield_zones(e, vehicles, lengths, LANE_WIDTH, ZONES) for e in egos]
    sim = np.stack([z.forced | z.probabilistic for z in zones])
    predicted, forced = yielding_mask(torch.from_numpy(egos), torch.from_numpy(vehicles)[None]
                                      .expand(300, -1, -1), torch.from_numpy(lengths),
                                      LANE_WIDTH, ZONES)
    np.testing.assert_array_equal(sim, predicted.numpy())
    np.testing.assert_array_equal(np.stack([z.forced for z in zones]), forced.numpy())
    assert 0 < sim.sum() < sim.size  # both outcomes occur
