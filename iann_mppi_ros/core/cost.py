"""The planning objective J (paper eq. objective), batched over K samples, with its breakdown.

Every term of the paper's objective is here with its own weight (``CostWeights``):

=================  =====================================================  ==================
term               per step                                               steps
=================  =====================================================  ==================
goal_x             lambda^goal 1(|x_k - x_goal|^2 >= eps_x)                k = t+1 .. t+H
goal_y             lambda^goal 1(|y_k - y_goal|^2 >= eps_y)                k = t+1 .. t+H
lane_centering     lambda^l |y^lane_k - y_k|^2                            k = t+1 .. t+H
velocity           lambda^v |v^ref - v_k|^2                               k = t+1 .. t+H
steering/accel     lambda^delta |delta_k|^2 + lambda^a |a_k|^2            k = t .. t+H-1
steering_rate      lambda^j |delta_k - delta_{k+1}|^2                     k = t .. t+H-2
jerk               lambda^s |a_k - a_{k+1}|^2                             k = t .. t+H-2
road_boundary      lambda^b log(1 + exp(-(y_k - y_b)^2)) for both edges   k = t+1 .. t+H
risk               lambda^rho sum_i rho(x^i_k, x^ego_k)                   k = t+1 .. t+H_pred
off_road           (project addition) squared overshoot of the ego's      k = t+1 .. t+H
                   side past an edge
collision          (project addition) lambda^c sum_i max(0, m - c_ik)/m   k = t+1 .. t+H_pred
                   with c_ik the three-circle clearance to vehicle i
lane_keeping       (project addition) lambda^k |y_goal - y^p_k|^2, only   k = t+1 .. t+H
                   while the goal is to keep a lane (``CostContext``);
                   y^p_k = y_k + T_p v_k sin(psi_k), T_p the preview
=================  =====================================================  ==================

Why lane keeping: after the merge the paper's objective has no term that holds the ego on the
lane's centre against the risk term, whose gradient pushes it sideways away from a slower car
ahead (it settled about 0.6 m off the centre; centering's weight is sized for the merge).
The term is zero unless ``CostContext.lane_keeping`` (planner_node's ``keep_lane`` goal,
``core/goal.py``), so the merge itself is the paper's J bit for bit; it is the last column, so
the zero it adds there leaves every sum as it was.

Why a collision term next to rho: the evaluation counts a collision when the three-circle
footprints overlap (2.5 m lateral reach for 4.5 x 2 m cars), while a Gaussian overlap with thin
tails cannot be made both small for a car in the next lane (4 m aside, always the case in a
dense merge) and large near contact. The ramp ``max(0, m - clearance) / m`` is zero beyond the
margin ``m`` (``collision_margin_m``), 1 at touching and grows with penetration; weight 0 gives
the paper's objective exactly.

Goal indicators: the paper writes ``1(|.|^2 < eps)``, which read literally charges for being
*near* the goal; we implement the intended "charge while not within epsilon". The local goal is
``x_goal = x_ego + v_ref H dt`` (from the state at planning time), ``y_goal = y_target_lane``.
``y^lane_k`` is the centre of the lane the ego occupies at step k (the nearest centreline), so
centering pulls towards the target lane once a sample has crossed into it
(``lane_centering: nearest``, the paper's reading). With the default ``committed``,
``y^lane_k`` is the target lane's centre wherever the sample is inside the lateral goal band
(``|y_k - y_goal|^2 < eps_y``): otherwise the band (2.5 m from the target centre, so 0.5 m
short of the lane line with 4 m lanes) is a stall, where the goal counts as reached while
centering pulls back toward the source lane, and an ego can hover there beside an open gap
until the time limit. Committed, the pull leads all the way into the target lane
and only the safety terms hold it back.

"Planning cost" (results tables) is J without the safety terms (risk and collision).

Risk over sampled futures (``RiskConfig``; beyond the paper): with S > 1 scenarios
the vehicle futures are ``[K, S * N, H_pred, 4]``, scenario-major along the vehicle axis. The
pairwise terms are evaluated per (vehicle, step) pair exactly as for one future, summed per
scenario into ``[S, K]``, and each candidate's S scenario totals (weighted risk + collision)
are combined by ``scenario_weights``: the mean (expectation), the mean of the worst
``1 - alpha`` (CVaR), or the worst. The risk and collision columns are the same weighted
combination of their per-scenario sums, so the columns still add up to J. S = 1 is today's J.

Two modes per vehicle (``ModesConfig``; beyond the paper): with ``yield_probability`` p
``[K, N]`` the vehicle futures are ``[K, 2 N, H_pred, 4]``, mode-major (rows 0..N-1 under
yield, N..2N-1 under no yield). The pair values are summed per (mode, vehicle) row into
``[2 N, K]`` (one ``index_add``; the ego's side is prepared once, as for one future), and each
vehicle's two weighted totals c_i(yield), c_i(no yield) are combined per vehicle: ``p c_i(yield)
+ (1 - p) c_i(no yield)`` (``expectation``) or the larger c_i among the modes at least
``chance_epsilon`` likely, the more likely mode always included (``chance``). The risk and
collision columns are the same per-vehicle combination of their own sums, so they add up to J.

Speed: a planning step on a CPU is bound by the number of tensor operations, not by
arithmetic (K x H is only 25,500 elements), so J is written as few, wide operations: each term
is declared once (``TERM_GROUPS``: its name, which is its weight's name, and its rows function),
the goal, control and rate terms of x and y (or steering and acceleration) in one group each,
all rows stacked into one ``[K, T]`` matrix weighted by one multiply, and each side of the
pairwise safety terms (the ego per candidate and step, each vehicle per step) prepared before the
``K x N x H_pred`` part. The same code runs on numpy arrays, which is how the planner scores its
single executed plan on the host (numpy is cheaper per op than torch on a small array).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from iann_mppi_ros.core.array_namespace import clip_, namespace, to_device
from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y
from iann_mppi_ros.core.footprint import CircleAxis, circle_axis, circle_radius, pair_clearance
from iann_mppi_ros.core.gaussian_risk import CovarianceTerms, covariance_terms, overlap_density
from iann_mppi_ros.core.planner_config import CostConfig, ModesConfig, RiskConfig

SCREEN_TOLERANCE = 1e-6  # the most the skipped (vehicle, step) pairs may change weighted J


@dataclass(frozen=True)
class CostContext:
    """What J needs besides the samples: goal, lanes, road edges, sizes.

    ``lane_centers_y`` is a few floats (a tuple, or a small array); ``vehicle_size`` is an
    array of the kind J is evaluated on (a device tensor for the K samples, numpy for the
    host-side evaluation of one plan). ``vehicle_size_host``, when given, is the same sizes as
    a host array of the same values (float32 for a float32 ``vehicle_size``): the pair
    screening reads its cutoffs from it instead of copying ``vehicle_size`` off the device.
    """

    x_goal: float
    y_goal: float
    reference_speed: float
    lane_centers_y: Any  # [L] floats
    boundary_low_y: float
    boundary_high_y: float
    ego_size: tuple[float, float]
    vehicle_size: Any  # [N, 2]
    vehicle_size_host: np.ndarray | None = None  # [N, 2], the same values on the host
    lane_keeping: bool = False  # the lane_keeping term counts (the goal is to keep a lane)

    def for_modes(self) -> CostContext:
        """This context for two futures per vehicle (mode-major ``[2 N, 2]`` sizes, the same
        tiling as two scenarios)."""
        return self.for_scenarios(2)

    def for_scenarios(self, scenarios: int) -> CostContext:
        """This context for ``scenarios`` futures per vehicle (scenario-major ``[S * N, 2]``
        sizes, as J takes them with ``scenarios`` S)."""
        if scenarios == 1:
            return self
        sizes = self.vehicle_size
        tiled = (sizes.repeat(scenarios, 1) if isinstance(sizes, torch.Tensor)
                 else np.tile(sizes, (scenarios, 1)))
        host = None if self.vehicle_size_host is None else np.tile(self.vehicle_size_host,
                                                                    (scenarios, 1))
        return replace(self, vehicle_size=tiled, vehicle_size_host=host)


@dataclass(frozen=True)
class EgoSide:
    """The ego's side of the safety terms over the first ``h_pred`` steps (arrays ``[.., K]``):
    its covariance's isotropic part, circle spacing and radius, the rows ``[dev_cos, dev_sin,
    x, y, ux, uy]`` ``[6, H_pred, K]``, and the box around all candidates per step
    ``(low, high)`` ``[2, H_pred]`` each (None: not screened)."""

    h_pred: int
    iso: Any
    spacing_sq: Any
    radius: Any
    rows: Any
    bounds: tuple[Any, Any] | None


@dataclass(frozen=True)
class PreparedTerms:
    """:meth:`MergeObjective.prepare`'s part of J: the sample-major states ``[4, H, K]``, each
    term group's unweighted rows (``[R, K]``; None for the safety terms, which
    :meth:`MergeObjective.finish` adds), the weights ``[T, 1]`` and the ego's side of the
    safety terms."""

    states: Any
    rows: tuple[Any, ...]
    weights: Any
    ego: EgoSide | None


@dataclass(frozen=True)
class SampleQuantities:
    """What several terms share, computed once per scoring: the samples' states ``[4, H, K]``
    and controls ``[2, H, K]`` sample-major, their squared distances to the local goal
    ``[2, H, K]`` (x, y) and whether each is outside the goal's epsilon band, and the signed
    distances to both road edges ``[2, H, K]`` (y - y_low, y - y_high) with the edges' outward
    signs ``[2, 1, 1]``."""

    xp: Any
    states: Any
    controls: Any
    to_goal_sq: Any
    off_band: Any
    to_edge: Any
    edge_sign: Any


RowsFunction = Callable[[SampleQuantities, CostContext, CostConfig], Any]


def _constant(values: tuple, like: Any) -> Any:
    """A small constant array of ``like``'s kind, dtype and device."""
    if isinstance(like, torch.Tensor):
        return to_device(values, like.dtype, like.device)
    return np.asarray(values, dtype=like.dtype)


def _shared_over_candidates(futures: Any) -> bool:
    """A non-interactive prediction: one future broadcast to all K (stride 0 along K)."""
    if futures.shape[0] <= 1:
        return False
    stride = futures.stride(0) if isinstance(futures, torch.Tensor) else futures.strides[0]
    return stride == 0


def sample_major(states: Any) -> Any:
    """All axes reversed, contiguous: ``[K, H, D]`` -> ``[D, H, K]`` (``[K, N, H, D]`` ->
    ``[D, H, N, K]``), the layout in which J's ops sweep the long sample axis. No copy for the
    planner's own arrays, which are already views of this memory."""
    if isinstance(states, torch.Tensor):
        return states.permute(tuple(reversed(range(states.dim())))).contiguous()
    return np.ascontiguousarray(states.T)


# -- the terms of J, one rows function each (a group computes its terms in one go) -------------
# The per-step quantities are fresh arrays, squared and reduced in place: fewer passes over
# freshly allocated memory, which is what a CPU step is made of here.

def goal_rows(q: SampleQuantities, ctx: CostContext, config: CostConfig) -> Any:
    """goal_x, goal_y: the steps outside epsilon of the local goal, ``[2, K]``. Counted in the
    float dtype (whole numbers <= H, exact; faster than an integer sum over a middle axis)."""
    dtype = q.states.dtype
    return q.off_band.to(dtype).sum(1) if q.xp is torch else q.off_band.sum(1).astype(dtype)


def lane_centering_rows(q: SampleQuantities, ctx: CostContext, config: CostConfig) -> Any:
    """lane_centering: squared distance to the nearest lane centre, or with ``committed``
    inside the lateral goal band to the target lane's centre (module docstring)."""
    xp, y = q.xp, q.states[Y]
    lane_offset = None
    for centre in _host_floats(ctx.lane_centers_y):
        offset = y - centre
        xp.abs(offset, out=offset)
        if lane_offset is None:
            lane_offset = offset
        else:
            xp.minimum(lane_offset, offset, out=lane_offset)
    lane_offset *= lane_offset
    if config.lane_centering == "committed":
        lane_offset = xp.where(q.off_band[1], lane_offset, q.to_goal_sq[1])
    return lane_offset.sum(0)[None]


def velocity_rows(q: SampleQuantities, ctx: CostContext, config: CostConfig) -> Any:
    """velocity: squared deviation from the reference speed."""
    speed_error = q.states[V] - ctx.reference_speed
    speed_error *= speed_error
    return speed_error.sum(0)[None]


def control_rows(q: SampleQuantities, ctx: CostContext, config: CostConfig) -> Any:
    """steering, acceleration: squared controls."""
    return (q.controls * q.controls).sum(1)


def control_rate_rows(q: SampleQuantities, ctx: CostContext, config: CostConfig) -> Any:
    """steering_rate, jerk: squared changes between consecutive controls."""
    change = q.controls[:, 1:] - q.controls[:, :-1]
    change *= change
    return change.sum(1)


def road_boundary_rows(q: SampleQuantities, ctx: CostContext, config: CostConfig) -> Any:
    """road_boundary: the paper's soft boundary at both edges."""
    return _soft_edge(q.xp, q.to_edge).sum((0, 1))[None]


def off_road_rows(q: SampleQuantities, ctx: CostContext, config: CostConfig) -> Any:
    """off_road: the squared overshoot of the ego's side past either edge, (y_low + w/2) - y
    below and y + w/2 - y_high above."""
    overshoot = q.to_edge * q.edge_sign
    overshoot += 0.5 * ctx.ego_size[1]
    clip_(overshoot, low=0.0)
    overshoot *= overshoot
    return overshoot.sum((0, 1))[None]


def lane_keeping_rows(q: SampleQuantities, ctx: CostContext, config: CostConfig) -> Any:
    """lane_keeping: squared distance to the target lane's centre while keeping a lane, else
    zeros (the merge's J unchanged)."""
    if not ctx.lane_keeping:
        k = q.states.shape[-1]
        return (q.states.new_zeros((1, k)) if q.xp is torch
                else np.zeros((1, k), dtype=q.states.dtype))
    preview = config.lane_keeping_preview_s
    if preview == 0.0:
        return q.to_goal_sq[1].sum(0)[None]
    # The offset of a point preview_s ahead along the heading: a heading toward the centre
    # counts as progress, so the pull does not overshoot the centre line.
    xp, states = q.xp, q.states
    offset = xp.sin(states[PSI]) * states[V]
    offset *= preview
    offset += states[Y]
    offset -= ctx.y_goal
    offset *= offset
    return offset.sum(0)[None]


@dataclass(frozen=True)
class TermGroup:
    """Terms of J computed together: their names, in the term matrix's column order, and
    ``rows(quantities, ctx, config) -> [len(names), K]``, unweighted. Each term is weighed by the
    ``CostWeights`` field of its name. ``rows`` None: a safety term, from the pairwise
    evaluation with the predictions (:meth:`MergeObjective.safety`, which gives all of them
    at once). Adding a term: a rows function, its group here, its weight in ``CostWeights``."""

    names: tuple[str, ...]
    rows: RowsFunction | None


TERM_GROUPS = (
    TermGroup(("goal_x", "goal_y"), goal_rows),
    TermGroup(("lane_centering",), lane_centering_rows),
    TermGroup(("velocity",), velocity_rows),
    TermGroup(("steering", "acceleration"), control_rows),
    TermGroup(("steering_rate", "jerk"), control_rate_rows),
    TermGroup(("road_boundary",), road_boundary_rows),
    TermGroup(("risk",), None),
    TermGroup(("off_road",), off_road_rows),
    TermGroup(("collision",), None),
    TermGroup(("lane_keeping",), lane_keeping_rows),  # last: see the module docstring
)
COST_TERMS = tuple(name for group in TERM_GROUPS for name in group.names)
# In the order MergeObjective.safety returns them.
SAFETY_TERMS = tuple(name for group in TERM_GROUPS if group.rows is None for name in group.names)


class MergeObjective:
    """``J(ego_states [K,H,4], controls [K,H,2], vehicle_futures [K,N,H_pred,4])``.

    ``device_resident``: the pair screening of the safety terms stays on the tensors' device
    (every (vehicle, step) pair evaluated, the screened-out ones masked to 0: no host round
    trip, more arithmetic; what a GPU wants). Off (the default, what a CPU wants), the
    screening mask is read on the host and only the pairs it keeps are evaluated. Both give
    the same J up to float rounding (the summation order differs). Numpy input is always
    screened on the host.
    """

    def __init__(self, config: CostConfig, device_resident: bool = False,
                 risk: RiskConfig | None = None, modes: ModesConfig | None = None) -> None:
        self.config = config
        self.risk_config = risk or RiskConfig()
        self.modes_config = modes or ModesConfig()
        self.device_resident = device_resident
        self.weights = config.weights
        self._weight_vector = tuple(float(getattr(config.weights, n)) for n in COST_TERMS)
        self._constant_cache: dict = {}

    def score(
        self, ego_states: Any, controls: Any, vehicle_futures: Any | None, ctx: CostContext,
        scenarios: int = 1, yield_probability: Any | None = None,
    ) -> Any:
        """The samples scored: the weighted cost of every term, ``[K, len(COST_TERMS)]``, columns
        in ``COST_TERMS`` order (J of each sample is the row sum). ``scenarios`` S:
        ``vehicle_futures`` holds S futures per vehicle (``[K, S * N, H_pred, 4]``,
        ``ctx.vehicle_size`` ``[S * N, 2]``), aggregated as the ``RiskConfig`` says.
        ``yield_probability`` ``[K, N]``: ``vehicle_futures`` holds the two modes
        (``[K, 2 N, H_pred, 4]``, ``ctx.for_modes()``), combined as the ``ModesConfig`` says.
        The same as :meth:`prepare` then :meth:`finish`."""
        h_pred = None if vehicle_futures is None else vehicle_futures.shape[2]
        return self.finish(self.prepare(ego_states, controls, ctx, h_pred), vehicle_futures, ctx,
                           scenarios, yield_probability)

    def prepare(
        self, ego_states: Any, controls: Any, ctx: CostContext, h_pred: int | None = None,
    ) -> PreparedTerms:
        """Everything of J that the predictions do not enter: every term but the safety terms,
        and the ego's side of those for the first ``h_pred`` steps (None: not needed). Then
        :meth:`finish` with the predictions, which gives :meth:`score`'s result bit for bit (the
        same operations on the same values, only earlier): the planner computes this part while
        a remote predictor works."""
        xp = namespace(ego_states, controls)
        states = sample_major(ego_states)  # [4, H, K]
        eps, edge_sign, weights = self._constants(states)
        to_goal = states[X:Y + 1] - _constant(((ctx.x_goal,), (ctx.y_goal,)), states)[..., None]
        to_goal *= to_goal
        y = states[Y]
        quantities = SampleQuantities(
            xp, states, sample_major(controls), to_goal_sq=to_goal, off_band=to_goal >= eps,
            to_edge=y - _constant(((ctx.boundary_low_y,), (ctx.boundary_high_y,)), y)[..., None],
            edge_sign=edge_sign)
        rows = tuple(None if group.rows is None else group.rows(quantities, ctx, self.config)
                     for group in TERM_GROUPS)
        ego = None
        if h_pred is not None:
            ego = self._ego_side(states, h_pred, ctx, screen=states.shape[-1] > 1)
        return PreparedTerms(states, rows, weights, ego)

    def finish(self, prepared: PreparedTerms, vehicle_futures: Any | None,
               ctx: CostContext, scenarios: int = 1, yield_probability: Any | None = None) -> Any:
        """:meth:`score` from :meth:`prepare`'s part and the predictions."""
        xp = namespace(prepared.states)
        safety = dict(zip(SAFETY_TERMS, self._safety(
            prepared.states, vehicle_futures, ctx, ego_side=prepared.ego, scenarios=scenarios,
            yield_probability=yield_probability), strict=True))
        rows = xp.concatenate([safety[group.names[0]][None] if r is None else r
                               for group, r in zip(TERM_GROUPS, prepared.rows, strict=True)], 0)
        # [T, K] term-major (contiguous rows, much cheaper than a [K, T] stack), one multiply
        return (rows * prepared.weights).T

    def _constants(self, like: Any) -> tuple[Any, Any, Any]:
        """Goal epsilons ``[2, 1, 1]``, edge signs ``[2, 1, 1]``, weights ``[T, 1]`` as arrays
        of ``like``'s kind (cached per dtype and device)."""
        key = (type(like), like.dtype, getattr(like, "device", None))
        cached = self._constant_cache.get(key)
        if cached is None:
            cfg = self.config
            cached = (_constant(((cfg.goal_epsilon_x,), (cfg.goal_epsilon_y,)), like)[..., None],
                      _constant(((-1.0,), (1.0,)), like)[..., None],
                      _constant(tuple((w,) for w in self._weight_vector), like))
            self._constant_cache[key] = cached
        return cached

    def breakdown(
        self, ego_states: Any, controls: Any, vehicle_futures: Any | None, ctx: CostContext,
        scenarios: int = 1, yield_probability: Any | None = None,
    ) -> tuple[Any, dict[str, Any]]:
        """A plan's (or each sample's) total J ``[K]`` and its weighted terms, name -> ``[K]``."""
        matrix = self.score(ego_states, controls, vehicle_futures, ctx, scenarios,
                            yield_probability)
        return matrix.sum(-1), self.columns(matrix)

    @staticmethod
    def columns(matrix: Any) -> dict[str, Any]:
        """A :meth:`score` result as name -> ``[K]`` (views)."""
        rows = matrix.T  # contiguous per term
        return {name: rows[i] for i, name in enumerate(COST_TERMS)}

    def safety(
        self, ego_states: Any, vehicle_futures: Any | None, ctx: CostContext,
        screen: bool = True, scenarios: int = 1, yield_probability: Any | None = None,
    ) -> tuple[Any, Any]:
        """Unweighted ``(sum rho, sum collision ramp)`` over vehicles and H_pred: ``[K]`` each.

        With ``screen``, only the (vehicle, step) pairs that some candidate comes near are
        evaluated, judged by the boxes around all K candidates' and the vehicle's positions
        at that step. For rho: with ``lambda_max`` the largest variance the two Gaussians can
        add up to along any axis and ``peak`` the largest rho any pair can reach, a pair a gap
        ``g`` apart has rho below ``peak exp(-g^2 / (2 lambda_max))`` for every candidate; the
        cutoff makes all skipped pairs together change the *weighted* risk by less than
        ``SCREEN_TOLERANCE`` (1e-6, below the float32 resolution of a J of order 10). For the
        collision ramp: a pair farther apart than the circles can reach plus the margin has a
        ramp of exactly 0. In a dense merge this leaves about a third of the pairs for rho and
        a few for the ramp.
        """
        return self._safety(sample_major(ego_states), vehicle_futures, ctx, screen,
                            scenarios=scenarios, yield_probability=yield_probability)

    def _ego_side(self, states: Any, h_pred: int, ctx: CostContext, screen: bool) -> EgoSide:
        """The ego's side of the safety terms for the first ``h_pred`` steps of ``states``
        ``[4, H, K]``: nothing of it depends on the predictions."""
        xp = namespace(states)
        cfg = self.config
        ego = states[:, :h_pred]  # [4, H_pred, K]
        ego_psi = ego[PSI]
        ego_cov = covariance_terms(ego_psi, ctx.ego_size[0], ctx.ego_size[1],
                                   cfg.risk_beta_length, cfg.risk_beta_width)
        axis = circle_axis(ego_psi, *ctx.ego_size)
        # [6, H_pred, K]: rows 0-3 for rho, rows 2-5 for the ramp.
        rows = xp.stack([ego_cov.dev_cos, ego_cov.dev_sin, ego[X], ego[Y], axis.ux, axis.uy])
        bounds = None
        if screen:  # the box around all K candidates per step, [2, H_pred] each
            ego_xy = ego[X:Y + 1]
            # (amin and amax: torch.aminmax is several times slower than the two here)
            bounds = ((ego_xy.amin(-1), ego_xy.amax(-1)) if isinstance(ego, torch.Tensor)
                      else (ego_xy.min(-1), ego_xy.max(-1)))
        return EgoSide(h_pred, ego_cov.iso, axis.spacing_sq, axis.radius, rows, bounds)

    def _safety(
        self, states: Any, vehicle_futures: Any | None, ctx: CostContext, screen: bool = True,
        ego_side: EgoSide | None = None, scenarios: int = 1, yield_probability: Any | None = None,
    ) -> tuple[Any, Any]:
        """:meth:`safety` on sample-major ego states ``[4, H, K]``. With ``yield_probability``
        the futures are the two modes, which sum per (mode, vehicle) row (``groups``: one per
        row) and combine per vehicle (:meth:`_combine_modes`).

        Pairwise arrays are ``[P, K]`` over the P screened (vehicle, step) pairs, sample axis
        innermost. The ego's side (position, covariance, circle axis) is computed once per
        step and candidate and gathered per pair (``ego_side``: already computed, by
        :meth:`prepare`); a vehicle's side once per pair (``[P, 1]`` when the prediction is
        shared by all candidates)."""
        xp = namespace(states)
        k = states.shape[-1]
        zeros = states.new_zeros(k) if xp is torch else np.zeros(k, dtype=states.dtype)
        if vehicle_futures is None or vehicle_futures.shape[1] == 0:
            return zeros, zeros
        cfg = self.config
        h_pred = vehicle_futures.shape[2]
        per_group, groups = _sum_groups(vehicle_futures.shape[1], scenarios, yield_probability)
        # A single trajectory (the executed plan) is cheaper to score whole than to screen.
        screen = screen and k > 1
        if ego_side is None or ego_side.h_pred != h_pred or (screen and ego_side.bounds is None):
            ego_side = self._ego_side(states, h_pred, ctx, screen)
        shared = vehicle_futures[:1] if _shared_over_candidates(vehicle_futures) \
            else vehicle_futures
        by_step = sample_major(shared)  # [4, H_pred, N, K or 1]
        others = by_step.transpose(0, 2, 1, 3) if xp is np else by_step.permute(0, 2, 1, 3)
        n = by_step.shape[2]
        by_step = by_step.reshape(4, h_pred * n, by_step.shape[3])  # row h N + i, a view
        sizes = ctx.vehicle_size  # [N, 2]
        risk_pairs, collision_pairs = self._near_pairs(ego_side, others, ctx, screen,
                                                       states.device if xp is torch else None)
        ego_rows = ego_side.rows

        risk = zeros
        if len(risk_pairs[0]):
            n_idx, h_idx, keep = risk_pairs
            e = _rows(ego_rows[:4], h_idx)  # [4, P, K]
            o = _rows(by_step, h_idx * n + n_idx)  # [4, P, K or 1]
            other_cov = covariance_terms(o[PSI], sizes[n_idx, 0, None], sizes[n_idx, 1, None],
                                         cfg.risk_beta_length, cfg.risk_beta_width)
            rho = overlap_density(e[2] - o[X], e[3] - o[Y],
                                  CovarianceTerms(ego_side.iso, e[0], e[1]), other_cov)
            if keep is not None:
                rho = torch.where(keep, rho, 0.0)
            rho = self._no_yield_window(rho, n_idx, h_idx, n, yield_probability)
            risk = _by_scenario(rho, n_idx, per_group, groups)

        collision = zeros
        if len(collision_pairs[0]) and self.weights.collision != 0.0:
            n_idx, h_idx, keep = collision_pairs
            e = _rows(ego_rows[2:], h_idx)
            o = _rows(by_step, h_idx * n + n_idx)
            clearance = pair_clearance(
                e[0] - o[X], e[1] - o[Y],
                CircleAxis(e[2], e[3], ego_side.spacing_sq, ego_side.radius),
                circle_axis(o[PSI], sizes[n_idx, 0, None], sizes[n_idx, 1, None]))
            margin = cfg.collision_margin_m
            ramp = (margin - clearance).clip(min=0.0)
            if keep is not None:
                ramp = torch.where(keep, ramp, 0.0)
            ramp = self._no_yield_window(ramp, n_idx, h_idx, n, yield_probability)
            collision = _by_scenario(ramp, n_idx, per_group, groups) / margin
        if yield_probability is not None:
            return self._combine_modes(xp, risk, collision, yield_probability, k)
        if scenarios == 1:
            return risk, collision
        return self._aggregate(xp, risk, collision, scenarios, k)

    def _aggregate(self, xp: Any, risk: Any, collision: Any, scenarios: int,
                   k: int) -> tuple[Any, Any]:
        """The per-scenario sums (``[S, K]``, or ``[K]`` zeros where no pair counted) combined
        with :meth:`scenario_weights` of their weighted totals."""
        risk, collision = _full(xp, risk, (scenarios, k)), _full(xp, collision, (scenarios, k))
        weights = self.scenario_weights(self.weights.risk * risk
                                        + self.weights.collision * collision)
        if weights is None:  # expectation
            return risk.mean(0), collision.mean(0)
        return (weights * risk).sum(0), (weights * collision).sum(0)

    def _no_yield_window(self, values: Any, vehicle_index: Any, step_index: Any, rows: int,
                         yield_probability: Any | None) -> Any:
        """Pair values ``[P, K]`` with the no-yield mode's pairs (rows N .. 2N - 1) beyond
        ``modes.no_yield_steps`` zeroed (``ModesConfig``: the contingency reading); as they
        are without modes or with 0."""
        steps = self.modes_config.no_yield_steps
        if yield_probability is None or steps == 0:
            return values
        counted = (vehicle_index < rows // 2) | (step_index < steps)
        return values * counted[:, None]

    def _combine_modes(self, xp: Any, risk: Any, collision: Any, yield_probability: Any,
                       k: int) -> tuple[Any, Any]:
        """The per-(mode, vehicle) sums (``[2 N, K]``, or ``[K]`` zeros where no pair counted)
        combined per vehicle as ``ModesConfig.safety`` says, summed over the vehicles: ``[K]``
        risk and collision. ``yield_probability [K, N]`` (or ``[1, N]``, shared)."""
        n = yield_probability.shape[-1]
        risk, collision = _full(xp, risk, (2 * n, k)), _full(xp, collision, (2 * n, k))
        p = yield_probability.T  # [N, K or 1]
        if self.modes_config.safety == "expectation":
            def expected(rows: Any) -> Any:
                return (p * rows[:n] + (1.0 - p) * rows[n:]).sum(0)
            return expected(risk), expected(collision)
        epsilon = self.modes_config.chance_epsilon
        # A mode counts when it is at least epsilon likely, or the more likely one.
        yield_counts = (p >= epsilon) | (p >= 0.5)
        no_yield_counts = (1.0 - p >= epsilon) | (p <= 0.5)
        totals = self.weights.risk * risk + self.weights.collision * collision
        use_yield = yield_counts & (~no_yield_counts | (totals[:n] >= totals[n:]))

        def chosen(rows: Any) -> Any:
            return xp.where(use_yield, rows[:n], rows[n:]).sum(0)
        return chosen(risk), chosen(collision)

    def scenario_weights(self, totals: Any) -> Any | None:
        """``[S, K]`` weights over the scenarios of each candidate (each column sums to 1)
        that turn the scenarios' ``totals [S, K]`` into the configured aggregate (None: the
        plain mean, ``expectation``). CVaR_alpha of S equally likely scenarios: sorted worst
        first, each takes up to 1/S of the tail mass 1 - alpha until it is spent, divided by
        1 - alpha; ``worst`` is all the weight on the worst."""
        risk = self.risk_config
        if risk.aggregate == "expectation":
            return None
        s = totals.shape[0]
        tail = 1.0 - risk.cvar_alpha if risk.aggregate == "cvar" else 0.0
        if tail * s <= 1.0:
            ranked = [1.0] + [0.0] * (s - 1)  # the worst alone
        else:
            ranked = [min(max(tail - i / s, 0.0), 1.0 / s) / tail for i in range(s)]
        if isinstance(totals, torch.Tensor):
            order = torch.sort(totals, dim=0, descending=True, stable=True).indices
            by_rank = to_device(tuple((w,) for w in ranked), totals.dtype, totals.device)
            return torch.zeros_like(totals).scatter_(0, order, by_rank.expand_as(totals))
        order = np.argsort(-totals, axis=0, kind="stable")
        weights = np.zeros_like(totals)
        np.put_along_axis(weights, order,
                          np.broadcast_to(np.asarray(ranked, totals.dtype)[:, None],
                                          totals.shape), axis=0)
        return weights

    def _near_pairs(
        self, ego: EgoSide, others: Any, ctx: CostContext, screen: bool, device: Any,
    ) -> tuple[tuple[Any, Any, Any], tuple[Any, Any, Any]]:
        """``(vehicle index, step index, keep)`` arrays of the pairs to evaluate for rho and for
        the collision ramp (the ego's side ``ego``, ``others [4, N, H_pred, K or 1]``;
        ``device``: the tensors' device, None for numpy).

        On the host path the masks are tiny (``[N, H_pred]``) and made on the host: the
        indices are the kept pairs only, ``keep`` is None. Device-resident (tensors, with
        ``device_resident``), the indices are all pairs and ``keep [P, 1]`` (bool, on the
        device) says which count."""
        n, h_pred = others.shape[1], others.shape[2]
        device_mask = self.device_resident and device is not None
        if not screen:
            if device_mask:
                pairs = (*self._all_pairs(n, h_pred, device), None)
                return pairs, pairs
            pairs = (*self._index_arrays(np.ones((n, h_pred), dtype=bool).nonzero(), device),
                     None)
            return pairs, pairs
        other_xy = others[X:Y + 1]
        assert ego.bounds is not None
        e_lo, e_hi = ego.bounds  # [2, H_pred]
        if device is not None:
            o_lo, o_hi = (other_xy[..., 0], other_xy[..., 0]) if other_xy.shape[-1] == 1 \
                else (other_xy.amin(-1), other_xy.amax(-1))  # [2, N, H_pred]
            gap = torch.maximum(o_lo - e_hi[:, None], e_lo[:, None] - o_hi).amax(0)
            if not device_mask:
                gap = gap.cpu().numpy()
        else:
            o_lo, o_hi = other_xy.min(-1), other_xy.max(-1)
            gap = np.maximum(o_lo - e_hi[:, None], e_lo[:, None] - o_hi).max(0)
        risk_cutoff, collision_cutoff = self._screen_distances(ctx, n * h_pred)
        if device_mask:
            n_idx, h_idx = self._all_pairs(n, h_pred, device)  # n-major, like gap's rows
            return ((n_idx, h_idx, (gap < risk_cutoff).reshape(-1, 1)),
                    (n_idx, h_idx, (gap < collision_cutoff).reshape(-1, 1)))
        return ((*self._index_arrays((gap < risk_cutoff).nonzero(), device), None),
                (*self._index_arrays((gap < collision_cutoff).nonzero(), device), None))

    @staticmethod
    def _all_pairs(n: int, h_pred: int, device: torch.device) -> tuple[Any, Any]:
        """Vehicle and step index of every (vehicle, step) pair, vehicle-major, made on the
        device (no host-to-device copy)."""
        n_idx = torch.arange(n, device=device)[:, None].expand(n, h_pred).reshape(-1)
        h_idx = torch.arange(h_pred, device=device)[None].expand(n, h_pred).reshape(-1)
        return n_idx, h_idx

    @staticmethod
    def _index_arrays(pairs: tuple[np.ndarray, np.ndarray], device: Any) -> tuple[Any, Any]:
        if device is not None:
            return tuple(torch.from_numpy(i).to(device) for i in pairs)
        return pairs

    def _screen_distances(self, ctx: CostContext, pair_count: int) -> tuple[float, float]:
        """Box gaps beyond which the skipped pairs change the weighted risk by less than
        ``SCREEN_TOLERANCE`` in total, and beyond which the collision ramp is exactly 0."""
        cfg = self.config
        sizes = (ctx.vehicle_size if ctx.vehicle_size_host is None
                 else ctx.vehicle_size_host).tolist()  # [N][2], a small host list
        longest = max(s[0] for s in sizes)
        widest = max(s[1] for s in sizes)
        smallest = min(min(s) for s in sizes)
        betas = (cfg.risk_beta_length, cfg.risk_beta_width)
        # Variance of the summed Gaussian along any axis: at most lambda_max, at least lambda_min.
        lambda_max = max(betas) * (max(ctx.ego_size) + max(longest, widest))
        lambda_min = min(betas) * (min(ctx.ego_size) + smallest)
        peak = 1.0 / (2.0 * math.pi * lambda_min)  # largest rho of any pair
        # A pair a gap g apart on either axis has rho <= peak exp(-g^2 / (2 lambda_max)).
        ratio = self.weights.risk * peak * pair_count / SCREEN_TOLERANCE
        risk_cutoff = math.sqrt(2.0 * lambda_max * math.log(max(ratio, 1.0)))

        def reach(length: float, width: float) -> float:  # farthest circle point from centre
            return length / 3.0 + circle_radius(length, width)

        return (risk_cutoff,
                reach(*ctx.ego_size) + reach(longest, widest) + cfg.collision_margin_m)


def _rows(table: Any, index: Any) -> Any:
    """``table[:, index]`` (``[D, R, K]`` -> ``[D, P, K]``): the pairs' rows, copied row by row
    (torch's ``index_select``: several times faster on the CPU than the general advanced
    indexing here, the same values; BENCHMARKS.md)."""
    if isinstance(table, torch.Tensor):
        return table.index_select(1, index)
    return np.take(table, index, axis=1)


def _sum_groups(rows: int, scenarios: int, yield_probability: Any | None) -> tuple[int, int]:
    """``(rows per group, groups)`` of the safety sums over ``rows`` vehicle futures: one group
    per scenario, or with modes (``yield_probability [K, N]``) one per (mode, vehicle) row."""
    if yield_probability is not None:
        if rows != 2 * yield_probability.shape[-1]:
            raise ValueError(f"{rows} vehicle futures are not the two modes of "
                             f"{yield_probability.shape[-1]} vehicles")
        return 1, rows
    if rows % scenarios:
        raise ValueError(f"{rows} vehicle futures are not {scenarios} scenarios of the same "
                         "vehicles")
    return rows // scenarios, scenarios


def _full(xp: Any, values: Any, shape: tuple[int, int]) -> Any:
    """Per-group sums ``values`` as ``shape``: ``[K]`` zeros (no pair counted) made full."""
    if values.ndim == 2:
        return values
    return values.new_zeros(shape) if xp is torch else np.zeros(shape, values.dtype)


def _by_scenario(values: Any, vehicle_index: Any, per_scenario: int, scenarios: int) -> Any:
    """Pair values ``[P, K]`` summed over the pairs: ``[K]`` for one scenario (the plain sum,
    today's J), ``[S, K]`` per scenario for more (pair p belongs to scenario
    ``vehicle_index[p] // per_scenario``)."""
    if scenarios == 1:
        return values.sum(0)
    scenario = vehicle_index // per_scenario
    if isinstance(values, torch.Tensor):
        out = values.new_zeros(scenarios, values.shape[1])
        return out.index_add_(0, scenario, values)
    out = np.zeros((scenarios, values.shape[1]), dtype=values.dtype)
    np.add.at(out, scenario, values)
    return out


def _soft_edge(xp: Any, distance: Any) -> Any:
    """The paper's road-boundary term ``log(1 + exp(-d^2))``.

    Written with log rather than log1p (torch's CPU log1p is not vectorized): the absolute
    error is below 6e-8 per step. ``d^2`` is capped at 80 so exp stays a normal float32
    (denormals are far slower on x86 CPUs), a change below 1e-34.
    """
    term = distance * distance
    clip_(term, high=80.0)
    xp.negative(term, out=term)
    xp.exp(term, out=term)
    term += 1.0
    return xp.log(term, out=term)


def _host_floats(values: Any) -> list[float]:
    """A small array (lane centres) as Python floats, so each enters J as a scalar operand."""
    if isinstance(values, torch.Tensor):
        return values.tolist()
    return [float(v) for v in np.asarray(values).ravel()]


def planning_cost(terms: dict[str, Any]) -> Any:
    """J without the safety terms (the "planning cost" of the paper's results tables: J
    without rho; the collision term is this project's companion of rho, so it goes too)."""
    return sum(v for name, v in terms.items() if name not in SAFETY_TERMS)
