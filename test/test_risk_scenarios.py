"""Risk over sampled futures (issue 15): the stochastic student, the scenario aggregation of
J's safety terms, and the planner's use of both."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from planner_helpers import observation

from iann_mppi_ros.core.bicycle_model import BicycleParams, bicycle_rollout
from iann_mppi_ros.core.config import ConfigError, build_config
from iann_mppi_ros.core.cost import CostContext, MergeObjective
from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import CostConfig, PlannerConfig, RiskConfig
from iann_mppi_ros.core.predictor import constant_velocity
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.predictors.evaluation import (
    bimodality_coefficient,
    nominal_range_coverage,
    probe_scene,
    scenario_calibration,
    scenario_probe,
)
from iann_mppi_ros.predictors.training import energy_score


def _terms(objective: MergeObjective, *args, **kwargs) -> dict:
    """The weighted terms of J by name (``MergeObjective.breakdown``'s second part)."""
    return objective.breakdown(*args, **kwargs)[1]


@pytest.fixture(scope="module")
def stochastic():
    return make_predictor("student_stochastic")


@pytest.fixture(scope="module")
def deterministic():
    return make_predictor("student")


# -- the stochastic student --------------------------------------------------------------------
def test_shipped_stochastic_student_is_the_student_plus_a_noise_pathway(stochastic, deterministic):
    base = deterministic.net.state_dict()
    own = stochastic.net.state_dict()
    assert set(own) - set(base) == {"noise_in.weight", "noise_gain.weight", "noise_gain.bias"}
    for name, tensor in base.items():
        assert torch.equal(own[name], tensor), name
    assert stochastic.capabilities.noise_size == 8
    assert deterministic.capabilities.noise_size == 0


def test_zero_noise_is_the_deterministic_student(stochastic, deterministic):
    """Up to float rounding (the scenario path multiplies in another layout); the planner's
    S = 1 uses the deterministic path itself, exactly (test below)."""
    context, futures = probe_scene(3.0)
    with torch.inference_mode():
        det = deterministic.predict(context, futures)
        zero = stochastic.predict_scenarios(context, futures, torch.zeros(1, 1, 8))
        noisy = stochastic.predict_scenarios(context, futures, torch.randn(
            3, 1, 8, generator=torch.Generator().manual_seed(0)))
    torch.testing.assert_close(zero, det, rtol=0, atol=1e-5)
    assert noisy.shape == (2, 3, 8, 4)
    # Each scenario is its own future; all start from the same state.
    assert float((noisy[:, 0] - noisy[:, 1]).abs().max()) > 1e-4
    torch.testing.assert_close(noisy[:, :, 0, :2], det[:, :, 0, :2].expand(-1, 3, -1),
                               atol=0.05, rtol=0)


def test_scenario_rows_are_scenario_major_and_shared_by_the_candidates(stochastic):
    """Row s * N + i is vehicle i in scenario s; the noise of a scenario is the same for every
    candidate, so two identical candidates get identical futures."""
    context, futures = probe_scene(3.0)
    two = replace(context, vehicle_history=context.vehicle_history.repeat(2, 1, 1),
                  vehicle_size=context.vehicle_size.repeat(2, 1))
    two = replace(two, vehicle_history=two.vehicle_history + torch.tensor(
        [[[0.0, 0.0, 0.0, 0.0]], [[-12.0, 0.0, 0.0, 0.0]]]))
    noise = torch.randn(3, 2, 8, generator=torch.Generator().manual_seed(1))
    same = futures[:1].expand(4, -1, -1).clone()
    with torch.inference_mode():
        out = stochastic.predict_scenarios(two, same, noise)
        single = stochastic.predict_scenarios(two, same[:1], noise[1:2])
    assert out.shape == (4, 6, 8, 4)
    for k in range(1, 4):
        assert torch.equal(out[k], out[0])
    torch.testing.assert_close(out[0, 2:4], single[0], rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="noise must be"):
        stochastic.predict_scenarios(two, same, torch.zeros(3, 1, 8))


def test_teacher_scenarios_at_zero_noise_are_its_prediction():
    teacher = make_predictor("teacher")
    context, futures = probe_scene(3.0)
    with torch.inference_mode():
        zero = teacher.predict_scenarios(context, futures, torch.zeros(2, 1, 8))
        det = teacher.predict(context, futures)
    torch.testing.assert_close(zero[:, :1], det, rtol=0, atol=1e-6)
    torch.testing.assert_close(zero[:, 1:], det, rtol=0, atol=1e-6)


def test_energy_score_values():
    truth = torch.zeros(1)
    # Two samples at -1 and +1 around the truth: E|X - y| = 1, E|X - X'| / 2 = 1.
    assert float(energy_score(torch.tensor([[-1.0], [1.0]]), truth)) == pytest.approx(0.0,
                                                                                    abs=1e-5)
    # Samples from the truth's distribution score better than a shifted or a collapsed set.
    gen = torch.Generator().manual_seed(0)
    y = torch.randn(2000, 3, generator=gen)
    right = torch.randn(8, 2000, 3, generator=gen)
    shifted = right + 1.0
    collapsed = torch.zeros(8, 2000, 3)
    score = {name: float(energy_score(x, y).mean())
             for name, x in (("right", right), ("shifted", shifted), ("collapsed", collapsed))}
    assert score["right"] < score["collapsed"] < score["shifted"]
    with pytest.raises(ValueError, match="at least 2"):
        energy_score(right[:1], y)


def test_range_coverage_is_nominal_for_a_calibrated_sampler():
    assert nominal_range_coverage(4) == pytest.approx(0.6)
    gen = torch.Generator().manual_seed(2)
    w, n, h = 3000, 2, 8
    truth = torch.randn(w, n, h, 4, generator=gen)
    samples = torch.randn(4, w, n, h, 4, generator=gen)
    windows = _windows(truth)
    report = scenario_calibration(samples, windows)
    assert report["nominal_coverage"] == pytest.approx(0.6)
    assert report["groups"]["all"]["coverage_x"] == pytest.approx(0.6, abs=0.02)
    # Too narrow a sampler covers less, too wide more.
    narrow = scenario_calibration(0.3 * samples, windows)["groups"]["all"]["coverage_x"]
    wide = scenario_calibration(3.0 * samples, windows)["groups"]["all"]["coverage_x"]
    assert narrow < 0.4 and wide > 0.75


def _windows(truth: torch.Tensor):
    from iann_mppi_ros.predictors.dataset import WindowSet

    w, n = truth.shape[:2]
    return WindowSet({"veh_fut": truth, "mask": torch.ones(w, n, dtype=torch.bool),
                      "interacting": torch.zeros(w, n, dtype=torch.bool),
                      "behavior": torch.zeros(w, dtype=torch.long)})


def test_bimodality_coefficient_separates_one_mode_from_two():
    rng = np.random.default_rng(0)
    one = rng.normal(size=2000)
    two = np.concatenate([rng.normal(-3, 0.5, 1000), rng.normal(3, 0.5, 1000)])
    assert bimodality_coefficient(one) < 5 / 9 < bimodality_coefficient(two)
    assert math.isnan(bimodality_coefficient(np.ones(10)))


def test_scenario_probe_of_the_shipped_stochastic_student(stochastic):
    probe = scenario_probe(stochastic, samples=64)
    assert probe.samples == 64
    assert probe.cut_in_q05 <= probe.cut_in_q50 <= probe.cut_in_q95
    assert probe.cut_in_q95 - probe.cut_in_q05 > 1e-3  # the noise spreads the reaction


# -- the scenario aggregation of J -------------------------------------------------------------
def _scene(k=32, scenarios=4):
    gen = torch.Generator().manual_seed(3)
    controls = torch.stack([torch.rand(k, 17, generator=gen) * 0.2 - 0.1,
                            torch.rand(k, 17, generator=gen) - 0.5], -1)
    ego = bicycle_rollout(torch.tensor([0.0, 1.0, 0.05, 2.5]), controls, 0.3, BicycleParams())
    now = torch.tensor([[4.0, 3.6, 0.0, 2.0], [-4.0, 3.2, 0.05, 3.0]])
    base = constant_velocity(now, 8, 0.3)  # [N, H, 4]
    # Scenario s: the vehicles shifted by a different amount toward the ego's path.
    shifts = torch.linspace(-1.5, 0.6, scenarios)
    per = torch.stack([base + torch.tensor([0.0, float(s), 0.0, 0.0]) for s in shifts])
    futures = per.reshape(scenarios * 2, 8, 4)[None].expand(k, -1, -1, -1).contiguous()
    sizes = torch.tensor([[4.5, 2.0], [5.0, 2.2]])
    return ego, controls, futures, sizes, per


def _ctx(sizes):
    return CostContext(x_goal=10.0, y_goal=4.0, reference_speed=2.5,
                       lane_centers_y=(0.0, 4.0), boundary_low_y=-2.0, boundary_high_y=6.0,
                       ego_size=(4.5, 2.0), vehicle_size=sizes)


def _per_scenario_safety(objective, ego, controls, per, sizes):
    """Weighted risk + collision of each scenario alone (S = 1 each): ``[S, K]``."""
    k = ego.shape[0]
    rows = []
    for s in range(per.shape[0]):
        terms = _terms(objective, ego, controls, per[s][None].expand(k, -1, -1, -1), _ctx(sizes))
        rows.append(terms["risk"] + terms["collision"])
    return torch.stack(rows)


@pytest.mark.parametrize("device_resident", [False, True])
def test_aggregates_of_the_scenarios(device_resident):
    ego, controls, futures, sizes, per = _scene()
    alone = _per_scenario_safety(MergeObjective(CostConfig()), ego, controls, per, sizes)
    assert float(alone.std(0).max()) > 1.0  # the scenarios differ for these candidates
    tiled = _ctx(sizes.repeat(4, 1))
    results = {}
    for name, risk in (("expectation", RiskConfig(4, "expectation")),
                       ("cvar_half", RiskConfig(4, "cvar", 0.5)),
                       ("cvar_09", RiskConfig(4, "cvar", 0.9)),
                       ("worst", RiskConfig(4, "worst"))):
        objective = MergeObjective(CostConfig(), device_resident, risk=risk)
        terms = _terms(objective, ego, controls, futures, tiled, scenarios=4)
        results[name] = terms["risk"] + terms["collision"]
    ordered = alone.sort(0, descending=True).values
    torch.testing.assert_close(results["expectation"], alone.mean(0), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(results["cvar_half"], ordered[:2].mean(0), rtol=1e-4, atol=1e-4)
    # (1 - 0.9) * 4 < 1: CVaR 0.9 of four scenarios is the worst one.
    torch.testing.assert_close(results["cvar_09"], ordered[0], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(results["worst"], ordered[0], rtol=1e-4, atol=1e-4)
    assert bool((results["expectation"] <= results["cvar_half"] + 1e-4).all())
    assert bool((results["cvar_half"] <= results["worst"] + 1e-4).all())


def test_cvar_with_a_fractional_tail():
    # S = 4, alpha = 0.6: tail 0.4 = the worst scenario (0.25) and 0.15 of the second.
    objective = MergeObjective(CostConfig(), risk=RiskConfig(4, "cvar", 0.6))
    totals = torch.tensor([[1.0, 5.0], [4.0, 5.0], [2.0, 0.0], [3.0, 5.0]])
    weights = objective.scenario_weights(totals)
    torch.testing.assert_close(weights.sum(0), torch.ones(2))
    value = (weights * totals).sum(0)
    torch.testing.assert_close(value, torch.tensor([(0.25 * 4 + 0.15 * 3) / 0.4, 5.0]))
    host = objective.scenario_weights(totals.numpy())
    np.testing.assert_allclose((host * totals.numpy()).sum(0), value.numpy(), rtol=1e-6)


def test_host_evaluation_aggregates_like_the_batch():
    ego, controls, futures, sizes, _ = _scene(k=6)
    objective = MergeObjective(CostConfig(), risk=RiskConfig(4, "cvar", 0.5))
    total, terms = objective.breakdown(ego, controls, futures, _ctx(sizes.repeat(4, 1)), 4)
    host_ctx = _ctx(sizes.repeat(4, 1).double().numpy())
    for i in range(ego.shape[0]):
        host_total, host_terms = objective.breakdown(ego[i:i + 1].double().numpy(),
                                           controls[i:i + 1].double().numpy(),
                                           futures[i:i + 1].double().numpy(), host_ctx, 4)
        assert host_total[0] == pytest.approx(float(total[i]), rel=1e-4, abs=1e-4)
        assert host_terms["risk"][0] == pytest.approx(float(terms["risk"][i]), rel=1e-4,
                                                      abs=1e-4)


def test_risk_config_is_validated_with_the_key_named():
    for values, key in (({"samples": 0}, "samples"), ({"samples": 65}, "samples"),
                        ({"cvar_alpha": 1.0}, "cvar_alpha"), ({"aggregate": "max"}, "aggregate")):
        with pytest.raises(ConfigError, match=key):
            build_config(PlannerConfig, {"risk": values}, prefix="planner")


# -- the planner -------------------------------------------------------------------------------
SCENE = ([6.0, 0.0, 0.0, 2.5], [[3.0, 4.0, 0.0, 2.5], [-5.0, 4.0, 0.0, 2.5], [12.0, 4.0, 0.0, 2.5]])


def _config(samples=1, aggregate="expectation", **extra):
    return replace(PlannerConfig(device="cpu", **extra), risk=RiskConfig(samples, aggregate))


def _commands(planner, steps=4):
    planner.reset(0)
    out = []
    for step in range(steps):
        ego, vehicles = SCENE
        ego = [ego[0] + 0.75 * step, *ego[1:]]
        vehicles = [[v[0] + 0.75 * step, *v[1:]] for v in vehicles]
        result = planner.plan(observation(ego, vehicles, step=step))
        out.append((result.steering, result.acceleration, result.total_cost))
    return out


def test_one_sample_is_the_deterministic_planner_exactly(stochastic, deterministic):
    assert _commands(IannMppiPlanner(_config(1), stochastic)) == \
        _commands(IannMppiPlanner(_config(1), deterministic))


def test_sampled_risk_planner_is_deterministic_and_keeps_the_control_samples(stochastic):
    planners = [IannMppiPlanner(_config(4, "cvar"), stochastic) for _ in range(2)]
    first, second = (_commands(p) for p in planners)
    assert first == second
    assert all(math.isfinite(v) for row in first for v in row)
    one, four = IannMppiPlanner(_config(1), stochastic), IannMppiPlanner(_config(4), stochastic)
    samples = []
    for planner in (one, four):
        planner.reset(0)
        result = planner.plan(observation(*SCENE), keep_samples=50)
        samples.append(result.sample_trajectories)
        assert result.predicted_vehicles.shape == (3, 8, 4)  # the zero-noise future, per vehicle
    np.testing.assert_array_equal(samples[0], samples[1])


def test_worst_case_costs_at_least_the_expectation_for_every_sample(stochastic):
    """Same seed: the same K control samples and the same 8 scenarios, so every sample's
    worst-case J is at least its expected J, and the best sample's too."""
    results = {}
    for aggregate in ("expectation", "worst"):
        planner = IannMppiPlanner(_config(8, aggregate), stochastic)
        planner.reset(0)
        results[aggregate] = planner.plan(observation(*SCENE), keep_samples=1500)
    expectation, worst = results["expectation"], results["worst"]
    np.testing.assert_array_equal(expectation.sample_trajectories, worst.sample_trajectories)
    assert bool((worst.sample_costs >= expectation.sample_costs - 1e-5).all())
    assert float((worst.sample_costs - expectation.sample_costs).max()) > 1e-3
    assert worst.best_sample_cost >= expectation.best_sample_cost


def test_samples_need_a_sampling_predictor(deterministic):
    for predictor in (None, deterministic):
        with pytest.raises(ConfigError, match="risk.samples"):
            IannMppiPlanner(_config(4), predictor)
