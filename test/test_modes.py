"""The two-mode planner: a yield probability and the futures under yield and under no yield per
(candidate, vehicle), combined per vehicle in J's safety terms (``planner.modes``), and the
IDM predictor's non-learned two modes (``idm_modes``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from planner_helpers import ROAD, observation

from iann_mppi_ros.core.config import ConfigError, build_config
from iann_mppi_ros.core.cost import CostContext, MergeObjective
from iann_mppi_ros.core.fallback_predictor import FallbackPredictor
from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import (
    CostConfig,
    ModesConfig,
    PlannerConfig,
    RiskConfig,
    SamplingConfig,
)
from iann_mppi_ros.core.predictor import (
    ConstantVelocityPredictor,
    ModePrediction,
    PredictionContext,
    PredictorCapabilities,
)
from iann_mppi_ros.core.yield_zones import YieldZoneGeometry
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.predictors.idm_predictor import IdmPredictor

H = 8


def _ctx(n: int) -> CostContext:
    return CostContext(x_goal=10.0, y_goal=4.0, reference_speed=2.5, lane_centers_y=(0.0, 4.0),
                       boundary_low_y=-2.0, boundary_high_y=6.0, ego_size=(4.5, 2.0),
                       vehicle_size=torch.tensor([[4.5, 2.0]] * n))


def _straight(k: int, x0: list[float], y: float, speed: float = 2.5) -> torch.Tensor:
    """``[k, H, 4]``: at ``y``, heading 0, from ``x0[k]`` at ``speed``."""
    t = 0.3 * torch.arange(1, H + 1, dtype=torch.float32)
    out = torch.zeros(k, H, 4)
    out[..., 0] = torch.tensor(x0)[:, None] + speed * t
    out[..., 1] = y
    out[..., 3] = speed
    return out


def _scene(k: int = 3):
    """Three ego candidates on the lane line and two vehicles in the target lane whose two
    modes differ: vehicle 0 is close under yield and far under no yield, vehicle 1 the other
    way round. Returns ego states, controls and the futures ``[2, K, N, H, 4]`` (mode-major)."""
    ego = _straight(k, [0.0, 0.5, 1.0][:k], 2.0)
    close0, far0 = _straight(1, [2.0], 4.0), _straight(1, [-14.0], 4.0)
    close1, far1 = _straight(1, [-3.0], 4.0), _straight(1, [18.0], 4.0)
    yield_f = torch.stack([close0[0], far1[0]])[None].expand(k, -1, -1, -1)
    no_yield_f = torch.stack([far0[0], close1[0]])[None].expand(k, -1, -1, -1)
    return ego, torch.zeros(k, H, 2), torch.stack([yield_f, no_yield_f])


def _alone(objective: MergeObjective, ego, controls, future) -> tuple[torch.Tensor, ...]:
    """(weighted risk, weighted collision) ``[K]`` of one vehicle's one future, J of one
    future per vehicle (the single-future path)."""
    terms = objective.breakdown(ego, controls, future.contiguous(), _ctx(1))[1]
    return terms["risk"], terms["collision"]


def _modes_terms(objective: MergeObjective, ego, controls, futures, p) -> dict:
    both = torch.cat([futures[0], futures[1]], 1)  # [K, 2N, H, 4], mode-major
    return objective.breakdown(ego, controls, both, _ctx(2).for_modes(),
                               yield_probability=p)[1]


@pytest.mark.parametrize("device_resident", [False, True])
def test_expectation_of_the_modes_against_a_hand_computation(device_resident):
    ego, controls, futures = _scene()
    objective = MergeObjective(CostConfig(), device_resident, modes=ModesConfig(enabled=True))
    # c_i(mode) of each vehicle and mode alone: [mode][vehicle] -> (risk, collision) [K]
    alone = [[_alone(objective, ego, controls, futures[m][:, i:i + 1]) for i in range(2)]
             for m in range(2)]
    for m, i in ((0, 0), (1, 1)):  # the close futures cost, the far ones do not
        assert float(alone[m][i][0].min()) > 1.0 and float(alone[m][i][1].min()) > 1.0
        assert float(alone[1 - m][i][0].max()) < 1e-3 and float(alone[1 - m][i][1].max()) == 0
    p = torch.tensor([[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]])
    terms = _modes_terms(objective, ego, controls, futures, p)
    for column, name in enumerate(("risk", "collision")):
        expected = sum(p[:, i] * alone[0][i][column] + (1 - p[:, i]) * alone[1][i][column]
                       for i in range(2))
        torch.testing.assert_close(terms[name], expected, rtol=1e-4, atol=1e-4)
    # p = (0, 1): both vehicles far (no cost); p = (1, 0): both close.
    assert float(terms["risk"][0]) < 1e-3 and float(terms["collision"][0]) == 0.0
    assert float(terms["risk"][1]) > float(alone[0][0][0][1])


@pytest.mark.parametrize(("epsilon", "vehicle0_modes"), [
    (0.2, (0, 1)),  # P(yield) 0.3 >= 0.2: both modes of vehicle 0 count, the worst is yield
    (0.4, (1,)),  # 0.3 < 0.4: only no yield (the more likely) counts for vehicle 0
    (0.9, (1,)),  # above 0.5 only the more likely mode counts
])
@pytest.mark.parametrize("device_resident", [False, True])
def test_chance_constraint_of_the_modes_against_a_hand_computation(epsilon, vehicle0_modes,
                                                                   device_resident):
    ego, controls, futures = _scene()
    objective = MergeObjective(CostConfig(), device_resident,
                               modes=ModesConfig(True, "chance", epsilon))
    alone = [[_alone(objective, ego, controls, futures[m][:, i:i + 1]) for i in range(2)]
             for m in range(2)]
    p = torch.tensor([[0.3, 0.5]] * 3)
    terms = _modes_terms(objective, ego, controls, futures, p)

    def worst(i: int, modes: tuple[int, ...]) -> int:
        totals = [float((alone[m][i][0] + alone[m][i][1])[0]) for m in modes]
        return modes[int(np.argmax(totals))]
    # Vehicle 1 at P(yield) 0.5: both modes count for every epsilon (the tie is both likely).
    chosen = (worst(0, vehicle0_modes), worst(1, (0, 1)))
    assert chosen[1] == 1
    for column, name in enumerate(("risk", "collision")):
        expected = alone[chosen[0]][0][column] + alone[chosen[1]][1][column]
        torch.testing.assert_close(terms[name], expected, rtol=1e-4, atol=1e-4)
    if vehicle0_modes == (0, 1):  # the close future of vehicle 0 is in: it costs
        assert float(terms["collision"].min()) > float(alone[1][1][1].max())


@pytest.mark.parametrize("safety", ["expectation", "chance"])
@pytest.mark.parametrize("steps", [1, 3])
@pytest.mark.parametrize("device_resident", [False, True])
def test_no_yield_steps_count_the_no_yield_mode_over_its_first_steps_only(safety, steps,
                                                                          device_resident):
    """With ``no_yield_steps`` k the two modes score as if the no-yield futures were gone after
    step k (moved 1 km back), the yield futures whole; and the window costs less than the
    whole horizon here (vehicle 1 stays beside the ego under no yield)."""
    ego, controls, futures = _scene()
    windowed = MergeObjective(CostConfig(), device_resident,
                              modes=ModesConfig(True, safety, 0.2, no_yield_steps=steps))
    whole = MergeObjective(CostConfig(), device_resident, modes=ModesConfig(True, safety, 0.2))
    gone = futures.clone()
    gone[1, :, :, steps:, 0] -= 1000.0
    p = torch.tensor([[0.3, 0.6]] * 3)
    got = _modes_terms(windowed, ego, controls, futures, p)
    want = _modes_terms(whole, ego, controls, gone, p)
    for name in ("risk", "collision"):
        torch.testing.assert_close(got[name], want[name], rtol=1e-4, atol=1e-4)
    full = _modes_terms(whole, ego, controls, futures, p)
    assert float((got["risk"] + got["collision"]).sum()) < float(
        (full["risk"] + full["collision"]).sum()) - 1e-3


@pytest.mark.parametrize("modes", [ModesConfig(True), ModesConfig(True, "chance", 0.0),
                                   ModesConfig(True, "chance", 0.3)])
def test_equal_modes_score_as_the_single_future(modes):
    generator = torch.Generator().manual_seed(3)
    ego, controls, futures = _scene()
    ego = ego + 0.3 * torch.randn(ego.shape, generator=generator)
    one = futures[0].contiguous()
    p = torch.rand(3, 2, generator=generator)
    single = MergeObjective(CostConfig()).score(ego, controls, one, _ctx(2))
    objective = MergeObjective(CostConfig(), modes=modes)
    both = objective.score(ego, controls, torch.cat([one, one], 1), _ctx(2).for_modes(),
                           yield_probability=p)
    assert float(single.sum(-1).min()) > 10.0  # the safety terms count here
    torch.testing.assert_close(both, single, rtol=1e-5, atol=1e-4)
    # on the host (the executed plan's evaluation) too
    host = objective.score(ego.double().numpy(), controls.double().numpy(),
                           torch.cat([one, one], 1).double().numpy(),
                           replace(_ctx(2).for_modes(), vehicle_size=np.tile([4.5, 2.0], (4, 1))),
                           yield_probability=p.double().numpy())
    np.testing.assert_allclose(host, single.double().numpy(), rtol=1e-4, atol=1e-3)


def test_mode_futures_must_be_two_per_vehicle():
    ego, controls, futures = _scene()
    with pytest.raises(ValueError, match="not the two modes of 3 vehicles"):
        MergeObjective(CostConfig(), modes=ModesConfig(True)).score(
            ego, controls, torch.cat([futures[0], futures[1]], 1), _ctx(2).for_modes(),
            yield_probability=torch.zeros(3, 3))


def test_expectation_future():
    futures = torch.zeros(2, 4, H, 4)
    futures[:, :2, :, 0] = 10.0  # under yield
    futures[:, 2:, :, 0] = 2.0  # under no yield
    p = torch.tensor([[0.0, 1.0], [0.25, 0.5]])
    x = ModePrediction(p, futures).expectation()[..., 0]
    torch.testing.assert_close(x[..., 0], torch.tensor([[2.0, 10.0], [4.0, 6.0]]))
    single = ModePrediction.single(futures[:, :2])
    assert torch.equal(single.expectation(), futures[:, :2])


# -- configuration ------------------------------------------------------------------------------
def test_modes_config_is_validated_with_the_key_named():
    for values, key in (({"modes": {"chance_epsilon": 1.5}}, "planner.modes.chance_epsilon"),
                        ({"modes": {"safety": "cvar"}}, "planner.modes.safety"),
                        ({"modes": {"no_yield_steps": -1}}, "planner.modes.no_yield_steps"),
                        ({"modes": {"enabled": True}, "risk": {"samples": 4}},
                         "planner.modes.enabled")):
        with pytest.raises(ConfigError) as err:
            build_config(PlannerConfig, values, prefix="planner")
        assert err.value.key == key
    config = build_config(PlannerConfig, {"modes": {"enabled": True, "safety": "chance"}},
                          prefix="planner")
    assert config.modes == ModesConfig(True, "chance", 0.1)
    assert PlannerConfig().modes.enabled is False
    assert RiskConfig().samples == 1


SMALL = PlannerConfig(device="cpu", sampling=SamplingConfig(num_samples=256,
                                                            samples_per_spline=32))
MODES = replace(SMALL, modes=ModesConfig(enabled=True))


def test_a_predictor_without_modes_is_refused():
    for predictor in (None, ConstantVelocityPredictor(), FallbackPredictor(make_predictor("cv"))):
        with pytest.raises(ConfigError) as err:
            IannMppiPlanner(MODES, predictor)
        assert err.value.key == "modes.enabled" and "predict_modes" in str(err.value)
    IannMppiPlanner(MODES, make_predictor("idm_modes"))  # declares modes


# -- the IDM predictor's two modes --------------------------------------------------------------
def _idm_scene():
    """One vehicle at x = 0 in the target lane (y = 4) at 2.5 m/s, and three candidates: cut in
    ahead of it (forced zone), push toward its lane from the source lane beside it (0.37 m/s
    laterally, short of the line), keep the source lane."""
    history = torch.zeros(1, 8, 4)
    history[..., 0] = 2.5 * 0.3 * torch.arange(-7, 1, dtype=torch.float32)
    history[..., 1] = 4.0
    history[..., 3] = 2.5
    context = PredictionContext(torch.zeros(8, 4), history, torch.tensor([[4.5, 2.0]]),
                                (4.5, 2.0), ROAD, 0.3, (0,), 0)
    cut_in = _straight(1, [7.0], 4.0)
    push = _straight(1, [4.0], 1.0)
    push[..., 2] = 0.15  # heading toward the lane: 2.5 sin(0.15) = 0.37 m/s
    keep = _straight(1, [4.0], 0.0)
    return context, torch.cat([cut_in, push, keep])


def test_idm_modes_probability_from_the_zones():
    context, ego = _idm_scene()
    predictor = IdmPredictor(zones=YieldZoneGeometry().active_push(0.2), yield_probability=0.3)
    modes = predictor.predict_modes(context, ego)
    torch.testing.assert_close(modes.yield_probability, torch.tensor([[1.0], [0.3], [0.0]]))
    assert modes.futures.shape == (3, 2, H, 4)
    # a slower push (below the 0.2 m/s threshold) is no push: no yield expected
    slow = ego.clone()
    slow[1, :, 2] = 0.05  # 0.125 m/s
    assert float(predictor.predict_modes(context, slow).yield_probability[1, 0]) == 0.0
    # The shipped two-mode baseline: 0.5 where it pushes.
    shipped = make_predictor("idm_modes")
    assert shipped.name == "idm_modes" and shipped.capabilities.modes
    assert shipped.predict_modes(context, ego).yield_probability[:, 0].tolist() == [1.0, 0.5, 0.0]


def test_idm_yield_future_brakes_behind_the_ego_and_no_yield_future_does_not():
    context, ego = _idm_scene()
    predictor = IdmPredictor(zones=YieldZoneGeometry().active_push(0.2), yield_probability=0.3)
    modes = predictor.predict_modes(context, ego)
    speed_yield, speed_no_yield = modes.futures[:, 0, :, 3], modes.futures[:, 1, :, 3]
    # The push beside it: under yield it falls back behind the ego, under no yield it keeps
    # its speed.
    assert float(speed_yield[1, -1]) < 2.5 - 1.0
    torch.testing.assert_close(speed_no_yield[1], torch.full((H,), 2.5), rtol=0, atol=1e-3)
    # The cut-in 3.5 m ahead: the forced zone applies to every driver, so both futures brake.
    assert float(speed_yield[0, -1]) < 2.5 - 0.5
    torch.testing.assert_close(modes.futures[0, 0], modes.futures[0, 1])
    # Lane keeping: no zone, the two futures are the same, at constant speed.
    torch.testing.assert_close(modes.futures[2, 0], modes.futures[2, 1])
    torch.testing.assert_close(speed_no_yield[2], torch.full((H,), 2.5), rtol=0, atol=1e-3)
    # The yield future is IDM's own prediction (the always-yield reading).
    torch.testing.assert_close(modes.futures[:, :1], predictor.predict(context, ego))
    expectation = modes.expectation()
    assert torch.equal(expectation[0], modes.futures[0, :1])  # p = 1: the yield future
    torch.testing.assert_close(expectation[1], 0.3 * modes.futures[1, :1]
                               + 0.7 * modes.futures[1, 1:])


def test_idm_modes_seen_yield_rule():
    """``seen_yield_decel``: a vehicle seen braking with the pushing ego in its zone is taken
    to be yielding already (p = 1 for the candidates in its zone: here all three, which start
    from the pushing ego); without the braking, or without the option, the configured
    probability."""
    context, ego = _idm_scene()
    pushing = torch.tensor([4.0, 1.0, 0.15, 2.5]).expand(8, 4).clone()
    braking = context.vehicle_history.clone()
    braking[0, -1, 3] = 2.5 - 0.3 * 0.6  # 0.6 m/s^2 over the last step
    zones = YieldZoneGeometry().active_push(0.2)
    seen = IdmPredictor(zones=zones, yield_probability=0.3, seen_yield_decel=0.3)
    for history, expected in ((braking, 1.0), (context.vehicle_history, 0.3)):
        scene = replace(context, ego_history=pushing, vehicle_history=history)
        p = seen.predict_modes(scene, ego).yield_probability[:, 0]
        assert p.tolist() == pytest.approx([expected] * 3)
    scene = replace(context, ego_history=pushing, vehicle_history=braking)
    plain = IdmPredictor(zones=zones, yield_probability=0.3).predict_modes(scene, ego)
    assert plain.yield_probability[:, 0].tolist() == pytest.approx([0.3] * 3)
    # The ego far ahead now (not in the braking vehicle's zone): no yield under way.
    far = replace(scene, ego_history=torch.tensor([40.0, 0.0, 0.0, 2.5]).expand(8, 4))
    p = seen.predict_modes(far, ego).yield_probability[:, 0]
    assert p.tolist() == pytest.approx([1.0, 0.3, 0.0])


# -- the planner --------------------------------------------------------------------------------
class SingleAsModes:
    """Constant velocity declared as two equal modes (probability ``p`` of a yield)."""

    name = "cv-modes"
    capabilities = PredictorCapabilities(interactive=False, modes=True)

    def __init__(self, p: float) -> None:
        self.p = p
        self.cv = ConstantVelocityPredictor()

    def predict(self, context, ego_futures):
        return self.cv.predict(context, ego_futures)

    def predict_modes(self, context, ego_futures):
        one = self.cv.predict(context, ego_futures)
        return ModePrediction(torch.full(one.shape[:2], self.p), torch.cat([one, one], 1))


SCENE = ([0.0, 1.0, 0.05, 2.5], [[3.0, 4.0, 0.0, 2.5], [-5.0, 4.0, 0.0, 2.5],
                                 [11.0, 4.0, 0.0, 2.5]])


def _commands(planner: IannMppiPlanner, steps: int = 3) -> list[tuple]:
    planner.reset(0)
    out = []
    for step in range(steps):
        ego, vehicles = SCENE
        ego = [ego[0] + 0.75 * step, *ego[1:]]
        vehicles = [[v[0] + 0.75 * step, *v[1:]] for v in vehicles]
        result = planner.plan(observation(ego, vehicles, step=step))
        out.append((result.steering, result.acceleration, result.best_sample_cost,
                    result.total_cost))
    return out


def test_modes_disabled_is_the_single_future_planner_bit_for_bit():
    """``modes.enabled: false`` with a two-mode predictor and the other modes settings set:
    the same commands, costs and evaluation as the plain IDM predictor, bit for bit."""
    plain = _commands(IannMppiPlanner(SMALL, IdmPredictor()))
    off = replace(SMALL, modes=ModesConfig(enabled=False, safety="chance", chance_epsilon=0.7))
    assert _commands(IannMppiPlanner(off, IdmPredictor(yield_probability=0.9))) == plain
    # ... and the modes do change the plan once enabled (this scene pushes into a zone).
    assert _commands(IannMppiPlanner(MODES, IdmPredictor(yield_probability=0.5))) != plain


@pytest.mark.parametrize("modes", [ModesConfig(True), ModesConfig(True, "chance", 0.2)])
def test_planner_with_equal_modes_plans_as_with_the_single_future(modes):
    single = _commands(IannMppiPlanner(SMALL, ConstantVelocityPredictor()))
    both = _commands(IannMppiPlanner(replace(SMALL, modes=modes), SingleAsModes(0.4)))
    np.testing.assert_allclose(np.asarray(both), np.asarray(single), rtol=1e-4, atol=1e-5)


def test_executed_plan_is_scored_against_its_modes_and_reports_their_expectation():
    predictor = IdmPredictor(yield_probability=0.5)
    planner = IannMppiPlanner(replace(SMALL, modes=ModesConfig(True, "chance", 0.2)), predictor)
    ego, vehicles = SCENE
    obs = observation(ego, vehicles)
    result = planner.plan(obs)
    _, context, cost_ctx = planner.contexts(obs)
    plan = torch.tensor(result.trajectory[:H], dtype=torch.float32)[None]
    modes = predictor.predict_modes(context, plan)
    np.testing.assert_allclose(result.predicted_vehicles, modes.expectation()[0].numpy(),
                               atol=1e-4)
    total, terms = planner.objective.breakdown(
        torch.tensor(result.trajectory, dtype=torch.float32)[None],
        torch.tensor(result.controls, dtype=torch.float32)[None], modes.futures,
        cost_ctx.for_modes(), yield_probability=modes.yield_probability)
    assert result.total_cost == pytest.approx(float(total[0]), rel=1e-4)
    for name in ("risk", "collision"):
        assert result.cost_breakdown[name] == pytest.approx(float(terms[name][0]), rel=1e-4,
                                                            abs=1e-5)


def test_no_vehicles_plans_without_predicting():
    planner = IannMppiPlanner(MODES, make_predictor("idm_modes"))
    result = planner.plan(observation([0.0, 0.0, 0.0, 2.5]))
    assert np.isfinite(result.total_cost) and result.predicted_vehicles is None


# -- closed loop, through iann-mppi eval's episode runner -----------------------------------------
def test_two_mode_idm_planner_merges_in_sticky_traffic_without_collision():
    """The two-mode planner with ``idm_modes`` in the sticky-yield traffic (the probabilistic
    drivers' ``yield_model: sticky``, its calibrated p = 0.3, T = 0.2 m/s), seeds 0-1 through
    the episode runner of ``iann-mppi eval``: no collision, and a merge on at least one seed
    (seed 1 merges, seed 0 runs to the time limit at the time of writing)."""
    from iann_mppi_ros.core.config import config_to_dict
    from iann_mppi_ros.core.planner_config import load_planner_config
    from iann_mppi_ros.tools.eval.episodes import EpisodeTask, run_task
    from iann_mppi_ros.tools.paths import default_params

    config = load_planner_config(default_params("planner.yaml"), {"modes": {"enabled": True}})
    sticky = (("scenario.behaviors.probabilistic.yield_model", "sticky"),)
    rows = [run_task(EpisodeTask(seed, "probabilistic", "idm_modes", True, config_to_dict(config),
                                 str(default_params("sim.yaml")), sticky)) for seed in (0, 1)]
    assert [row["collision"] for row in rows] == [0, 0]
    assert sum(row["success"] for row in rows) >= 1, rows
    assert all(row["termination_reason"] in ("merged", "time_limit") for row in rows)
