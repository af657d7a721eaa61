"""Safety risk rho (paper eq. gaussian_risk): overlap of two vehicle Gaussians, closed form.

Each vehicle is ``N(p, Sigma)`` with ``Sigma = R(psi) diag(beta_L L, beta_W W) R(psi)^T``. The
overlap integral of two Gaussian densities is itself a Gaussian density evaluated at the
difference of the means:

    integral N(z; p_ego, S_ego) N(z; p_i, S_i) dz = N(p_ego; p_i, S_ego + S_i)

so rho needs only the 2x2 sum covariance, its determinant and one quadratic form. Everything is
elementwise over arbitrary leading dims (``[K, N, H_pred]`` in the planner), numpy or torch.

The covariance is kept in the form ``Sigma = iso I + dev [[cos 2psi, sin 2psi], [sin 2psi,
-cos 2psi]]`` (``iso = (beta_L L + beta_W W) / 2``, ``dev = (beta_L L - beta_W W) / 2``): sums
of covariances are sums of these three numbers, and each side's numbers are computed once
(the ego's per candidate and step, each vehicle's per step) before the ``K x N x H_pred``
pairwise part, which is what keeps the planner's risk term cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from iann_mppi_ros.core.array_namespace import multiply_add, namespace
from iann_mppi_ros.core.bicycle_model import PSI, X, Y


@dataclass(frozen=True)
class CovarianceTerms:
    """``Sigma = iso I + [[dev_cos, dev_sin], [dev_sin, -dev_cos]]``, elementwise arrays."""

    iso: Any
    dev_cos: Any  # dev cos(2 psi)
    dev_sin: Any  # dev sin(2 psi)


def covariance_terms(
    psi: Any, length: Any, width: Any, beta_length: float, beta_width: float,
) -> CovarianceTerms:
    """The covariance of a ``length x width`` vehicle heading ``psi`` (broadcast together)."""
    xp = namespace(psi, length, width)
    along = beta_length * length
    across = beta_width * width
    dev = 0.5 * (along - across)
    two_psi = 2.0 * psi
    return CovarianceTerms(iso=0.5 * (along + across), dev_cos=dev * xp.cos(two_psi),
                           dev_sin=dev * xp.sin(two_psi))


def vehicle_covariance(
    psi: Any, length: Any, width: Any, beta_length: float, beta_width: float,
) -> tuple[Any, Any, Any]:
    """Entries ``(s_xx, s_xy, s_yy)`` of ``R(psi) diag(beta_L L, beta_W W) R(psi)^T``."""
    t = covariance_terms(psi, length, width, beta_length, beta_width)
    return t.iso + t.dev_cos, t.dev_sin, t.iso - t.dev_cos


def overlap_density(dx: Any, dy: Any, ego: CovarianceTerms, other: CovarianceTerms) -> Any:
    """``N((dx, dy); 0, S_ego + S_other)``, the overlap of the two Gaussians, elementwise."""
    xp = namespace(dx, dy)
    iso = ego.iso + other.iso
    p = ego.dev_cos + other.dev_cos
    q = ego.dev_sin + other.dev_sin
    det = multiply_add(iso * iso - p * p, q, q, -1.0)
    dx2, dy2 = dx * dx, dy * dy
    # -1/2 (s_yy dx^2 - 2 s_xy dx dy + s_xx dy^2) with s_xx = iso + p, s_yy = iso - p, s_xy = q.
    half_quad = multiply_add(multiply_add((-0.5 * iso) * (dx2 + dy2), p, dx2 - dy2, 0.5),
                             q, dx * dy)
    # The exponent is capped at -80 so exp stays a normal float32 (denormals are far slower on
    # x86 CPUs): rho of far pairs becomes <= exp(-80) of its peak instead of smaller still.
    exponent = (half_quad / det).clip(min=-80.0)
    return xp.exp(exponent) / ((2.0 * math.pi) * xp.sqrt(det))


def gaussian_overlap_risk(
    ego: Any, ego_size: tuple[float, float],
    others: Any, other_length: Any, other_width: Any,
    beta_length: float, beta_width: float,
) -> Any:
    """rho between the ego and other vehicles, broadcast over leading dims.

    ``ego [..., 4]`` and ``others [..., 4]`` are states ``[x, y, psi, v]``; ``other_length`` and
    ``other_width`` broadcast against ``others[..., 0]``. Returns ``[...]``.
    """
    ego_cov = covariance_terms(ego[..., PSI], ego_size[0], ego_size[1], beta_length, beta_width)
    other_cov = covariance_terms(others[..., PSI], other_length, other_width, beta_length,
                                 beta_width)
    return overlap_density(ego[..., X] - others[..., X], ego[..., Y] - others[..., Y],
                           ego_cov, other_cov)
