"""The predictor interface of the interactive prediction (paper eq. interactive_prediction).

One batched call per planning step: the K candidate ego futures go in together with the observed
history, and every surrounding vehicle's future comes out *per candidate*. The planner does not
care which model sits behind this interface.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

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


@runtime_checkable
class Predictor(Protocol):
    """``predict(context, ego_futures [K, H_pred, 4]) -> vehicle_futures [K, N, H_pred, 4]``.

    A model that can only predict one horizon exposes it as ``prediction_horizon`` (an int);
    the planner then refuses a configuration with another ``H_pred`` at construction. A model
    trained on histories of one shape exposes ``history_steps`` (``T_hist``, an int) and
    ``sample_period_s`` (their ``dt`` [s], which is also the step of its futures): the planner
    refuses a configuration with another ``dt`` at construction and an observation with
    another ``dt`` or ``T_hist`` at each step. Models without them accept any history.
    A predictor that works elsewhere may also have ``submit`` (see :func:`submit_prediction`).
    """

    name: str
    interactive: bool

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor: ...


PendingPrediction = Callable[[], torch.Tensor]
"""An answer on its way: call it (once) for ``vehicle_futures`` (it waits, or raises as
``predict`` would)."""


def submit_prediction(predictor: Predictor, context: PredictionContext,
                      ego_futures: torch.Tensor) -> PendingPrediction:
    """Start ``predictor.predict(context, ego_futures)``; its result comes from the returned
    callable. A predictor that works elsewhere (a ``submit`` method with ``predict``'s
    arguments that returns a :data:`PendingPrediction`, e.g. the PredictBatch client) sends
    its request now, so the caller can compute what does not need the answer meanwhile; any
    other predicts now. The answer is the same either way."""
    submit = getattr(predictor, "submit", None)
    if submit is not None:
        return submit(context, ego_futures)
    futures = predictor.predict(context, ego_futures)
    return lambda: futures


def history_mismatch(predictor: Predictor, history_steps: int | None = None,
                     dt: float | None = None) -> tuple[str, str] | None:
    """``(key, reason)`` when histories of ``history_steps`` rows ``dt`` [s] apart (None: not
    checked) are not what ``predictor`` was trained on, with ``key`` the one that differs
    (``history_steps`` or ``dt``); None when they fit or it declares no training shape."""
    name = getattr(predictor, "name", type(predictor).__name__)
    period = getattr(predictor, "sample_period_s", None)
    if dt is not None and period is not None and not math.isclose(dt, period, rel_tol=1e-6):
        return "dt", (f"predictor '{name}' was trained on histories {period} s apart, not "
                      f"{dt} s")
    steps = getattr(predictor, "history_steps", None)
    if history_steps is not None and steps is not None and history_steps != steps:
        return "history_steps", (f"predictor '{name}' was trained on {steps}-row histories, "
                                 f"not {history_steps}")
    return None


class ConstantVelocityPredictor:
    """Non-interactive baseline: each vehicle keeps its current speed and heading."""

    name = "cv"
    interactive = False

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
