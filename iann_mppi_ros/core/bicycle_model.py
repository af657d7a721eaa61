"""Kinematic bicycle model (paper, Problem Formulation), batched over any leading dims.

State ``[x, y, psi, v]`` (position [m], heading [rad], speed [m/s]); control
``[delta, a]`` (steering angle [rad], acceleration [m/s^2]). Works on numpy arrays (the
simulator) and torch tensors (the planner) alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from iann_mppi_ros.core.array_namespace import namespace
from iann_mppi_ros.core.config import bounded, check_fields

STATE_DIM = 4
CONTROL_DIM = 2
X, Y, PSI, V = 0, 1, 2, 3
STEER, ACCEL = 0, 1


@dataclass(frozen=True)
class BicycleParams:
    """Axle distances from the centre of mass [m]; ``min_speed`` stops the model reversing."""

    l_f: float = bounded(1.4, 0, low_open=True)
    l_r: float = bounded(1.4, 0, low_open=True)
    min_speed: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self)


def slip_angle(delta: Any, params: BicycleParams) -> Any:
    """beta = atan(l_r / (l_f + l_r) * tan(delta))."""
    xp = namespace(delta)
    return xp.arctan(params.l_r / (params.l_f + params.l_r) * xp.tan(delta))


def bicycle_step(state: Any, control: Any, dt: float, params: BicycleParams) -> Any:
    """One explicit-Euler step of the paper's discrete bicycle model: ``[..., 4] -> [..., 4]``.

    Speed is clamped at ``params.min_speed`` after the update (vehicles here never reverse).
    """
    xp = namespace(state, control)
    x, y, psi, v = state[..., X], state[..., Y], state[..., PSI], state[..., V]
    beta = slip_angle(control[..., STEER], params)
    heading = psi + beta
    x_next = x + v * xp.cos(heading) * dt
    y_next = y + v * xp.sin(heading) * dt
    psi_next = psi + v / params.l_r * xp.sin(beta) * dt
    v_next = xp.maximum(v + control[..., ACCEL] * dt, v * 0.0 + params.min_speed)
    return xp.stack([x_next, y_next, psi_next, v_next], -1)


def bicycle_rollout(state0: Any, controls: Any, dt: float, params: BicycleParams,
                    host_check: bool = True) -> Any:
    """Roll ``controls [..., H, 2]`` out from ``state0 [..., 4]``: states ``x_{t+1..t+H}``.

    Exactly the recursion of :func:`bicycle_step`, evaluated in closed form with prefix sums so
    all K samples and all H steps advance in a couple of dozen array ops instead of a loop of H
    steps: the slip angle depends only on the controls; the speed floor is a Lindley recursion
    ``v_{k+1} = max(v_k + a_k dt, v_min)``, whose solution is the unclamped prefix sum minus its
    running minimum below the floor; heading and position are prefix sums of increments that
    use the state at the start of each step. (``test_bicycle_model`` checks it against the
    step-by-step recursion.)

    Internally time-major (``[H, ...]``): for the planner's controls, which live in ``[2, H, K]``
    memory, every op then sweeps the long contiguous sample axis, and the result is a
    ``[..., H, 4]`` view of ``[4, H, ...]`` memory, the layout the cost wants.

    ``host_check``: look on the host whether the speed floor binds anywhere and take the
    cheaper form when it does not (one device-to-host read); off, the general form always
    (the same recursion, equal up to float rounding), with no host round trip.
    """
    xp = namespace(state0, controls)
    u = xp.moveaxis(controls, (-1, -2), (0, 1))  # [2, H, ...]
    s0 = xp.moveaxis(state0, -1, 0)  # [4, ...]
    beta = slip_angle(u[STEER], params)  # [H, ...]
    accel_dt = u[ACCEL] * dt

    v0 = s0[V]
    excess = (v0 - params.min_speed) + _prefix_sum(accel_dt)  # unclamped speed above the floor
    # The floor never binds: v_k + a_k dt is the next speed.
    if host_check and float(excess.min()) >= 0.0:
        v_next = params.min_speed + excess
        v_now = v_next - accel_dt  # v_{t..t+H-1}
    else:
        floor_hits = xp.minimum(_running_min(excess), 0.0 * excess)
        v_next = params.min_speed + excess - floor_hits  # v_{t+1..t+H}
        v_now = xp.concatenate([v0 + 0.0 * v_next[:1], v_next[:-1]], 0)

    yaw_rate_dt = v_now * xp.sin(beta) * (dt / params.l_r)
    states = xp.empty((4, *v_next.shape), dtype=v_next.dtype) if xp is np else \
        v_next.new_empty((4, *v_next.shape))  # [4, H, ...], the result's memory
    xp.add(s0[PSI], _prefix_sum(yaw_rate_dt), out=states[PSI])
    heading = states[PSI] - yaw_rate_dt + beta  # psi_k + beta_k
    travel = v_now * dt
    # The x and y increments side by side [H, 2, ...]: one prefix sum for both.
    moves = xp.stack([travel * xp.cos(heading), travel * xp.sin(heading)], 1)
    path = _prefix_sum(moves)
    xp.add(s0[X], path[:, 0], out=states[X])
    xp.add(s0[Y], path[:, 1], out=states[Y])
    states[V] = v_next
    return xp.moveaxis(states, (0, 1), (-1, -2))


_LOWER_TRIANGLES: dict[tuple, Any] = {}


def _prefix_sum(a: Any) -> Any:
    """Cumulative sum over the leading (time) axis. For tensors as one small matmul with a
    lower-triangular ones matrix: torch's cumsum over a non-innermost axis is several times
    slower than that on a CPU."""
    if isinstance(a, np.ndarray):
        return np.cumsum(a, 0)
    horizon = a.shape[0]
    key = (horizon, a.dtype, a.device)
    lower = _LOWER_TRIANGLES.get(key)
    if lower is None:
        import torch

        lower = torch.tril(torch.ones(horizon, horizon, dtype=a.dtype, device=a.device))
        _LOWER_TRIANGLES[key] = lower
    return (lower @ a.reshape(horizon, -1)).reshape(a.shape)


def _running_min(a: Any) -> Any:
    if isinstance(a, np.ndarray):
        return np.minimum.accumulate(a, 0)
    return a.cummin(0).values
