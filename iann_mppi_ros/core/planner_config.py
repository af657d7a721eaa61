"""Typed planner configuration with the paper's Table simulation-params as defaults.

Loaded from the ``planner`` namespace of ``params/planner.yaml``. Noise variances: the paper
prints ``Sigma = diag(0.1, 1e-3)`` and ``Sigma_spline = diag(0.1, 5e-4)``; read in the control
order ``[delta, a]`` that would give steering a standard deviation of 0.32 rad, three times its
0.1 rad bound, so we read them as (acceleration variance, steering variance) and name each.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from iann_mppi_ros.core.bicycle_model import BicycleParams
from iann_mppi_ros.core.config import bounded, check, check_fields, load_config

# Upper bounds of the sizes and magnitudes: a finite but absurd value (K = 10**9, dt = 1e300)
# would exhaust memory or overflow the cost instead of failing with the key named.
MAX_SAMPLES = 100_000
MAX_HORIZON = 1000
MAX_VEHICLES = 1024
MAX_DT_S = 10.0
MAX_STEERING_RAD = 1.5  # just below pi/2
MAX_ACCEL = 20.0  # [m/s^2], about 2 g


def weight(default: float) -> Any:
    """A cost weight's field: ``default``, at least 0."""
    return bounded(default, 0, note=" (a cost weight)")


@dataclass(frozen=True)
class CostWeights:
    """lambda^* of the paper's objective (eq. objective), one per term, plus ``off_road``.

    ``off_road`` is this project's addition: the paper's boundary term
    ``log(1 + exp(-(y - y_b)^2))`` peaks *at* the boundary and decays beyond it, so on its own it
    would let a sample that has already left the road escape cost. ``off_road`` charges the
    squared distance by which the ego's side leaves the road.

    Scale: with the paper's temperature lambda = 1 the weights are sized so that a good plan
    costs about 10 and sample-to-sample differences are a few units (effective sample size of a
    few hundred out of 1500); ten times larger weights collapse the weights onto one sample and
    the closed loop weaves between lanes. Chosen on the empty-target-lane closed loop (merge in
    about 9 s, no overshoot), before any Monte Carlo evaluation.
    """

    goal_x: float = weight(0.1)
    goal_y: float = weight(1.0)
    lane_centering: float = weight(0.2)
    velocity: float = weight(0.5)
    steering: float = weight(5.0)
    acceleration: float = weight(0.5)
    steering_rate: float = weight(20.0)
    jerk: float = weight(1.0)
    road_boundary: float = weight(1.0)
    risk: float = weight(1000.0)
    off_road: float = weight(50.0)
    collision: float = weight(50.0)
    # Only while keeping a lane (core/goal.py; the term is 0 in the merge, the paper's J).
    # Behind a slower car the risk term pushes the ego sideways, away from the centre (the
    # centre is a maximum of the risk), and lane_centering (0.2) is sized for the merge and
    # loses. With the 1 s preview (CostConfig.lane_keeping_preview_s) 10 holds the centre
    # within 0.2 m from 5 s after the merge in the lead-car closed loops (test_goal.py,
    # test_goal_ros.py) with a margin that 4 lacks; the price, sharper MPPI weights while
    # keeping a lane, and the figures: docs/integration.md.
    lane_keeping: float = weight(10.0)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class CostConfig:
    """Objective J settings. ``goal_epsilon_*`` are the epsilon of the goal indicators [m^2].

    The paper writes the goal terms as ``lambda^goal 1(|x_k - x_goal|^2 < eps)``, which read
    literally *charges* for being near the goal; the intended meaning is implemented: charge
    while the sample is NOT within epsilon of the local goal.
    """

    weights: CostWeights = field(default_factory=CostWeights)
    goal_epsilon_x: float = bounded(4.0, 0, low_open=True)
    goal_epsilon_y: float = bounded(6.25, 0, low_open=True)
    # nearest: y^lane is the nearest lane centre (paper); committed: the target lane's centre
    # inside the lateral goal band (cost.py explains the stall this removes).
    lane_centering: Literal["nearest", "committed"] = "committed"
    risk_beta_length: float = bounded(0.25, 0, low_open=True)
    risk_beta_width: float = bounded(0.25, 0, low_open=True)
    collision_margin_m: float = bounded(0.5, 0, low_open=True)
    # [s] lane_keeping charges the offset of the point this far ahead along the heading
    # (0: of the ego itself), which damps the approach to the centre line
    lane_keeping_preview_s: float = bounded(1.0, 0, 10.0)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class SamplingConfig:
    """How the K control samples are drawn (paper Algorithm 1, steps 1-2).

    ``sigma`` and ``sigma_spline`` are the paper's ``Sigma = diag(0.1, 1e-3)`` and
    ``Sigma_spline = diag(0.1, 5e-4)`` as printed (variances); ``sigma_order`` says which
    control each diagonal entry belongs to. The paper orders its controls ``u = [delta, a]``
    (steering, acceleration), so the literal reading is ``steering_acceleration`` (steering
    variance 0.1: std 0.32 rad against bounds of +-0.1 rad, nearly bang-bang noise;
    acceleration variance 1e-3: std 0.03 m/s^2 against +-0.5). The default,
    ``acceleration_steering``, reads them the other way round, which scales each noise with its
    bounds (acceleration std 0.32 m/s^2, steering std 0.03 rad). Both are run in the results.

    ``weighting``: ``biased`` is Biased-MPPI's ``exp(-C / lambda)`` (paper eq.
    biased-mppi-weight), which any mixture of samples admits; ``importance`` is plain MPPI's
    importance weight (eq. importance-weight), valid for a single Gaussian only, so it requires
    ``use_spline_prior: false``.
    """

    num_samples: int = bounded(1500, 2, MAX_SAMPLES)
    samples_per_spline: int = bounded(300, 1)
    use_spline_prior: bool = True
    sigma: tuple[float, float] = (0.1, 1e-3)
    sigma_spline: tuple[float, float] = (0.1, 5e-4)
    sigma_order: Literal["acceleration_steering", "steering_acceleration"] = (
        "acceleration_steering")
    weighting: Literal["biased", "importance"] = "biased"

    def __post_init__(self) -> None:
        check_fields(self)
        check(2 * self.samples_per_spline < self.num_samples, "samples_per_spline",
              f"2 * samples_per_spline ({2 * self.samples_per_spline}) must be < num_samples "
              f"({self.num_samples}) so the nominal distribution keeps samples")
        for name in ("sigma", "sigma_spline"):
            value = getattr(self, name)
            check(len(value) == 2 and all(v >= 0.0 for v in value), name,
                  f"must be two variances >= 0, got {list(value)}")
        check(self.weighting == "biased" or not self.use_spline_prior, "weighting",
              "'importance' (plain MPPI) assumes one Gaussian: set use_spline_prior: false")

    def _steer_accel(self, diag: tuple[float, float]) -> tuple[float, float]:
        if self.sigma_order == "steering_acceleration":
            return diag[0], diag[1]
        return diag[1], diag[0]

    @property
    def noise_var(self) -> tuple[float, float]:
        """Nominal noise variances as (steering, acceleration), the controls' order."""
        return self._steer_accel(self.sigma)

    @property
    def spline_var(self) -> tuple[float, float]:
        """Spline-mode noise variances as (steering, acceleration)."""
        return self._steer_accel(self.sigma_spline)


@dataclass(frozen=True)
class SplinePriorConfig:
    """Spline prior path and its PID (speed) + Stanley (steering) tracker."""

    lane_change_time_s: float = bounded(8.0, 0, low_open=True)
    min_length_m: float = bounded(15.0, 0, low_open=True)
    stanley_gain: float = 0.5
    stanley_softening: float = bounded(1.0, 0, low_open=True)
    speed_kp: float = 0.5
    speed_ki: float = 0.05
    speed_kd: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self)


MAX_SCENARIOS = 64


@dataclass(frozen=True)
class RiskConfig:
    """Risk over sampled futures (beyond the paper, which scores one prediction per
    candidate). With ``samples`` S > 1 the predictor gives S futures per candidate and vehicle
    (a stochastic model: ``student_stochastic``; one noise draw per scenario and vehicle for
    all K candidates), J's safety terms (risk, collision) are computed per scenario, and
    ``aggregate`` combines the S scenario totals of each candidate:

    - ``expectation``: their mean;
    - ``cvar``: CVaR at ``cvar_alpha``, the mean of the worst ``1 - cvar_alpha`` of the
      scenarios (equally likely; the scenario on the boundary counts with its fraction). With
      ``(1 - cvar_alpha) S <= 1`` that is the worst scenario alone (alpha = 0.9 and S <= 10);
    - ``worst``: the worst scenario (CVaR as alpha -> 1).

    ``samples: 1`` is the paper's planner: one zero-noise prediction per candidate, J unchanged.
    """

    samples: int = bounded(  # S futures per candidate and vehicle (1: one zero-noise prediction)
        1, 1, MAX_SCENARIOS)
    aggregate: Literal["expectation", "cvar", "worst"] = "expectation"  # over the S scenarios
    cvar_alpha: float = bounded(  # CVaR level: the mean of the worst 1 - alpha of the scenarios
        0.9, 0, 1, high_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class ModesConfig:
    """Two outcomes per vehicle (beyond the paper): with ``enabled`` the predictor gives, per
    candidate and vehicle, a yield probability p and the futures under yield and under no
    yield (``predict_modes``), and J's safety terms (risk, collision), sums over vehicles, are
    per vehicle i:

    - ``expectation``: ``p c_i(yield) + (1 - p) c_i(no yield)``;
    - ``chance``: the worst ``c_i(mode)`` over the modes at least ``chance_epsilon`` likely
      (the plan must be safe in each of them), the more likely mode always among them (both
      at p = 0.5; so an epsilon above 0.5 leaves the most likely mode alone, 0 is the worst
      of both).

    ``c_i`` is vehicle i's weighted risk + collision. The progress and comfort terms are the
    ego's own and stay as they are. ``enabled: false`` is the single-future planner.

    ``no_yield_steps`` (0: the whole horizon) reads the no-yield mode as a contingency: its
    safety terms count over its first this many steps only. The plan is re-planned every
    step, so beyond the time the ego needs to see that no yield came and turn back, the
    no-yield branch is not the plan the ego would drive; within it, the plan must be safe
    against a driver who does not yield. The yield mode counts over the whole horizon.
    """

    enabled: bool = False  # plan against the two modes (needs a predictor with predict_modes)
    safety: Literal["expectation", "chance"] = "expectation"  # per vehicle, over the modes
    chance_epsilon: float = bounded(  # chance: the modes at least this likely must be safe
        0.1, 0, 1)
    # the no-yield mode's safety over its first steps only (0: all)
    no_yield_steps: int = bounded(0, 0, 1000)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class PlannerConfig:
    """IANN-MPPI planner. Defaults: the paper's Table simulation-params."""

    horizon: int = bounded(17, 2, MAX_HORIZON)
    prediction_horizon: int = 8
    dt: float = bounded(0.3, 0, MAX_DT_S, low_open=True)
    num_vehicles: int = bounded(5, 0, MAX_VEHICLES)
    vehicle_range_m: float = bounded(40.0, 0, low_open=True)
    steering_min: float = bounded(-0.1, -MAX_STEERING_RAD, 0)
    steering_max: float = bounded(0.1, 0, MAX_STEERING_RAD)
    accel_min: float = bounded(-0.5, -MAX_ACCEL, 0, note=" (the fallback decelerates at accel_min)")
    accel_max: float = bounded(0.5, high=MAX_ACCEL)
    temperature: float = bounded(1.0, 0, low_open=True)  # lambda
    eta: float = bounded(  # cancels in the normalized weights; kept for the paper's eq.
        1.0, 0, low_open=True)
    reference_speed: float = bounded(2.5, 0)  # used when the observation carries none
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    report_predictions: bool = True
    ego_length: float = 4.5  # used when the observation carries no ego_size
    ego_width: float = 2.0
    bicycle: BicycleParams = field(default_factory=BicycleParams)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    spline: SplinePriorConfig = field(default_factory=SplinePriorConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    risk: RiskConfig = field(default_factory=RiskConfig)
    modes: ModesConfig = field(default_factory=ModesConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        check(1 <= self.prediction_horizon <= self.horizon, "prediction_horizon",
              f"must be in [1, horizon={self.horizon}], got {self.prediction_horizon}")
        # The fallback command (steering 0, accel_min) must lie inside the bounds and slow
        # the car down; beyond pi/2 the bicycle model's tan(delta) has no meaning.
        check(self.steering_min < self.steering_max, "steering_max",
              "steering_min must be below steering_max")
        check(self.accel_min < self.accel_max, "accel_max", "accel_min must be below accel_max")
        check(not (self.modes.enabled and self.risk.samples > 1), "modes.enabled",
              f"the two-mode planner scores one prediction per mode; set risk.samples: 1 "
              f"(got {self.risk.samples}) or modes.enabled: false")


PLANNER_NODE_NAME = "planner_node"


def load_planner_config(path: str | Path,
                        overrides: Mapping[str, Any] | None = None) -> PlannerConfig:
    """The ``planner`` namespace of a planner params file (ROS 2 YAML), with ``overrides``
    (dotted keys relative to it, e.g. ``{"sampling.num_samples": 400}``) over it."""
    return load_config(PlannerConfig, path, PLANNER_NODE_NAME, overrides, section="planner")
