"""A predictor that never lets the planning step fail: primary model, constant velocity behind it.

The nodes plan through this wrapper. When the primary predictor raises (a service that is down
or late, a model error) or returns something unusable (wrong shape, NaN/inf), this step's
prediction comes from the constant-velocity predictor instead, and the reason is kept for the
node to report (``STATUS_FALLBACK_PREDICTOR``). The next call tries the primary again, so the
planner recovers as soon as the primary does; any back-off is the primary's own business.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numpy as np
import torch

from iann_mppi_ros.core.predictor import (
    ConstantVelocityPredictor,
    EncodingPredictor,
    ModePrediction,
    ModePredictor,
    PendingPrediction,
    PredictionContext,
    Predictor,
    ScenarioPredictor,
    check_capabilities,
    submit_prediction,
)


def all_finite(values: torch.Tensor) -> bool:
    """Whether every element is finite. On the CPU through numpy (a view, no copy): torch's
    ``isfinite(x).all()`` on a full answer is many times slower than numpy's, and this check
    runs on every planning step."""
    if values.device.type == "cpu" and values.dtype in (torch.float32, torch.float64):
        return bool(np.isfinite(values.detach().numpy()).all())
    return bool(torch.isfinite(values).all())


class PredictorUnavailable(RuntimeError):
    """The predictor cannot answer this call (e.g. its service is down or timed out)."""


class FallbackPredictor:
    """``primary`` with ``fallback`` (constant velocity by default) when it fails.

    Its capabilities are the primary's (:meth:`PredictorCapabilities.forwarded`), so the
    planner checks and uses the same horizon, history shape, scenarios and request protocol as
    with the primary itself. A scenarios call (``predict_scenarios``, the primary declaring
    ``noise_size`` > 0) that fails falls back to the fallback's one future per vehicle for each
    of the S scenarios: S identical futures, the failure reported as for ``predict``. A modes
    call (``predict_modes``, the primary declaring ``modes``) that fails, or answers a yield
    probability outside [0, 1], falls back to the fallback's future as both modes
    (:meth:`ModePrediction.single`: every aggregate of the modes scores it as that one future).
    """

    def __init__(self, primary: Predictor, fallback: Predictor | None = None) -> None:
        self.primary = primary
        self.fallback = fallback or ConstantVelocityPredictor()
        self.capabilities = check_capabilities(primary).forwarded()
        self._reasons: list[str] = []
        self._last_ok = True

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

    def predict_scenarios(self, context: PredictionContext, ego_futures: torch.Tensor,
                          noise: torch.Tensor) -> torch.Tensor:
        """The primary's ``predict_scenarios`` (``[K, S * N, H, 4]``), with the same checks as
        :meth:`predict`; on a failure the fallback's future repeated for each scenario."""
        primary = cast(ScenarioPredictor, self.primary)
        return self._checked(context, ego_futures,
                             lambda: primary.predict_scenarios(context, ego_futures, noise),
                             scenarios=int(noise.shape[0]))

    def predict_modes(self, context: PredictionContext,
                      ego_futures: torch.Tensor) -> ModePrediction:
        """The primary's ``predict_modes``, its futures checked as :meth:`predict`'s and its
        yield probability ``[K, N]`` checked to lie in [0, 1]; on a failure the fallback's
        future as both modes."""
        primary = cast(ModePredictor, self.primary)
        answer: list[ModePrediction] = []

        def futures() -> torch.Tensor:
            modes = primary.predict_modes(context, ego_futures)
            p = modes.yield_probability
            expected = (ego_futures.shape[0], context.num_vehicles)
            if tuple(p.shape) != expected:
                raise ValueError(f"returned yield probabilities of shape {tuple(p.shape)}, "
                                 f"expected {expected}")
            if not bool(((p >= 0.0) & (p <= 1.0)).all()):  # NaN fails too
                raise ValueError("returned a yield probability outside [0, 1] (or NaN)")
            answer.append(modes)
            return modes.futures

        checked = self._checked(context, ego_futures, futures, scenarios=2)
        if answer and checked is answer[0].futures:
            return answer[0]
        # The fallback's future once per mode (rows i and N + i equal), no yield.
        return ModePrediction(checked.new_zeros(checked.shape[0], context.num_vehicles), checked)

    def submit(self, context: PredictionContext, ego_futures: torch.Tensor) -> PendingPrediction:
        """:func:`submit_prediction` of the primary (a request sent now, when it can), with the
        same checks and fallback as :meth:`predict` when its answer is taken."""
        try:
            pending = submit_prediction(self.primary, context, ego_futures)
        except Exception as err:  # noqa: BLE001 - as in predict: fall back
            futures = self._fall_back(context, ego_futures, err)
            return lambda: futures
        return lambda: self._checked(context, ego_futures, pending)

    def encode(self, context: PredictionContext, device: torch.device) -> Any:
        """The primary's ``encode`` (declared with ``encodes``): a cache filled ahead, so a
        failure here is the primary's to report when it predicts."""
        return cast(EncodingPredictor, self.primary).encode(context, device)

    def _checked(self, context: PredictionContext, ego_futures: torch.Tensor,
                 primary: Callable[[], torch.Tensor], scenarios: int = 1) -> torch.Tensor:
        expected = (ego_futures.shape[0], scenarios * context.num_vehicles, ego_futures.shape[1],
                    4)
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
            return self._fall_back(context, ego_futures, err, scenarios)
        self._last_ok = True
        return futures

    def _fall_back(self, context: PredictionContext, ego_futures: torch.Tensor,
                   err: Exception, scenarios: int = 1) -> torch.Tensor:
        self._reasons.append(f"{self.primary.name}: {err}")
        self._last_ok = False
        futures = self.fallback.predict(context, ego_futures)
        if scenarios == 1:
            return futures
        # Row s * N + i is vehicle i in scenario s: the one future, once per scenario (still a
        # broadcast over K when the fallback's answer is one).
        if futures.stride(0) == 0:
            return futures[:1].repeat(1, scenarios, 1, 1).expand(futures.shape[0], -1, -1, -1)
        return futures.repeat(1, scenarios, 1, 1)
