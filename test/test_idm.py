"""IDM law: free road, stopping behind a stopped leader, clamps, numpy/torch agreement."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from iann_mppi_ros.core.config import ConfigError
from iann_mppi_ros.core.idm import IdmParams, idm_acceleration, idm_desired_gap

PARAMS = IdmParams(v0=3.0)


def test_defaults_match_documentation() -> None:
    p = IdmParams()
    assert (p.time_headway, p.s0, p.a_max, p.b_comfort, p.delta, p.b_max) == (
        1.0,
        2.0,
        1.0,
        1.5,
        4.0,
        4.0,
    )


def test_free_road_acceleration_is_the_closed_form() -> None:
    accel = idm_acceleration(1.5, math.inf, math.nan, PARAMS)
    assert float(accel) == pytest.approx(1.0 * (1.0 - (1.5 / 3.0) ** 4))


def test_free_road_drives_speed_to_v0() -> None:
    speed, dt = 0.0, 0.1
    for _ in range(600):
        speed += float(idm_acceleration(speed, math.inf, 0.0, PARAMS)) * dt
    assert speed == pytest.approx(PARAMS.v0, abs=1e-3)
    # Above v0 it brakes back down.
    assert float(idm_acceleration(4.0, math.inf, 0.0, PARAMS)) < 0.0


def test_stopped_leader_stops_the_follower_without_collision() -> None:
    length, dt = 4.5, 0.05
    x_leader = 60.0
    x, v = 0.0, 3.0
    min_gap = math.inf
    for _ in range(4000):
        gap = x_leader - x - length
        a = float(idm_acceleration(v, gap, 0.0, PARAMS))
        v_next = max(v + a * dt, 0.0)
        x += 0.5 * (v + v_next) * dt
        v = v_next
        min_gap = min(min_gap, x_leader - x - length)
    assert v == pytest.approx(0.0, abs=1e-3)
    assert 0.0 < min_gap <= PARAMS.s0 + 0.05  # stops about s0 behind, never touches
    assert min_gap > 0.9 * PARAMS.s0


def test_collapsed_gap_gives_hard_braking_clamp() -> None:
    for gap in (0.0, -3.0, 1e-9):
        assert float(idm_acceleration(2.0, gap, 2.0, PARAMS)) == -PARAMS.b_max


def test_desired_gap_and_equilibrium() -> None:
    assert float(idm_desired_gap(2.0, 0.0, PARAMS)) == pytest.approx(2.0 + 2.0 * 1.0)
    # Closing in raises s*; a leader pulling away lowers it, but never below s0.
    assert float(idm_desired_gap(2.0, 1.0, PARAMS)) > 4.0
    assert float(idm_desired_gap(0.5, -10.0, PARAMS)) == pytest.approx(PARAMS.s0)


def test_numpy_and_torch_agree_batched() -> None:
    rng = np.random.default_rng(0)
    speed = rng.uniform(0, 4, (5, 7))
    gap = rng.uniform(-1, 30, (5, 7))
    gap[0, :3] = np.inf
    lead = rng.uniform(0, 4, (5, 7))
    v0 = rng.uniform(1.5, 3.5, (5, 1))
    expected = idm_acceleration(speed, gap, lead, PARAMS, desired_speed=v0)
    got = idm_acceleration(
        torch.tensor(speed), torch.tensor(gap), torch.tensor(lead), PARAMS, torch.tensor(v0)
    )
    assert isinstance(got, torch.Tensor) and got.shape == (5, 7)
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12)
    assert np.all(np.isfinite(expected))
    assert np.all((expected >= -PARAMS.b_max) & (expected <= PARAMS.a_max))


def test_torch_float32_with_scalar_gap() -> None:
    speed = torch.full((3,), 2.0, dtype=torch.float32)
    accel = idm_acceleration(speed, math.inf, 0.0, PARAMS)
    assert accel.dtype == torch.float32
    assert torch.allclose(accel, torch.tensor(1.0 - (2.0 / 3.0) ** 4))


@pytest.mark.parametrize("key", ["v0", "a_max", "b_comfort", "b_max", "delta"])
def test_invalid_params_name_the_key(key: str) -> None:
    with pytest.raises(ConfigError) as err:
        IdmParams(**{key: 0.0})
    assert err.value.key == key
