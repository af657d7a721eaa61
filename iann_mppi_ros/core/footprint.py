"""Three-circle vehicle footprint and collision check (Ziegler & Stiller 2010).

A ``length x width`` box is covered by three equal circles on its long axis, centred at
``-L/3, 0, +L/3`` from the reference point along the heading, each of radius
``sqrt((L/6)^2 + (W/2)^2)`` (the circle through the corners of its third of the box). The
cover is conservative: boxes that do not touch can still "collide" near their corners, which
is the intended safety margin of the metric. Batched over leading dims, numpy or torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from iann_mppi_ros.core.array_namespace import multiply_add, namespace

CIRCLES = 3


def _as_array(xp: Any, value: Any, like: Any) -> Any:
    if xp.__name__ == "torch":
        return xp.as_tensor(value, dtype=like.dtype, device=like.device)
    return xp.asarray(value, dtype=float)


def circle_radius(length: Any, width: Any) -> Any:
    """Radius of each of the three circles [m]."""
    return ((length / 6.0) ** 2 + (width / 2.0) ** 2) ** 0.5


def fitting_gap(ego_size: tuple[float, float], vehicle_size: tuple[float, float]) -> float:
    """Shortest bumper-to-bumper gap between two in-lane vehicles of ``vehicle_size`` that an
    ego of ``ego_size`` fits into, centred, aligned and on the lane centre, without a
    three-circle overlap [m].

    The nearest circles are the ego's end circle and the neighbour's facing one: their centres
    are ``g + (L_ego + L_i) / 6`` apart for a bumper gap ``g``, which must reach ``r_ego + r_i``.
    So ``G = L_ego + 2 max(0, r_ego + r_i - (L_ego + L_i) / 6)`` (6.5 m for 4.5 x 2 m cars).
    """
    (length_e, width_e), (length_i, width_i) = ego_size, vehicle_size
    clearance = circle_radius(length_e, width_e) + circle_radius(length_i, width_i)
    return float(length_e + 2.0 * max(0.0, clearance - (length_e + length_i) / 6.0))


def circle_centres(states: Any, length: Any, width: Any) -> Any:
    """Circle centres ``[..., 3, 2]`` (rear, middle, front) of ``states [..., 4]``.

    ``length`` broadcasts against ``states[..., 0]``; ``width`` is accepted for symmetry with
    :func:`circle_radius` (the centres do not depend on it).
    """
    del width
    xp = namespace(states, length)
    length = _as_array(xp, length, states)
    x, y, psi = states[..., 0], states[..., 1], states[..., 2]
    offsets = xp.stack([-length / 3.0, 0.0 * length, length / 3.0], -1)  # [..., 3]
    cx = x[..., None] + offsets * xp.cos(psi)[..., None]
    cy = y[..., None] + offsets * xp.sin(psi)[..., None]
    return xp.stack([cx, cy], -1)


def three_circle_collision(state_a: Any, size_a: Any, state_b: Any, size_b: Any) -> Any:
    """True where any of the 3 x 3 circle pairs of vehicles a and b overlap; shape ``[...]``.

    ``state_* [..., 4]`` and ``size_* [..., 2]`` (length, width) broadcast against each other.
    Touching circles (distance exactly the sum of radii) do not count as a collision.
    """
    xp = namespace(state_a, size_a, state_b, size_b)
    like = state_a if xp.__name__ != "torch" or xp.is_tensor(state_a) else state_b
    state_a, state_b = _as_array(xp, state_a, like), _as_array(xp, state_b, like)
    size_a, size_b = _as_array(xp, size_a, like), _as_array(xp, size_b, like)
    centres_a = circle_centres(state_a, size_a[..., 0], size_a[..., 1])
    centres_b = circle_centres(state_b, size_b[..., 0], size_b[..., 1])
    offset = centres_a[..., :, None, :] - centres_b[..., None, :, :]  # [..., 3, 3, 2]
    distance_sq = (offset**2).sum(-1)
    reach = circle_radius(size_a[..., 0], size_a[..., 1]) + circle_radius(
        size_b[..., 0], size_b[..., 1]
    )
    overlap = distance_sq < (reach**2)[..., None, None]
    return overlap.reshape((*overlap.shape[:-2], CIRCLES * CIRCLES)).any(-1)


@dataclass(frozen=True)
class CircleAxis:
    """A vehicle's circle spacing vector ``o (cos psi, sin psi)`` with ``o = L / 3``, ``o^2``
    and the circle radius: all the pairwise clearance needs from one side."""

    ux: Any
    uy: Any
    spacing_sq: Any
    radius: Any


def circle_axis(psi: Any, length: Any, width: Any) -> CircleAxis:
    """The :class:`CircleAxis` of vehicles heading ``psi`` (broadcast with the sizes)."""
    xp = namespace(psi, length, width)
    spacing = length / 3.0
    return CircleAxis(ux=spacing * xp.cos(psi), uy=spacing * xp.sin(psi),
                      spacing_sq=spacing * spacing, radius=circle_radius(length, width))


def pair_clearance(dx: Any, dy: Any, ego: CircleAxis, other: CircleAxis) -> Any:
    """Smallest gap [m] between two vehicles' three circles (negative when they overlap), for
    centre offsets ``(dx, dy) = p_ego - p_other``, elementwise.

    The 9 circle-pair distances are not materialized. Pair ``(m, n)`` (m, n in -1, 0, 1) is at
    squared distance ``|d|^2 + E m^2 + F n^2 + 2 a m - 2 b n - 2 c m n`` with ``u_e``, ``u_i``
    the spacing vectors, ``a = d.u_e``, ``b = d.u_i``, ``c = u_e.u_i``, ``E = |u_e|^2``,
    ``F = |u_i|^2``; its minimum over the nine pairs is ``|d|^2 + 2 min(0, E/2 - |a|,
    F/2 - |b|, (E+F)/2 - c - |a - b|, (E+F)/2 + c - |a + b|)``.
    """
    xp = namespace(dx, dy)
    a = multiply_add(dx * ego.ux, dy, ego.uy)
    b = multiply_add(dx * other.ux, dy, other.uy)
    c = multiply_add(ego.ux * other.ux, ego.uy, other.uy)
    half_e, half_f = 0.5 * ego.spacing_sq, 0.5 * other.spacing_sq
    half_sum = half_e + half_f
    best = xp.minimum(half_e - xp.abs(a), half_f - xp.abs(b))
    best = xp.minimum(best, (half_sum - c) - xp.abs(a - b))
    best = xp.minimum(best, (half_sum + c) - xp.abs(a + b))
    distance_sq = multiply_add(dx * dx, dy, dy) + 2.0 * best.clip(max=0.0)
    return xp.sqrt(distance_sq.clip(min=0.0)) - (ego.radius + other.radius)


def three_circle_clearance(
    ego: Any, ego_size: tuple[float, float],
    others: Any, other_length: Any, other_width: Any,
) -> Any:
    """Smallest gap [m] between the ego's and other vehicles' three circles (negative when
    they overlap), broadcast over leading dims: :func:`three_circle_collision` made graded."""
    return pair_clearance(ego[..., 0] - others[..., 0], ego[..., 1] - others[..., 1],
                          circle_axis(ego[..., 2], ego_size[0], ego_size[1]),
                          circle_axis(others[..., 2], other_length, other_width))
