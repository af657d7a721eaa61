"""Shared builders for planner tests: observations on the default two-lane road."""

from __future__ import annotations

import numpy as np
import torch

from iann_mppi_ros.core.observation import Observation, RoadGeometry
from iann_mppi_ros.core.predictor import PredictionContext

ROAD = RoadGeometry(lane_centers_y=(0.0, 4.0), lane_width=4.0, boundary_low_y=-2.0,
                    boundary_high_y=6.0, source_lane=0, target_lane=1)


def padded_history(state: np.ndarray, length: int = 8, dt: float = 0.3) -> np.ndarray:
    """``[length, 4]`` history ending at ``state``, extrapolated backwards at constant speed."""
    back = np.arange(length - 1, -1, -1) * dt
    hist = np.repeat(np.asarray(state, dtype=np.float64)[None], length, 0)
    hist[:, 0] -= state[3] * np.cos(state[2]) * back
    hist[:, 1] -= state[3] * np.sin(state[2]) * back
    return hist


def observation(ego, vehicles=(), ego_history=None, step=0, reference_speed=2.5):
    vehicles = [np.asarray(v, dtype=np.float64) for v in vehicles]
    n = len(vehicles)
    return Observation(
        time=0.3 * step, step=step, dt=0.3,
        ego_history=padded_history(np.asarray(ego, float)) if ego_history is None
        else ego_history,
        vehicle_ids=np.arange(n),
        vehicle_history=np.stack([padded_history(v) for v in vehicles]) if n
        else np.zeros((0, 8, 4)),
        vehicle_size=np.tile([4.5, 2.0], (n, 1)),
        road=ROAD, reference_speed=reference_speed, ego_size=(4.5, 2.0),
    )


def prediction_context(n: int = 2) -> PredictionContext:
    """A predictor input of ``n`` vehicles 8 m apart at 2 m/s (8 rows, 0.3 s) on ``ROAD``."""
    history = torch.zeros(n, 8, 4)
    history[..., 0] = torch.arange(n, dtype=torch.float32)[:, None] * 8.0
    history[..., 3] = 2.0
    return PredictionContext(torch.zeros(8, 4), history, torch.full((n, 2), 2.0), (4.5, 2.0),
                             ROAD, 0.3, tuple(range(n)), 0)
