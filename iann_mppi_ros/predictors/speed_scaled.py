"""A predictor run on a longitudinally compressed copy of the scene (speed normalization).

The neural predictors were trained on the simulator's 0.5-4.5 m/s traffic. For a faster scene,
:class:`SpeedScaledPredictor` scales every longitudinal quantity by ``alpha = reference_speed /
scene speed`` (at most 1: slower scenes are left alone): positions ``x -> alpha x``, velocity
vectors ``(v_x, v_y) -> (alpha v_x, v_y)`` (so heading and speed change accordingly), vehicle
lengths ``-> alpha length``; lateral positions, widths, the road and ``dt`` are kept. Time
headways (gap / speed) are unchanged by it, and a constant-velocity prediction commutes with it
exactly. The inner predictor predicts the compressed scene and its futures are mapped back.
The scene speed is the mean current speed of the ego and the context's vehicles. Frozen
before any result was looked at: ``reference_speed`` = 2.5 m/s, the simulator's ego reference
speed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar, cast

import torch

from iann_mppi_ros.core.bicycle_model import PSI, V, X
from iann_mppi_ros.core.predictor import (
    ModePrediction,
    ModePredictor,
    PendingPrediction,
    PredictionContext,
    Predictor,
    ScenarioPredictor,
    SubmittingPredictor,
    check_capabilities,
)

REFERENCE_SPEED = 2.5  # [m/s]
T = TypeVar("T")


def scale_states(states: torch.Tensor, alpha: float) -> torch.Tensor:
    """``[..., 4]`` states with x and the velocity's x component scaled by ``alpha``."""
    out = states.clone()
    vx = states[..., V] * torch.cos(states[..., PSI]) * alpha
    vy = states[..., V] * torch.sin(states[..., PSI])
    out[..., X] = states[..., X] * alpha
    out[..., PSI] = torch.atan2(torch.sin(states[..., PSI]),
                                alpha * torch.cos(states[..., PSI]))
    out[..., V] = torch.hypot(vx, vy)
    return out


class SpeedScaledPredictor:
    """``inner`` on the scene compressed to ``reference_speed`` (see the module doc).

    Its capabilities are the inner predictor's (the compression keeps ``dt``, the history's
    rows and the horizon, so the planner's checks of them still apply), scenarios, modes and
    ``submit`` included, all through the same compression (a mode's yield probability is the
    inner predictor's, unchanged); only ``encodes`` is dropped: the
    compressed context is a new object each call, so an encoding made ahead for the caller's
    context would never be found.
    """

    def __init__(self, inner: Predictor, reference_speed: float = REFERENCE_SPEED) -> None:
        if reference_speed <= 0.0:
            raise ValueError(f"reference_speed must be > 0, got {reference_speed}")
        self.inner = inner
        self.reference_speed = reference_speed
        self.name = f"{inner.name}-speed-scaled"
        self.capabilities = check_capabilities(inner).forwarded(encodes=False)

    def scale_factor(self, context: PredictionContext) -> float:
        speeds = torch.cat([context.ego_history[-1:, V], context.vehicle_history[:, -1, V]])
        scene = float(speeds.mean())
        return min(1.0, self.reference_speed / scene) if scene > 0.0 else 1.0

    def scaled_context(self, context: PredictionContext, alpha: float) -> PredictionContext:
        """``context`` compressed by ``alpha`` (positions, velocities' x, lengths)."""
        sizes = context.vehicle_size.clone()
        sizes[:, 0] = sizes[:, 0] * alpha
        return PredictionContext(
            ego_history=scale_states(context.ego_history, alpha),
            vehicle_history=scale_states(context.vehicle_history, alpha),
            vehicle_size=sizes, ego_size=(context.ego_size[0] * alpha, context.ego_size[1]),
            road=context.road, dt=context.dt, vehicle_ids=context.vehicle_ids,
            step=context.step)

    def _compressed(self, context: PredictionContext, ego_futures: torch.Tensor,
                    call: Callable[[PredictionContext, torch.Tensor], T]) -> tuple[T, float]:
        """``call`` on the compressed scene (the caller's own when alpha is 1), and alpha."""
        alpha = self.scale_factor(context)
        if alpha == 1.0:
            return call(context, ego_futures), alpha
        return call(self.scaled_context(context, alpha), scale_states(ego_futures, alpha)), alpha

    @staticmethod
    def _restored(predicted: torch.Tensor, alpha: float) -> torch.Tensor:
        return predicted if alpha == 1.0 else scale_states(predicted, 1.0 / alpha)

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        predicted, alpha = self._compressed(context, ego_futures, self.inner.predict)
        return self._restored(predicted, alpha)

    def predict_scenarios(self, context: PredictionContext, ego_futures: torch.Tensor,
                          noise: torch.Tensor) -> torch.Tensor:
        """The inner predictor's scenarios (declared by it) on the compressed scene."""
        inner = cast(ScenarioPredictor, self.inner)
        predicted, alpha = self._compressed(
            context, ego_futures, lambda c, e: inner.predict_scenarios(c, e, noise))
        return self._restored(predicted, alpha)

    def predict_modes(self, context: PredictionContext,
                      ego_futures: torch.Tensor) -> ModePrediction:
        """The inner predictor's two modes (declared by it) on the compressed scene."""
        inner = cast(ModePredictor, self.inner)
        predicted, alpha = self._compressed(context, ego_futures, inner.predict_modes)
        return ModePrediction(predicted.yield_probability,
                              self._restored(predicted.futures, alpha))

    def submit(self, context: PredictionContext, ego_futures: torch.Tensor) -> PendingPrediction:
        """The inner predictor's request (declared by it) for the compressed scene, its answer
        mapped back when taken."""
        inner = cast(SubmittingPredictor, self.inner)
        pending, alpha = self._compressed(context, ego_futures, inner.submit)
        return lambda: self._restored(pending(), alpha)
