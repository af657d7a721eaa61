import math

import numpy as np
import pytest
import torch

from iann_mppi_ros.core.bicycle_model import BicycleParams, bicycle_rollout, bicycle_step


def test_step_matches_hand_computation():
    params = BicycleParams(l_f=1.0, l_r=1.5)
    state = np.array([1.0, 2.0, 0.2, 3.0])
    delta, a, dt = 0.05, 0.4, 0.3
    beta = math.atan(1.5 / 2.5 * math.tan(delta))
    expected = [
        1.0 + 3.0 * math.cos(0.2 + beta) * dt,
        2.0 + 3.0 * math.sin(0.2 + beta) * dt,
        0.2 + 3.0 / 1.5 * math.sin(beta) * dt,
        3.0 + a * dt,
    ]
    got = bicycle_step(state, np.array([delta, a]), dt, params)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_straight_line_and_speed_floor():
    params = BicycleParams()
    state = np.array([0.0, 0.0, 0.0, 0.1])
    got = bicycle_step(state, np.array([0.0, -1.0]), 0.3, params)
    np.testing.assert_allclose(got, [0.03, 0.0, 0.0, 0.0], atol=1e-12)  # never reverses


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_rollout_equals_step_recursion(backend):
    params = BicycleParams(l_f=1.2, l_r=1.6)
    rng = np.random.default_rng(3)
    controls = np.stack([rng.normal(0, 0.1, (64, 17)), rng.normal(0, 2.0, (64, 17))], -1)
    state0 = np.column_stack([rng.normal(0, 5, 64), rng.normal(0, 2, 64),
                              rng.normal(0, 0.2, 64), rng.uniform(0, 2, 64)])
    if backend == "torch":
        controls, state0 = torch.from_numpy(controls), torch.from_numpy(state0)
    rolled = bicycle_rollout(state0, controls, 0.3, params)
    state, stepped = state0, []
    for k in range(17):
        state = bicycle_step(state, controls[..., k, :], 0.3, params)
        stepped.append(state)
    expected = np.stack([np.asarray(s) for s in stepped], -2)
    np.testing.assert_allclose(np.asarray(rolled), expected, atol=1e-10)
    # The speed floor was actually exercised by this data.
    assert (expected[..., 3] == 0.0).any()


def test_params_validation_names_key():
    with pytest.raises(ValueError, match="l_r"):
        BicycleParams(l_r=0.0)


def test_rollout_of_sample_major_memory_without_the_speed_floor():
    # The planner's controls are [K, H, 2] views of [2, H, K] memory, and at cruise speed the
    # floor never binds (the fast branch): still exactly the step recursion.
    params = BicycleParams()
    rng = np.random.default_rng(5)
    memory = np.stack([rng.uniform(-0.1, 0.1, (17, 32)), rng.uniform(-0.5, 0.5, (17, 32))])
    controls = torch.from_numpy(memory).permute(2, 1, 0)
    state0 = torch.tensor([1.0, 2.0, 0.1, 8.0], dtype=torch.float64)
    rolled = bicycle_rollout(state0, controls, 0.3, params)
    assert rolled.shape == (32, 17, 4)
    state = state0.expand(32, 4)
    for k in range(17):
        state = bicycle_step(state, controls[:, k], 0.3, params)
        torch.testing.assert_close(rolled[:, k], state, atol=1e-10, rtol=0)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_rollout_broadcasts_a_batch_of_start_states_over_one_control_sequence(backend):
    params = BicycleParams()
    rng = np.random.default_rng(6)
    controls = np.stack([rng.uniform(-0.1, 0.1, 17), rng.uniform(-0.5, 0.5, 17)], -1)  # [H, 2]
    state0 = np.column_stack([rng.normal(0, 5, 3), rng.normal(0, 2, 3), rng.normal(0, 0.1, 3),
                              rng.uniform(5, 9, 3)])  # [3, 4]
    expected = np.stack([bicycle_rollout(s, controls, 0.3, params) for s in state0])
    if backend == "torch":
        controls, state0 = torch.from_numpy(controls), torch.from_numpy(state0)
    rolled = bicycle_rollout(state0, controls[None], 0.3, params)  # [3, H, 4]
    np.testing.assert_allclose(np.asarray(rolled), expected, atol=1e-10)
