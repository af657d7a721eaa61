"""FallbackPredictor: the primary answers when it can, constant velocity when it cannot."""

from __future__ import annotations

import torch
from planner_helpers import observation, prediction_context

from iann_mppi_ros.core.fallback_predictor import FallbackPredictor, PredictorUnavailable
from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import PlannerConfig, SamplingConfig
from iann_mppi_ros.core.predictor import (
    ConstantVelocityPredictor,
    PredictionContext,
    PredictorCapabilities,
)


class Scripted:
    """A primary whose next answer the test chooses: 'ok', 'raise', 'nan' or 'shape'."""

    name = "scripted"
    capabilities = PredictorCapabilities(interactive=True)

    def __init__(self) -> None:
        self.mode = "ok"
        self.cv = ConstantVelocityPredictor()

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        if self.mode == "raise":
            raise PredictorUnavailable("service down")
        out = self.cv.predict(context, ego_futures).clone() + 1.0  # distinguishable from cv
        if self.mode == "nan":
            out[0, 0, 0, 0] = float("nan")
        if self.mode == "shape":
            out = out[:, :, :-1]
        return out


def test_primary_answer_passes_and_failures_fall_back_with_a_reason() -> None:
    primary = Scripted()
    guard = FallbackPredictor(primary)
    ctx, ego = prediction_context(), torch.zeros(5, 8, 4)
    cv = ConstantVelocityPredictor().predict(ctx, ego)
    assert torch.equal(guard.predict(ctx, ego), cv + 1.0)
    assert guard.take_reasons() == [] and guard.name == "scripted"
    for mode, reason in (("raise", "service down"), ("nan", "NaN"), ("shape", "shape")):
        primary.mode = mode
        assert torch.equal(guard.predict(ctx, ego), cv)
        reasons = guard.take_reasons()
        assert len(reasons) == 1 and reason in reasons[0]
        assert guard.name.startswith("cv (fallback")
    primary.mode = "ok"  # recovers on the next call
    assert torch.equal(guard.predict(ctx, ego), cv + 1.0) and guard.take_reasons() == []


def test_planner_plans_through_a_failing_predictor() -> None:
    primary = Scripted()
    primary.mode = "raise"
    config = PlannerConfig(device="cpu", sampling=SamplingConfig(num_samples=64,
                                                                 samples_per_spline=8))
    guard = FallbackPredictor(primary)
    result = IannMppiPlanner(config, guard).plan(
        observation([0.0, 0.0, 0.0, 2.5], vehicles=[[8.0, 4.0, 0.0, 2.5]]))
    assert result.predictor_name.startswith("cv (fallback")
    assert guard.take_reasons()  # the node turns this into STATUS_FALLBACK_PREDICTOR


class Remote(Scripted):
    """A primary that works elsewhere: ``submit`` sends, the returned callable answers."""

    capabilities = PredictorCapabilities(interactive=True, submits=True)

    def __init__(self) -> None:
        super().__init__()
        self.events: list[str] = []
        self.submit_mode = "ok"

    def submit(self, context: PredictionContext, ego_futures: torch.Tensor):
        self.events.append("sent")
        if self.submit_mode == "raise":
            raise PredictorUnavailable("not available")

        def answer() -> torch.Tensor:
            self.events.append("answered")
            return self.predict(context, ego_futures)
        return answer


def test_submitted_answers_get_the_same_checks_and_fallback_when_taken() -> None:
    primary = Remote()
    guard = FallbackPredictor(primary)
    ctx, ego = prediction_context(), torch.zeros(5, 8, 4)
    cv = ConstantVelocityPredictor().predict(ctx, ego)
    pending = guard.submit(ctx, ego)
    assert primary.events == ["sent"]  # out, not yet waited for
    assert torch.equal(pending(), cv + 1.0) and guard.take_reasons() == []
    assert primary.events == ["sent", "answered"]
    for mode, reason in (("raise", "service down"), ("nan", "NaN"), ("shape", "shape")):
        primary.mode = mode
        assert torch.equal(guard.submit(ctx, ego)(), cv)
        reasons = guard.take_reasons()
        assert len(reasons) == 1 and reason in reasons[0]
    primary.mode, primary.submit_mode = "ok", "raise"  # the send itself fails
    assert torch.equal(guard.submit(ctx, ego)(), cv)
    assert "not available" in guard.take_reasons()[0]


def test_planner_sends_the_request_before_the_prediction_free_cost_and_plans_the_same() -> None:
    config = PlannerConfig(device="cpu", sampling=SamplingConfig(num_samples=64,
                                                                 samples_per_spline=8))
    obs = observation([0.0, 0.0, 0.0, 2.5], vehicles=[[8.0, 4.0, 0.0, 2.5]])
    remote, local = Remote(), Scripted()
    planner = IannMppiPlanner(config, FallbackPredictor(remote))
    prepare = planner.objective.prepare

    def prepare_logged(*args):
        remote.events.append("prepare")
        return prepare(*args)
    planner.objective.prepare = prepare_logged
    result = planner.plan(obs)
    assert remote.events == ["sent", "prepare", "answered"]
    # Bit for bit what the same model gives when called in place.
    reference = IannMppiPlanner(config, FallbackPredictor(local)).plan(obs)
    assert (result.steering, result.acceleration) == (reference.steering, reference.acceleration)
    assert result.best_sample_cost == reference.best_sample_cost
