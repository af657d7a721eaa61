"""A merge behind a slower car that goes on after the merge (the simulator ends its episodes at
the merge): the scene of the lane-keeping closed loops, headless (test_goal.py) and through
planner_node (test_goal_ros.py).

The ego starts in lane 0 at the reference speed; one car drives at ``LEAD_SPEED`` ahead in the
target lane 1, so the ego merges behind it and then follows it, where the risk term pushes it
sideways (without lane keeping it settled about 0.6 m off the centre)."""

from __future__ import annotations

import numpy as np

from iann_mppi_ros.core.bicycle_model import BicycleParams, bicycle_step
from iann_mppi_ros.core.observation import Observation, RoadGeometry, padded_history

ROAD = RoadGeometry(lane_centers_y=(0.0, 4.0), lane_width=4.0, boundary_low_y=-2.0,
                    boundary_high_y=6.0, source_lane=0, target_lane=1)
DT = 0.3
HISTORY = 8
REFERENCE_SPEED = 2.5
LEAD_SPEED = 1.5
SIZE = (4.5, 2.0)
EGO_START = np.array([0.0, 0.0, 0.0, REFERENCE_SPEED])
LEAD_START = np.array([14.0, 4.0, 0.0, LEAD_SPEED])


class Scene:
    """The ego (bicycle model, the planner's own parameters) and the lead car (constant
    speed), advanced one ``DT`` per command."""

    def __init__(self, params: BicycleParams | None = None) -> None:
        self.params = params or BicycleParams()
        self.ego = [EGO_START.copy()]
        self.lead = [LEAD_START.copy()]
        self.step = 0

    @property
    def time(self) -> float:
        return self.step * DT

    def observation(self) -> Observation:
        lead = padded_history(self.lead, HISTORY, DT)  # [T, 4]
        return Observation(
            time=self.time, step=self.step, dt=DT,
            ego_history=padded_history(self.ego, HISTORY, DT),
            vehicle_ids=np.array([7]), vehicle_history=lead[None],
            vehicle_size=np.array([SIZE]), road=ROAD, reference_speed=REFERENCE_SPEED,
            ego_size=SIZE)

    def advance(self, steering: float, acceleration: float) -> None:
        self.ego.append(np.asarray(bicycle_step(self.ego[-1], np.array([steering, acceleration]),
                                                DT, self.params), dtype=np.float64))
        lead = self.lead[-1].copy()
        lead[0] += LEAD_SPEED * DT
        self.lead.append(lead)
        self.step += 1

    def trace(self) -> np.ndarray:
        """The ego's states so far ``[S + 1, 4]``."""
        return np.stack(self.ego)

    def gap(self) -> float:
        """Bumper-to-bumper distance to the lead car now [m]."""
        return float(self.lead[-1][0] - self.ego[-1][0] - SIZE[0])


def merge_index(trace: np.ndarray, completed: int, centre_y: float) -> int:
    """The first state of the merge rule's stretch that ends at state ``completed`` (where the
    goal became keep lane): the merge time as sim_node counts it (``merge_time``)."""
    from iann_mppi_ros.core.goal import MERGE_TOLERANCE_Y, MERGE_TOLERANCE_YAW

    def holds(i: int) -> bool:
        return (abs(trace[i, 1] - centre_y) < MERGE_TOLERANCE_Y
                and abs(trace[i, 2]) < MERGE_TOLERANCE_YAW)

    assert holds(completed)
    first = completed
    while first > 0 and holds(first - 1):
        first -= 1
    return first
