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


def test_tracker_rollout_is_the_bicycle_model_and_scalar_spline_matches_vector():
    from iann_mppi_ros.core.bicycle_model import bicycle_rollout
    from iann_mppi_ros.core.spline_prior import _hermite_point

    prior = SplinePrior(PlannerConfig())
    start = np.array([3.0, 0.4, 0.03, 2.2])
    controls, states = prior.track(start, np.array([4.0, -4.0]), 2.5)
    replay = bicycle_rollout(np.repeat(start[None], 2, 0), controls, 0.3, prior.bicycle)
    np.testing.assert_allclose(states, replay, atol=1e-9)
    spline = prior.path(start, np.array([4.0]))
    for x in (1.0, 3.0, 10.0, 20.0, 40.0):
        y, dy = spline.evaluate(np.array([x]))
        m0 = spline.length * spline.slope0
        assert _hermite_point(spline.x0, spline.y0, m0, 4.0, spline.length, x) == \
            pytest.approx((float(y[0]), float(dy[0])), abs=1e-12)
