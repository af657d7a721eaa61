"""The reference line and its Frenet frame (core/reference_line.py): round trips, a circle of
known radius, a straight line, numpy and torch alike, and the curvature feedforward."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from iann_mppi_ros.core.bicycle_model import BicycleParams, bicycle_step
from iann_mppi_ros.core.reference_line import (
    ReferenceLine,
    ReferenceLineError,
    check_road_fits,
    curvature_steering,
)


def circle_points(radius: float, angle: float, count: int = 400) -> np.ndarray:
    """Counter-clockwise (turning left) from (0, -R) around the origin."""
    phi = np.linspace(-0.5 * math.pi, -0.5 * math.pi + angle, count)
    return np.stack([radius * np.cos(phi), radius * np.sin(phi)], 1)


def wavy_points() -> np.ndarray:
    x = np.linspace(0.0, 300.0, 61)
    return np.stack([x, 8.0 * np.sin(x / 60.0)], 1)


def test_circle_has_curvature_one_over_radius_and_exact_offsets():
    radius = 80.0
    # 400 points 0.3 m apart: the polyline's corners bend the curvature between the knots by
    # about 8 sag / spacing^2, which 5 m knots keep below 0.5 %.
    line = ReferenceLine(circle_points(radius, 1.5), knot_spacing=5.0)
    assert line.length == pytest.approx(1.5 * radius, rel=1e-4)
    s = np.linspace(15.0, line.length - 15.0, 50)  # away from the natural spline's free ends
    assert np.allclose(line.curvature(s), 1.0 / radius, rtol=5e-3)
    # The heading of the tangent turns by s / R.
    assert np.allclose(line.heading(s), s / radius, atol=1e-4)
    # A point at distance R - d from the centre has offset d (left = +d: toward the centre).
    phi = -0.5 * math.pi + s / radius
    for d in (-3.0, 0.0, 2.5):
        q = np.stack([(radius - d) * np.cos(phi), (radius - d) * np.sin(phi)], 1)
        foot = line.project(q)
        # The input polyline's chords sag 1.4e-4 m below the circle between its points.
        assert np.allclose(foot.d, d, atol=3e-4)
        assert np.allclose(foot.s, s, atol=1e-3)
        assert np.allclose(foot.kappa, 1.0 / radius, rtol=5e-3)


def test_straight_line_is_identity_up_to_the_offset():
    start = np.array([5.0, -2.0])
    line = ReferenceLine(np.stack([start + [x, 0.0] for x in np.linspace(0, 200, 7)]), 2.0)
    states = np.array([[5.0, -2.0, 0.0, 1.0], [60.0, 1.5, 0.2, 3.0], [150.0, -5.0, -0.3, 0.0],
                       [-20.0, 0.0, 0.1, 2.0], [230.0, 3.0, 0.0, 2.0]])  # the last two beyond
    frenet = line.to_frenet(states)
    expected = states - np.array([5.0, -2.0, 0.0, 0.0])
    assert np.allclose(frenet, expected, atol=1e-9)
    assert np.allclose(line.curvature(frenet[:, 0]), 0.0, atol=1e-12)
    assert np.allclose(line.to_map(frenet), states, atol=1e-9)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_round_trips_map_frenet_map_and_back(backend):
    line = ReferenceLine(wavy_points(), knot_spacing=3.0)
    rng = np.random.default_rng(0)
    frenet = np.stack([rng.uniform(-20, line.length + 20, (5, 40)),  # beyond the ends too
                       rng.uniform(-6, 6, (5, 40)), rng.uniform(-1, 1, (5, 40)),
                       rng.uniform(0, 5, (5, 40))], -1)
    data = torch.as_tensor(frenet) if backend == "torch" else frenet
    states = line.to_map(data)
    back = line.to_frenet(states)
    assert type(back) is type(data) and tuple(back.shape) == (5, 40, 4)
    assert np.allclose(np.asarray(back), frenet, atol=1e-6)
    again = line.to_map(back)
    assert np.allclose(np.asarray(again), np.asarray(states), atol=1e-6)


def test_torch_and_numpy_agree():
    line = ReferenceLine(wavy_points(), knot_spacing=3.0)
    xy = np.random.default_rng(1).uniform([0, -10], [300, 10], (30, 2))
    states = np.concatenate([xy, np.zeros((30, 1)), np.ones((30, 1))], 1)
    a = line.to_frenet(states)
    b = line.to_frenet(torch.as_tensor(states, dtype=torch.float64)).numpy()
    assert np.allclose(a, b, atol=1e-9)


def test_polyline_corners_are_smoothed_to_bounded_curvature():
    # A 30 degree corner of two straight segments: the spline turns it into a bend.
    corner = np.array([[0.0, 0.0], [100.0, 0.0], [100 + 100 * math.cos(0.52),
                                                   100 * math.sin(0.52)]])
    line = ReferenceLine(corner, knot_spacing=5.0)
    assert 0.0 < line.max_abs_curvature() < 2 * 0.52 / 5.0  # twice the turn per knot
    # It still passes near the corner and follows both legs.
    assert np.min(np.hypot(*(line.fine_xy - [100.0, 0.0]).T)) < 1.0


@pytest.mark.parametrize(("points", "match"), [
    (np.zeros((1, 2)), "less than one knot"),
    (np.array([[0.0, 0.0], [0.5, 0.0]]), "less than one knot"),
    (np.array([[0.0, np.nan], [10.0, 0.0]]), "NaN"),
    (np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 0.1]]), "turn back"),
    (np.zeros((3, 3)), r"\[P, 2\]"),
])
def test_bad_points_are_refused(points, match):
    with pytest.raises(ReferenceLineError, match=match):
        ReferenceLine(points, knot_spacing=2.0)


def test_road_must_stay_inside_the_centre_of_curvature():
    line = ReferenceLine(circle_points(20.0, 1.0), knot_spacing=1.0)
    check_road_fits(line, -5.0, 5.0)
    with pytest.raises(ReferenceLineError, match="bends with radius"):
        check_road_fits(line, -2.0, 12.0)


def test_curvature_steering_is_the_identity_on_a_straight_road():
    params = BicycleParams()
    steering = np.array([-0.1, 0.0, 0.05])
    state = np.array([[0.0, 1.0, 0.1, 2.0]] * 3)
    assert np.allclose(curvature_steering(steering, state, np.zeros(3), params), steering,
                       atol=1e-12)


def test_curvature_steering_holds_the_lane_centre_on_a_circle():
    """The feedforward alone (no planned steering) keeps a car on the line's centre: driven
    by the true bicycle model in the map, its offset stays near 0 along a quarter circle,
    while without it the car leaves the bend tangentially. It starts with the steady-state
    side slip of a centre-of-mass bicycle on a circle (velocity along the tangent, the body
    turned in by beta = asin(l_r kappa)), which a straight-road plan reaches by feedback."""
    params = BicycleParams()
    radius = 60.0
    line = ReferenceLine(circle_points(radius, 2.0), knot_spacing=2.0)
    kappa = 1.0 / radius
    ff = curvature_steering(0.0, np.array([0.0, 0.0, 0.0, 3.0]), kappa, params)
    assert ff == pytest.approx(math.atan((params.l_f + params.l_r) * kappa), rel=0.01)
    for steer, limit in ((None, 0.05), (0.0, None)):
        slip = math.asin(params.l_r * kappa)
        state = line.to_map(np.array([5.0, 0.0, -slip, 3.0]))
        worst = 0.0
        # A quarter circle in 0.02 s Euler steps (0.1 s steps drift outward 0.2 m on their own).
        for _ in range(int(0.25 * math.pi * radius / (3.0 * 0.02))):
            frenet = line.to_frenet(state)
            command = (curvature_steering(0.0, frenet, line.curvature(frenet[0]), params)
                       if steer is None else steer)
            state = bicycle_step(state, np.array([command, 0.0]), 0.02, params)
            worst = max(worst, abs(float(line.to_frenet(state)[1])))
        if limit is not None:
            assert worst < limit
        else:
            assert worst > 5.0
