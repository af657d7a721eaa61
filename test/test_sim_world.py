"""TrafficWorld: initial scene, determinism, stepping, termination, observations, speed."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iann_mppi_ros.core.config import ConfigError
from iann_mppi_ros.core.footprint import fitting_gap
from iann_mppi_ros.core.idm import IdmParams, idm_acceleration, idm_equilibrium_gap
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


def lane_keeping_gaps(world: TrafficWorld, seed: int, behavior: str) -> tuple[np.ndarray, ...]:
    """Run a 60 s episode with a lane-keeping ego (no steering, no acceleration): per step, the
    target-lane bumper gaps ``[S, N - 1]``, their centres ``[S, N - 1]`` and the ego's x."""
    world.reset(seed, behavior)
    while not world.status.done:
        world.step((0.0, 0.0))
    log = world.log
    assert not any(y.any() for y in log.yielding), "a lane-keeping ego made a driver yield"
    target_y = log.road.lane_centers_y[log.road.target_lane]
    vehicles = log.vehicle_array()
    in_lane = np.abs(vehicles[0, :, 1] - target_y) < 1e-9
    x = np.sort(vehicles[:, in_lane, 0], axis=1)
    length = log.vehicle_sizes[in_lane, 0]
    assert np.all(length == length[0])
    gaps = np.diff(x, axis=1) - length[0]
    centres = 0.5 * (x[:, 1:] + x[:, :-1])
    return gaps, centres, log.ego_array()[:, 0]


def test_fitting_gap_is_the_shortest_collision_free_gap() -> None:
    ego, other = (4.5, 2.0), (4.5, 2.0)
    need = fitting_gap(ego, other)
    assert need == pytest.approx(6.5)  # r = 1.25 m, circles 1.5 m from the centre

    def fits(gap: float) -> bool:
        ego_x = 0.5 * other[0] + 0.5 * gap  # rear vehicle centred at 0, ego centred in the gap
        front_x = other[0] + gap
        states = np.array([[0.0, 0.0, 0.0, 1.0], [front_x, 0.0, 0.0, 1.0]])
        return not bool(scene_collisions(np.array([ego_x, 0.0, 0.0, 1.0]), ego, states,
                                         np.array([other, other])))

    assert fits(need + 1e-6) and not fits(need - 1e-3)
    assert fitting_gap((4.0, 1.8), (6.0, 2.4)) > fitting_gap((4.0, 1.8), (4.0, 1.8))


@settings(max_examples=50, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1))
@pytest.mark.parametrize("behavior", ["probabilistic", "uncooperative", "cooperative"])
@pytest.mark.parametrize("reading", ["per_step", "sticky"])
def test_platoon_gaps_neither_open_nor_close_by_themselves(
    reading: str, behavior: str, seed: int,
) -> None:
    """Over 60 s with a lane-keeping ego, every gap keeps its initial size (steady state); in
    probabilistic and uncooperative traffic none within 20 m of the ego is one it fits in.
    Under either reading (sticky: with per-driver gaps drawn in uncooperative traffic, up to
    the highest ceiling allowed): without an attempt nobody yields."""
    world = _WORLDS[reading]
    gaps, centres, ego_x = lane_keeping_gaps(world, seed, behavior)
    assert len(gaps) == 600 // 3 + 1  # the whole 60 s
    np.testing.assert_allclose(gaps, np.broadcast_to(gaps[0], gaps.shape), atol=1e-6)
    assert gaps.min() > 0.0
    if behavior != "cooperative":  # cooperative drivers keep larger gaps (paper)
        traffic = world.config.traffic
        need = fitting_gap((world.config.ego.length, world.config.ego.width),
                           (traffic.vehicle_length, traffic.vehicle_width))
        near = np.abs(centres - ego_x[:, None]) <= 20.0
        # The ego stays inside the platoon all along: its ends are no gap within reach.
        assert np.all(centres[:, 0] < ego_x - 20.0) and np.all(centres[:, -1] > ego_x + 20.0)
        assert gaps[near].max() < need, (seed, gaps[near].max(), need)


def _sticky_config(gap_draw_max: float = 0.0, behaviors_with_draws: tuple[str, ...] = (
        "probabilistic", "uncooperative")) -> SimConfig:
    behaviors = SimConfig().behaviors
    return SimConfig(behaviors=replace(behaviors, **{
        name: replace(behaviors.get(name), yield_model="sticky",
                      gap_draw_max=gap_draw_max if name in behaviors_with_draws else 0.0)
        for name in ("probabilistic", "uncooperative", "cooperative")}))


# Gap draws up to just below the 6.5 m fitting gap: the density check's hardest case.
_WORLDS = {"per_step": TrafficWorld(),
           "sticky": TrafficWorld(_sticky_config(6.49, ("uncooperative",)))}


def test_drawn_gaps_are_each_drivers_equilibrium_below_the_ceiling() -> None:
    """With gap_draw_max, the gaps differ per driver, lie in [s_e, ceiling], and each driver's
    v0 makes its own gap the equilibrium; the ego starts beside the middle of its gap."""
    world = TrafficWorld(_sticky_config(6.2))
    spreads = []
    for seed in range(20):
        obs = world.reset(seed, "uncooperative")
        gaps = bumper_gaps(obs)
        v = float(obs.vehicle_states[0, 3])
        idm = world._idm
        s_e = idm_equilibrium_gap(v, replace(idm, v0=2.0 * v))
        assert np.all(gaps >= s_e - 1e-9) and np.all(gaps <= max(s_e, 6.2) + 1e-9)
        for i, g in enumerate(gaps):
            own = replace(idm, v0=float(world._desired_speeds[i]))
            assert idm_equilibrium_gap(v, own) == pytest.approx(g, rel=1e-9)
        x = np.sort(obs.vehicle_states[:, 0])
        behind = x[x < 0.0].max()
        ahead = x[x > 0.0].min()
        offset = 0.5 * (behind + ahead)
        assert abs(offset) <= world.config.randomization.position_jitter + 1e-9
        spreads.append(gaps.max() - gaps.min())
    assert max(spreads) > 1.0


def test_gap_draw_ceiling_must_stay_below_the_fitting_gap() -> None:
    from sim_node.config import sim_node_config

    with pytest.raises(ConfigError) as err:
        sim_node_config({"scenario": {"behaviors": {"uncooperative": {"gap_draw_max": 6.5}}}})
    assert err.value.key == "scenario.behaviors.uncooperative.gap_draw_max"
    assert "6.50 m" in str(err.value)
    sim_node_config({"scenario": {"behaviors": {"uncooperative": {"gap_draw_max": 6.4}}}})


def test_initial_scene_is_the_idm_steady_state() -> None:
    world = TrafficWorld()
    for seed in range(20):
        obs = world.reset(seed, "probabilistic")
        speeds = obs.vehicle_states[:, 3]
        assert np.all(speeds == speeds[0])  # one platoon speed
        v_p = float(speeds[0])
        idm = world.config.behaviors.probabilistic.driver.idm_params(2.0 * v_p)
        # The IDM law gives a = 0 for every follower at the equilibrium gap.
        gaps = bumper_gaps(obs)
        np.testing.assert_allclose(idm_acceleration(speeds[:-1], gaps, speeds[1:], idm), 0.0,
                                   atol=1e-12)
        np.testing.assert_allclose(gaps, idm_equilibrium_gap(v_p, idm))
        xs = obs.vehicle_states[:, 0]
        assert (xs < obs.ego_state[0]).sum() == 12 and (xs > obs.ego_state[0]).sum() == 12
        assert abs(v_p - obs.reference_speed) <= 1.0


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
        assert np.all(np.abs(speeds - v_ref) <= 1.0) and np.all(speeds > 0)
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
    # A hang guard, not a speed target (that is `iann-mppi bench`'s job): about 0.3 s quiet,
    # 1.6 s seen on the loaded 2-core machine.
    assert elapsed < 10.0, f"60 s episode took {elapsed:.3f} s"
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
    assert obs.vehicle_history.shape == (24, 8, 4)
    assert obs.vehicle_ids.tolist() == list(range(1, 25))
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
    # The front vehicle follows the downstream pace: a virtual leader at the platoon speed,
    # one equilibrium spacing ahead, so three 0.1 s IDM substeps leave it at that speed.
    front = np.argmax(before[:, 0])
    v_p = before[front, 3]
    idm = world.config.behaviors.uncooperative.driver.idm_params(2.0 * v_p)
    x, v, pace_x = before[front, 0], before[front, 3], before[front, 0] + 4.5
    pace_x += idm_equilibrium_gap(v_p, idm)
    for _ in range(3):
        a = float(idm_acceleration(v, pace_x - x - 4.5, v_p, idm))
        x, v, pace_x = x + v * 0.1 + 0.5 * a * 0.01, v + a * 0.1, pace_x + v_p * 0.1
    assert after[front, 3] == pytest.approx(v, abs=1e-12) and v == pytest.approx(v_p)
    assert after[front, 0] == pytest.approx(x, abs=1e-12)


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


def test_drive_after_merge_goes_on_in_the_new_lane_with_the_same_merge() -> None:
    """``episode.drive_after_merge_s``: the same episode up to the merge, then that long on,
    merged (with the same merge time) at every step after it, and still ended by a
    collision."""
    def drive(world: TrafficWorld, controller) -> list:
        obs, statuses = world.reset(0, "cooperative"), []
        while not statuses or not statuses[-1].done:
            obs, status = world.step(controller(obs))
            statuses.append(status)
        return statuses

    ends = drive(TrafficWorld(), merging_controller)
    after = SimConfig(episode=EpisodeConfig(drive_after_merge_s=3.0))
    world = TrafficWorld(after)
    goes_on = drive(world, merging_controller)
    completed = len(ends)
    assert goes_on[:completed - 1] == ends[:-1]  # the same episode until the merge completes
    assert len(goes_on) == completed + 10  # 3 s = 10 steps more
    assert all(s.merged and s.merge_time == ends[-1].merge_time for s in goes_on[completed - 1:])
    assert [s.done for s in goes_on[completed - 1:]] == [False] * 10 + [True]
    assert goes_on[-1].termination_reason == "merged" and world.metrics().success
    assert abs(world.log.ego_array()[-1, 1] - 4.0) < 0.5  # still in the target lane
    # A collision after the merge (the ego speeding into its new leader) ends the episode as
    # a collision, not as a merge.
    merged_at = ends[-1].time
    crash = drive(TrafficWorld(SimConfig(episode=EpisodeConfig(drive_after_merge_s=20.0))),
                  lambda obs: merging_controller(obs) if obs.time < merged_at
                  else (-0.8 * obs.ego_state[2], 2.0))
    assert crash[-1].termination_reason == "collision", crash[-1]
    assert crash[-1].collided and not crash[-1].merged and math.isnan(crash[-1].merge_time)
    with pytest.raises(ConfigError, match="drive_after_merge_s"):
        EpisodeConfig(drive_after_merge_s=-1.0)


def test_lead_vehicle_option() -> None:
    config = SimConfig(traffic=TrafficConfig(lead_vehicle=True, lead_vehicle_distance=25.0))
    world = TrafficWorld(config)
    obs = world.reset(5, "probabilistic")
    assert obs.vehicle_states.shape == (25, 4)
    lead = obs.vehicle_states[-1]
    assert lead[1] == 0.0 and 24.0 <= lead[0] <= 26.0 and obs.vehicle_ids[-1] == 25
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
