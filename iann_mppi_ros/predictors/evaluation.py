"""Accuracy and interaction probes of predictors, through the ``Predictor`` interface.

ADE = mean over the horizon of the position error, FDE = position error at its last step, in
metres, each predicted vehicle weighted equally. Interactive predictors are conditioned on the
ego's *recorded* future (the candidate that was actually driven), exactly one prediction per
window (neural predictors: the deterministic z = 0 sample).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from iann_mppi_ros.core.bicycle_model import BicycleParams, V, bicycle_rollout
from iann_mppi_ros.core.observation import RoadGeometry
from iann_mppi_ros.core.predictor import PredictionContext, Predictor, ScenarioPredictor
from iann_mppi_ros.predictors.dataset import BEHAVIOR_IDS, WindowSet

DEFAULT_ROAD = RoadGeometry(lane_centers_y=(0.0, 4.0), lane_width=4.0, boundary_low_y=-2.0,
                            boundary_high_y=6.0, source_lane=0, target_lane=1)


def window_context(windows: WindowSet, index: int) -> tuple[PredictionContext, torch.Tensor]:
    """The planner's view of window ``index`` and its recorded ego future ``[1, H, 4]``."""
    mask = windows["mask"][index]
    ego_size = windows["ego_size"][index].tolist()
    context = PredictionContext(
        ego_history=windows["ego_hist"][index],
        vehicle_history=windows["veh_hist"][index][mask],
        vehicle_size=windows["veh_size"][index][mask],
        ego_size=(float(ego_size[0]), float(ego_size[1])),
        road=windows.roads[int(windows["road_index"][index])],
        dt=windows.dt,
    )
    return context, windows["ego_fut"][index][None]


@dataclass
class Accuracy:
    ade: float
    fde: float
    count: int

    def as_dict(self) -> dict[str, float]:
        return {"ade": self.ade, "fde": self.fde, "count": self.count}


def prediction_errors(predictor: Predictor, windows: WindowSet) -> dict[str, np.ndarray]:
    """Per predicted vehicle: ``ade``, ``fde``, ``interacting``, ``behavior``."""
    ade, fde, flags, behaviors = [], [], [], []
    with torch.inference_mode():
        for i in range(len(windows)):
            context, ego_future = window_context(windows, i)
            predicted = predictor.predict(context, ego_future)[0]  # [N, H, 4]
            mask = windows["mask"][i]
            truth = windows["veh_fut"][i][mask]
            error = (predicted[..., :2] - truth[..., :2]).norm(dim=-1)  # [N, H]
            ade.append(error.mean(-1))
            fde.append(error[:, -1])
            flags.append(windows["interacting"][i][mask])
            behaviors.append(windows["behavior"][i].expand(int(mask.sum())))
    return {"ade": torch.cat(ade).numpy(), "fde": torch.cat(fde).numpy(),
            "interacting": torch.cat(flags).numpy(), "behavior": torch.cat(behaviors).numpy()}


def summarize_errors(errors: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """ADE/FDE over all vehicles, the interacting ones, and the interacting ones per behavior."""
    groups = {"all": np.ones_like(errors["interacting"]), "interacting": errors["interacting"]}
    for name, code in BEHAVIOR_IDS.items():
        groups[f"interacting/{name}"] = errors["interacting"] & (errors["behavior"] == code)
    out = {}
    for name, selected in groups.items():
        count = int(selected.sum())
        if count:
            out[name] = Accuracy(float(errors["ade"][selected].mean()),
                                 float(errors["fde"][selected].mean()), count).as_dict()
    return out


# -- interaction probe -------------------------------------------------------------------------
@dataclass(frozen=True)
class ProbeResult:
    """Predicted mean deceleration [m/s^2] of the target-lane vehicle over the horizon
    (``(v_now - v_H) / (H dt)``) for the ego cutting in ahead of it vs keeping its lane; the
    same with the whole ego (history and futures) moved ``far_offset`` m ahead."""

    cut_in_decel: float
    keep_lane_decel: float
    far_cut_in_decel: float
    far_keep_lane_decel: float

    @property
    def margin(self) -> float:
        return self.cut_in_decel - self.keep_lane_decel

    @property
    def far_margin(self) -> float:
        return self.far_cut_in_decel - self.far_keep_lane_decel


def cut_in_steering(road: RoadGeometry) -> float:
    """The probes' cut-in: the steering bound (0.1 rad) toward the target lane."""
    return 0.1 * math.copysign(1.0, road.lane_centers_y[road.target_lane]
                               - road.lane_centers_y[road.source_lane])


def probe_scene(ego_ahead: float, speed: float = 2.5, horizon: int = 8, dt: float = 0.3,
                road: RoadGeometry = DEFAULT_ROAD, history: int = 8,
                ) -> tuple[PredictionContext, torch.Tensor]:
    """A target-lane vehicle at x = 0 and the ego ``ego_ahead`` m ahead of it in the source lane,
    both at ``speed`` in steady state; two ego candidates from the same state: ``[0]`` keeps
    its lane, ``[1]`` steers into the target lane at the steering bound."""
    y_source = road.lane_centers_y[road.source_lane]
    y_target = road.lane_centers_y[road.target_lane]
    back = dt * torch.arange(history - 1, -1, -1, dtype=torch.float32)
    def steady(x: float, y: float) -> torch.Tensor:
        rows = torch.zeros(history, 4)
        rows[:, 0] = x - speed * back
        rows[:, 1] = y
        rows[:, V] = speed
        return rows
    ego_history = steady(ego_ahead, y_source)
    vehicle_history = steady(0.0, y_target)[None]
    steer = cut_in_steering(road)
    controls = torch.zeros(2, horizon, 2)
    controls[1, :, 0] = steer
    futures = bicycle_rollout(ego_history[-1].expand(2, 4), controls, dt, BicycleParams())
    context = PredictionContext(ego_history=ego_history, vehicle_history=vehicle_history,
                                vehicle_size=torch.tensor([[4.5, 2.0]]), ego_size=(4.5, 2.0),
                                road=road, dt=dt)
    return context, futures


def _shifted(context: PredictionContext, futures: torch.Tensor,
             offset: float) -> tuple[PredictionContext, torch.Tensor]:
    shift = torch.tensor([offset, 0.0, 0.0, 0.0])
    moved = PredictionContext(context.ego_history + shift, context.vehicle_history,
                              context.vehicle_size, context.ego_size, context.road, context.dt)
    return moved, futures + shift


def interaction_probe(predictor: Predictor, ego_ahead: float = 3.0,
                      far_offset: float = 35.0) -> ProbeResult:
    """Cut-in vs lane keeping in :func:`probe_scene`; also with the ego far away."""
    def decel(context: PredictionContext, futures: torch.Tensor) -> list[float]:
        with torch.inference_mode():
            predicted = predictor.predict(context, futures)  # [2, 1, H, 4]
        v_now = float(context.vehicle_history[0, -1, V])
        horizon = predicted.shape[2]
        return [(v_now - float(p)) / (horizon * context.dt) for p in predicted[:, 0, -1, V]]

    context, futures = probe_scene(ego_ahead)
    keep, cut = decel(context, futures)
    far_keep, far_cut = decel(*_shifted(context, futures, far_offset))
    return ProbeResult(cut, keep, far_cut, far_keep)


def ego_speed_probe(predictor: Predictor, ego_ahead: float = 6.0,
                    accel: float = 0.5) -> tuple[float, float]:
    """Does the prediction react to the ego's *speed* during a cut-in? In :func:`probe_scene`,
    the cut-in candidate once accelerating at ``+accel`` and once braking at ``-accel``:
    the target-lane vehicle's predicted final speeds ``(v_H accelerating, v_H braking)``
    [m/s]. A driver yielding to the ego as its leader must end slower behind a braking ego.
    6 m ahead by default: at 3 m every model has the vehicle stop for either candidate."""
    context, futures = probe_scene(ego_ahead)
    controls = torch.zeros(2, futures.shape[1], 2)
    controls[:, :, 0] = cut_in_steering(context.road)
    controls[0, :, 1], controls[1, :, 1] = accel, -accel
    candidates = bicycle_rollout(context.ego_history[-1].expand(2, 4), controls, context.dt,
                                 BicycleParams())
    with torch.inference_mode():
        predicted = predictor.predict(context, candidates)  # [2, 1, H, 4]
    return float(predicted[0, 0, -1, V]), float(predicted[1, 0, -1, V])


# -- calibration of sampled futures -------------------------------------------------------
def nominal_range_coverage(samples: int) -> float:
    """How often one more draw from a distribution falls between the min and max of ``samples``
    independent draws from it (any continuous distribution): ``(S - 1) / (S + 1)``. A
    calibrated sampler's truth lies in its samples' range this often."""
    return (samples - 1) / (samples + 1)


def scenario_calibration(futures: torch.Tensor, windows: WindowSet) -> dict[str, dict]:
    """minADE_S, minFDE_S and range coverage of sampled futures ``[S, W, N, H, 4]`` (for the
    windows' recorded ego futures) against the windows' truth, per group of vehicles: all,
    interacting, and both per behavior.

    ``coverage_x`` / ``coverage_v``: share of vehicles whose true final x / final speed lies
    within the S samples' range (nominal: :func:`nominal_range_coverage`, printed alongside);
    ``spread_x``: median std over the samples of the final x [m]."""
    count = futures.shape[0]
    mask = windows["mask"]
    truth = windows["veh_fut"]
    error = (futures[..., :2] - truth[None, ..., :2]).norm(dim=-1)  # [S, W, N, H]
    min_ade = error.mean(-1).amin(0)
    min_fde = error[..., -1].amin(0)
    final = futures[..., -1, :]  # [S, W, N, 4]
    true_final = truth[..., -1, :]

    def covered(axis: int) -> torch.Tensor:
        lo, hi = final[..., axis].amin(0), final[..., axis].amax(0)
        return (true_final[..., axis] >= lo) & (true_final[..., axis] <= hi)

    cover_x, cover_v = covered(0), covered(V)
    spread = final[..., 0].std(0) if count > 1 else torch.zeros_like(min_ade)
    behavior = windows["behavior"][:, None].expand_as(mask)
    interacting = windows["interacting"] & mask
    groups = {"all": mask, "interacting": interacting}
    for name, code in BEHAVIOR_IDS.items():
        groups[name] = mask & (behavior == code)
        groups[f"interacting/{name}"] = interacting & (behavior == code)
    out: dict[str, dict] = {}
    for name, selected in groups.items():
        n = int(selected.sum())
        if n == 0:
            continue
        out[name] = {"min_ade": float(min_ade[selected].mean()),
                     "min_fde": float(min_fde[selected].mean()),
                     "coverage_x": float(cover_x[selected].float().mean()),
                     "coverage_v": float(cover_v[selected].float().mean()),
                     "spread_x": float(spread[selected].median()), "count": n}
    return {"samples": count, "nominal_coverage": nominal_range_coverage(count),
            "groups": out}


@dataclass(frozen=True)
class ScenarioProbe:
    """The cut-in probe (:func:`probe_scene`, the ego 3 m ahead) under ``samples`` noise draws:
    quantiles of the target-lane vehicle's mean deceleration [m/s^2] for the cut-in and the
    lane-keeping candidate, the zero-noise cut-in value, and Sarle's bimodality coefficient of
    the cut-in decelerations (above 5/9, the uniform distribution's, suggests two modes: yield
    and no yield)."""

    samples: int
    cut_in_q05: float
    cut_in_q25: float
    cut_in_q50: float
    cut_in_q75: float
    cut_in_q95: float
    keep_lane_q05: float
    keep_lane_q50: float
    keep_lane_q95: float
    zero_noise_cut_in: float
    bimodality: float


def bimodality_coefficient(values: np.ndarray) -> float:
    """Sarle's ``(skewness^2 + 1) / (excess kurtosis + 3 (n-1)^2 / ((n-2)(n-3)))`` with the
    sample (bias-corrected) skewness and kurtosis; nan for fewer than 4 values or no spread."""
    x = np.asarray(values, dtype=np.float64)
    n = x.size
    if n < 4 or x.std() == 0.0:
        return float("nan")
    d = x - x.mean()
    m2, m3, m4 = (d**2).mean(), (d**3).mean(), (d**4).mean()
    skew = math.sqrt(n * (n - 1)) / (n - 2) * m3 / m2**1.5
    kurt = (n - 1) / ((n - 2) * (n - 3)) * ((n + 1) * (m4 / m2**2 - 3) + 6)
    return float((skew**2 + 1) / (kurt + 3 * (n - 1) ** 2 / ((n - 2) * (n - 3))))


def scenario_probe(predictor: ScenarioPredictor, samples: int = 256, seed: int = 0,
                   ego_ahead: float = 3.0) -> ScenarioProbe:
    """:class:`ScenarioProbe` of a predictor that declares scenarios (``noise_size`` > 0)."""
    size = predictor.capabilities.noise_size
    if size <= 0:
        raise ValueError(f"predictor '{predictor.name}' samples no scenarios (noise_size 0)")
    context, futures = probe_scene(ego_ahead)
    noise = torch.randn(samples, 1, size, generator=torch.Generator().manual_seed(seed))
    with torch.inference_mode():
        sampled = predictor.predict_scenarios(context, futures, noise)
        central = predictor.predict(context, futures)
    v_now = float(context.vehicle_history[0, -1, V])
    span = futures.shape[1] * context.dt
    decel = ((v_now - sampled[:, :, -1, V]) / span).numpy()  # [2, S]: keep lane, cut in
    keep, cut = decel[0], decel[1]
    q = np.quantile(cut, [0.05, 0.25, 0.5, 0.75, 0.95])
    k = np.quantile(keep, [0.05, 0.5, 0.95])
    return ScenarioProbe(samples, *map(float, q), *map(float, k),
                         float((v_now - central[1, 0, -1, V]) / span),
                         bimodality_coefficient(cut))
