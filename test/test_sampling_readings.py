"""Both readings of the paper's Sigma, and plain MPPI's importance weight (issue 11)."""

from __future__ import annotations

import pytest
import torch

from iann_mppi_ros.core.biased_mppi import BiasedMppi
from iann_mppi_ros.core.config import ConfigError, build_config
from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import PlannerConfig, SamplingConfig
from sim_node.world import TrafficWorld


def test_sigma_order_maps_the_printed_diagonal_to_steering_and_acceleration():
    default = SamplingConfig()
    assert default.noise_var == (1e-3, 0.1) and default.spline_var == (5e-4, 0.1)
    literal = SamplingConfig(sigma_order="steering_acceleration")
    assert literal.noise_var == (0.1, 1e-3) and literal.spline_var == (0.1, 5e-4)
    planner = IannMppiPlanner(PlannerConfig(device="cpu", sampling=literal))
    torch.testing.assert_close(planner.nominal_std.double(),
                               torch.tensor([0.1, 1e-3], dtype=torch.float64).sqrt())


def test_importance_weighting_needs_a_single_gaussian():
    with pytest.raises(ConfigError, match="weighting"):
        build_config(SamplingConfig, {"weighting": "importance"})
    build_config(SamplingConfig, {"weighting": "importance", "use_spline_prior": False})


def test_importance_weight_offset_is_the_papers_exponent():
    generator = torch.Generator().manual_seed(0)
    controls = torch.randn(6, 4, 2, generator=generator, dtype=torch.float64)
    mean = torch.randn(4, 2, generator=generator, dtype=torch.float64)
    variance = torch.tensor([1e-3, 0.1], dtype=torch.float64)
    offset = BiasedMppi.importance_weight_offset(controls, mean, variance)
    inverse = torch.diag(1.0 / variance)
    for k in range(6):
        linear = sum(mean[t] @ inverse @ controls[k, t] for t in range(4))
        quadratic = sum(mean[t] @ inverse @ mean[t] for t in range(4))
        assert float(offset[k]) == pytest.approx(float(linear - 0.5 * quadratic), rel=1e-12)
    # A zero mean leaves the weights those of Biased-MPPI.
    assert torch.equal(BiasedMppi.importance_weight_offset(controls, torch.zeros(4, 2,
                       dtype=torch.float64), variance), torch.zeros(6, dtype=torch.float64))


def test_importance_weighting_changes_the_plan_only_through_the_weights():
    world = TrafficWorld()
    base = {"device": "cpu", "sampling": {"use_spline_prior": False, "num_samples": 300,
                                          "samples_per_spline": 50}}
    plans = {}
    for weighting in ("biased", "importance"):
        cfg = build_config(PlannerConfig, {**base, "sampling": {**base["sampling"],
                                                                 "weighting": weighting}})
        planner = IannMppiPlanner(cfg)
        planner.reset(1)
        obs = world.reset(0, "probabilistic")
        first = planner.plan(obs)  # warm start is zero: the offset vanishes, same plan
        second = planner.plan(world.step((first.steering, first.acceleration))[0])
        plans[weighting] = (first, second)
    assert plans["biased"][0].acceleration == plans["importance"][0].acceleration
    assert plans["biased"][0].steering == plans["importance"][0].steering
    assert (plans["biased"][1].acceleration, plans["biased"][1].steering) != (
        plans["importance"][1].acceleration, plans["importance"][1].steering)
