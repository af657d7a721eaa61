"""IANN-MPPI planner (paper Algorithm 1 "Interaction-aware MPPI"), usable without ROS.

    planner = IannMppiPlanner(config, predictor)   # or iann_mppi_ros.planning.planner_from_params
    planner.reset(seed)                            # at the start of each episode
    result = planner.plan(observation)             # -> PlanResult
    apply(result.steering, result.acceleration)

Each call is Algorithm 1, one named stage after another (``_step``): steps 1-2 sample M control
sequences around each spline prior and the rest around the shifted previous solution
(``_modes``, ``BiasedMppi.sample``); step 3 rolls all K out through the bicycle model, asks the
predictor once, batched, for the surrounding vehicles' futures conditioned on each candidate
(``_request_prediction``) and scores J (``_score``); step 4 takes the Biased-MPPI weighted mean
(``_weigh``) and copies the plan and its diagnostics to the host in one copy (``HostCopy``).
The executed plan's evaluation is deferred (``core/plan_evaluation.py``); how the step is timed
is fixed with the planner's settings (``core/step_timing.py``). Deterministic for a given seed
and input sequence.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import cast

import numpy as np
import torch

from iann_mppi_ros.core.array_namespace import to_device
from iann_mppi_ros.core.biased_mppi import (
    BiasedMppi,
    HostCopy,
    MppiUpdate,
    SamplingMode,
    WeightedMean,
)
from iann_mppi_ros.core.bicycle_model import V, X, Y, bicycle_rollout
from iann_mppi_ros.core.config import ConfigError
from iann_mppi_ros.core.cost import CostContext, MergeObjective
from iann_mppi_ros.core.observation import Observation
from iann_mppi_ros.core.plan_evaluation import ExecutedPlan, PlanEvaluation
from iann_mppi_ros.core.planner_config import CostWeights, PlannerConfig
from iann_mppi_ros.core.predictor import (
    ConstantVelocityPredictor,
    ModePrediction,
    ModePredictor,
    PredictionContext,
    Predictor,
    ScenarioPredictor,
    check_capabilities,
    history_mismatch,
    submit_prediction,
)
from iann_mppi_ros.core.spline_prior import SplinePrior
from iann_mppi_ros.core.step_timing import STAGES, StepTimer, StepTiming

MODE_NAMES = ("left_spline", "right_spline", "nominal")
__all__ = ["STAGES", "IannMppiPlanner", "InvalidObservation", "NewEpisodeWarning",
           "PlanEvaluation", "PlanResult", "resolve_device"]
# A new episode is assumed when the ego is farther from its previous position than it could
# have driven since (at the faster of its two speeds, over at least one history period) plus
# this much: accelerating at 0.5 m/s^2 adds 0.02 m per 0.3 s step; the rest is room for a
# noisy position estimate.
EPISODE_JUMP_M = 2.0
# The scenario noise generator's seed is the episode seed plus this (a separate stream from
# the control samples'; any fixed offset would do).
SCENARIO_SEED_OFFSET = 1_000_003


class InvalidObservation(ValueError):
    """The observation has non-finite values, inconsistent shapes, or a history its predictor
    was not trained on."""


class NewEpisodeWarning(UserWarning):
    """The planner saw a new episode it was not told about (no ``reset``) and reset itself."""


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU. ``cuda`` without a GPU is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' requested but torch.cuda.is_available() is False")
    return torch.device(name)


@dataclass
class PlanResult:
    """One planning step's output. Arrays are numpy on the host.

    The command, the optimal controls and the sample statistics are ready when
    :meth:`IannMppiPlanner.plan` returns. The executed plan's evaluation (its trajectory, cost
    breakdown, total and planning cost, the predictions for it) is diagnostics: computed on
    first access of any of those attributes (once), so a node publishes the command without
    waiting for it.
    """

    steering: float
    acceleration: float
    controls: np.ndarray  # [H, 2] optimal control sequence (weighted mean)
    vehicle_ids: np.ndarray  # [N] the vehicles the planner considered
    best_sample_cost: float
    effective_sample_size: float
    mode_weight_share: dict[str, float]
    solve_time_ms: float  # the planning step, up to the command
    prediction_time_ms: float
    predictor_name: str
    sample_trajectories: np.ndarray | None = None  # [K', H, 4] when requested
    sample_costs: np.ndarray | None = None  # [K']
    extras: dict = field(default_factory=dict)
    # Why this step started a new episode the caller had not announced with reset(); None
    # otherwise (see IannMppiPlanner.plan).
    new_episode: str | None = None
    evaluate: Callable[[], PlanEvaluation] | None = field(default=None, repr=False)
    _evaluation: PlanEvaluation | None = field(default=None, repr=False)

    @property
    def evaluation(self) -> PlanEvaluation:
        if self._evaluation is None:
            if self.evaluate is None:
                raise ValueError("this PlanResult has no evaluation")
            self._evaluation = self.evaluate()
            self.evaluate = None  # release what it held (tensors of the step)
        return self._evaluation

    @property
    def trajectory(self) -> np.ndarray:
        return self.evaluation.trajectory

    @property
    def cost_breakdown(self) -> dict[str, float]:
        return self.evaluation.cost_breakdown

    @property
    def total_cost(self) -> float:
        return self.evaluation.total_cost

    @property
    def planning_cost(self) -> float:
        return self.evaluation.planning_cost

    @property
    def predicted_vehicles(self) -> np.ndarray | None:
        return self.evaluation.predicted_vehicles


class IannMppiPlanner:
    """Interaction-aware MPPI with spline prior and Biased-MPPI weights.

    ``predictor`` defaults to constant velocity; the planner a params file names, predictor
    included, comes from :func:`iann_mppi_ros.planning.planner_from_params`. Inputs and their
    conventions: :class:`~iann_mppi_ros.core.observation.Observation`, ``docs/integration.md``.
    """

    def __init__(self, config: PlannerConfig, predictor: Predictor | None = None) -> None:
        self.config = config
        self.device = resolve_device(config.device)
        self.dtype = torch.float32
        self.predictor: Predictor = predictor or ConstantVelocityPredictor()
        capabilities = check_capabilities(self.predictor)
        fixed = capabilities.prediction_horizon
        # ConfigError (a ValueError) names the planner key that does not fit the predictor.
        if fixed is not None and fixed != config.prediction_horizon:
            raise ConfigError("prediction_horizon",
                              f"predictor '{self.predictor.name}' predicts {fixed} steps but "
                              f"prediction_horizon is {config.prediction_horizon}")
        # Its futures come at the planner's dt, and it learnt motion per row at its own.
        mismatch = history_mismatch(self.predictor, dt=config.dt)
        if mismatch is not None:
            raise ConfigError(*mismatch)
        self.scenarios = config.risk.samples
        if self.scenarios > 1 and not capabilities.scenarios:
            raise ConfigError("risk.samples",
                              f"risk.samples = {self.scenarios} needs a predictor that samples "
                              f"futures (such as student_stochastic, in process); "
                              f"'{self.predictor.name}' gives one future per candidate")
        # Two outcomes per vehicle (modes.enabled): the yield and no-yield futures and their
        # probability, combined per vehicle in J's safety terms (ModesConfig).
        self.outcome_modes = config.modes.enabled
        if self.outcome_modes and not capabilities.modes:
            raise ConfigError("modes.enabled",
                              f"modes.enabled needs a predictor that predicts the yield and "
                              f"no-yield outcomes (predict_modes, such as idm_modes, in "
                              f"process); '{self.predictor.name}' gives one future per "
                              f"candidate")
        self.episodes_detected = 0  # new episodes plan() found without a reset()
        self.objective = MergeObjective(config.cost, risk=config.risk, modes=config.modes)
        # Device-resident step (default on a GPU): nothing inside the planning step waits for
        # the device until the one copy of the command and its diagnostics to the host (the
        # pair screening masks stay on the device, the rollout skips its host check of the
        # speed floor). Off (the default on the CPU, where a host read is free and the
        # screened, cheaper forms are faster), the step is the CPU step. Either setting works
        # on either device; the two give the same plan up to float rounding.
        self._stage_timing = False
        self.device_resident = self.device.type != "cpu"
        self.spline_prior = SplinePrior(config)
        self.lower = torch.tensor([config.steering_min, config.accel_min], device=self.device,
                                  dtype=self.dtype)
        self.upper = torch.tensor([config.steering_max, config.accel_max], device=self.device,
                                  dtype=self.dtype)
        s = config.sampling
        self.nominal_std = torch.tensor(s.noise_var,
                                        device=self.device, dtype=self.dtype).sqrt()
        self.spline_std = torch.tensor(s.spline_var,
                                       device=self.device, dtype=self.dtype).sqrt()
        self.generator = torch.Generator(device=self.device)
        # The scenarios' noise has its own stream, so S > 1 leaves the control samples as
        # they are for a seed.
        self.scenario_generator = torch.Generator(device=self.device)
        self.optimizer = BiasedMppi(self.lower, self.upper, config.temperature, self.generator)
        self.reset()

    @property
    def device_resident(self) -> bool:
        return self._device_resident

    @device_resident.setter
    def device_resident(self, value: bool) -> None:
        self._device_resident = bool(value)
        self.objective.device_resident = bool(value)
        self._timing = StepTiming.for_planner(self.device, self._device_resident,
                                              self._stage_timing)

    @property
    def stage_timing(self) -> bool:
        """Per-stage wall times in ``PlanResult.extras["stage_ms"]`` (``STAGES``); on a GPU
        each stage boundary then synchronizes, so it is off unless a benchmark asks."""
        return self._stage_timing

    @stage_timing.setter
    def stage_timing(self, value: bool) -> None:
        self._stage_timing = bool(value)
        self._timing = StepTiming.for_planner(self.device, self._device_resident,
                                              self._stage_timing)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: forget the warm start (the previous solution, shifted, is the
        nominal distribution's mean at every step) and reseed the sampling with ``seed``
        (default ``planner.seed``).

        Call it before each episode's first ``plan``: an episode then depends only on its seed
        and its observations, whatever the planner planned before. A new episode that was not
        announced this way is detected by ``plan`` (time going back, the ego jumping) and reset
        with the default seed, with a :class:`NewEpisodeWarning`.
        """
        seed = self.config.seed if seed is None else seed
        self.generator.manual_seed(seed)
        self.scenario_generator.manual_seed(SCENARIO_SEED_OFFSET + seed)
        self.mean = torch.zeros(self.config.horizon, 2, device=self.device, dtype=self.dtype)
        self._previous: tuple[float, np.ndarray] | None = None  # (time, ego state) last planned

    def set_cost_weights(self, weights: CostWeights) -> None:
        """New weights of J's terms from the next step on (nothing else depends on them)."""
        cost = replace(self.config.cost, weights=weights)
        self.config = replace(self.config, cost=cost)
        device_resident = self.objective.device_resident
        self.objective = MergeObjective(cost, device_resident=device_resident,
                                        risk=self.config.risk, modes=self.config.modes)

    def reference_speed(self, obs: Observation) -> float:
        """The ego's reference speed v_ref [m/s] for ``obs``: its own, else the config's."""
        if obs.reference_speed is None:
            return self.config.reference_speed
        return float(obs.reference_speed)

    def ego_size(self, obs: Observation) -> tuple[float, float]:
        """The ego's (length, width) [m] for ``obs``: its own, else the config's."""
        if obs.ego_size is None:
            return (self.config.ego_length, self.config.ego_width)
        return (float(obs.ego_size[0]), float(obs.ego_size[1]))

    def _new_episode(self, obs: Observation) -> str | None:
        """Why ``obs`` cannot continue the episode planned so far (None if it can)."""
        if self._previous is None:
            return None
        then, ego = self._previous
        now = obs.ego_state
        if obs.time < then:
            return f"time went back from {then:.3f} s to {float(obs.time):.3f} s"
        elapsed = max(float(obs.time) - then, float(obs.dt))
        reach = max(float(ego[V]), float(now[V])) * elapsed + EPISODE_JUMP_M
        moved = math.hypot(float(now[X] - ego[X]), float(now[Y] - ego[Y]))
        if moved > reach:
            return (f"the ego moved {moved:.1f} m in {elapsed:.2f} s, farther than it can "
                    f"drive ({reach:.1f} m)")
        return None

    # -- inputs -------------------------------------------------------------------------------
    def select_vehicles(self, obs: Observation) -> np.ndarray:
        """Indices of the N_veh nearest vehicles in the ego's or an adjacent lane within range."""
        if len(obs.vehicle_ids) == 0 or self.config.num_vehicles == 0:
            return np.zeros(0, dtype=np.int64)
        ego = obs.ego_state
        now = obs.vehicle_states
        lane_width = obs.road.lane_width
        lateral = np.abs(now[:, Y] - ego[Y])
        longitudinal = np.abs(now[:, X] - ego[X])
        near = (lateral < 1.5 * lane_width) & (longitudinal < self.config.vehicle_range_m)
        candidates = np.flatnonzero(near)
        distance = np.hypot(now[candidates, X] - ego[X], now[candidates, Y] - ego[Y])
        order = np.argsort(distance, kind="stable")[: self.config.num_vehicles]
        return np.sort(candidates[order])

    def _validate(self, obs: Observation) -> None:
        n = len(obs.vehicle_ids)
        if obs.ego_history.ndim != 2 or obs.ego_history.shape[1] != 4:
            raise InvalidObservation(f"ego_history must be [T, 4], got {obs.ego_history.shape}")
        length = obs.ego_history.shape[0]
        if obs.vehicle_history.shape[0] != n or (
                n and obs.vehicle_history.shape[1:] != (length, 4)):
            raise InvalidObservation(f"vehicle_history must be [N={n}, T={length}, 4] like "
                                     f"ego_history, got {obs.vehicle_history.shape}")
        if obs.vehicle_size.shape != (n, 2):
            raise InvalidObservation(f"vehicle_size must be [{n}, 2], got {obs.vehicle_size.shape}")
        for name in ("ego_history", "vehicle_history", "vehicle_size"):
            if not np.isfinite(getattr(obs, name)).all():
                raise InvalidObservation(f"{name} contains NaN or inf")
        if not (math.isfinite(obs.time) and math.isfinite(obs.dt) and obs.dt > 0.0):
            raise InvalidObservation(f"time must be finite and dt > 0, got time={obs.time}, "
                                     f"dt={obs.dt}")
        mismatch = history_mismatch(self.predictor, length, float(obs.dt))
        if mismatch is not None:
            raise InvalidObservation(f"observation history of {length} rows, dt = {obs.dt} s: "
                                     f"{mismatch[1]} (resample it, or pad a short one with "
                                     "padded_history)")
        speed = obs.reference_speed
        if speed is not None and not (math.isfinite(speed) and speed >= 0.0):
            raise InvalidObservation(f"reference_speed must be finite and >= 0, got {speed}")
        size = obs.ego_size
        if size is not None and not (len(size) == 2 and all(
                math.isfinite(v) and v > 0.0 for v in size)):
            raise InvalidObservation(f"ego_size must be (length, width) > 0, got {size}")

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        if self.device.type == "cpu":
            # numpy's float64 -> float32 cast (the same rounding) is several times cheaper
            # than torch's on these small arrays; no copy when they already are float32.
            return torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))
        return to_device(np.ascontiguousarray(array), self.dtype, self.device)

    def _modes(self, obs: Observation, reference_speed: float) -> list[SamplingMode]:
        cfg = self.config.sampling
        spline_modes: dict[str, SamplingMode] = {}
        if cfg.use_spline_prior:
            lane = obs.road.lane_of(float(obs.ego_state[Y]))
            if lane < 0:  # off the road: aim for the nearest lane's neighbours
                lane = int(np.argmin(np.abs(np.asarray(obs.road.lane_centers_y)
                                            - obs.ego_state[Y])))
            left, right = obs.road.neighbour_lanes(lane)
            names = [n for n, idx in (("left_spline", left), ("right_spline", right))
                     if idx is not None]
            lanes = [idx for idx in (left, right) if idx is not None]
            if lanes:
                lane_y = np.asarray([obs.road.lane_centers_y[i] for i in lanes])
                controls, _ = self.spline_prior.track(obs.ego_state, lane_y, reference_speed)
                reference = self._tensor(controls)
                for i, name in enumerate(names):
                    spline_modes[name] = SamplingMode(name, reference[i], self.spline_std,
                                                      cfg.samples_per_spline)
        nominal_count = cfg.num_samples - sum(m.count for m in spline_modes.values())
        modes = list(spline_modes.values())
        modes.append(SamplingMode("nominal", self.mean, self.nominal_std, nominal_count))
        return modes

    # -- the planning step --------------------------------------------------------------------
    def plan(self, obs: Observation, keep_samples: int = 0) -> PlanResult:
        """One IANN-MPPI step. ``keep_samples`` > 0 returns that many sampled trajectories.

        Raises :class:`InvalidObservation` (nothing planned, state unchanged) for an input it
        cannot use. An observation that cannot follow the previous one (its time is earlier,
        or the ego is farther away than it could have driven) starts a new episode: the
        planner resets itself with the default seed, warns (:class:`NewEpisodeWarning`), counts
        it in ``episodes_detected`` and says why in ``PlanResult.new_episode``.

        The step runs in ``torch.inference_mode()``: the tensors it keeps (the warm start
        ``mean``, and the constants its rollout, cost and predictor cache on first use) are
        inference tensors, which code outside inference mode may read but not modify in place
        (``reset()`` replaces the warm start; nothing here modifies the caches).
        """
        self._validate(obs)
        new_episode = self._new_episode(obs)
        if new_episode is not None:
            warnings.warn(f"step {obs.step}: new episode without reset(): {new_episode}; "
                          "the planner resets itself (planner.seed)", NewEpisodeWarning,
                          stacklevel=2)
            self.reset()
            self.episodes_detected += 1
        self._previous = (float(obs.time), obs.ego_state.astype(np.float64))
        # Inference mode: no autograd bookkeeping (version counters, views' grad metadata) on
        # the step's tensor ops (BENCHMARKS.md: "inference mode"); the same kernels, so the
        # same numbers bit for bit. Nothing of a step is differentiated.
        with torch.inference_mode():
            return self._step(obs, keep_samples, new_episode)

    def contexts(self, obs: Observation) -> tuple[np.ndarray, PredictionContext, CostContext]:
        """What a planning step for ``obs`` works with: the indices of the vehicles it
        considers (:meth:`select_vehicles`), the predictor's input for them and J's context
        (goal, lanes, edges, sizes). The step builds its own with this; a tool that scores
        plans or predictions as the planner would uses it too (``scripts/risk_inflation.py``)."""
        cfg = self.config
        reference_speed = self.reference_speed(obs)
        ego_size = self.ego_size(obs)
        selected = self.select_vehicles(obs)
        context = PredictionContext(
            ego_history=self._tensor(obs.ego_history),
            vehicle_history=self._tensor(obs.vehicle_history[selected]),
            vehicle_size=self._tensor(obs.vehicle_size[selected]),
            ego_size=ego_size,
            road=obs.road,
            dt=cfg.dt,
            vehicle_ids=tuple(int(i) for i in np.asarray(obs.vehicle_ids)[selected]),
            step=int(obs.step),
        )
        road = obs.road
        cost_ctx = CostContext(
            x_goal=float(obs.ego_state[X]) + reference_speed * cfg.horizon * cfg.dt,
            y_goal=float(road.lane_centers_y[road.target_lane]),
            reference_speed=reference_speed,
            lane_centers_y=tuple(float(c) for c in road.lane_centers_y),
            boundary_low_y=road.boundary_low_y,
            boundary_high_y=road.boundary_high_y,
            ego_size=ego_size,
            vehicle_size=context.vehicle_size,
            # The same float32 values on the host, for the screening cutoffs.
            vehicle_size_host=obs.vehicle_size[selected].astype(np.float32),
            lane_keeping=bool(obs.lane_keeping),
        )
        return selected, context, cost_ctx

    def _step(self, obs: Observation, keep_samples: int, new_episode: str | None) -> PlanResult:
        """:meth:`plan` after its checks, in inference mode: Algorithm 1, stage by stage."""
        cfg = self.config
        timer = self._timing.start()
        selected, context, cost_ctx = self.contexts(obs)
        timer.lap("inputs")
        # Steps 1-2: sample around the spline priors and the shifted previous solution.
        modes = self._modes(obs, cost_ctx.reference_speed)
        timer.lap("prior")
        controls, mode_index = self.optimizer.sample(modes)
        timer.lap("sampling")
        # Step 3: roll each candidate out, predict the vehicles' reactions to it, score J.
        ego_states = bicycle_rollout(context.ego_history[-1], controls, cfg.dt, cfg.bicycle,
                                     host_check=not self.device_resident)  # [K, H, 4]
        timer.lap("rollout")
        scenarios, noise, cost_ctx = self._scenarios(context, cost_ctx)
        answer = self._request_prediction(context, ego_states[:, : cfg.prediction_horizon],
                                          noise, timer)
        timer.lap("prediction")
        futures, sample_matrix, costs = self._score(ego_states, controls, cost_ctx, scenarios,
                                                    answer, context, timer)
        # Step 4: the Biased-MPPI weights and weighted mean; the step's one copy to the host.
        weighed = self._weigh(controls, costs, mode_index, len(modes))
        host = HostCopy.of(weighed, [costs.index_select(0, weighed.best_index.reshape(1))],
                           copy=self._to_host)
        update = host.update([m.name for m in modes])  # raises if no cost is finite
        executed = ExecutedPlan(  # host copies: the caller may reuse obs
            cfg, self.objective, self.predictor, self._predict, self._tensor, context,
            obs.ego_history[-1].astype(np.float64), obs.vehicle_size[selected].astype(np.float64),
            host.mean, futures, cost_ctx, update, sample_matrix, costs, noise)
        self.mean = BiasedMppi.shift(weighed.mean)
        solve_ms = timer.solve_ms()
        timer.lap("update")
        result = self._result(obs, selected, host, update, timer, solve_ms, new_episode)
        result.evaluate = executed.evaluate
        if keep_samples > 0:
            stride = max(1, controls.shape[0] // keep_samples)
            result.sample_trajectories = ego_states[::stride].cpu().numpy()
            result.sample_costs = costs[::stride].cpu().numpy()
        return result

    def _scenarios(self, context: PredictionContext,
                   cost_ctx: CostContext) -> tuple[int, torch.Tensor | None, CostContext]:
        """S futures per candidate with ``risk.samples`` S > 1 (and vehicles to predict): one
        noise draw per scenario and vehicle, shared by all K, and J's context for them."""
        scenarios = self.scenarios if context.num_vehicles > 0 else 1
        if scenarios == 1:
            return 1, None, cost_ctx
        noise = torch.randn(scenarios, context.num_vehicles,
                            self.predictor.capabilities.noise_size,
                            generator=self.scenario_generator, device=self.device,
                            dtype=self.dtype)
        return scenarios, noise, cost_ctx.for_scenarios(scenarios)

    def _request_prediction(
        self, context: PredictionContext, ego_futures: torch.Tensor,
        noise: torch.Tensor | None, timer: StepTimer,
    ) -> Callable[[], torch.Tensor | ModePrediction | None]:
        """Step 3's one batched, ego-conditioned prediction for all K candidates, asked for
        now; the returned call gives the futures (the two modes with ``modes.enabled``; None:
        no vehicles). A predictor behind a transport (PredictBatch) answers while J's part
        without predictions is computed (``submit_prediction``); any other predicts here."""
        if context.num_vehicles == 0:
            return lambda: None
        if noise is not None or self.outcome_modes or timer.timing.events:
            with timer.predicting():
                futures = self._predict(context, ego_futures, noise)
            return lambda: futures
        with timer.predicting():
            pending = submit_prediction(self.predictor, context, ego_futures)

        def answer() -> torch.Tensor:
            with timer.predicting():
                futures = pending()
            timer.lap("prediction")
            return futures
        return answer

    def _score(
        self, ego_states: torch.Tensor, controls: torch.Tensor, cost_ctx: CostContext,
        scenarios: int, answer: Callable[[], torch.Tensor | ModePrediction | None],
        context: PredictionContext, timer: StepTimer,
    ) -> tuple[torch.Tensor | ModePrediction | None, torch.Tensor, torch.Tensor]:
        """J of every sample: the terms without predictions first, then (the answer in) the
        safety terms; the same operations as one :meth:`MergeObjective.score`, in the same
        order. Returns the futures, the ``[K, T]`` weighted terms and J ``[K]``."""
        h_pred = self.config.prediction_horizon if context.num_vehicles > 0 else None
        prepared = self.objective.prepare(ego_states, controls, cost_ctx, h_pred)
        timer.lap("cost")
        futures = answer()
        if isinstance(futures, ModePrediction):  # the two modes' safety terms, per vehicle
            sample_matrix = self.objective.finish(prepared, futures.futures, cost_ctx.for_modes(),
                                                  yield_probability=futures.yield_probability)
        else:
            sample_matrix = self.objective.finish(prepared, futures, cost_ctx, scenarios)
        costs = sample_matrix.sum(-1)
        timer.lap("cost")
        return futures, sample_matrix, costs

    def _weigh(self, controls: torch.Tensor, costs: torch.Tensor, mode_index: torch.Tensor,
               mode_count: int) -> WeightedMean:
        """Biased-MPPI weights (or, for the no-spline ablation, plain MPPI's importance weight
        around the mean) and the weighted mean, on the device."""
        offset = None
        if self.config.sampling.weighting == "importance":
            if self.device_resident and not all(v > 0.0 for v in self.config.sampling.noise_var):
                raise ValueError("the importance weight needs every sampling variance > 0")
            offset = BiasedMppi.importance_weight_offset(controls, self.mean,
                                                         self.nominal_std ** 2,
                                                         on_device=self.device_resident)
        return self.optimizer.weigh(controls, costs, mode_index, mode_count, offset)

    def _result(self, obs: Observation, selected: np.ndarray, host: HostCopy,
                update: MppiUpdate, timer: StepTimer, solve_ms: float,
                new_episode: str | None) -> PlanResult:
        share = {name: 0.0 for name in MODE_NAMES}
        share.update(update.mode_weight_share)
        command = host.mean[0].tolist()
        result = PlanResult(
            steering=float(command[0]),
            acceleration=float(command[1]),
            controls=host.mean,
            vehicle_ids=np.asarray(obs.vehicle_ids)[selected],
            best_sample_cost=host.extra[0],  # J of the best sample as J gave it
            effective_sample_size=update.effective_sample_size,
            mode_weight_share=share,
            solve_time_ms=solve_ms,
            prediction_time_ms=timer.prediction_ms(),
            predictor_name=self.predictor.name,
            new_episode=new_episode,
        )
        if self.stage_timing:
            result.extras["stage_ms"] = timer.stage_ms
        return result

    def _predict(self, context: PredictionContext, ego_futures: torch.Tensor,
                 noise: torch.Tensor | None) -> torch.Tensor | ModePrediction:
        """One future per candidate (``noise`` None), or S per candidate: ``[K, S * N, ...]``;
        with ``modes.enabled`` the two modes (:class:`ModePrediction`)."""
        if self.outcome_modes:
            return cast(ModePredictor, self.predictor).predict_modes(context, ego_futures)
        if noise is None:
            return self.predictor.predict(context, ego_futures)
        return cast(ScenarioPredictor, self.predictor).predict_scenarios(context, ego_futures,
                                                                        noise)

    @staticmethod
    def _to_host(packed: torch.Tensor) -> np.ndarray:
        """The step's one device-to-host copy (waits for the device's queued work)."""
        return packed.cpu().numpy()
