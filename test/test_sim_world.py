"""TrafficWorld: initial scene, determinism, stepping, termination, observations, speed."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from iann_mppi_ros.core.idm import IdmParams, idm_acceleration
from iann_mppi_ros.core.observation import Observation
from sim_node.config import EpisodeConfig, SimConfig, TrafficConfig
from sim_node.metrics import scene_collisions
from sim_node.plot import render_episode
from sim_node.world import TrafficWorld


def bumper_gaps(obs: Observation) -> np.ndarray:
    """Bumper-to-bumper gaps between consecutive target-lane vehicles."""
    target_y = obs.road.lane_centers_y[obs.road.target_lane]
    in_lane = np.abs(obs.vehicle_states[:, 1] - target_y) < 1e-9
    x = np.sort(obs.vehicle_states[in_lane, 0])
    lengths = obs.vehicle_size[in_lane, 0]
    return np.diff(x) - lengths[0]


@pytest.mark.parametrize("behavior", ["probabilistic", "uncooperative"])
def test_default_scenario_has_no_gap_the_ego_fits_in(behavior: str) -> None:
    world = TrafficWorld()
    s0 = world.config.behaviors.get(behavior).driver.s0
    ego_length = world.config.ego.length
    for seed in range(50):
        obs = world.reset(seed, behavior)
        gaps = bumper_gaps(obs)
        assert len(gaps) == world.config.traffic.num_vehicles - 1
        assert gaps.max() < ego_length + 2 * s0, (seed, gaps)
        assert gaps.min() > 0.0
        # The platoon spans the ego: vehicles behind and ahead of it.
        xs = obs.vehicle_states[:, 0]
        assert (xs < obs.ego_state[0]).sum() == 4 and (xs > obs.ego_state[0]).sum() == 4


def test_initial_state_and_randomization_ranges() -> None:
    world = TrafficWorld()
    v_refs = []
    for seed in range(200):
        obs = world.reset(seed, "probabilistic")
        v_ref = obs.reference_speed
        v_refs.append(v_ref)
        assert 1.5 <= v_ref <= 3.5
        np.testing.assert_allclose(obs.ego_state, [0.0, 0.0, 0.0, v_ref])
        speeds = obs.vehicle_states[:, 3]
        assert np.all(np.abs(speeds - v_ref) <= 1.0) and np.all(speeds >= 0)
        assert np.all(obs.vehicle_states[:, 1] == 4.0) and np.all(obs.vehicle_states[:, 2] == 0)
    assert min(v_refs) < 1.7 and max(v_refs) > 3.3  # the draw spans U(-1, 1)


def run(world: TrafficWorld, seed: int, behavior: str, commands: list[tuple[float, float]]):
    obs = world.reset(seed, behavior)
    out = [obs]
    for command in commands:
        obs, status = world.step(command)
        out.append(obs)
        if status.done:
            break
    return out


MERGE_COMMANDS = [(0.05, 0.1)] * 10 + [(-0.05, -0.2)] * 10 + [(0.0, 0.0)] * 10


def test_same_seed_same_episode_different_seed_differs() -> None:
    a = run(TrafficWorld(), 7, "probabilistic", MERGE_COMMANDS)
    b = run(TrafficWorld(), 7, "probabilistic", MERGE_COMMANDS)
    c = run(TrafficWorld(), 8, "probabilistic", MERGE_COMMANDS)
    assert len(a) == len(b)
    for oa, ob in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa.vehicle_history, ob.vehicle_history)
        np.testing.assert_array_equal(oa.ego_history, ob.ego_history)
    assert not np.array_equal(a[-1].vehicle_states, c[-1].vehicle_states)
    assert a[0].reference_speed != c[0].reference_speed


def test_reset_restarts_the_same_world_identically() -> None:
    world = TrafficWorld()
    first = run(world, 3, "cooperative", MERGE_COMMANDS)
    log_first = world.log
    second = run(world, 3, "cooperative", MERGE_COMMANDS)
    np.testing.assert_array_equal(first[-1].vehicle_history, second[-1].vehicle_history)
    assert [y.tolist() for y in log_first.yielding] == [y.tolist() for y in world.log.yielding]


def test_zero_command_episode_runs_to_the_time_limit_fast() -> None:
    world = TrafficWorld()
    world.reset(0, "probabilistic")
    start = time.perf_counter()
    status = None
    while status is None or not status.done:
        _, status = world.step((0.0, 0.0))
    elapsed = time.perf_counter() - start
    assert status.termination_reason == "time_limit"
    assert not status.collided and not status.merged and math.isnan(status.merge_time)
    assert status.step == 200 and status.time == pytest.approx(60.0)
    assert elapsed < 1.0, f"60 s episode took {elapsed:.3f} s"
    metrics = world.metrics()
    assert metrics.steps == 200 and not metrics.collision and not metrics.success
    assert metrics.mean_abs_acceleration == 0.0
    with pytest.raises(RuntimeError):
        world.step((0.0, 0.0))


def test_ego_integration_matches_substepped_bicycle_model() -> None:
    from iann_mppi_ros.core.bicycle_model import BicycleParams, bicycle_step

    world = TrafficWorld()
    obs = world.reset(1, "probabilistic")
    command = np.array([0.08, 0.4])  # outside the planner's bounds: the sim applies it as is
    expected = obs.ego_state.copy()
    for _ in range(3):
        expected = bicycle_step(expected, command, 0.1, BicycleParams(1.4, 1.4))
    obs, _ = world.step(command)
    np.testing.assert_allclose(obs.ego_state, expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(world.log.commands[-1], command)


@pytest.mark.parametrize("bad", [(math.nan, 0.0), (0.0, math.inf), (0.0,), (1.0, 2.0, 3.0)])
def test_rejects_invalid_commands(bad: tuple[float, ...]) -> None:
    world = TrafficWorld()
    world.reset(0, "probabilistic")
    with pytest.raises(ValueError):
        world.step(bad)
    assert world.status.step == 0 and len(world.log.commands) == 0


def test_unknown_behavior_is_rejected() -> None:
    with pytest.raises(ValueError, match="behavior"):
        TrafficWorld().reset(0, "polite")


def test_history_padding_and_shapes() -> None:
    world = TrafficWorld()
    obs = world.reset(2, "probabilistic")
    assert obs.ego_history.shape == (8, 4)
    assert obs.vehicle_history.shape == (8, 8, 4)
    assert obs.vehicle_ids.tolist() == list(range(1, 9))
    v_ref = obs.reference_speed
    # Padding: the start state extrapolated backwards at its own speed.
    np.testing.assert_allclose(np.diff(obs.ego_history[:, 0]), v_ref * 0.3)
    np.testing.assert_allclose(obs.ego_history[:, 3], v_ref)
    speeds = obs.vehicle_states[:, 3]
    steps = np.diff(obs.vehicle_history[:, :, 0], axis=1)
    np.testing.assert_allclose(steps, np.broadcast_to(speeds[:, None] * 0.3, steps.shape))
    for _ in range(3):
        obs, _ = world.step((0.0, 0.0))
    np.testing.assert_array_equal(obs.ego_history[-4:], np.stack(world.log.ego_states))
    np.testing.assert_array_equal(obs.vehicle_history[:, -1], world.log.vehicle_states[-1])
    for _ in range(10):
        obs, _ = world.step((0.0, 0.0))
    np.testing.assert_array_equal(obs.ego_history, np.stack(world.log.ego_states[-8:]))
    assert obs.step == 13 and obs.time == pytest.approx(3.9)


def test_traffic_follows_idm_on_its_lane_centre() -> None:
    world = TrafficWorld()
    obs = world.reset(4, "uncooperative")
    before = obs.vehicle_states.copy()
    obs, _ = world.step((0.0, 0.0))
    after = obs.vehicle_states
    np.testing.assert_array_equal(after[:, 1:3], before[:, 1:3])  # y and yaw fixed
    # The front vehicle is on a free road: three 0.1 s substeps of free-road IDM.
    front = np.argmax(before[:, 0])
    idm = IdmParams(v0=obs.reference_speed)
    x, v = before[front, 0], before[front, 3]
    for _ in range(3):
        a = float(idm_acceleration(v, math.inf, 0.0, idm))
        x, v = x + v * 0.1 + 0.5 * a * 0.01, v + a * 0.1
    assert after[front, 3] == pytest.approx(v, abs=1e-12)
    assert after[front, 0] == pytest.approx(x, abs=1e-12)
    assert after[front, 3] != before[front, 3]


def test_collision_ends_the_episode() -> None:
    world = TrafficWorld()
    obs = world.reset(0, "uncooperative")
    status = None
    for _ in range(200):
        # Swerve hard into the platoon.
        obs, status = world.step((0.1 if obs.ego_state[2] < 0.4 else 0.0, 0.5))
        if status.done:
            break
    assert status is not None and status.termination_reason == "collision" and status.collided
    assert not status.merged
    ego = world.log.ego_array()
    assert bool(
        scene_collisions(
            ego[-1], world.log.ego_size, world.log.vehicle_array()[-1], world.log.vehicle_sizes
        )
    )
    assert world.metrics().collision and not world.metrics().success


def merging_controller(obs: Observation) -> tuple[float, float]:
    """Steer to the target lane while following the nearest vehicle ahead (a sanity driver)."""
    x, y, psi, v = obs.ego_state
    others = obs.vehicle_states
    ahead = others[others[:, 0] > x + 2.0]
    gap = ahead[:, 0].min() - x - 4.5 if len(ahead) else math.inf
    lead_speed = ahead[np.argmin(ahead[:, 0]), 3] if len(ahead) else v
    target = 4.0 if obs.time > 3.0 else 1.2
    steering = float(np.clip(0.08 * (target - y) - 0.8 * psi, -0.1, 0.1))
    accel = float(idm_acceleration(v, gap, lead_speed, IdmParams(v0=obs.reference_speed, s0=1.0)))
    return steering, float(np.clip(accel, -0.5, 0.5))


def test_a_cooperative_merge_succeeds_and_status_matches_metrics(tmp_path) -> None:
    world = TrafficWorld()
    obs = world.reset(0, "cooperative")
    status = None
    while status is None or not status.done:
        world.record_planning_cost(1.5)
        obs, status = world.step(merging_controller(obs))
    assert status.termination_reason == "merged" and status.merged and not status.collided
    metrics = world.metrics()
    assert metrics.success
    assert metrics.merge_time == pytest.approx(status.merge_time)
    # The held stretch: merged 1.0 s (rounded up to whole steps) after the stretch began.
    assert status.time - status.merge_time == pytest.approx(1.2)
    assert metrics.planning_cost == pytest.approx(1.5)
    png = render_episode(world.log, tmp_path / "episode.png")
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_lead_vehicle_option() -> None:
    config = SimConfig(traffic=TrafficConfig(lead_vehicle=True, lead_vehicle_distance=25.0))
    world = TrafficWorld(config)
    obs = world.reset(5, "probabilistic")
    assert obs.vehicle_states.shape == (9, 4)
    lead = obs.vehicle_states[-1]
    assert lead[1] == 0.0 and 24.0 <= lead[0] <= 26.0 and obs.vehicle_ids[-1] == 9
    status = None
    while status is None or not status.done:
        _, status = world.step((0.0, 0.0))  # the ego keeps v_ref; the lead drives at ~v_ref
    assert status.termination_reason == "time_limit"


def test_short_time_limit_and_substeps_are_config() -> None:
    config = SimConfig(episode=EpisodeConfig(time_limit=3.0, substeps=1))
    world = TrafficWorld(config)
    world.reset(0, "probabilistic")
    statuses = [world.step((0.0, 0.0))[1] for _ in range(10)]
    assert statuses[-1].termination_reason == "time_limit" and statuses[-1].step == 10
    assert all(not s.done for s in statuses[:-1])
