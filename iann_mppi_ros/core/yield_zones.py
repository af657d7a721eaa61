"""Yield-zone geometry: where a surrounding driver has to (forced) or may (probabilistic) give
way to the ego. One definition for the simulator's drivers (``sim_node.behaviors``, which adds
the per-step yield decision and draws the ASCII sketch) and the IDM predictor, which assumes
drivers always yield inside either zone. Numpy or torch, broadcast over leading dims.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from iann_mppi_ros.core.array_namespace import namespace
from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y
from iann_mppi_ros.core.config import bounded, check, check_fields


@dataclass(frozen=True)
class YieldZoneGeometry:
    """Zone thresholds (the ``scenario.zones`` parameters of the simulator)."""

    forced_range: float = bounded(  # ego at most this far ahead of the vehicle [m]
        30.0, 0, low_open=True)
    # Where the forced zone starts: the ego's centre in the vehicle's lane corridor and more
    # than this far ahead of the vehicle's centre [m]. 0: "directly in its path" as soon as
    # the ego's centre is ahead of the driver's; L_ego (4.5): only once the ego is fully ahead.
    forced_min_ahead: float = 0.0
    probabilistic_ahead: float = bounded(12.0, 0, low_open=True)  # x_ego - x_i <= this [m]
    probabilistic_behind_fraction: float = bounded(0.5, 0)  # x_ego - x_i >= -fraction * L_i [-]
    lateral_speed_threshold: float = bounded(0.05, 0)  # "moving toward the lane" [m/s]
    boundary_margin: float = bounded(0.5, 0)  # or ego centre this close to the shared lane line [m]

    def __post_init__(self) -> None:
        check_fields(self)
        check(0.0 <= self.forced_min_ahead < self.forced_range, "forced_min_ahead",
              f"must be in [0, forced_range), got {self.forced_min_ahead}")

    def active_push(self, lateral_speed_threshold: float) -> YieldZoneGeometry:
        """The same zones, but the probabilistic one entered only by an active merge attempt:
        lateral speed toward the driver's lane above ``lateral_speed_threshold``, no boundary
        margin (an ego hovering at the line without pushing is not attempting). The sticky
        yield's zone (``sim_node.behaviors``), and the IDM oracle's."""
        return replace(self, lateral_speed_threshold=lateral_speed_threshold,
                       boundary_margin=0.0)


def yield_zone_masks(
    ego: Any, vehicles: Any, lengths: Any, lane_width: float, zones: YieldZoneGeometry,
) -> tuple[Any, Any]:
    """``(forced, probabilistic)`` masks ``[..., N]`` for the ego ``[..., 4]`` and vehicles
    ``[..., N, 4]`` of lengths ``[N]``.

    Forced: the ego's centre is in vehicle i's lane corridor, more than ``forced_min_ahead``
    and at most ``forced_range`` ahead of i's centre. Probabilistic: the ego's centre is in an
    adjacent corridor, beside or just ahead of i, and moving toward i's lane (or already within
    ``boundary_margin`` of the line).
    """
    xp = namespace(ego, vehicles)
    ahead = ego[..., None, X] - vehicles[..., X]
    lateral = ego[..., None, Y] - vehicles[..., Y]
    distance = abs(lateral)
    half_lane = 0.5 * lane_width
    own_corridor = distance < half_lane
    forced = own_corridor & (ahead > zones.forced_min_ahead) & (ahead <= zones.forced_range)
    adjacent = (distance >= half_lane) & (distance < 3.0 * half_lane)
    beside_or_ahead = (ahead >= -zones.probabilistic_behind_fraction * lengths) & (
        ahead <= zones.probabilistic_ahead)
    # Lateral speed toward i's lane centre: positive when the ego closes in on it.
    speed_toward = -xp.sign(lateral) * (ego[..., None, V] * xp.sin(ego[..., None, PSI]))
    merging = (speed_toward > zones.lateral_speed_threshold) | (
        distance - half_lane < zones.boundary_margin)
    return forced, adjacent & beside_or_ahead & merging


@dataclass(frozen=True)
class YieldRule:
    """How a simulated driver decides to yield (``sim_node.behaviors.decide_yield``), in the
    terms a predictor's training can apply to an ego future that was never driven: the zones
    the decision is made in, whether the probabilistic zone applies at all, the chance that a
    driver in it starts yielding at a step, and whether a started yield holds while the ego
    stays in the zone (the sticky model) or is redrawn every step."""

    zones: YieldZoneGeometry
    probabilistic: bool
    p_start: float
    holds: bool

    def __post_init__(self) -> None:
        check(0.0 <= self.p_start <= 1.0, "p_start", f"must be in [0, 1], got {self.p_start}")


def yield_probability(rule: YieldRule, ego_path: Any, vehicle_paths: Any, lengths: Any,
                      lane_width: Any, yielding_now: Any) -> Any:
    """The probability, under ``rule``, that each vehicle yields at one or more decision steps
    at least: ``[..., N]`` for the ego's states at the decision times ``ego_path [..., S, 4]``
    and the vehicles' ``vehicle_paths [..., S, N, 4]`` (lengths ``[..., N]``, broadcast),
    ``yielding_now [..., N]`` whether each yielded at the step before the first (a held yield
    continues where the ego is still in the zone). Decisions are independent draws given the
    paths, so P(no yield) is the product over steps of (1 - the step's hazard): 1 in the
    forced zone, ``p_start`` in the probabilistic zone (1 at the first step for a held yield),
    0 elsewhere. The vehicles' paths are taken as given: how a yield would change them is not
    fed back into later steps' zones."""
    xp = namespace(ego_path, vehicle_paths)
    forced, probabilistic = yield_zone_masks(ego_path, vehicle_paths, lengths, lane_width,
                                             rule.zones)
    hazard = xp.where(forced, 1.0, 0.0)
    if rule.probabilistic:
        hazard = xp.where(probabilistic & ~forced, rule.p_start, hazard)
        if rule.holds:
            steps = ego_path.shape[-2]
            first_step = (xp.arange(steps) == 0)[:, None]  # [S, 1]
            held = probabilistic & (yielding_now > 0)[..., None, :] & first_step
            hazard = xp.where(held, 1.0, hazard)
    return 1.0 - (1.0 - hazard).prod(-2)
