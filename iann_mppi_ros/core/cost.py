"""The planning objective J (paper eq. objective), batched over K samples, with its breakdown.

Every term of the paper's objective is here with its own weight (``CostWeights``):

=================  =====================================================  ==================
term               per step                                               steps
=================  =====================================================  ==================
goal_x             lambda^goal 1(|x_k - x_goal|^2 >= eps_x)                k = t+1 .. t+H
goal_y             lambda^goal 1(|y_k - y_goal|^2 >= eps_y)                k = t+1 .. t+H
lane_centering     lambda^l |y^lane_k - y_k|^2                            k = t+1 .. t+H
velocity           lambda^v |v^ref - v_k|^2                               k = t+1 .. t+H
steering/accel     lambda^delta |delta_k|^2 + lambda^a |a_k|^2            k = t .. t+H-1
steering_rate      lambda^j |delta_k - delta_{k+1}|^2                     k = t .. t+H-2
jerk               lambda^s |a_k - a_{k+1}|^2                             k = t .. t+H-2
road_boundary      lambda^b log(1 + exp(-(y_k - y_b)^2)) for both edges   k = t+1 .. t+H
risk               lambda^rho sum_i rho(x^i_k, x^ego_k)                   k = t+1 .. t+H_pred
off_road           (project addition) squared overshoot of the ego's      k = t+1 .. t+H
                   side past an edge
collision          (project addition) lambda^c sum_i max(0, m - c_ik)/m   k = t+1 .. t+H_pred
                   with c_ik the three-circle clearance to vehicle i
=================  =====================================================  ==================

Why a collision term next to rho: the evaluation counts a collision when the three-circle
footprints overlap (2.5 m lateral reach for 4.5 x 2 m cars), while a Gaussian overlap with thin
tails cannot be made both small for a car in the next lane (4 m aside, always the case in a
dense merge) and large near contact. The ramp ``max(0, m - clearance) / m`` is zero beyond the
margin ``m`` (``collision_margin_m``), 1 at touching and grows with penetration; weight 0 gives
the paper's objective exactly.

Goal indicators: the paper writes ``1(|.|^2 < eps)``, which read literally charges for being
*near* the goal; we implement the intended "charge while not within epsilon". The local goal is
``x_goal = x_ego + v_ref H dt`` (from the state at planning time), ``y_goal = y_target_lane``.
``y^lane_k`` is the centre of the lane the ego occupies at step k (the nearest centreline), so
centering pulls towards the target lane once a sample has crossed into it.

"Planning cost" (results tables) is J without the safety terms (risk and collision).

Speed: a planning step on a CPU is bound by the number of tensor operations, not by
arithmetic (K x H is only 25,500 elements), so J is written as few, wide operations: the goal,
control and rate terms of x and y (or steering and acceleration) in one go, all terms stacked
into one ``[K, 12]`` matrix weighted by one multiply, and each side of the pairwise safety terms
(the ego per candidate and step, each vehicle per step) prepared before the ``K x N x H_pred``
part. The same code runs on numpy arrays, which is how the planner scores its single executed
plan on the host (a small array costs ~1 us per numpy op against ~4 us per torch op).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from iann_mppi_ros.core.array_namespace import namespace
from iann_mppi_ros.core.bicycle_model import ACCEL, PSI, STEER, V, X, Y
from iann_mppi_ros.core.footprint import circle_axis, pair_clearance
from iann_mppi_ros.core.gaussian_risk import covariance_terms, overlap_density
from iann_mppi_ros.core.planner_config import CostConfig

COST_TERMS = (
    "goal_x", "goal_y", "lane_centering", "velocity", "steering", "acceleration",
    "steering_rate", "jerk", "road_boundary", "risk", "off_road", "collision",
)
SAFETY_TERMS = ("risk", "collision")


@dataclass(frozen=True)
class CostContext:
    """What J needs besides the samples: goal, lanes, road edges, sizes.

    ``lane_centers_y`` and ``vehicle_size`` are arrays of the kind J is evaluated on (device
    tensors for the K samples, numpy for a host-side evaluation).
    """

    x_goal: float
    y_goal: float
    reference_speed: float
    lane_centers_y: Any  # [L]
    boundary_low_y: float
    boundary_high_y: float
    ego_size: tuple[float, float]
    vehicle_size: Any  # [N, 2]


def _constant(values: tuple[float, ...], like: Any) -> Any:
    """A small constant array of ``like``'s kind, dtype and device."""
    if isinstance(like, torch.Tensor):
        return torch.tensor(values, dtype=like.dtype, device=like.device)
    return np.asarray(values, dtype=like.dtype)


def _shared_over_candidates(futures: Any) -> bool:
    """A non-interactive prediction: one future broadcast to all K (stride 0 along K)."""
    if futures.shape[0] <= 1:
        return False
    stride = futures.stride(0) if isinstance(futures, torch.Tensor) else futures.strides[0]
    return stride == 0


def sample_major(states: Any) -> Any:
    """``[K, H, D]`` (or ``[K, N, H, D]``) -> ``[D, H, K]`` (``[D, N, H, K]``), contiguous: the
    layout in which J's ops sweep the long sample axis. No copy for the planner's own arrays,
    which are already views of this memory."""
    if isinstance(states, torch.Tensor):
        return states.permute(*range(states.dim() - 1, -1, -1)).contiguous()
    return np.ascontiguousarray(states.T)


class MergeObjective:
    """``J(ego_states [K,H,4], controls [K,H,2], vehicle_futures [K,N,H_pred,4])``."""

    def __init__(self, config: CostConfig) -> None:
        self.config = config
        self.weights = config.weights
        self._weight_vector = tuple(float(getattr(config.weights, n)) for n in COST_TERMS)

    def term_matrix(
        self, ego_states: Any, controls: Any, vehicle_futures: Any | None, ctx: CostContext,
    ) -> Any:
        """Weighted per-sample cost of every term: ``[K, len(COST_TERMS)]``, columns in
        ``COST_TERMS`` order."""
        xp = namespace(ego_states, controls)
        cfg = self.config
        states = sample_major(ego_states)  # [4, H, K]
        u = sample_major(controls)  # [2, H, K]
        x, y, v = states[X], states[Y], states[V]
        steer, accel = u[STEER], u[ACCEL]

        def total(a: Any) -> Any:  # sum over the horizon -> [K]
            return a.sum(0)

        def steps_outside(error: Any, epsilon: float) -> Any:
            outside = error * error >= epsilon
            return total(outside.to(x.dtype) if xp is torch else outside.astype(x.dtype))

        goal_x = steps_outside(x - ctx.x_goal, cfg.goal_epsilon_x)
        goal_y = steps_outside(y - ctx.y_goal, cfg.goal_epsilon_y)
        lane_offset = None  # distance to the nearest lane centre
        for centre in _host_floats(ctx.lane_centers_y):
            offset = xp.abs(y - centre)
            lane_offset = offset if lane_offset is None else xp.minimum(lane_offset, offset)
        speed_error = v - ctx.reference_speed
        steer_change = steer[1:] - steer[:-1]
        accel_change = accel[1:] - accel[:-1]
        to_low = y - ctx.boundary_low_y
        to_high = y - ctx.boundary_high_y
        half_width = 0.5 * ctx.ego_size[1]
        below = (half_width - to_low).clip(min=0.0)  # (y_low + w/2) - y
        above = (to_high + half_width).clip(min=0.0)  # y + w/2 - y_high
        risk, collision = self._safety(states, vehicle_futures, ctx)
        columns = [
            goal_x, goal_y,
            total(lane_offset * lane_offset),
            total(speed_error * speed_error),
            total(steer * steer), total(accel * accel),
            total(steer_change * steer_change), total(accel_change * accel_change),
            total(_soft_edge(xp, to_low) + _soft_edge(xp, to_high)),
            risk,
            total(below * below + above * above),
            collision,
        ]
        # Stacked term-major ([12, K], contiguous rows: much cheaper than a [K, 12] stack).
        rows = xp.stack(columns, 0)
        return (rows * _constant(self._weight_vector, rows)[:, None]).T

    def terms(
        self, ego_states: Any, controls: Any, vehicle_futures: Any | None, ctx: CostContext,
    ) -> dict[str, Any]:
        """Weighted per-sample cost of every term: name -> ``[K]``."""
        return self._columns(self.term_matrix(ego_states, controls, vehicle_futures, ctx))

    def __call__(
        self, ego_states: Any, controls: Any, vehicle_futures: Any | None, ctx: CostContext,
    ) -> tuple[Any, dict[str, Any]]:
        """Total ``[K]`` and the per-term breakdown."""
        matrix = self.term_matrix(ego_states, controls, vehicle_futures, ctx)
        return matrix.sum(-1), self._columns(matrix)

    @staticmethod
    def _columns(matrix: Any) -> dict[str, Any]:
        rows = matrix.T  # contiguous per term
        return {name: rows[i] for i, name in enumerate(COST_TERMS)}

    def risk(self, ego_states: Any, vehicle_futures: Any | None, ctx: CostContext) -> Any:
        """Unweighted sum over vehicles and the prediction horizon of rho: ``[K]``."""
        return self.safety(ego_states, vehicle_futures, ctx)[0]

    def collision(self, ego_states: Any, vehicle_futures: Any | None, ctx: CostContext) -> Any:
        """Unweighted sum over vehicles and H_pred of the clearance ramp: ``[K]``."""
        return self.safety(ego_states, vehicle_futures, ctx)[1]

    def safety(
        self, ego_states: Any, vehicle_futures: Any | None, ctx: CostContext,
        screen: bool = True,
    ) -> tuple[Any, Any]:
        """Unweighted ``(sum rho, sum collision ramp)`` over vehicles and H_pred: ``[K]`` each.

        With ``screen``, vehicles that no candidate comes near at any step are skipped: with
        ``sigma^2`` the largest variance the two Gaussians can add up to along any axis, a
        vehicle whose bounding box over all K candidates stays more than ``sqrt(80 sigma^2)``
        away (and beyond the collision margin) has rho below ``exp(-40)`` of its peak for every
        candidate, so skipping it changes J by less than float32 resolution.
        """
        return self._safety(sample_major(ego_states), vehicle_futures, ctx, screen)

    def _safety(
        self, states: Any, vehicle_futures: Any | None, ctx: CostContext, screen: bool = True,
    ) -> tuple[Any, Any]:
        """:meth:`safety` on sample-major ego states ``[4, H, K]``. Pairwise arrays are
        ``[N, H_pred, K]``: the ego's side is computed once per candidate and step
        (``[1, H_pred, K]``), each vehicle's once per step (``[N, H_pred, 1]`` when the
        prediction is shared by all candidates)."""
        k = states.shape[-1]
        zeros = states.new_zeros(k) if isinstance(states, torch.Tensor) \
            else np.zeros(k, dtype=states.dtype)
        if vehicle_futures is None or vehicle_futures.shape[1] == 0:
            return zeros, zeros
        h_pred = vehicle_futures.shape[2]
        ego = states[:, None, :h_pred]  # [4, 1, H_pred, K]
        shared = vehicle_futures[:1] if _shared_over_candidates(vehicle_futures) \
            else vehicle_futures
        others = sample_major(shared)  # [4, H_pred, N, K or 1]
        others = others.transpose(0, 2, 1, 3) if isinstance(others, np.ndarray) \
            else others.permute(0, 2, 1, 3)  # [4, N, H_pred, K or 1]
        sizes = ctx.vehicle_size
        if screen:
            keep = self._near_vehicles(ego, others, ctx)
            if len(keep) == 0:
                return zeros, zeros
            if len(keep) < others.shape[1]:
                others, sizes = others[:, keep], sizes[keep]
        length, width = sizes[:, 0, None, None], sizes[:, 1, None, None]  # [N, 1, 1]
        cfg = self.config
        ego_psi, other_psi = ego[PSI], others[PSI]
        dx = ego[X] - others[X]  # [N, H_pred, K]
        dy = ego[Y] - others[Y]
        rho = overlap_density(
            dx, dy,
            covariance_terms(ego_psi, ctx.ego_size[0], ctx.ego_size[1], cfg.risk_beta_length,
                             cfg.risk_beta_width),
            covariance_terms(other_psi, length, width, cfg.risk_beta_length,
                             cfg.risk_beta_width))
        risk = rho.sum((0, 1))
        if self.weights.collision == 0.0:
            return risk, zeros
        clearance = pair_clearance(dx, dy, circle_axis(ego_psi, *ctx.ego_size),
                                   circle_axis(other_psi, length, width))
        margin = cfg.collision_margin_m
        return risk, (margin - clearance).clip(min=0.0).sum((0, 1)) / margin

    def _near_vehicles(self, ego: Any, others: Any, ctx: CostContext) -> Any:
        """Indices of the vehicles whose box over all candidates comes within the screening
        distance of the candidates' box at some step (``ego [4, 1, H_pred, K]``, ``others
        [4, N, H_pred, K or 1]``)."""
        xp = namespace(ego)
        cutoff = self._screen_distance(ctx)
        ego_xy, other_xy = ego[X:Y + 1], others[X:Y + 1]
        e_lo, e_hi = xp.amin(ego_xy, axis=-1), xp.amax(ego_xy, axis=-1)  # [2, 1, H_pred]
        o_lo, o_hi = xp.amin(other_xy, axis=-1), xp.amax(other_xy, axis=-1)  # [2, N, H_pred]
        gap = xp.maximum(o_lo - e_hi, e_lo - o_hi)
        near = (gap < cutoff).all(0).any(-1)  # [N]
        if isinstance(near, torch.Tensor):
            return near.nonzero().flatten()
        return np.flatnonzero(near)

    def _screen_distance(self, ctx: CostContext) -> float:
        cfg = self.config
        beta = max(cfg.risk_beta_length, cfg.risk_beta_width)
        ego_extent = max(ctx.ego_size)
        other_extent = float(ctx.vehicle_size.max())
        variance = beta * (ego_extent + other_extent)
        reach = 0.5 * (ego_extent + other_extent) + 2.0 * max(ego_extent, other_extent)
        return max(math.sqrt(80.0 * variance), reach + cfg.collision_margin_m)


def _soft_edge(xp: Any, distance: Any) -> Any:
    """The paper's road-boundary term ``log(1 + exp(-d^2))``.

    Written with log rather than log1p (torch's CPU log1p is not vectorized, 15x slower here):
    the absolute error is below 6e-8 per step. ``d^2`` is capped at 80 so exp stays a normal
    float32 (denormals are ~50x slower on x86 CPUs), a change below 1e-34.
    """
    return xp.log(1.0 + xp.exp(-(distance * distance).clip(max=80.0)))


def _host_floats(values: Any) -> list[float]:
    """A small array (lane centres) as Python floats, so each enters J as a scalar operand."""
    if isinstance(values, torch.Tensor):
        return values.tolist()
    return [float(v) for v in np.asarray(values).ravel()]


def planning_cost(terms: dict[str, Any]) -> Any:
    """J without the safety terms (the "planning cost" of the paper's results tables: J
    without rho; the collision term is this project's companion of rho, so it goes too)."""
    return sum(v for name, v in terms.items() if name not in SAFETY_TERMS)
