import math

import numpy as np
import pytest
import torch

from iann_mppi_ros.core.gaussian_risk import gaussian_overlap_risk, vehicle_covariance


def _density(points, mean, cov):
    inv = np.linalg.inv(cov)
    d = points - mean
    quad = np.einsum("...i,ij,...j->...", d, inv, d)
    return np.exp(-0.5 * quad) / (2 * math.pi * math.sqrt(np.linalg.det(cov)))


def _cov(psi, length, width, bl, bw):
    r = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
    return r @ np.diag([bl * length, bw * width]) @ r.T


@pytest.mark.parametrize("ego,other", [
    ((0.0, 0.0, 0.0), (1.0, 0.5, 0.3)),
    ((2.0, 1.0, 0.4), (0.0, 3.0, -0.2)),
    ((0.0, 0.0, 1.2), (4.0, 0.0, 0.0)),
])
def test_closed_form_matches_numerical_integration(ego, other):
    bl, bw, size = 0.5, 0.5, (4.5, 2.0)
    cov_e = _cov(ego[2], *size, bl, bw)
    cov_o = _cov(other[2], 4.0, 1.8, bl, bw)
    grid = np.linspace(-15, 20, 1401)
    xx, yy = np.meshgrid(grid, grid, indexing="ij")
    points = np.stack([xx, yy], -1)
    integrand = _density(points, np.array(ego[:2]), cov_e) * _density(
        points, np.array(other[:2]), cov_o)
    numeric = np.trapezoid(np.trapezoid(integrand, grid, axis=1), grid)
    closed = gaussian_overlap_risk(
        torch.tensor([*ego, 2.0], dtype=torch.float64), size,
        torch.tensor([*other, 1.0], dtype=torch.float64),
        torch.tensor(4.0, dtype=torch.float64), torch.tensor(1.8, dtype=torch.float64), bl, bw)
    assert abs(float(closed) - numeric) / numeric < 1e-3


def test_covariance_is_rotated_diagonal():
    s_xx, s_xy, s_yy = vehicle_covariance(torch.tensor(0.7), 4.0, 2.0, 0.5, 0.25)
    expected = _cov(0.7, 4.0, 2.0, 0.5, 0.25)
    np.testing.assert_allclose([float(s_xx), float(s_xy), float(s_yy)],
                               [expected[0, 0], expected[0, 1], expected[1, 1]], atol=1e-6)


def test_symmetric_and_decreasing_with_distance():
    a = torch.tensor([0.0, 0.0, 0.1, 2.0])
    b = torch.tensor([3.0, 1.0, -0.2, 2.0])
    size = torch.tensor(4.5), torch.tensor(2.0)
    ab = gaussian_overlap_risk(a, (4.5, 2.0), b, *size, 0.5, 0.5)
    ba = gaussian_overlap_risk(b, (4.5, 2.0), a, *size, 0.5, 0.5)
    assert torch.allclose(ab, ba)
    far = gaussian_overlap_risk(a, (4.5, 2.0), b + torch.tensor([5.0, 0, 0, 0]), *size, 0.5, 0.5)
    assert far < ab
    # 4 m aside (next lane) is far less risky than 4 m ahead in lane (exp(-4) vs exp(-1.78)).
    beside = gaussian_overlap_risk(a, (4.5, 2.0), torch.tensor([0.0, 4.0, 0.1, 2.0]),
                                   *size, 0.5, 0.5)
    ahead = gaussian_overlap_risk(a, (4.5, 2.0), torch.tensor([4.0, 0.0, 0.1, 2.0]),
                                  *size, 0.5, 0.5)
    assert ahead > 5 * beside
