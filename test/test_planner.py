from pathlib import Path

import numpy as np
import pytest
import torch
from planner_helpers import ROAD, observation

from iann_mppi_ros.core.bicycle_model import BicycleParams, bicycle_rollout, bicycle_step
from iann_mppi_ros.core.config import ConfigError, build_config
from iann_mppi_ros.core.cost import CostContext
from iann_mppi_ros.core.planner import IannMppiPlanner, InvalidObservation
from iann_mppi_ros.core.planner_config import PlannerConfig, load_planner_config

PARAMS = Path(__file__).resolve().parents[1] / "params" / "planner.yaml"


def _closed_loop(planner, steps, vehicles=()):
    ego = np.array([0.0, 0.0, 0.0, 2.5])
    history = [ego] * 8
    states = []
    for k in range(steps):
        obs = observation(ego, vehicles, ego_history=np.stack(history[-8:]), step=k)
        result = planner.plan(obs)
        assert abs(result.steering) <= 0.1 + 1e-6 and abs(result.acceleration) <= 0.5 + 1e-6
        ego = bicycle_step(ego, np.array([result.steering, result.acceleration]), 0.3,
                           BicycleParams())
        history.append(ego)
        states.append(ego)
    return np.array(states)


def test_params_file_equals_the_typed_defaults():
    assert load_planner_config(PARAMS) == PlannerConfig()


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="planner.sampling.num_sampels"):
        load_planner_config(PARAMS, {"sampling": {"num_sampels": 3}})
    with pytest.raises(ConfigError, match="planner.horizon"):
        load_planner_config(PARAMS, {"horizon": "17"})
    with pytest.raises(ConfigError, match="planner.cost.weights.risk"):
        load_planner_config(PARAMS, {"cost": {"weights": {"risk": -1.0}}})
    with pytest.raises(ConfigError, match="planner.device"):
        load_planner_config(PARAMS, {"device": "gpu"})


def test_empty_target_lane_closed_loop_changes_lane_and_settles():
    planner = IannMppiPlanner(PlannerConfig(device="cpu"))
    states = _closed_loop(planner, 120)  # 36 s
    y = states[:, 1]
    assert y.min() > ROAD.boundary_low_y + 1.0 and y.max() < ROAD.boundary_high_y - 1.0
    on_target = (np.abs(y - 4.0) < 0.5) & (np.abs(states[:, 2]) < 0.05)
    first = int(np.argmax(on_target))
    assert on_target.any() and first * 0.3 < 20.0
    assert on_target[first:].all(), "left the target centreline after reaching it"


def test_vehicle_alongside_keeps_risk_low():
    # The ego has started towards the target lane; a vehicle is right beside it there.
    ego = [0.0, 1.5, 0.08, 2.5]
    alongside = [np.array([0.0, 4.0, 0.0, 2.5])]
    planner = IannMppiPlanner(PlannerConfig(device="cpu"))
    for _ in range(5):
        result = planner.plan(observation(ego, alongside))
    plan_risk = result.cost_breakdown["risk"] / planner.config.cost.weights.risk
    vehicle = torch.tensor([[[[2.5 * 0.3 * (k + 1), 4.0, 0.0, 2.5] for k in range(8)]]])
    merge_controls, _ = planner.spline_prior.track(np.asarray(ego), np.array([4.0]), 2.5)
    merging = bicycle_rollout(torch.tensor(ego), torch.tensor(merge_controls, dtype=torch.float32),
                              0.3, planner.config.bicycle)
    drifting = bicycle_rollout(torch.tensor(ego), torch.zeros(17, 2), 0.3,
                               planner.config.bicycle)[None]
    merge_risk = float(planner.objective.safety(merging, vehicle, _risk_ctx())[0])
    drift_risk = float(planner.objective.safety(drifting, vehicle, _risk_ctx())[0])
    # Measured: plan ~0.040, zero-steering drift ~0.074, spline merge ~0.103.
    assert plan_risk < 0.7 * drift_risk < 0.7 * merge_risk
    assert result.trajectory[:8, 1].max() < 1.7  # it stops closing in on the vehicle


def _risk_ctx():
    return CostContext(0.0, 4.0, 2.5, torch.tensor([0.0, 4.0]), -2.0, 6.0, (4.5, 2.0),
                       torch.tensor([[4.5, 2.0]]))


def test_same_seed_same_command_and_reset_reproduces():
    obs = observation([0.0, 0.2, 0.01, 2.4], [[-8.0, 4.0, 0.0, 2.5], [6.0, 4.0, 0.0, 2.5]])
    a = IannMppiPlanner(PlannerConfig(device="cpu", seed=7))
    b = IannMppiPlanner(PlannerConfig(device="cpu", seed=7))
    ra, rb = a.plan(obs), b.plan(obs)
    assert (ra.steering, ra.acceleration) == (rb.steering, rb.acceleration)
    np.testing.assert_array_equal(ra.controls, rb.controls)
    a.reset()
    assert a.plan(obs).steering == ra.steering
    c = IannMppiPlanner(PlannerConfig(device="cpu", seed=8))
    assert c.plan(obs).steering != ra.steering


def test_result_contents_and_diagnostics():
    vehicles = [[x, 4.0, 0.0, 2.5] for x in (-30.0, -18.0, -9.0, 0.0, 9.0, 18.0, 60.0)]
    planner = IannMppiPlanner(PlannerConfig(device="cpu"))
    result = planner.plan(observation([0.0, 0.0, 0.0, 2.5], vehicles), keep_samples=50)
    assert result.controls.shape == (17, 2) and result.trajectory.shape == (17, 4)
    # Five nearest within 40 m: not the ones at -30 (farther than the others) or +60 m.
    assert sorted(result.vehicle_ids.tolist()) == [1, 2, 3, 4, 5]
    assert result.predicted_vehicles.shape == (5, 8, 4)
    assert set(result.mode_weight_share) == {"left_spline", "right_spline", "nominal"}
    assert result.mode_weight_share["right_spline"] == 0.0  # no lane to the right
    assert abs(sum(result.mode_weight_share.values()) - 1.0) < 1e-5
    assert 1.0 <= result.effective_sample_size <= 1500.0
    assert result.planning_cost == pytest.approx(
        result.total_cost - result.cost_breakdown["risk"] - result.cost_breakdown["collision"],
        rel=1e-4, abs=1e-4)
    assert result.sample_trajectories.shape == (50, 17, 4)
    assert result.solve_time_ms > 0 and result.predictor_name == "cv"


def test_spline_prior_off_puts_every_sample_in_nominal():
    cfg = build_config(PlannerConfig, {"device": "cpu", "sampling": {"use_spline_prior": False}})
    result = IannMppiPlanner(cfg).plan(observation([0.0, 0.0, 0.0, 2.5]))
    assert result.mode_weight_share["nominal"] == pytest.approx(1.0)


def test_missing_lane_gives_its_samples_to_nominal():
    planner = IannMppiPlanner(PlannerConfig(device="cpu"))
    modes = planner._modes(observation([0.0, 0.0, 0.0, 2.5]), 2.5)
    assert {m.name: m.count for m in modes} == {"left_spline": 300, "nominal": 1200}


def test_non_finite_observation_is_rejected():
    obs = observation([0.0, float("nan"), 0.0, 2.5])
    with pytest.raises(InvalidObservation, match="ego_history"):
        IannMppiPlanner(PlannerConfig(device="cpu")).plan(obs)


def test_params_file_wildcard_section_merges_per_key(tmp_path):
    from iann_mppi_ros.core.config import read_ros_params

    path = tmp_path / "p.yaml"
    path.write_text("/**:\n  ros__parameters:\n    planner: {dt: 0.2, horizon: 9}\n"
                    "planner_node:\n  ros__parameters:\n    planner: {horizon: 12}\n")
    assert read_ros_params(path, "planner_node") == {"planner": {"dt": 0.2, "horizon": 12}}


def test_a_predictor_with_a_fixed_horizon_refuses_another_one():
    from iann_mppi_ros.predictors import make_predictor

    student = make_predictor("student")
    assert student.capabilities.prediction_horizon == 8
    with pytest.raises(ValueError, match="prediction_horizon"):
        IannMppiPlanner(PlannerConfig(device="cpu", prediction_horizon=6), student)
    IannMppiPlanner(PlannerConfig(device="cpu", prediction_horizon=6))  # CV: any horizon


def test_executed_plan_evaluation_is_deferred_and_equals_scoring_the_plan_directly():
    vehicles = [[-6.0, 4.0, 0.0, 2.5], [5.0, 4.0, 0.02, 2.4], [3.0, 0.0, 0.0, 2.3]]
    obs = observation([0.0, 0.5, 0.03, 2.5], vehicles)
    planner = IannMppiPlanner(PlannerConfig(device="cpu"))
    result = planner.plan(obs)
    assert result._evaluation is None  # nothing scored before someone asks
    evaluation = result.evaluation
    assert result.evaluation is evaluation and result.evaluate is None  # once, then released
    # The same plan scored by hand in torch float32, K = 1: rollout, CV futures, J.
    ctrl = torch.tensor(result.controls, dtype=torch.float32)[None]
    traj = bicycle_rollout(torch.tensor(obs.ego_history[-1], dtype=torch.float32), ctrl, 0.3,
                           BicycleParams())
    np.testing.assert_allclose(result.trajectory, traj[0].numpy(), atol=1e-4)
    from iann_mppi_ros.core.predictor import constant_velocity
    ids = result.vehicle_ids
    futures = constant_velocity(torch.tensor(obs.vehicle_history[ids, -1], dtype=torch.float32),
                                8, 0.3)[None]
    np.testing.assert_allclose(result.predicted_vehicles, futures[0].numpy(), atol=1e-4)
    ctx = CostContext(x_goal=0.0 + 2.5 * 17 * 0.3, y_goal=4.0, reference_speed=2.5,
                      lane_centers_y=(0.0, 4.0), boundary_low_y=-2.0, boundary_high_y=6.0,
                      ego_size=(4.5, 2.0), vehicle_size=torch.tensor([[4.5, 2.0]] * len(ids)))
    total, terms = planner.objective.breakdown(traj, ctrl, futures, ctx)
    assert result.total_cost == pytest.approx(float(total[0]), rel=1e-4)
    for name, value in terms.items():
        assert result.cost_breakdown[name] == pytest.approx(float(value[0]), rel=1e-4, abs=1e-5)
    assert evaluation.time_ms > 0.0


def test_the_step_runs_in_inference_mode_and_its_caches_serve_callers_outside_it():
    # plan() runs without autograd bookkeeping (its tensors are inference tensors); the caches
    # it fills (the rollout's prefix-sum matrix, J's constants) then serve a caller outside
    # inference mode, with the values a fresh process gets there.
    vehicles = [[-6.0, 4.0, 0.0, 2.5], [5.0, 4.0, 0.02, 2.4]]
    obs = observation([0.0, 0.5, 0.03, 2.5], vehicles)
    planner = IannMppiPlanner(PlannerConfig(device="cpu"))
    result = planner.plan(obs)
    assert planner.mean.is_inference() and not torch.is_inference_mode_enabled()
    controls = torch.tensor(result.controls, dtype=torch.float32)[None]
    ego = torch.tensor(obs.ego_history[-1], dtype=torch.float32)
    traj = bicycle_rollout(ego, controls, 0.3, BicycleParams())
    assert not traj.is_inference()
    ctx = CostContext(x_goal=12.75, y_goal=4.0, reference_speed=2.5, lane_centers_y=(0.0, 4.0),
                      boundary_low_y=-2.0, boundary_high_y=6.0, ego_size=(4.5, 2.0),
                      vehicle_size=torch.tensor([[4.5, 2.0]] * 2))
    total, _ = planner.objective.breakdown(traj, controls, None, ctx)
    total.add_(0.0)  # in place: refused on an inference tensor outside inference mode
    with torch.inference_mode():
        inside = planner.objective.breakdown(bicycle_rollout(ego, controls, 0.3, BicycleParams()),
                                   controls, None, ctx)[0]
    assert torch.equal(total, inside)


def test_contexts_are_the_inputs_of_the_step():
    # What plan() scores with: its considered vehicles, the predictor's input and J's context.
    vehicles = [[-6.0, 4.0, 0.0, 2.5], [5.0, 4.0, 0.02, 2.4], [80.0, 4.0, 0.0, 2.5]]
    obs = observation([0.0, 0.5, 0.03, 2.5], vehicles)
    planner = IannMppiPlanner(PlannerConfig(device="cpu"))
    selected, context, ctx = planner.contexts(obs)
    result = planner.plan(obs)
    np.testing.assert_array_equal(np.asarray(obs.vehicle_ids)[selected], result.vehicle_ids)
    assert len(selected) == 2  # the vehicle 80 m ahead is out of range
    assert context.vehicle_ids == tuple(int(i) for i in result.vehicle_ids)
    np.testing.assert_array_equal(context.vehicle_history.numpy(),
                                  obs.vehicle_history[selected].astype(np.float32))
    assert ctx.x_goal == pytest.approx(0.0 + 2.5 * 17 * 0.3) and ctx.y_goal == 4.0
    assert ctx.vehicle_size is context.vehicle_size


def test_command_does_not_depend_on_whether_the_evaluation_is_read():
    obs = observation([0.0, 0.2, 0.01, 2.4], [[-8.0, 4.0, 0.0, 2.5], [6.0, 4.0, 0.0, 2.5]])
    a = IannMppiPlanner(PlannerConfig(device="cpu", seed=3))
    b = IannMppiPlanner(PlannerConfig(device="cpu", seed=3))
    for _ in range(3):
        ra, rb = a.plan(obs), b.plan(obs)
        _ = ra.cost_breakdown  # only a's evaluation is read
        assert (ra.steering, ra.acceleration) == (rb.steering, rb.acceleration)


def test_a_late_evaluation_with_an_interactive_predictor_equals_an_immediate_one():
    # The evaluation captures its step's inputs: read after the next plan() it is the same.
    from iann_mppi_ros.predictors import make_predictor

    obs = [observation([0.3 * k, 0.3, 0.02, 2.5], [[-6.0 + 0.7 * k, 4.0, 0.0, 2.4],
                                                   [4.0 + 0.7 * k, 4.0, 0.0, 2.5]], step=k)
           for k in range(2)]
    late = IannMppiPlanner(PlannerConfig(device="cpu", seed=2), make_predictor("idm"))
    early = IannMppiPlanner(PlannerConfig(device="cpu", seed=2), make_predictor("idm"))
    first_late = late.plan(obs[0])
    late.plan(obs[1])
    first_early = early.plan(obs[0]).evaluation
    np.testing.assert_allclose(first_late.predicted_vehicles, first_early.predicted_vehicles,
                               atol=1e-5)
    np.testing.assert_allclose(first_late.trajectory, first_early.trajectory)
    assert first_late.cost_breakdown == pytest.approx(first_early.cost_breakdown, rel=1e-9)
