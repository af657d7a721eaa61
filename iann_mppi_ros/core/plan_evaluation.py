"""The executed plan scored, for diagnostics: its trajectory, J's terms along it and the
predictions conditioned on it. Deferred: a planning step keeps what it needs
(:class:`ExecutedPlan`) and ``PlanResult.evaluation`` computes it on first access, after the
command is out.

One trajectory is rolled out and scored on the host in float64 with the same J (numpy is
cheaper per op than torch on a small array), after one more predictor call only for an
interactive model (a non-interactive one already answered the same future for every
candidate). With ``report_predictions`` off, the terms are the MPPI weights' average of the
samples' terms. With ``modes.enabled`` the plan is scored against its two modes with the
same per-vehicle combination as the samples (the breakdown is of the J the planner minimized),
and the future reported for it is the modes' expectation.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from iann_mppi_ros.core.biased_mppi import MppiUpdate
from iann_mppi_ros.core.bicycle_model import bicycle_rollout
from iann_mppi_ros.core.cost import CostContext, MergeObjective, planning_cost
from iann_mppi_ros.core.planner_config import PlannerConfig
from iann_mppi_ros.core.predictor import ModePrediction, PredictionContext, Predictor


@dataclass(frozen=True)
class PlanEvaluation:
    """The executed plan scored: J's terms along it and the predictions conditioned on it."""

    trajectory: np.ndarray  # [H, 4] ego rollout of the optimal controls (float64)
    cost_breakdown: dict[str, float]  # J terms of the executed plan
    total_cost: float
    planning_cost: float  # J without the safety terms
    predicted_vehicles: np.ndarray | None  # [N, H_pred, 4] conditioned on the trajectory
    time_ms: float  # what the evaluation took


@dataclass(frozen=True)
class ExecutedPlan:
    """What a planning step keeps to evaluate its plan later: the planner's parts it needs
    (``predict(context, ego_futures, noise)``: one future per candidate, or S with noise;
    ``tensor``: a host array as the step's tensor), the plan, its inputs (host copies: the
    caller may reuse the observation) and the samples' scores."""

    config: PlannerConfig
    objective: MergeObjective
    predictor: Predictor
    predict: Callable[[PredictionContext, torch.Tensor, torch.Tensor | None],
                      torch.Tensor | ModePrediction]
    tensor: Callable[[np.ndarray], torch.Tensor]
    context: PredictionContext
    ego_now: np.ndarray  # [4] float64
    vehicle_size: np.ndarray  # [N, 2] float64
    controls: np.ndarray  # [H, 2] float64
    futures: torch.Tensor | ModePrediction | None  # the samples' predictions
    cost_context: CostContext
    update: MppiUpdate
    sample_matrix: torch.Tensor  # [K, T] the samples' weighted terms
    costs: torch.Tensor  # [K]
    noise: torch.Tensor | None  # the scenarios' noise (risk.samples > 1)

    def evaluate(self) -> PlanEvaluation:
        with torch.inference_mode():
            return self._evaluate()

    def _evaluate(self) -> PlanEvaluation:
        start = time.perf_counter()
        cfg = self.config
        scenarios = 1 if self.noise is None else self.noise.shape[0]
        modes = isinstance(self.futures, ModePrediction)
        host_ctx = replace(self.cost_context, vehicle_size=self.vehicle_size,
                           vehicle_size_host=None).for_scenarios(2 if modes else scenarios)
        trajectory = bicycle_rollout(self.ego_now, self.controls[None], cfg.dt, cfg.bicycle)
        plan_futures, reported, probability = self._predictions(trajectory)
        if cfg.report_predictions or self.futures is None:
            total, terms = self.objective.breakdown(trajectory, self.controls[None],
                                                    plan_futures, host_ctx, scenarios,
                                                    probability)
            breakdown = {name: float(value[0]) for name, value in terms.items()}
            plan_cost = float(planning_cost(terms)[0])
            total_cost = float(total[0])
        else:
            # Zero-weight samples may have infinite costs: leave them out of the average.
            weighted = self.update.weights > 0

            def average(values: Any) -> float:
                return float(self.update.weights[weighted] @ values[weighted])

            sample_terms = MergeObjective.columns(self.sample_matrix)
            breakdown = {name: average(value) for name, value in sample_terms.items()}
            plan_cost = average(planning_cost(sample_terms))
            total_cost = average(self.costs)
        return PlanEvaluation(
            trajectory=trajectory[0], cost_breakdown=breakdown, total_cost=total_cost,
            planning_cost=plan_cost,
            predicted_vehicles=None if reported is None else reported[0],
            time_ms=1e3 * (time.perf_counter() - start))

    def _predictions(self, trajectory: np.ndarray) -> tuple[Any, Any, Any]:
        """The futures J scores the plan against (S per vehicle with scenarios, the two modes
        with modes), the ones reported for it (its zero-noise future, the modes' expectation)
        and the modes' yield probability (None without modes); None without vehicles or
        reporting."""
        cfg = self.config
        if not cfg.report_predictions or self.futures is None:
            return None, None, None
        if isinstance(self.futures, ModePrediction):
            return self._mode_predictions(trajectory)
        if not self.predictor.capabilities.interactive:
            shared = self.futures[:1].double().cpu().numpy()
            return shared, shared, None
        plan_ego = self.tensor(trajectory[:, : cfg.prediction_horizon])
        plan_futures = self.predict(self.context, plan_ego, self.noise)
        assert isinstance(plan_futures, torch.Tensor)
        plan_futures = plan_futures.double().cpu().numpy()
        if self.noise is None:
            return plan_futures, plan_futures, None
        return plan_futures, self.predictor.predict(self.context,
                                                    plan_ego).double().cpu().numpy(), None

    def _mode_predictions(self, trajectory: np.ndarray) -> tuple[Any, Any, Any]:
        """:meth:`_predictions` with modes: the plan's two modes, their expectation and the
        yield probability (the samples' first candidate's for a non-interactive predictor)."""
        if self.predictor.capabilities.interactive:
            plan_ego = self.tensor(trajectory[:, : self.config.prediction_horizon])
            modes = self.predict(self.context, plan_ego, None)
            assert isinstance(modes, ModePrediction)
        else:
            assert isinstance(self.futures, ModePrediction)
            modes = ModePrediction(self.futures.yield_probability[:1], self.futures.futures[:1])

        def host(values: torch.Tensor) -> np.ndarray:
            return values.double().cpu().numpy()
        return host(modes.futures), host(modes.expectation()), host(modes.yield_probability)
