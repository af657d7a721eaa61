"""Three-circle footprint: geometry, touching vs overlapping vs separated, rotation, batching."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from iann_mppi_ros.core.footprint import circle_centres, circle_radius, three_circle_collision

L, W = 4.5, 2.0
SIZE = np.array([L, W])
R = math.sqrt((L / 6) ** 2 + (W / 2) ** 2)  # 1.25


def state(x: float, y: float, psi: float = 0.0) -> np.ndarray:
    return np.array([x, y, psi, 0.0])


def collide(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(three_circle_collision(a, SIZE, b, SIZE))


def test_radius_and_centres() -> None:
    assert float(circle_radius(L, W)) == pytest.approx(1.25)
    centres = circle_centres(state(10.0, 2.0, math.pi / 2), L, W)
    np.testing.assert_allclose(centres, [[10.0, 0.5], [10.0, 2.0], [10.0, 3.5]], atol=1e-12)


def test_side_by_side_touching_overlapping_separated() -> None:
    a = state(0.0, 0.0)
    assert collide(a, state(0.0, 2 * R - 1e-6))
    assert not collide(a, state(0.0, 2 * R + 1e-6))
    assert not collide(a, state(0.0, 4.0))  # neighbouring lane centres never collide


def test_nose_to_tail() -> None:
    # Front circle of a at +L/3, rear circle of b at -L/3: contact at 2L/3 + 2R.
    contact = 2 * L / 3 + 2 * R
    a = state(0.0, 0.0)
    assert collide(a, state(contact - 1e-6, 0.0))
    assert not collide(a, state(contact + 1e-6, 0.0))


def test_rotated_pair() -> None:
    # b turned 90 deg, placed in front of a's nose: a's front circle (1.5, 0) vs b's circles
    # at (x_b, -1.5), (x_b, 0), (x_b, 1.5); nearest is the middle one.
    a = state(0.0, 0.0)
    contact = L / 3 + 2 * R
    assert collide(a, state(contact - 1e-6, 0.0, math.pi / 2))
    assert not collide(a, state(contact + 1e-6, 0.0, math.pi / 2))
    # A diagonal contact: b at 45 deg, offset only in y from a's front circle.
    b_psi = math.pi / 4
    b_rear = np.array([math.cos(b_psi), math.sin(b_psi)]) * (-L / 3)
    target = np.array([L / 3, 2 * R + 1e-3])  # b's rear circle just clear of a's front one
    b = state(*(target - b_rear), b_psi)
    assert not collide(a, b)
    b_close = state(*(target - b_rear - [0.0, 2e-3]), b_psi)
    assert collide(a, b_close)


def test_batched_broadcast_and_torch() -> None:
    a = np.stack([state(0.0, 0.0)] * 3)
    b = np.stack([state(0.0, 1.0), state(20.0, 0.0), state(0.0, 4.0)])
    expected = np.array([True, False, False])
    np.testing.assert_array_equal(three_circle_collision(a, SIZE, b, SIZE), expected)
    got = three_circle_collision(torch.tensor(a), SIZE, torch.tensor(b), SIZE)
    assert isinstance(got, torch.Tensor)
    np.testing.assert_array_equal(got.numpy(), expected)
    # All pairs of 4 vehicles at once: [4, 1] x [1, 4] -> [4, 4].
    cars = np.stack([state(0, 0), state(3, 0), state(30, 0), state(30, 4)])
    pairs = three_circle_collision(cars[:, None], SIZE, cars[None, :], SIZE)
    assert pairs.shape == (4, 4)
    assert pairs[0, 1] and pairs[1, 0] and not pairs[0, 2] and not pairs[2, 3]


def test_different_sizes() -> None:
    truck = np.array([12.0, 2.5])
    r_truck = math.sqrt((12.0 / 6) ** 2 + 1.25**2)
    gap = 12.0 / 3 + L / 3 + r_truck + R  # truck front circle vs car rear circle
    assert bool(three_circle_collision(state(0, 0), truck, state(gap - 1e-6, 0), SIZE))
    assert not bool(three_circle_collision(state(0, 0), truck, state(gap + 1e-6, 0), SIZE))
