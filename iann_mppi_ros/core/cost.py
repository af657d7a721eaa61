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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from iann_mppi_ros.core.bicycle_model import ACCEL, PSI, STEER, V, X, Y
from iann_mppi_ros.core.footprint import circle_radius
from iann_mppi_ros.core.gaussian_risk import gaussian_overlap_risk
from iann_mppi_ros.core.planner_config import CostConfig

COST_TERMS = (
    "goal_x", "goal_y", "lane_centering", "velocity", "steering", "acceleration",
    "steering_rate", "jerk", "road_boundary", "risk", "off_road", "collision",
)
SAFETY_TERMS = ("risk", "collision")


@dataclass(frozen=True)
class CostContext:
    """What J needs besides the samples: goal, lanes, road edges, sizes (device tensors)."""

    x_goal: float
    y_goal: float
    reference_speed: float
    lane_centers_y: torch.Tensor  # [L]
    boundary_low_y: float
    boundary_high_y: float
    ego_size: tuple[float, float]
    vehicle_size: torch.Tensor  # [N, 2]


class MergeObjective:
    """``J(ego_states [K,H,4], controls [K,H,2], vehicle_futures [K,N,H_pred,4])``."""

    def __init__(self, config: CostConfig) -> None:
        self.config = config
        self.weights = config.weights

    def terms(
        self, ego_states: torch.Tensor, controls: torch.Tensor,
        vehicle_futures: torch.Tensor | None, ctx: CostContext,
    ) -> dict[str, torch.Tensor]:
        """Weighted per-sample cost of every term: name -> ``[K]``."""
        w = self.weights
        cfg = self.config
        x, y, v = ego_states[..., X], ego_states[..., Y], ego_states[..., V]
        steer, accel = controls[..., STEER], controls[..., ACCEL]

        out: dict[str, torch.Tensor] = {}
        out["goal_x"] = w.goal_x * ((x - ctx.x_goal) ** 2 >= cfg.goal_epsilon_x).sum(-1).to(x)
        out["goal_y"] = w.goal_y * ((y - ctx.y_goal) ** 2 >= cfg.goal_epsilon_y).sum(-1).to(y)

        to_centres = y.unsqueeze(-1) - ctx.lane_centers_y  # [K, H, L]
        lane_offset = to_centres.abs().amin(-1)
        out["lane_centering"] = w.lane_centering * (lane_offset ** 2).sum(-1)
        out["velocity"] = w.velocity * ((ctx.reference_speed - v) ** 2).sum(-1)
        out["steering"] = w.steering * (steer ** 2).sum(-1)
        out["acceleration"] = w.acceleration * (accel ** 2).sum(-1)
        out["steering_rate"] = w.steering_rate * (torch.diff(steer, dim=-1) ** 2).sum(-1)
        out["jerk"] = w.jerk * (torch.diff(accel, dim=-1) ** 2).sum(-1)

        d_low = y - ctx.boundary_low_y
        d_high = y - ctx.boundary_high_y
        boundary = torch.log1p(torch.exp(-d_low ** 2)) + torch.log1p(torch.exp(-d_high ** 2))
        out["road_boundary"] = w.road_boundary * boundary.sum(-1)

        half_width = 0.5 * ctx.ego_size[1]
        below = torch.clamp(ctx.boundary_low_y - (y - half_width), min=0.0)
        above = torch.clamp((y + half_width) - ctx.boundary_high_y, min=0.0)
        out["off_road"] = w.off_road * (below ** 2 + above ** 2).sum(-1)

        risk, collision = self.safety(ego_states, vehicle_futures, ctx)
        out["risk"] = w.risk * risk
        out["collision"] = w.collision * collision
        return out

    def risk(
        self, ego_states: torch.Tensor, vehicle_futures: torch.Tensor | None, ctx: CostContext,
    ) -> torch.Tensor:
        """Unweighted sum over vehicles and the prediction horizon of rho: ``[K]``."""
        return self.safety(ego_states, vehicle_futures, ctx)[0]

    def collision(
        self, ego_states: torch.Tensor, vehicle_futures: torch.Tensor | None, ctx: CostContext,
    ) -> torch.Tensor:
        """Unweighted sum over vehicles and H_pred of the clearance ramp: ``[K]``."""
        return self.safety(ego_states, vehicle_futures, ctx)[1]

    def safety(
        self, ego_states: torch.Tensor, vehicle_futures: torch.Tensor | None, ctx: CostContext,
        screen: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Unweighted ``(sum rho, sum collision ramp)`` over vehicles and H_pred: ``[K]`` each.

        Only (vehicle, step) pairs that some candidate comes near are evaluated: with
        ``sigma^2`` the largest variance the two Gaussians can add up to along any axis,
        a pair whose bounding boxes over all K candidates are more than
        ``sqrt(80 sigma^2)`` apart has rho below ``exp(-40)`` of its peak for every
        candidate (and is far outside the collision margin), so skipping it changes J by
        less than float32 resolution. In a dense merge this halves the pairwise work.
        """
        k = ego_states.shape[0]
        zeros = ego_states.new_zeros(k)
        if vehicle_futures is None or vehicle_futures.shape[1] == 0:
            return zeros, zeros
        h_pred = vehicle_futures.shape[2]
        ego = ego_states[:, :h_pred]  # [K, H_pred, 4]
        others = vehicle_futures
        if others.shape[0] > 1 and others.stride(0) == 0:
            others = others[:1]  # one future shared by all candidates: compute it once
        length, width = ctx.vehicle_size[:, 0], ctx.vehicle_size[:, 1]  # [N]
        if screen:
            cutoff = self._screen_distance(ctx)
            e_lo, e_hi = ego[..., :2].amin(0), ego[..., :2].amax(0)  # [H_pred, 2]
            o_lo, o_hi = others[..., :2].amin(0), others[..., :2].amax(0)  # [N, H_pred, 2]
            gap = torch.maximum(o_lo - e_hi, e_lo - o_hi)  # [N, H_pred, 2]
            near = (gap < cutoff).all(-1)
            n_idx, h_idx = near.nonzero(as_tuple=True)
            if n_idx.numel() == 0:
                return zeros, zeros
            ego_p = ego[:, h_idx]  # [K, P, 4]
            others_p = others[:, n_idx, h_idx]  # [K or 1, P, 4]
            length, width = length[n_idx], width[n_idx]
        else:
            ego_p = ego[:, None]  # [K, 1, H_pred, 4]
            others_p = others
            length, width = length[:, None], width[:, None]
        rho = gaussian_overlap_risk(ego_p, ctx.ego_size, others_p, length, width,
                                    self.config.risk_beta_length, self.config.risk_beta_width)
        risk = rho.reshape(k, -1).sum(-1)
        if self.weights.collision == 0.0:
            return risk, zeros
        clearance = three_circle_clearance(ego_p, ctx.ego_size, others_p, length, width)
        margin = self.config.collision_margin_m
        ramp = torch.clamp(margin - clearance, min=0.0) / margin
        return risk, ramp.reshape(k, -1).sum(-1)

    def _screen_distance(self, ctx: CostContext) -> float:
        cfg = self.config
        beta = max(cfg.risk_beta_length, cfg.risk_beta_width)
        ego_extent = max(ctx.ego_size)
        other_extent = float(ctx.vehicle_size.max())
        variance = beta * (ego_extent + other_extent)
        reach = 0.5 * (ego_extent + other_extent) + 2.0 * max(ego_extent, other_extent)
        return max(math.sqrt(80.0 * variance), reach + cfg.collision_margin_m)

    def __call__(
        self, ego_states: torch.Tensor, controls: torch.Tensor,
        vehicle_futures: torch.Tensor | None, ctx: CostContext,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Total ``[K]`` and the per-term breakdown."""
        terms = self.terms(ego_states, controls, vehicle_futures, ctx)
        total = torch.stack(list(terms.values())).sum(0)
        return total, terms


def planning_cost(terms: dict[str, torch.Tensor]) -> torch.Tensor:
    """J without the safety terms (the "planning cost" of the paper's results tables: J
    without rho; the collision term is this project's companion of rho, so it goes too)."""
    return torch.stack([v for name, v in terms.items() if name not in SAFETY_TERMS]).sum(0)


def three_circle_clearance(
    ego: torch.Tensor, ego_size: tuple[float, float],
    others: torch.Tensor, other_length: torch.Tensor, other_width: torch.Tensor,
) -> torch.Tensor:
    """Smallest gap [m] between the ego's and another vehicle's three circles (negative when
    they overlap), broadcast over leading dims: the metric's collision check, made graded.

    The 9 circle-pair distances are not materialized. With ``d`` the centre offset, ``u_e``,
    ``u_i`` the headings and ``o = L/3`` the circle spacing, pair ``(m, n)`` (m, n in -1, 0, 1)
    is at squared distance ``|d|^2 + o_e^2 m^2 + o_i^2 n^2 + A m - B n - C m n`` with
    ``A = 2 o_e d.u_e``, ``B = 2 o_i d.u_i``, ``C = 2 o_e o_i u_e.u_i``, and the minimum over the
    nine pairs reduces to ``|d|^2 + min(0, E - |A|, F - |B|, E + F - C - |A - B|,
    E + F + C - |A + B|)`` with ``E = o_e^2``, ``F = o_i^2``.
    """
    o_e = ego_size[0] / 3.0
    o_i = other_length / 3.0
    dx = ego[..., X] - others[..., X]
    dy = ego[..., Y] - others[..., Y]
    ce, se = torch.cos(ego[..., PSI]), torch.sin(ego[..., PSI])
    ci, si = torch.cos(others[..., PSI]), torch.sin(others[..., PSI])
    a = (2.0 * o_e) * (dx * ce + dy * se)
    b = (2.0 * o_i) * (dx * ci + dy * si)
    c = (2.0 * o_e * o_i) * (ce * ci + se * si)
    e, f = o_e * o_e, o_i * o_i
    best = torch.minimum(e - a.abs(), f - b.abs())
    best = torch.minimum(best, e + f - c - (a - b).abs())
    best = torch.minimum(best, e + f + c - (a + b).abs())
    distance_sq = dx * dx + dy * dy + torch.clamp(best, max=0.0)
    reach = circle_radius(ego_size[0], ego_size[1]) + circle_radius(other_length, other_width)
    return torch.clamp(distance_sq, min=0.0).sqrt() - reach
