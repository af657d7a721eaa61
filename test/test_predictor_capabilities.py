"""Predictor capabilities: declared once, kept by every wrapper (issue 26 item 3).

The planner and the nodes read ``predictor.capabilities`` (horizon, history shape,
interactivity, scenarios, submit, encode) and never look for attributes. Each wrapper builds its
own from the wrapped predictor's, so wrapping, and wrapping a wrapper, loses nothing.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from planner_helpers import observation, prediction_context

from iann_mppi_ros.core.config import ConfigError
from iann_mppi_ros.core.fallback_predictor import FallbackPredictor, PredictorUnavailable
from iann_mppi_ros.core.planner import IannMppiPlanner, InvalidObservation
from iann_mppi_ros.core.planner_config import PlannerConfig, RiskConfig, SamplingConfig
from iann_mppi_ros.core.predictor import (
    ConstantVelocityPredictor,
    ModePrediction,
    PredictionContext,
    PredictorCapabilities,
    check_capabilities,
    submit_prediction,
)
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.predictors.speed_scaled import SpeedScaledPredictor

FULL = PredictorCapabilities(interactive=True, prediction_horizon=8, history_steps=8,
                             sample_period_s=0.3, noise_size=4, submits=True, encodes=True,
                             modes=True)
SMALL = PlannerConfig(device="cpu", sampling=SamplingConfig(num_samples=64,
                                                            samples_per_spline=8))


class Everything:
    """Declares every capability; its answers are constant velocity (+ scenario s, so the S
    futures differ), and it records which protocol was used."""

    name = "everything"
    capabilities = FULL

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.fail = False
        self.cv = ConstantVelocityPredictor()

    def _cv(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        if self.fail:
            raise PredictorUnavailable("model down")
        return self.cv.predict(context, ego_futures).clone()

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        self.calls.append("predict")
        return self._cv(context, ego_futures)

    def predict_scenarios(self, context: PredictionContext, ego_futures: torch.Tensor,
                          noise: torch.Tensor) -> torch.Tensor:
        self.calls.append("predict_scenarios")
        one = self._cv(context, ego_futures)
        offsets = torch.arange(noise.shape[0], dtype=one.dtype).repeat_interleave(
            context.num_vehicles)  # row s * N + i: + s metres in y
        out = one.repeat(1, noise.shape[0], 1, 1)
        out[..., 1] += offsets[None, :, None]
        return out

    def predict_modes(self, context: PredictionContext,
                      ego_futures: torch.Tensor) -> ModePrediction:
        """Yield: constant velocity; no yield: 1 m over; P(yield) 0.25."""
        self.calls.append("predict_modes")
        one = self._cv(context, ego_futures)
        other = one.clone()
        other[..., 1] += 1.0
        return ModePrediction(torch.full(one.shape[:2], 0.25), torch.cat([one, other], 1))

    def submit(self, context: PredictionContext, ego_futures: torch.Tensor):
        self.calls.append("submit")
        return lambda: self._cv(context, ego_futures)

    def encode(self, context: PredictionContext, device: torch.device) -> str:
        self.calls.append("encode")
        return "encoded"


WRAPPERS = {
    "fallback": (FallbackPredictor, {}),
    "speed_scaled": (SpeedScaledPredictor, {"encodes": False}),
    "fallback(speed_scaled)": (lambda p: FallbackPredictor(SpeedScaledPredictor(p)),
                               {"encodes": False}),
    "speed_scaled(fallback)": (lambda p: SpeedScaledPredictor(FallbackPredictor(p)),
                               {"encodes": False}),
    "fallback(fallback)": (lambda p: FallbackPredictor(FallbackPredictor(p)), {}),
}


@pytest.mark.parametrize("wrap", WRAPPERS)
@pytest.mark.parametrize("inner", [
    FULL,
    PredictorCapabilities(interactive=False),
    PredictorCapabilities(interactive=True, history_steps=6, sample_period_s=0.1),
    dataclasses.replace(FULL, noise_size=0, submits=False, encodes=False),
], ids=["everything", "cv-like", "other-history", "deterministic"])
def test_every_wrapper_keeps_every_capability(wrap: str, inner: PredictorCapabilities) -> None:
    make, dropped = WRAPPERS[wrap]
    primary = Everything()
    primary.capabilities = inner
    wrapped = make(primary)
    expected = dataclasses.replace(inner, **{k: v for k, v in dropped.items()
                                             if getattr(inner, k)})
    assert wrapped.capabilities == expected
    assert check_capabilities(wrapped) == expected  # and it implements what it declares


@pytest.mark.parametrize("wrap", WRAPPERS)
def test_a_wrapper_uses_the_declared_protocols_of_what_it_wraps(wrap: str) -> None:
    primary = Everything()
    wrapped = WRAPPERS[wrap][0](primary)
    ctx, ego = prediction_context(), torch.zeros(5, 8, 4)  # the scene stands still: speed scale 1
    cv = ConstantVelocityPredictor().predict(ctx, ego)
    assert torch.equal(submit_prediction(wrapped, ctx, ego)(), cv)
    assert primary.calls == ["submit"]  # the request went out through the wrapper
    sampled = wrapped.predict_scenarios(ctx, ego, torch.zeros(3, 2, 4))
    assert sampled.shape == (5, 6, 8, 4) and primary.calls[-1] == "predict_scenarios"
    torch.testing.assert_close(sampled[:, 4:, :, 1] - sampled[:, :2, :, 1],
                               torch.full((5, 2, 8), 2.0))  # scenario 2 is 2 m over
    modes = wrapped.predict_modes(ctx, ego)
    assert primary.calls[-1] == "predict_modes" and modes.futures.shape == (5, 4, 8, 4)
    assert torch.equal(modes.yield_probability, torch.full((5, 2), 0.25))
    torch.testing.assert_close(modes.futures[:, 2:, :, 1] - modes.futures[:, :2, :, 1],
                               torch.full((5, 2, 8), 1.0))
    # The single future: 0.25 of the way from the no-yield future to the yield future.
    torch.testing.assert_close(modes.expectation()[..., 1], cv[..., 1] + 0.75)


def test_speed_scaled_scenarios_and_submit_go_through_the_compression() -> None:
    """A fast scene: the inner predictor sees it compressed and its answers come back; for
    constant velocity, which commutes with the compression, that is constant velocity again."""
    ctx, ego = prediction_context(), torch.zeros(5, 8, 4)
    ctx.vehicle_history[..., 3] = 10.0
    ego[..., 3] = 10.0
    ego[..., 0] = 3.0 * torch.arange(1, 9, dtype=torch.float32)
    primary = Everything()
    wrapped = SpeedScaledPredictor(primary)
    assert wrapped.scale_factor(ctx) < 1.0
    cv = ConstantVelocityPredictor().predict(ctx, ego)
    torch.testing.assert_close(wrapped.submit(ctx, ego)(), cv, rtol=0, atol=1e-4)
    sampled = wrapped.predict_scenarios(ctx, ego, torch.zeros(2, 2, 4))
    torch.testing.assert_close(sampled[:, :2], cv, rtol=0, atol=1e-4)
    torch.testing.assert_close(sampled[:, 2:, :, 1], cv[..., 1] + 1.0, rtol=0, atol=1e-4)
    modes = wrapped.predict_modes(ctx, ego)
    torch.testing.assert_close(modes.futures[:, :2], cv, rtol=0, atol=1e-4)
    torch.testing.assert_close(modes.futures[:, 2:, :, 1], cv[..., 1] + 1.0, rtol=0, atol=1e-4)
    assert torch.equal(modes.yield_probability, torch.full((5, 2), 0.25))


def test_fallback_for_a_failed_scenarios_call_is_cv_once_per_scenario_and_reported() -> None:
    primary = Everything()
    guard = FallbackPredictor(primary)
    ctx, ego = prediction_context(), torch.zeros(5, 8, 4)
    cv = ConstantVelocityPredictor().predict(ctx, ego)
    assert guard.predict_scenarios(ctx, ego, torch.zeros(3, 2, 4)).shape == (5, 6, 8, 4)
    assert guard.take_reasons() == [] and guard.name == "everything"
    primary.fail = True
    futures = guard.predict_scenarios(ctx, ego, torch.zeros(3, 2, 4))
    assert futures.shape == (5, 6, 8, 4)
    for s in range(3):  # row s * N + i is vehicle i in scenario s
        assert torch.equal(futures[:, 2 * s: 2 * s + 2], cv)
    reasons = guard.take_reasons()
    assert len(reasons) == 1 and "model down" in reasons[0]
    assert guard.name == "cv (fallback for everything)"
    primary.fail = False  # a wrong shape is a failure too: S * N rows are expected
    primary.predict_scenarios = lambda c, e, noise: ConstantVelocityPredictor().predict(c, e)
    assert torch.equal(guard.predict_scenarios(ctx, ego, torch.zeros(3, 2, 4))[:, 4:], cv)
    assert "expected (5, 6, 8, 4)" in guard.take_reasons()[0]


def test_fallback_for_a_failed_modes_call_is_cv_in_both_modes_and_reported() -> None:
    primary = Everything()
    guard = FallbackPredictor(primary)
    ctx, ego = prediction_context(), torch.zeros(5, 8, 4)
    cv = ConstantVelocityPredictor().predict(ctx, ego)
    assert guard.predict_modes(ctx, ego).futures.shape == (5, 4, 8, 4)
    assert guard.take_reasons() == []
    primary.fail = True
    modes = guard.predict_modes(ctx, ego)
    assert torch.equal(modes.futures[:, :2], cv) and torch.equal(modes.futures[:, 2:], cv)
    assert torch.equal(modes.yield_probability, torch.zeros(5, 2))
    assert "model down" in guard.take_reasons()[0]
    primary.fail = False  # a probability outside [0, 1] (or NaN) is a failure too
    for bad in (1.5, float("nan")):
        primary.predict_modes = lambda c, e, bad=bad: ModePrediction(
            torch.full((5, 2), bad), torch.cat([cv, cv], 1))
        assert torch.equal(guard.predict_modes(ctx, ego).yield_probability, torch.zeros(5, 2))
        assert "outside [0, 1]" in guard.take_reasons()[0]
    primary.predict_modes = lambda c, e: ModePrediction(torch.zeros(5, 3), torch.cat([cv, cv], 1))
    guard.predict_modes(ctx, ego)
    assert "yield probabilities of shape (5, 3), expected (5, 2)" in guard.take_reasons()[0]


def test_declarations_are_checked_once() -> None:
    class Undeclared:
        name = "old-style"
        interactive = True

        def predict(self, context, ego_futures):
            return ego_futures

    with pytest.raises(TypeError, match="'old-style' declares no capabilities"):
        IannMppiPlanner(SMALL, Undeclared())
    liar = Undeclared()
    liar.capabilities = PredictorCapabilities(interactive=True, submits=True)
    with pytest.raises(TypeError, match="declares submits but has no submit"):
        FallbackPredictor(liar)
    with pytest.raises(ValueError, match="noise_size"):
        PredictorCapabilities(interactive=True, noise_size=-1)


# -- through the planner, with the shipped models ------------------------------------------------
def test_planner_plans_risk_scenarios_through_the_fallback_wrapper_as_without_it() -> None:
    """planner_node wraps its predictor in FallbackPredictor: with risk.samples > 1 the
    wrapped stochastic student was refused (ConfigError 'risk.samples'); now it plans exactly
    what the bare model plans."""
    config = dataclasses.replace(SMALL, risk=RiskConfig(samples=4, aggregate="cvar"))
    obs = observation([0.0, 0.0, 0.0, 2.5], vehicles=[[6.0, 4.0, 0.0, 2.5],
                                                      [-6.0, 4.0, 0.0, 2.5]])
    bare = IannMppiPlanner(config, make_predictor("student_stochastic")).plan(obs)
    guard = FallbackPredictor(make_predictor("student_stochastic"))
    wrapped = IannMppiPlanner(config, guard).plan(obs)
    assert guard.take_reasons() == [] and wrapped.predictor_name == "student_stochastic"
    assert (wrapped.steering, wrapped.acceleration) == (bare.steering, bare.acceleration)
    assert wrapped.best_sample_cost == bare.best_sample_cost
    np.testing.assert_array_equal(wrapped.controls, bare.controls)
    with pytest.raises(ConfigError, match="risk.samples"):  # still: one future per candidate
        IannMppiPlanner(config, FallbackPredictor(make_predictor("student")))


@pytest.mark.parametrize("wrap", [SpeedScaledPredictor, FallbackPredictor,
                                  lambda p: FallbackPredictor(SpeedScaledPredictor(p))])
def test_wrapped_student_keeps_its_training_shape_checks(wrap) -> None:
    wrapped = wrap(make_predictor("student"))
    with pytest.raises(ConfigError, match="trained on histories 0.3 s apart, not 0.2 s"):
        IannMppiPlanner(dataclasses.replace(SMALL, dt=0.2), wrapped)
    with pytest.raises(ConfigError, match="predicts 8 steps"):
        IannMppiPlanner(dataclasses.replace(SMALL, prediction_horizon=6), wrapped)
    planner = IannMppiPlanner(SMALL, wrapped)
    obs = observation([0.0, 0.0, 0.0, 2.5], vehicles=[[8.0, 4.0, 0.0, 2.5]])
    short = dataclasses.replace(obs, ego_history=obs.ego_history[-6:],
                                vehicle_history=obs.vehicle_history[:, -6:])
    with pytest.raises(InvalidObservation, match="trained on 8-row histories, not 6"):
        planner.plan(short)


def test_service_client_declares_submit_and_its_wrapper_keeps_it(ros_context) -> None:
    pytest.importorskip("iann_mppi_msgs.srv")
    from iann_mppi_ros.ros.service_predictor import ServicePredictor

    client = ServicePredictor("predict_batch_capabilities", context=ros_context)
    try:
        expected = PredictorCapabilities(interactive=True, submits=True)
        assert client.capabilities == expected
        for wrapped in (FallbackPredictor(client), SpeedScaledPredictor(client),
                        FallbackPredictor(SpeedScaledPredictor(client))):
            assert check_capabilities(wrapped) == expected
        with pytest.raises(ConfigError, match="risk.samples"):  # no noise over PredictBatch
            IannMppiPlanner(dataclasses.replace(SMALL, risk=RiskConfig(samples=4)),
                            FallbackPredictor(client))
    finally:
        client.close()
