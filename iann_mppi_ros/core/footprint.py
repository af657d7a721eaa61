"""Three-circle vehicle footprint and collision check (Ziegler & Stiller 2010).

A ``length x width`` box is covered by three equal circles on its long axis, centred at
``-L/3, 0, +L/3`` from the reference point along the heading, each of radius
``sqrt((L/6)^2 + (W/2)^2)`` (the circle through the corners of its third of the box). The
cover is conservative: boxes that do not touch can still "collide" near their corners, which
is the intended safety margin of the metric. Batched over leading dims, numpy or torch.
"""

from __future__ import annotations

from typing import Any

from iann_mppi_ros.core.array_namespace import namespace

CIRCLES = 3


def _as_array(xp: Any, value: Any, like: Any) -> Any:
    if xp.__name__ == "torch":
        return xp.as_tensor(value, dtype=like.dtype, device=like.device)
    return xp.asarray(value, dtype=float)


def circle_radius(length: Any, width: Any) -> Any:
    """Radius of each of the three circles [m]."""
    return ((length / 6.0) ** 2 + (width / 2.0) ** 2) ** 0.5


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
