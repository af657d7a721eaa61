"""Intelligent Driver Model (Treiber et al. 2000), batched over any leading dims.

One law for the simulator's surrounding drivers (numpy, a handful of vehicles) and the IDM
predictor (torch, K x N vehicles at once), so the predictor's model of the traffic is exactly
the traffic's own model. Pure functions only: no state, no RNG.

    a = a_max * (1 - (v / v0)^delta - (s* / s)^2)
    s* = s0 + max(0, v T + v (v - v_lead) / (2 sqrt(a_max b_comfort)))

then clamped to ``[-b_max, a_max]`` (the plain law can demand unbounded braking when the gap
collapses). A missing leader is ``gap = +inf`` (free-road term only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from iann_mppi_ros.core.array_namespace import namespace
from iann_mppi_ros.core.config import bounded, check, check_fields

# Gaps at or below this are treated as this (the interaction term is then huge and the
# clamp yields -b_max), so overlapping vehicles brake as hard as allowed instead of dividing by 0.
_MIN_GAP = 1e-6


@dataclass(frozen=True)
class IdmParams:
    """IDM parameters. ``v0`` desired speed [m/s], ``time_headway`` T [s], ``s0`` jam gap [m],
    ``a_max`` max acceleration, ``b_comfort`` comfortable deceleration, ``b_max`` hard braking
    clamp [m/s^2], ``delta`` free-road exponent [-]."""

    v0: float = bounded(2.5, 0, low_open=True)
    time_headway: float = bounded(1.0, 0)
    s0: float = bounded(2.0, 0)
    a_max: float = bounded(1.0, 0, low_open=True)
    b_comfort: float = bounded(1.5, 0, low_open=True)
    delta: float = bounded(4.0, 0, low_open=True)
    b_max: float = bounded(4.0, 0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


def _clip(xp: Any, x: Any, low: float | None, high: float | None) -> Any:
    if xp.__name__ == "torch":
        return xp.clamp(x, min=low, max=high)
    return xp.clip(x, low, high)


def _as_arrays(xp: Any, *values: Any) -> list[Any]:
    """Arrays of one kind (torch: on the first tensor's dtype and device) for ``where``."""
    if xp.__name__ != "torch":
        return [xp.asarray(v, dtype=float) for v in values]
    like = next(v for v in values if isinstance(v, xp.Tensor))
    return [xp.as_tensor(v, dtype=like.dtype, device=like.device) for v in values]


def idm_desired_gap(speed: Any, approach_rate: Any, params: IdmParams) -> Any:
    """s*(v, dv) with ``approach_rate = v - v_lead`` (> 0 when closing in) [m]."""
    xp = namespace(speed, approach_rate)
    dynamic = speed * params.time_headway + speed * approach_rate / (
        2.0 * math.sqrt(params.a_max * params.b_comfort)
    )
    return params.s0 + _clip(xp, dynamic, 0.0, None)


def idm_equilibrium_gap(speed: float, params: IdmParams) -> float:
    """Steady-state bumper gap behind a leader at the same speed ``v < v0`` [m]: where
    ``a = 0``, ``s_e = s*(v, 0) / sqrt(1 - (v / v0)^delta)``. A platoon spaced this way keeps
    its gaps; any other spacing relaxes toward it (and the old scenario's platoon, spaced at
    ``s*`` with ``v = v0``, braked at ``-a_max`` at once)."""
    check(0.0 <= speed < params.v0, "speed", f"must be in [0, v0 = {params.v0}), got {speed}")
    return float(idm_desired_gap(speed, 0.0, params)) / math.sqrt(
        1.0 - (speed / params.v0) ** params.delta)


def yield_braking_floor(forced: Any, ego_gap: Any, params: IdmParams,
                        courtesy_limit: float | None) -> Any:
    """The hardest a driver yielding to the ego may brake [m/s^2, negative], ``[...]``.

    A yield is a courtesy, capped at ``courtesy_limit`` (e.g. the comfortable deceleration),
    except in an emergency: the ego is in the driver's lane (``forced``) less than the jam gap
    ``s0`` ahead of its bumper (``ego_gap``), where it brakes up to ``b_max``. ``None``: no cap
    (always ``b_max``). One rule for the simulator's drivers and the IDM predictor.
    """
    xp = namespace(ego_gap)
    hard = -params.b_max + 0.0 * ego_gap
    if courtesy_limit is None:
        return hard
    emergency = forced & (ego_gap < params.s0)
    return xp.where(emergency, hard, -min(courtesy_limit, params.b_max) + 0.0 * ego_gap)


def idm_acceleration(
    speed: Any,
    gap: Any,
    leader_speed: Any,
    params: IdmParams,
    desired_speed: Any = None,
) -> Any:
    """IDM acceleration [m/s^2], clamped to ``[-b_max, a_max]``; broadcasts over all inputs.

    ``gap`` is bumper to bumper [m] (``inf`` = no leader; then ``leader_speed`` is ignored and
    may be anything, even inf/nan). ``desired_speed`` overrides ``params.v0`` per element
    (the simulator draws v0 per episode; the predictor may batch several). Speeds are >= 0.
    """
    xp = namespace(speed, gap, leader_speed, desired_speed)
    if desired_speed is None:
        speed, gap, leader_speed = _as_arrays(xp, speed, gap, leader_speed)
        v0: Any = params.v0
    else:
        speed, gap, leader_speed, v0 = _as_arrays(xp, speed, gap, leader_speed, desired_speed)
    has_leader = gap != math.inf  # nan gaps stay "with leader" so they propagate, not hide
    # Substitute harmless values where there is no leader so inf/nan cannot leak through.
    safe_leader_speed = xp.where(has_leader, leader_speed, speed)
    safe_gap = _clip(xp, xp.where(has_leader, gap, 1.0), _MIN_GAP, None)
    desired_gap = idm_desired_gap(speed, speed - safe_leader_speed, params)
    interaction = xp.where(has_leader, (desired_gap / safe_gap) ** 2, 0.0 * safe_gap)
    free_road = (speed / v0) ** params.delta
    accel = params.a_max * (1.0 - free_road - interaction)
    return _clip(xp, accel, -params.b_max, params.a_max)
