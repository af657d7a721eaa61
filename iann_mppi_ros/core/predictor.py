"""The predictor interface of the interactive prediction (paper eq. interactive_prediction).

One batched call per planning step: the K candidate ego futures go in together with the observed
history, and every surrounding vehicle's future comes out *per candidate*. The planner does not
care which model sits behind this interface.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, cast, runtime_checkable

import torch

from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y
from iann_mppi_ros.core.observation import RoadGeometry


@dataclass(frozen=True)
class PredictionContext:
    """The observed past (tensors on the planner's device, float32).

    ``ego_history [T, 4]``, ``vehicle_history [N, T, 4]`` (oldest first, last row = now),
    ``vehicle_size [N, 2]`` (length, width), ``ego_size`` (length, width), the road, and ``dt``.
    ``vehicle_ids`` and ``step`` say which vehicles (by id) and which observation these are: a
    predictor behind a transport (the PredictBatch service) needs them to name its request.
    """

    ego_history: torch.Tensor
    vehicle_history: torch.Tensor
    vehicle_size: torch.Tensor
    ego_size: tuple[float, float]
    road: RoadGeometry
    dt: float
    vehicle_ids: tuple[int, ...] = ()
    step: int = 0

    @property
    def num_vehicles(self) -> int:
        return int(self.vehicle_history.shape[0])


@dataclass(frozen=True)
class PredictorCapabilities:
    """What a predictor can do, declared by it: the planner and the nodes read this and never
    look for attributes or methods. A wrapper (``FallbackPredictor``, ``SpeedScaledPredictor``,
    ...) builds its own with :meth:`forwarded` from the wrapped predictor's, so whatever the
    wrapped one declares carries over unless the wrapper says it changes.

    ``interactive``: its futures depend on the ego candidate (else one future serves all K).
    ``prediction_horizon``: the one ``H_pred`` it can predict (None: any); the planner refuses
    another ``planner.prediction_horizon`` at construction. ``history_steps`` and
    ``sample_period_s``: the history shape it was trained on (``T_hist`` rows, ``dt`` [s] apart,
    which is also the step of its futures; None: any); the planner refuses another ``dt`` at
    construction and another history at each step. Optional protocols, each a method it then
    implements: ``noise_size`` > 0, the size of z per (scenario, vehicle) of
    ``predict_scenarios`` (:class:`ScenarioPredictor`); ``submits``: ``submit``
    (:class:`SubmittingPredictor`); ``encodes``: ``encode`` (:class:`EncodingPredictor`);
    ``modes``: ``predict_modes`` (:class:`ModePredictor`, a yield probability and the futures
    under yield and under no yield).
    """

    interactive: bool
    prediction_horizon: int | None = None
    history_steps: int | None = None
    sample_period_s: float | None = None
    noise_size: int = 0
    submits: bool = False
    encodes: bool = False
    modes: bool = False

    def __post_init__(self) -> None:
        for key in ("prediction_horizon", "history_steps"):
            value = getattr(self, key)
            if value is not None and not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{key} must be None or an int >= 1, got {value!r}")
        period = self.sample_period_s
        if period is not None and not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"sample_period_s must be None or > 0, got {period!r}")
        if not (isinstance(self.noise_size, int) and self.noise_size >= 0):
            raise ValueError(f"noise_size must be an int >= 0, got {self.noise_size!r}")

    @property
    def scenarios(self) -> bool:
        """Whether it samples S futures per candidate (``predict_scenarios``)."""
        return self.noise_size > 0

    def forwarded(self, **changes: Any) -> PredictorCapabilities:
        """These capabilities with ``changes`` (what a wrapper does differently)."""
        return dataclasses.replace(self, **changes)


# The method each optional capability promises (checked once by check_capabilities).
PROTOCOL_METHODS = {"scenarios": "predict_scenarios", "submits": "submit", "encodes": "encode",
                    "modes": "predict_modes"}


@runtime_checkable
class Predictor(Protocol):
    """``predict(context, ego_futures [K, H_pred, 4]) -> vehicle_futures [K, N, H_pred, 4]``,
    with its ``name`` and its :class:`PredictorCapabilities` (``capabilities``)."""

    name: str
    capabilities: PredictorCapabilities

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor: ...


class ScenarioPredictor(Predictor, Protocol):
    """A predictor with ``capabilities.noise_size`` > 0: S sampled futures per candidate."""

    def predict_scenarios(self, context: PredictionContext, ego_futures: torch.Tensor,
                          noise: torch.Tensor) -> torch.Tensor:
        """``noise [S, N, noise_size]`` (one z per scenario and vehicle, shared by all K
        candidates) -> ``[K, S * N, H_pred, 4]``, row ``s * N + i`` vehicle i in scenario s."""
        ...


@dataclass(frozen=True)
class ModePrediction:
    """Two outcomes per (candidate, vehicle): the vehicle yields to the ego or it does not."""

    yield_probability: torch.Tensor  # [K, N] in [0, 1]: P(vehicle i yields | history, candidate k)
    futures: torch.Tensor  # [K, 2 * N, H, 4] mode-major along the vehicle axis:
    # rows 0..N-1 the futures under yield, N..2N-1 under no yield

    @property
    def num_vehicles(self) -> int:
        return int(self.yield_probability.shape[1])

    def expectation(self) -> torch.Tensor:
        """``[K, N, H, 4]``: ``p * f_yield + (1 - p) * f_no_yield``, the single future."""
        n = self.num_vehicles
        p = self.yield_probability[..., None, None].to(self.futures)
        return torch.lerp(self.futures[:, n:], self.futures[:, :n], p)

    @staticmethod
    def single(futures: torch.Tensor) -> ModePrediction:
        """One future ``[K, N, H, 4]`` as two equal modes (probability 0 of a yield): every
        aggregate of the modes then scores it as the single future."""
        k, n = futures.shape[0], futures.shape[1]
        return ModePrediction(futures.new_zeros(k, n), torch.cat([futures, futures], 1))


class ModePredictor(Predictor, Protocol):
    """A predictor with ``capabilities.modes``: the yield and no-yield outcomes per candidate."""

    def predict_modes(self, context: PredictionContext,
                      ego_futures: torch.Tensor) -> ModePrediction: ...


PendingPrediction = Callable[[], torch.Tensor]
"""An answer on its way: call it (once) for ``vehicle_futures`` (it waits, or raises as
``predict`` would)."""


class SubmittingPredictor(Predictor, Protocol):
    """A predictor with ``capabilities.submits``: it works elsewhere (the PredictBatch client)."""

    def submit(self, context: PredictionContext,
               ego_futures: torch.Tensor) -> PendingPrediction:
        """Send the request now; the returned callable waits for the answer."""
        ...


class EncodingPredictor(Predictor, Protocol):
    """A predictor with ``capabilities.encodes``: it caches its history encoding per context
    object, and ``encode`` fills that cache ahead of the ``predict`` call (predictor_node)."""

    def encode(self, context: PredictionContext, device: torch.device) -> Any:
        ...


def check_capabilities(predictor: Predictor) -> PredictorCapabilities:
    """``predictor.capabilities``, once checked against what it implements: TypeError naming
    the predictor when it declares none or promises a method it lacks."""
    name = getattr(predictor, "name", type(predictor).__name__)
    capabilities = getattr(predictor, "capabilities", None)
    if not isinstance(capabilities, PredictorCapabilities):
        raise TypeError(f"predictor '{name}' declares no capabilities (a PredictorCapabilities "
                        f"as its 'capabilities', core/predictor.py), got {capabilities!r}")
    for flag, method in PROTOCOL_METHODS.items():
        if getattr(capabilities, flag) and not callable(getattr(predictor, method, None)):
            raise TypeError(f"predictor '{name}' declares {flag} but has no {method}()")
    return capabilities


def submit_prediction(predictor: Predictor, context: PredictionContext,
                      ego_futures: torch.Tensor) -> PendingPrediction:
    """Start ``predictor.predict(context, ego_futures)``; its result comes from the returned
    callable. A predictor that declares ``submits`` (e.g. the PredictBatch client) sends its
    request now, so the caller can compute what does not need the answer meanwhile; any other
    predicts now. The answer is the same either way."""
    if predictor.capabilities.submits:
        return cast(SubmittingPredictor, predictor).submit(context, ego_futures)
    futures = predictor.predict(context, ego_futures)
    return lambda: futures


def history_mismatch(predictor: Predictor, history_steps: int | None = None,
                     dt: float | None = None) -> tuple[str, str] | None:
    """``(key, reason)`` when histories of ``history_steps`` rows ``dt`` [s] apart (None: not
    checked) are not what ``predictor`` was trained on, with ``key`` the one that differs
    (``history_steps`` or ``dt``); None when they fit or it declares no training shape."""
    capabilities = predictor.capabilities
    period = capabilities.sample_period_s
    if dt is not None and period is not None and not math.isclose(dt, period, rel_tol=1e-6):
        return "dt", (f"predictor '{predictor.name}' was trained on histories {period} s "
                      f"apart, not {dt} s")
    steps = capabilities.history_steps
    if history_steps is not None and steps is not None and history_steps != steps:
        return "history_steps", (f"predictor '{predictor.name}' was trained on {steps}-row "
                                 f"histories, not {history_steps}")
    return None


class ConstantVelocityPredictor:
    """Non-interactive baseline: each vehicle keeps its current speed and heading."""

    name = "cv"
    capabilities = PredictorCapabilities(interactive=False)

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        k, horizon = ego_futures.shape[0], ego_futures.shape[1]
        futures = constant_velocity(context.vehicle_history[:, -1], horizon, context.dt)
        # The same future for every candidate: a broadcast view, no K copies.
        return futures.unsqueeze(0).expand(k, -1, -1, -1)


def constant_velocity(now: torch.Tensor, horizon: int, dt: float) -> torch.Tensor:
    """``now [..., 4]`` extrapolated at constant speed and heading: ``[..., horizon, 4]``."""
    t = dt * torch.arange(1, horizon + 1, device=now.device, dtype=now.dtype)[:, None]  # [H, 1]
    psi, speed = now[..., PSI, None], now[..., V, None]
    velocity = torch.cat([torch.cos(psi), torch.sin(psi)], -1) * speed  # [..., 2]
    xy = now[..., None, X:Y + 1] + velocity[..., None, :] * t  # [..., H, 2]
    return torch.cat([xy, now[..., None, PSI:V + 1].expand(*xy.shape[:-1], 2)], -1)
