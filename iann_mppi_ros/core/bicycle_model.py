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
from iann_mppi_ros.core.config import check

STATE_DIM = 4
CONTROL_DIM = 2
X, Y, PSI, V = 0, 1, 2, 3
STEER, ACCEL = 0, 1


@dataclass(frozen=True)
class BicycleParams:
    """Axle distances from the centre of mass [m]; ``min_speed`` stops the model reversing."""

    l_f: float = 1.4
    l_r: float = 1.4
    min_speed: float = 0.0

    def __post_init__(self) -> None:
        check(self.l_f > 0.0, "l_f", f"must be > 0, got {self.l_f}")
        check(self.l_r > 0.0, "l_r", f"must be > 0, got {self.l_r}")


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


def bicycle_rollout(state0: Any, controls: Any, dt: float, params: BicycleParams) -> Any:
    """Roll ``controls [..., H, 2]`` out from ``state0 [..., 4]``: states ``x_{t+1..t+H}``.

    Exactly the recursion of :func:`bicycle_step`, evaluated in closed form with prefix sums so
    all K samples and all H steps advance in a dozen tensor ops instead of a loop of H steps:
    the slip angle depends only on the controls; the speed floor is a Lindley recursion
    ``v_{k+1} = max(v_k + a_k dt, v_min)``, whose solution is the unclamped prefix sum minus its
    running minimum below the floor; heading and position are prefix sums of increments that
    use the state at the start of each step. (``test_bicycle_model`` checks it against the
    step-by-step recursion.)
    """
    xp = namespace(state0, controls)
    is_torch = xp is not np
    beta = slip_angle(controls[..., STEER], params)  # [..., H]
    accel_dt = controls[..., ACCEL] * dt

    def cumsum(a: Any) -> Any:
        return a.cumsum(-1) if is_torch else np.cumsum(a, -1)

    def running_min(a: Any) -> Any:
        return a.cummin(-1).values if is_torch else np.minimum.accumulate(a, -1)

    v0 = state0[..., V, None]
    excess = v0 - params.min_speed + cumsum(accel_dt)  # unclamped speed above the floor
    floor_hits = xp.minimum(running_min(excess), excess * 0.0)
    v_next = params.min_speed + excess - floor_hits  # v_{t+1..t+H}
    v_now = xp.concatenate([v0 + 0.0 * v_next[..., :1], v_next[..., :-1]], -1)  # v_{t..t+H-1}

    yaw_rate_dt = v_now / params.l_r * xp.sin(beta) * dt
    psi_next = state0[..., PSI, None] + cumsum(yaw_rate_dt)
    psi_now = psi_next - yaw_rate_dt
    heading = psi_now + beta
    x_next = state0[..., X, None] + cumsum(v_now * xp.cos(heading) * dt)
    y_next = state0[..., Y, None] + cumsum(v_now * xp.sin(heading) * dt)
    return xp.stack([x_next, y_next, psi_next, v_next], -1)
