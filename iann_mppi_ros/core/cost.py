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

from dataclasses import dataclass

import torch

from iann_mppi_ros.core.bicycle_model import ACCEL, STEER, V, X, Y
from iann_mppi_ros.core.footprint import circle_centres, circle_radius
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

        out["risk"] = w.risk * self.risk(ego_states, vehicle_futures, ctx)
        out["collision"] = w.collision * self.collision(ego_states, vehicle_futures, ctx)
        return out

    def collision(
        self, ego_states: torch.Tensor, vehicle_futures: torch.Tensor | None, ctx: CostContext,
    ) -> torch.Tensor:
        """Unweighted sum over vehicles and H_pred of the clearance ramp: ``[K]``."""
        k = ego_states.shape[0]
        if vehicle_futures is None or vehicle_futures.shape[1] == 0 or \
                self.weights.collision == 0.0:
            return ego_states.new_zeros(k)
        h_pred = vehicle_futures.shape[2]
        ego = ego_states[:, None, :h_pred]  # [K, 1, H_pred, 4]
        length, width = ctx.vehicle_size[None, :, None, 0], ctx.vehicle_size[None, :, None, 1]
        clearance = three_circle_clearance(ego, ctx.ego_size, vehicle_futures, length, width)
        margin = self.config.collision_margin_m
        return (torch.clamp(margin - clearance, min=0.0) / margin).sum((-1, -2))

    def risk(
        self, ego_states: torch.Tensor, vehicle_futures: torch.Tensor | None, ctx: CostContext,
    ) -> torch.Tensor:
        """Unweighted sum over vehicles and the prediction horizon of rho: ``[K]``."""
        k = ego_states.shape[0]
        if vehicle_futures is None or vehicle_futures.shape[1] == 0:
            return ego_states.new_zeros(k)
        h_pred = vehicle_futures.shape[2]
        ego = ego_states[:, None, :h_pred]  # [K, 1, H_pred, 4]
        rho = gaussian_overlap_risk(
            ego, ctx.ego_size, vehicle_futures,
            ctx.vehicle_size[None, :, None, 0], ctx.vehicle_size[None, :, None, 1],
            self.config.risk_beta_length, self.config.risk_beta_width,
        )
        return rho.sum((-1, -2))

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
    they overlap), broadcast over leading dims: the metric's collision check, made graded."""
    ego_centres = circle_centres(ego, torch.as_tensor(ego_size[0], dtype=ego.dtype,
                                                      device=ego.device), None)
    other_centres = circle_centres(others, other_length.expand(others.shape[:-1]), None)
    offset = ego_centres[..., :, None, :] - other_centres[..., None, :, :]  # [..., 3, 3, 2]
    distance = offset.pow(2).sum(-1).amin((-1, -2)).sqrt()
    reach = circle_radius(ego_size[0], ego_size[1]) + circle_radius(other_length, other_width)
    return distance - reach
