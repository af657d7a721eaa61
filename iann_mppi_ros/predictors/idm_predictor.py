"""IDM predictor: the paper's optimistic interactive baseline ("vehicles always yield").

Every surrounding vehicle follows the core IDM law (``iann_mppi_ros.core.idm``, the same law
the simulator's drivers use) behind the nearest predicted vehicle ahead in its lane, and it
*always* yields to the ego candidate whenever the candidate is in its forced or probabilistic
yield zone (the simulator's zone geometry, with the yield probability fixed at 1): it then also
follows the ego as a leader and the stricter acceleration wins. ``zones`` is that geometry;
for the simulator's sticky yield reading pass the one its drivers decide in,
``BehaviorConfig.zone_geometry(scenario.zones)`` (the probabilistic zone entered by an active
push only, ``YieldZoneGeometry.active_push``): the "IDM oracle", which predicts a yield
wherever a sticky driver may start one. Batched over the K candidates:
all K x N vehicles advance together, ``substeps`` integration steps per ``dt`` like the
simulator, with the ego candidate interpolated linearly between its sampled states.

Two modes (``predict_modes``, a non-learned two-mode baseline): the future under yield is the
one above (IDM with the ego as a leader wherever a zone applies); the future under no yield is
IDM car following that ignores the ego's push (the probabilistic zone) but still gives way in
the forced zone, where every simulated driver does (ignoring the ego there too would drive the
follower through a cut-in ego, an outcome no driver of the simulator has). Both are one
batched rollout of 2 K candidates. The yield probability per (candidate, vehicle) comes from
the zone geometry along the yield rollout: the constructor's ``yield_probability`` when the
candidate pushes into the vehicle's probabilistic zone at some step, else 1 when it enters
the forced zone (both futures are then the same forced yield), else 0 (both futures are the
same car following). Optionally (``seen_yield_decel``), 1 instead of ``yield_probability`` for
a vehicle seen braking at least that hard over the last history step with the ego in one of
its zones: a yield under way, which the simulator's sticky drivers keep up while the ego stays
in their zone. Nothing of it is learned or fitted to a result.

The predictor only sees the N selected vehicles, so a vehicle whose real leader was not
selected drives on the free road toward its desired speed. The desired speed (IDM ``v0``) is
not observable; by default it is inverted from each vehicle's last observed acceleration
(see ``_desired_speed``), a fixed value can be given instead.
"""

from __future__ import annotations

import math

import torch

from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y
from iann_mppi_ros.core.idm import (
    IdmParams,
    idm_acceleration,
    idm_desired_gap,
    yield_braking_floor,
)
from iann_mppi_ros.core.predictor import ModePrediction, PredictionContext, PredictorCapabilities
from iann_mppi_ros.core.yield_zones import YieldZoneGeometry, yield_zone_masks


def yielding_mask(
    ego: torch.Tensor, vehicles: torch.Tensor, lengths: torch.Tensor, lane_width: float,
    zones: YieldZoneGeometry,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(yielding, forced)`` ``[K, N]``: the ego ``[K, 4]`` is in vehicle i's forced or
    probabilistic zone (``vehicles [K, N, 4]``, ``lengths [N]``); a vehicle that always yields
    yields there. ``forced`` alone decides whether a yield may be an emergency stop."""
    forced, probabilistic = yield_zone_masks(ego, vehicles, lengths, lane_width, zones)
    return forced | probabilistic, forced


class IdmPredictor:
    """Interactive, rule-based: IDM car following + always yielding to the ego candidate;
    ``predict_modes``: the yield and no-yield outcomes, ``yield_probability`` where the
    candidate pushes into a probabilistic zone (module docstring)."""

    capabilities = PredictorCapabilities(interactive=True, modes=True)

    def __init__(
        self,
        idm: IdmParams | None = None,
        zones: YieldZoneGeometry | None = None,
        substeps: int = 3,
        desired_speed: float | None = None,
        min_desired_speed: float = 0.5,
        yield_decel_limit: float | None = 1.5,
        max_desired_speed_ratio: float = 2.5,
        yield_probability: float = 0.5,
        name: str = "idm",
        seen_yield_decel: float | None = None,
    ) -> None:
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        if not 0.0 <= yield_probability <= 1.0:
            raise ValueError(f"yield_probability must be in [0, 1], got {yield_probability}")
        self.name = name
        self.yield_probability = yield_probability
        self.seen_yield_decel = seen_yield_decel
        self.idm = idm or IdmParams()
        self.zones = zones or YieldZoneGeometry()
        self.substeps = substeps
        self.desired_speed = desired_speed
        self.min_desired_speed = min_desired_speed
        self.yield_decel_limit = yield_decel_limit  # the simulator's courtesy cap (sim.yaml)
        if not max_desired_speed_ratio >= 1.0:
            raise ValueError(f"max_desired_speed_ratio must be >= 1, got {max_desired_speed_ratio}")
        # Lowest base of the v0 inversion: v0 <= ratio * v for delta's power.
        self._min_base = max_desired_speed_ratio ** -self.idm.delta

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        return self._rollout(context, ego_futures)[0]

    def predict_modes(self, context: PredictionContext,
                      ego_futures: torch.Tensor) -> ModePrediction:
        """The yield future (:meth:`predict`'s), the no-yield future (no yield to a push, the
        forced zone still applies) and the yield probability from the zones the candidate
        enters (module docstring)."""
        k = ego_futures.shape[0]
        futures, forced, zoned = self._rollout(context, ego_futures.repeat(2, 1, 1), modes=True)
        probability = torch.where(forced, 1.0, 0.0)
        probability = torch.where(zoned, self.yield_probability, probability).to(ego_futures)
        if self.seen_yield_decel is not None:
            probability = torch.where(zoned & self._seen_yielding(context)[None], 1.0,
                                      probability)
        return ModePrediction(probability, torch.cat([futures[:k], futures[k:]], 1))

    def _seen_yielding(self, context: PredictionContext) -> torch.Tensor:
        """``[N]``: vehicle i decelerated by at least ``seen_yield_decel`` over the last
        history step with the ego in one of its zones then (a yield under way)."""
        history = context.vehicle_history
        if history.shape[1] < 2:
            return torch.zeros(history.shape[0], dtype=torch.bool, device=history.device)
        accel = (history[:, -1, V] - history[:, -2, V]) / context.dt
        forced, probabilistic = yield_zone_masks(
            context.ego_history[-2].to(history), history[:, -2], context.vehicle_size[:, 0],
            context.road.lane_width, self.zones)
        return (accel <= -float(self.seen_yield_decel)) & (forced | probabilistic)

    def _rollout(
        self, context: PredictionContext, ego_futures: torch.Tensor, modes: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The vehicles' futures ``[K, N, H, 4]`` for the candidates; with ``modes`` the
        candidates come twice (``[2 K', ...]``), the second K' yielding in the forced zone
        only, and the first K' one's zones are kept: whether each candidate enters vehicle i's
        forced zone, and its probabilistic zone, at some step (``[K', N]`` each; empty without
        ``modes``)."""
        k, horizon = ego_futures.shape[0], ego_futures.shape[1]
        history = context.vehicle_history.to(ego_futures)
        n = history.shape[0]
        no_zones = torch.zeros(k // 2 if modes else 0, n, dtype=torch.bool,
                               device=ego_futures.device)
        if n == 0:
            return ego_futures.new_zeros(k, 0, horizon, 4), no_zones, no_zones
        lengths = context.vehicle_size[:, 0].to(ego_futures)
        ego_length = float(context.ego_size[0])
        lane_width = context.road.lane_width
        # Lanes are fixed over the horizon (vehicles keep theirs); same lane = same nearest
        # centreline. Leader candidates: same lane, not oneself.
        centres = torch.tensor(context.road.lane_centers_y).to(ego_futures)
        lane = (history[:, -1, None, Y] - centres).abs().argmin(-1)
        same_lane = (lane[:, None] == lane[None, :]) & ~torch.eye(n, dtype=torch.bool,
                                                                 device=lane.device)
        half_lengths = 0.5 * (lengths[:, None] + lengths[None, :])  # [N, N] bumper offsets
        if self.desired_speed is not None:
            v0 = torch.full((n,), float(self.desired_speed)).to(ego_futures)
        else:
            v0 = self._desired_speed(history, same_lane, half_lengths, context.dt)

        state = history[:, -1].expand(k, n, 4).clone()  # [K, N, 4]
        ego_now = context.ego_history[-1].to(ego_futures).expand(k, 4)
        ego_path = torch.cat([ego_now[:, None], ego_futures], 1)  # [K, H+1, 4]
        h = context.dt / self.substeps
        out = ego_futures.new_empty(k, n, horizon, 4)
        entered_forced, entered = no_zones.clone(), no_zones.clone()
        for step in range(horizon):
            # Yield decisions once per control step from its start, as the simulator does.
            yielding, forced = yielding_mask(ego_path[:, step], state, lengths, lane_width,
                                             self.zones)
            if modes:  # the second half yields in the forced zone only; the first's zones kept
                half = k // 2
                entered_forced |= forced[:half]
                entered |= yielding[:half] & ~forced[:half]
                yielding[half:] = forced[half:]
            for sub in range(self.substeps):
                frac = sub / self.substeps
                ego = torch.lerp(ego_path[:, step], ego_path[:, step + 1], frac)
                accel = self._acceleration(state, ego, ego_length, lengths, v0, same_lane,
                                           half_lengths, yielding, forced)
                state = _advance(state, accel, h)
            out[:, :, step] = state
        return out, entered_forced, entered

    def _desired_speed(self, history: torch.Tensor, same_lane: torch.Tensor,
                       half_lengths: torch.Tensor, dt: float) -> torch.Tensor:
        """IDM v0 per vehicle ``[N]``, inverted from its last observed acceleration:
        ``(v / v0)^delta = 1 - a / a_max - (s* / s)^2``. The base is clamped to
        ``[ratio^-delta, 1]`` (v0 in [v, 2.5 v] by default: the simulator's congested drivers
        want twice the platoon speed, ``params/sim.yaml``) because near equilibrium behind a
        leader the inversion is ill-conditioned and a noisy speed must not give an absurd v0."""
        now = history[:, -1]
        accel = (history[:, -1, V] - history[:, -2, V]) / dt if history.shape[1] > 1 else 0.0
        base = 1.0 - accel / self.idm.a_max - self._interaction(now, same_lane, half_lengths)
        base = base.clamp(self._min_base, 1.0)
        v0 = now[:, V] * base ** (-1.0 / self.idm.delta)
        return v0.clamp(min=self.min_desired_speed)

    def _interaction(self, now: torch.Tensor, same_lane: torch.Tensor,
                     half_lengths: torch.Tensor) -> torch.Tensor:
        """``(s* / s)^2`` behind each vehicle's observed leader (0 without one), ``[N]``."""
        x, speed = now[:, X], now[:, V]
        ahead = x[None, :] - x[:, None]
        distance = torch.where(same_lane & (ahead > 0.0), ahead, torch.full_like(ahead, math.inf))
        nearest, leader = distance.min(-1)
        gap = (nearest - half_lengths.gather(1, leader[:, None]).squeeze(1)).clamp(min=1e-3)
        desired = idm_desired_gap(speed, speed - speed[leader], self.idm)
        return torch.where(torch.isfinite(nearest), (desired / gap) ** 2,
                           torch.zeros_like(speed))

    def _acceleration(
        self, state: torch.Tensor, ego: torch.Tensor, ego_length: float, lengths: torch.Tensor,
        v0: torch.Tensor, same_lane: torch.Tensor, half_lengths: torch.Tensor,
        yielding: torch.Tensor, forced: torch.Tensor,
    ) -> torch.Tensor:
        x, speed = state[..., X], state[..., V]
        ahead = x[:, None, :] - x[:, :, None]  # [K, i, j]: x_j - x_i
        candidate = same_lane & (ahead > 0.0)
        distance = torch.where(candidate, ahead, torch.full_like(ahead, math.inf))
        nearest, leader = distance.min(-1)  # [K, N]
        has_leader = torch.isfinite(nearest)
        bumper_offset = torch.gather(half_lengths.expand(state.shape[0], -1, -1), 2,
                                     leader[..., None]).squeeze(-1)
        gap = torch.where(has_leader, nearest - bumper_offset, torch.full_like(nearest, math.inf))
        leader_speed = torch.gather(speed, 1, leader)
        accel = idm_acceleration(speed, gap, leader_speed, self.idm, desired_speed=v0)
        ego_gap = ego[:, None, X] - x - 0.5 * (ego_length + lengths)
        ego_speed = (ego[:, V] * torch.cos(ego[:, PSI]))[:, None].expand_as(speed)
        behind_ego = idm_acceleration(speed, ego_gap, ego_speed, self.idm, desired_speed=v0)
        floor = yield_braking_floor(forced, ego_gap, self.idm, self.yield_decel_limit)
        behind_ego = torch.maximum(behind_ego, floor)
        return torch.where(yielding, torch.minimum(accel, behind_ego), accel)


def _advance(state: torch.Tensor, accel: torch.Tensor, h: float) -> torch.Tensor:
    """Ballistic move along the heading over ``h`` that stops at v = 0 instead of reversing
    (the simulator's integration, generalized from +x to the vehicle's heading)."""
    v = state[..., V]
    v_next = v + accel * h
    stops = v_next < 0.0
    # -v^2 / (2a) is only evaluated where the vehicle stops (a < 0 there).
    stopping = -(v * v) / (2.0 * torch.where(stops, accel, -torch.ones_like(accel)))
    distance = torch.where(stops, stopping, v * h + 0.5 * accel * h * h)
    psi = state[..., PSI]
    return torch.stack([
        state[..., X] + distance * torch.cos(psi),
        state[..., Y] + distance * torch.sin(psi),
        psi,
        v_next.clamp(min=0.0),
    ], -1)
