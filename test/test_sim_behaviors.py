"""Yield zones and decisions of the three behavior models, on hand-placed ego states."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_node.behaviors import (
    decide_yield,
    lane_leaders,
    surrounding_accelerations,
    yield_zones,
)
from sim_node.config import BehaviorsConfig, SimConfig, ZoneConfig, per_step_scenario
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
    rule = behavior_config.yield_rule(ZONES)
    return np.array([bool(decide_yield(z, rule, np.array([u]))[0]) for u in draws])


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
    """Step the world with the ego pinned in vehicle 0's probabilistic zone; count its yields
    (the per-step redraw: the previous scenario's reading)."""
    world = TrafficWorld(per_step_scenario())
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
    steps, p = 2400, per_step_scenario().behaviors.probabilistic.p_yield
    hits, in_zone = _run_probabilistic_zone_frequency(steps)
    assert in_zone == steps
    frequency = hits / steps
    sigma = math.sqrt(p * (1 - p) / steps)
    assert abs(frequency - p) < 4 * sigma


STICKY = replace(BEHAVIORS.probabilistic, yield_model="sticky")
STICKY_ZONES = STICKY.zone_geometry(ZONES)
STICKY_RULE = STICKY.yield_rule(ZONES)
PUSH_SPEED = STICKY.sticky.lateral_speed_threshold


def sticky_sequence(egos: list[np.ndarray], draws: list[float]) -> list[bool]:
    """The sticky decisions of VEHICLE over consecutive steps, one ego state and draw each."""
    yielding = np.zeros(1, dtype=bool)
    out = []
    for ego_state, u in zip(egos, draws, strict=True):
        z = yield_zones(ego_state, VEHICLE, LENGTHS, LANE_WIDTH, STICKY_ZONES)
        yielding = decide_yield(z, STICKY_RULE, np.array([u]), yielding)
        out.append(bool(yielding[0]))
    return out


def pushing(x: float, y: float, speed_toward: float, v: float = 2.5) -> np.ndarray:
    return ego(x, y, psi=math.asin(speed_toward / v), v=v)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    draws=st.lists(st.floats(0.0, 1.0, exclude_max=True), min_size=1, max_size=80),
    x=st.floats(-2.25, 12.0), y=st.floats(0.5, 1.9),
    speed_toward=st.floats(1.01 * PUSH_SPEED, 1.0),
)
def test_sticky_yield_keeps_yielding_while_the_attempt_lasts(
    draws: list[float], x: float, y: float, speed_toward: float,
) -> None:
    """A pushing ego: the driver starts at the first draw below p and yields every step after,
    whatever the later draws are."""
    decisions_ = sticky_sequence([pushing(x, y, speed_toward)] * len(draws), draws)
    starts = [i for i, u in enumerate(draws) if u < STICKY.sticky.p_yield]
    first = starts[0] if starts else len(draws)
    assert decisions_ == [False] * first + [True] * (len(draws) - first)


def test_sticky_yield_ends_with_the_attempt_and_needs_a_new_draw() -> None:
    push, hover = pushing(5.0, 1.0, 2 * PUSH_SPEED), ego(5.0, 1.0)
    egos = [push] * 3 + [hover] + [push] * 3
    draws = [0.0, 0.99, 0.99, 0.0, 0.99, 0.99, 0.0]
    assert sticky_sequence(egos, draws) == [True, True, True, False, False, False, True]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    x=st.floats(-2.25, 12.0), y=st.floats(1.51, 1.99),
    speed_toward=st.floats(-1.0, 0.99 * PUSH_SPEED), u=st.floats(0.0, 1.0, exclude_max=True),
    held=st.booleans(),
)
def test_sticky_hovering_ego_draws_no_yields(
    x: float, y: float, speed_toward: float, u: float, held: bool,
) -> None:
    """An ego hovering within the boundary margin of the line without pushing (lateral speed
    toward the lane at most the threshold): no sticky yield, whatever the draw or the memory;
    the per-step reading counts the same state as an attempt (boundary margin)."""
    hovering = pushing(x, y, speed_toward)
    z = yield_zones(hovering, VEHICLE, LENGTHS, LANE_WIDTH, STICKY_ZONES)
    assert not decide_yield(z, STICKY_RULE, np.array([u]), np.array([held]))[0]
    assert zones_of(hovering)[1]  # per_step: in the probabilistic zone


def test_sticky_world_yields_from_the_first_start_on_while_pinned_in_the_zone() -> None:
    """In the world, an ego pinned in vehicle 0's zone and pushing: vehicle 0's yields are
    a run of no-yields, then yields to the end; the first start is geometric in p."""
    config = SimConfig(behaviors=replace(BEHAVIORS, probabilistic=STICKY))
    world = TrafficWorld(config)
    firsts = []
    for seed in range(40):
        world.reset(seed=seed, behavior="probabilistic")
        for _ in range(40):
            world._ego = pushing(world._vehicles[0, 0] + 4.0, 1.0, 2 * PUSH_SPEED)
            world.step((0.0, 0.0))
        column = [bool(y[0]) for y in world.log.yielding]
        first = column.index(True) if True in column else len(column)
        assert column == [False] * first + [True] * (len(column) - first), seed
        firsts.append(first)
    p = STICKY.sticky.p_yield
    assert abs(np.mean(firsts) - (1 - p) / p) < 1.5  # mean failures before the first success


@pytest.mark.parametrize("geometry", [ZONES, STICKY_ZONES], ids=["per_step", "sticky"])
def test_idm_predictor_and_simulator_use_the_same_zones(geometry: ZoneConfig) -> None:
    """The IDM predictor given the simulator's zone definition (per-step reading: the
    default; sticky: the active-push zone, the IDM oracle) yields exactly where it does."""
    import torch

    from iann_mppi_ros.predictors.idm_predictor import yielding_mask

    rng = np.random.default_rng(5)
    egos = np.column_stack([rng.uniform(-15, 35, 300), rng.uniform(-1, 5, 300),
                            rng.uniform(-0.2, 0.2, 300), rng.uniform(0, 4, 300)])
    vehicles = np.column_stack([rng.uniform(-10, 30, 6), np.full(6, 4.0), np.zeros(6),
                                rng.uniform(1, 3, 6)])
    lengths = np.full(6, 4.5)
    zones = [yield_zones(e, vehicles, lengths, LANE_WIDTH, geometry) for e in egos]
    sim = np.stack([z.forced | z.probabilistic for z in zones])
    predicted, forced = yielding_mask(torch.from_numpy(egos), torch.from_numpy(vehicles)[None]
                                      .expand(300, -1, -1), torch.from_numpy(lengths),
                                      LANE_WIDTH, geometry)
    np.testing.assert_array_equal(sim, predicted.numpy())
    np.testing.assert_array_equal(np.stack([z.forced for z in zones]), forced.numpy())
    assert 0 < sim.sum() < sim.size  # both outcomes occur
    assert np.stack([z.probabilistic for z in zones]).any()


def _draw_outcomes(rule, egos: np.ndarray, held: bool, draws: int,
                   rng: np.random.Generator) -> float:
    """The share of ``draws`` independent drivers, all at VEHICLE, deciding by
    ``decide_yield`` along the ego states ``egos [S, 4]`` that yield at one step or more."""
    vehicles = np.repeat(VEHICLE, draws, 0)
    lengths = np.repeat(LENGTHS, draws)
    yielding = np.full(draws, held)
    ever = np.zeros(draws, dtype=bool)
    for state in egos:
        z = yield_zones(state, vehicles, lengths, LANE_WIDTH, rule.zones)
        yielding = decide_yield(z, rule, rng.random(draws), yielding)
        ever |= yielding
    return float(ever.mean())


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    xs=st.lists(st.floats(-4.0, 14.0), min_size=8, max_size=8),
    ys=st.lists(st.floats(-0.5, 4.5), min_size=8, max_size=8),
    toward=st.lists(st.floats(-0.3, 0.8), min_size=8, max_size=8),
    held=st.booleans(), sticky=st.booleans(),
)
def test_yield_probability_is_the_frequency_of_the_drivers_decisions(
    xs: list[float], ys: list[float], toward: list[float], held: bool, sticky: bool,
) -> None:
    """``yield_probability`` under ``BehaviorConfig.yield_rule`` (what the counterfactual
    training labels use) equals the share of simulated drivers that yield at least once along
    the same ego path (20,000 drivers, 4.5 sigma), for the sticky and the per-step reading,
    a held yield or none."""
    from iann_mppi_ros.core.yield_zones import yield_probability

    behavior = STICKY if sticky else per_step_scenario().behaviors.probabilistic
    egos = np.stack([pushing(x, y, s) for x, y, s in zip(xs, ys, toward, strict=True)])
    rule = behavior.yield_rule(ZONES)
    predicted = float(yield_probability(rule, egos, VEHICLE[None], LENGTHS, LANE_WIDTH,
                                        np.array([held]))[0])
    drawn = _draw_outcomes(rule, egos, held, 20_000, np.random.default_rng(7))
    sigma = math.sqrt(max(predicted * (1 - predicted), 1e-4) / 20_000)
    assert abs(predicted - drawn) < 4.5 * sigma + 1e-9


def test_yield_probability_counts_an_uncooperative_driver_only_in_its_forced_zone() -> None:
    from iann_mppi_ros.core.yield_zones import yield_probability

    rule = BEHAVIORS.uncooperative.yield_rule(ZONES)
    beside = np.stack([pushing(3.0, 1.5, 0.5)] * 8)
    ahead_in_lane = np.stack([ego(3.0, 4.0)] * 8)
    assert yield_probability(rule, beside, VEHICLE[None], LENGTHS, LANE_WIDTH,
                             np.array([True]))[0] == 0.0
    assert yield_probability(rule, ahead_in_lane, VEHICLE[None], LENGTHS, LANE_WIDTH,
                             np.array([False]))[0] == 1.0


@pytest.mark.parametrize("held", [True, False])
def test_a_held_yield_counts_while_the_push_lasts_into_the_first_step(held: bool) -> None:
    """One pushing step in the zone, then the ego turns back: a driver already yielding yields
    (probability 1), a fresh one with the sticky p only; the drivers' decisions agree."""
    from iann_mppi_ros.core.yield_zones import yield_probability

    egos = np.stack([pushing(3.0, 1.5, 0.5)] + [ego(3.0, 0.0)] * 7)
    predicted = float(yield_probability(STICKY.yield_rule(ZONES), egos, VEHICLE[None],
                                        LENGTHS, LANE_WIDTH, np.array([held]))[0])
    assert predicted == pytest.approx(1.0 if held else STICKY.sticky.p_yield)
    drawn = _draw_outcomes(STICKY_RULE, egos, held, 20_000, np.random.default_rng(3))
    assert drawn == pytest.approx(predicted, abs=0.015)
