"""A predictor that never lets the planning step fail: primary model, constant velocity behind it.

The nodes plan through this wrapper. When the primary predictor raises (a service that is down
or late, a model error) or returns something unusable (wrong shape, NaN/inf), this step's
prediction comes from the constant-velocity predictor instead, and the reason is kept for the
node to report (``STATUS_FALLBACK_PREDICTOR``). The next call tries the primary again, so the
planner recovers as soon as the primary does; any back-off is the primary's own business.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from iann_mppi_ros.core.predictor import (
    ConstantVelocityPredictor,
    PendingPrediction,
    PredictionContext,
    Predictor,
    submit_prediction,
)


def all_finite(values: torch.Tensor) -> bool:
    """Whether every element is finite. On the CPU through numpy (a view, no copy): torch's
    ``isfinite(x).all()`` takes 0.8 - 1.6 ms for a [1500, 5, 8, 4] float32 answer on one
    thread, numpy's 0.05 ms, and this check runs on every planning step."""
    if values.device.type == "cpu" and values.dtype in (torch.float32, torch.float64):
        return bool(np.isfinite(values.detach().numpy()).all())
    return bool(torch.isfinite(values).all())


class PredictorUnavailable(RuntimeError):
    """The predictor cannot answer this call (e.g. its service is down or timed out)."""


class FallbackPredictor:
    """``primary`` with ``fallback`` (constant velocity by default) when it fails."""

    def __init__(self, primary: Predictor, fallback: Predictor | None = None) -> None:
        self.primary = primary
        self.fallback = fallback or ConstantVelocityPredictor()
        self.interactive = primary.interactive
        self._reasons: list[str] = []
        self._last_ok = True

    @property
    def prediction_horizon(self) -> int | None:
        """The primary's fixed horizon, if it has one."""
        return getattr(self.primary, "prediction_horizon", None)

    @property
    def history_steps(self) -> int | None:
        """The primary's history length, if it was trained on one (the planner checks it)."""
        return getattr(self.primary, "history_steps", None)

    @property
    def sample_period_s(self) -> float | None:
        """The primary's history period, if it was trained on one (the planner checks it)."""
        return getattr(self.primary, "sample_period_s", None)

    @property
    def name(self) -> str:
        if self._last_ok:
            return self.primary.name
        return f"{self.fallback.name} (fallback for {self.primary.name})"

    def take_reasons(self) -> list[str]:
        """Why predictions fell back since the last call (empty: the primary answered)."""
        reasons, self._reasons = self._reasons, []
        return reasons

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        return self._checked(context, ego_futures,
                             lambda: self.primary.predict(context, ego_futures))

    def submit(self, context: PredictionContext, ego_futures: torch.Tensor) -> PendingPrediction:
        """:func:`submit_prediction` of the primary (a request sent now, when it can), with the
        same checks and fallback as :meth:`predict` when its answer is taken."""
        try:
            pending = submit_prediction(self.primary, context, ego_futures)
        except Exception as err:  # noqa: BLE001 - as in predict: fall back
            futures = self._fall_back(context, ego_futures, err)
            return lambda: futures
        return lambda: self._checked(context, ego_futures, pending)

    def _checked(self, context: PredictionContext, ego_futures: torch.Tensor,
                 primary: Callable[[], torch.Tensor]) -> torch.Tensor:
        expected = (ego_futures.shape[0], context.num_vehicles, ego_futures.shape[1], 4)
        try:
            futures = primary()
            if tuple(futures.shape) != expected:
                raise ValueError(f"returned shape {tuple(futures.shape)}, expected {expected}")
            # A broadcast answer (stride 0 over K, e.g. constant velocity) is one future:
            # check that one instead of K views of it.
            distinct = futures[:1] if futures.stride(0) == 0 else futures
            if not all_finite(distinct):
                raise ValueError("returned NaN or inf")
        except Exception as err:  # noqa: BLE001 - any failure of the primary means: fall back
            return self._fall_back(context, ego_futures, err)
        self._last_ok = True
        return futures

    def _fall_back(self, context: PredictionContext, ego_futures: torch.Tensor,
                   err: Exception) -> torch.Tensor:
        self._reasons.append(f"{self.primary.name}: {err}")
        self._last_ok = False
        return self.fallback.predict(context, ego_futures)
