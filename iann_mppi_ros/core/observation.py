"""What the planner sees each step: the ego, the surrounding vehicles' histories and the road.

The simulator produces it headlessly; the nodes assemble it from ``TrafficState`` and
``RoadGeometry`` messages. Arrays are numpy float64 (the planner moves them to its device).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# Plausibility bounds of the inputs: finite but absurd values (1e300 m) would overflow the cost
# to inf and leave MPPI with no finite sample, so they are rejected at the door with a clear
# reason (the nodes' input checks and the parameters that place things on the road).
MAX_ABS_POSITION_M = 1e6
MAX_ABS_YAW_RAD = 100.0
MAX_ABS_SPEED_MPS = 100.0


@dataclass(frozen=True)
class RoadGeometry:
    """A straight road along +x. Lane ``i`` is centred at ``lane_centers_y[i]`` (ascending y)."""

    lane_centers_y: tuple[float, ...]
    lane_width: float
    boundary_low_y: float
    boundary_high_y: float
    source_lane: int
    target_lane: int

    def __post_init__(self) -> None:
        if len(self.lane_centers_y) == 0:
            raise ValueError("RoadGeometry needs at least one lane")
        if list(self.lane_centers_y) != sorted(self.lane_centers_y):
            raise ValueError(f"lane_centers_y must be ascending, got {self.lane_centers_y}")
        if not self.lane_width > 0.0:
            raise ValueError(f"lane_width must be > 0, got {self.lane_width}")
        if not self.boundary_low_y < self.boundary_high_y:
            raise ValueError("boundary_low_y must be below boundary_high_y")
        for name in ("source_lane", "target_lane"):
            index = getattr(self, name)
            if not 0 <= index < len(self.lane_centers_y):
                raise ValueError(f"{name}={index} is not a lane index")

    def lane_of(self, y: float) -> int:
        """Index of the lane whose corridor contains ``y``; -1 when off the road."""
        if not self.boundary_low_y <= y <= self.boundary_high_y:
            return -1
        return int(np.argmin(np.abs(np.asarray(self.lane_centers_y) - y)))

    def neighbour_lanes(self, lane: int) -> tuple[int | None, int | None]:
        """(left, right) neighbour lane indices of ``lane`` (left = +y), None where missing."""
        left = lane + 1 if lane + 1 < len(self.lane_centers_y) else None
        right = lane - 1 if lane - 1 >= 0 else None
        return left, right


@dataclass
class Observation:
    """One planning-step input, in the road frame (``docs/integration.md``).

    Histories are ``[T_hist, 4]`` rows of ``[x, y, psi, v]`` (m, m, rad from +x, m/s), oldest
    first, the last row the current state, one row every ``dt`` seconds. A predictor trained on
    histories (the neural ones) is refused another ``dt`` or ``T_hist``. At the start of an
    episode pad them with :func:`padded_history` (the simulator and the nodes do), so ``T_hist``
    is always full.

    ``time`` [s] is the time of the last row: within an episode it never goes back, and the
    planner takes a step back (or a jump of the ego) as the start of a new episode.
    ``reference_speed`` [m/s] and ``ego_size`` (length, width) [m] are optional: ``None``
    means the planner's configuration (``planner.reference_speed``, ``planner.ego_length`` and
    ``planner.ego_width``) applies.
    """

    time: float
    step: int
    dt: float  # [s] sampling period of the history rows
    ego_history: np.ndarray  # [T_hist, 4]
    vehicle_ids: np.ndarray  # [N] int
    vehicle_history: np.ndarray  # [N, T_hist, 4]
    vehicle_size: np.ndarray  # [N, 2] (length, width) [m]
    road: RoadGeometry
    reference_speed: float | None = None  # [m/s]; None: planner.reference_speed
    ego_size: tuple[float, float] | None = None  # (length, width) [m]; None: the config's
    # Hold road.target_lane's centre (J's lane_keeping term): the goal is to keep that lane,
    # not to merge into it (planner_node's goal, core/goal.py); false: the paper's merge.
    lane_keeping: bool = False

    @property
    def ego_state(self) -> np.ndarray:
        return self.ego_history[-1]

    @property
    def vehicle_states(self) -> np.ndarray:
        return self.vehicle_history[:, -1]


def padded_history(states: Sequence[np.ndarray] | np.ndarray, length: int,
                   dt: float) -> np.ndarray:
    """The last ``length`` of ``states`` (each ``[..., 4]``; a list, or an array whose first
    axis is time) stacked oldest first.

    While fewer than ``length`` states exist, the missing older rows extrapolate the first state
    backwards at its own speed and heading. The simulator's observation and the nodes' message
    histories both pad with this function, so the planner sees the same input either way.
    """
    recent = np.stack(states[-length:])
    missing = length - len(recent)
    if missing <= 0:
        return recent
    first = states[0]
    lags = dt * np.arange(missing, 0, -1).reshape((-1,) + (1,) * (first.ndim - 1))
    padded = np.repeat(first[None], missing, axis=0)
    padded[..., 0] -= lags * first[..., 3] * np.cos(first[..., 2])
    padded[..., 1] -= lags * first[..., 3] * np.sin(first[..., 2])
    return np.concatenate([padded, recent], axis=0)
