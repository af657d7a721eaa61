import numpy as np
import pytest

from iann_mppi_ros.core.planner_config import PlannerConfig, SplinePriorConfig
from iann_mppi_ros.core.spline_prior import HermiteLaneChange, SplinePrior


def test_hermite_endpoints_and_tangents():
    spline = HermiteLaneChange(x0=2.0, y0=0.5, slope0=0.1, y1=np.array([4.0, -4.0]), length=20.0)
    y, dy = spline.evaluate(np.array([[2.0], [22.0]]))
    np.testing.assert_allclose(y, [[0.5, 0.5], [4.0, -4.0]], atol=1e-12)
    np.testing.assert_allclose(dy[0], [0.1, 0.1], atol=1e-12)
    np.testing.assert_allclose(dy[1], [0.0, 0.0], atol=1e-12)
    # Past the end the path stays on the lane centre.
    y_after, dy_after = spline.evaluate(np.array([[40.0]]))
    np.testing.assert_allclose(y_after, [[4.0, -4.0]])
    np.testing.assert_allclose(dy_after, [[0.0, 0.0]])
    # Monotone between the ends (no overshoot of the target lane).
    ys, _ = spline.evaluate(np.linspace(2, 22, 200)[:, None])
    assert np.all(np.diff(ys[:, 0]) >= -1e-12) and ys[:, 0].max() <= 4.0 + 1e-12


def test_stanley_tracking_converges_to_lane_centre():
    config = PlannerConfig(horizon=120, spline=SplinePriorConfig())
    prior = SplinePrior(config)
    controls, states = prior.track(np.array([0.0, 0.0, 0.0, 2.5]), np.array([4.0, -4.0]), 2.5)
    assert controls.shape == (2, 120, 2) and states.shape == (2, 120, 4)
    # Within the bounds, and ends on the centre lines with the heading along the road.
    assert np.all(np.abs(controls[..., 0]) <= 0.1 + 1e-12)
    assert np.all(np.abs(controls[..., 1]) <= 0.5 + 1e-12)
    np.testing.assert_allclose(states[:, -1, 1], [4.0, -4.0], atol=0.2)
    np.testing.assert_allclose(states[:, -1, 2], [0.0, 0.0], atol=0.02)
    np.testing.assert_allclose(states[:, -1, 3], [2.5, 2.5], atol=0.05)
    # The lane change makes progress within the planning horizon of 17 steps.
    assert states[0, 16, 1] > 1.0 and states[1, 16, 1] < -1.0


@pytest.mark.parametrize("offset", [1.5, -1.0])
def test_stanley_recovers_from_an_offset_start(offset):
    prior = SplinePrior(PlannerConfig(horizon=120))
    _, states = prior.track(np.array([0.0, offset, 0.05, 2.0]), np.array([0.0]), 2.5)
    assert abs(states[0, -1, 1]) < 0.2
