"""Safety risk rho (paper eq. gaussian_risk): overlap of two vehicle Gaussians, closed form.

Each vehicle is ``N(p, Sigma)`` with ``Sigma = R(psi) diag(beta_L L, beta_W W) R(psi)^T``. The
overlap integral of two Gaussian densities is itself a Gaussian density evaluated at the
difference of the means:

    integral N(z; p_ego, S_ego) N(z; p_i, S_i) dz = N(p_ego; p_i, S_ego + S_i)

so rho needs only the 2x2 sum covariance, its determinant and one quadratic form. Everything is
elementwise over arbitrary leading dims (``[K, N, H_pred]`` in the planner).
"""

from __future__ import annotations

import math

import torch

from iann_mppi_ros.core.bicycle_model import PSI, X, Y


def vehicle_covariance(
    psi: torch.Tensor, length: torch.Tensor | float, width: torch.Tensor | float,
    beta_length: float, beta_width: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Entries ``(s_xx, s_xy, s_yy)`` of ``R(psi) diag(beta_L L, beta_W W) R(psi)^T``."""
    along = beta_length * length
    across = beta_width * width
    c, s = torch.cos(psi), torch.sin(psi)
    s_xx = along * c * c + across * s * s
    s_yy = along * s * s + across * c * c
    s_xy = (along - across) * c * s
    return s_xx, s_xy, s_yy


def gaussian_overlap_risk(
    ego: torch.Tensor, ego_size: tuple[float, float],
    others: torch.Tensor, other_length: torch.Tensor, other_width: torch.Tensor,
    beta_length: float, beta_width: float,
) -> torch.Tensor:
    """rho between the ego and other vehicles, broadcast over leading dims.

    ``ego [..., 4]`` and ``others [..., 4]`` are states ``[x, y, psi, v]``; ``other_length`` and
    ``other_width`` broadcast against ``others[..., 0]``. Returns ``[...]``.
    """
    e_xx, e_xy, e_yy = vehicle_covariance(ego[..., PSI], ego_size[0], ego_size[1],
                                          beta_length, beta_width)
    o_xx, o_xy, o_yy = vehicle_covariance(others[..., PSI], other_length, other_width,
                                          beta_length, beta_width)
    a = e_xx + o_xx
    b = e_xy + o_xy
    c = e_yy + o_yy
    det = a * c - b * b
    dx = ego[..., X] - others[..., X]
    dy = ego[..., Y] - others[..., Y]
    quad = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
    return torch.exp(-0.5 * quad) / (2.0 * math.pi * torch.sqrt(det))
