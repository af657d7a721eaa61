"""Input normalization shared by the neural predictors and their training.

Everything a network sees is translation invariant along the road: motion enters as per-step
displacements, other agents as positions relative to the agent being predicted, and the only
absolute coordinate is the lateral offset from the target-lane centre in lane widths (bounded,
and what tells a network which lane an agent is in). x itself, which grows without bound on
the straight road, never enters. Scales put typical values near 1 at the paper's speeds.
"""

from __future__ import annotations

import torch

from iann_mppi_ros.core.bicycle_model import PSI, V, Y

POSITION_SCALE = 10.0  # [m] relative positions between agents
STEP_SCALE = 1.0  # [m] displacement per dt (0.75 m at 2.5 m/s, dt = 0.3 s)
SPEED_SCALE = 3.0  # [m/s]
HEADING_SCALE = 0.1  # [rad] headings stay within the steering-limited +-0.2 rad
MOTION_FEATURES = 5  # dx, dy, psi, v, lateral offset
# The training windows' history by default: 8 rows 0.3 s apart (the simulator's history_steps
# and dt). Motion enters as displacement per row, so a network is only valid at its own dt.
HISTORY_STEPS = 8
SAMPLE_PERIOD_S = 0.3


def motion_features(states: torch.Tensor, lane_y: torch.Tensor,
                    lane_width: torch.Tensor) -> torch.Tensor:
    """Per step of ``states [..., T, 4]``: ``[..., T-1, 5]`` = displacement since the previous
    state, heading, speed and lateral offset from ``lane_y`` (broadcast to ``states[..., 0, 0]``),
    all scaled."""
    step = (states[..., 1:, :2] - states[..., :-1, :2]) / STEP_SCALE
    later = states[..., 1:, :]
    offset = (later[..., Y] - lane_y[..., None]) / lane_width[..., None]
    return torch.cat([
        step,
        (later[..., PSI] / HEADING_SCALE)[..., None],
        (later[..., V] / SPEED_SCALE)[..., None],
        offset[..., None],
    ], -1)


def relative_kinematics(query: torch.Tensor, others: torch.Tensor) -> torch.Tensor:
    """``[..., 4]`` of ``others [..., 4]`` seen from ``query [..., 4]`` (broadcast): relative
    position (scaled) and relative velocity vector (scaled)."""
    rel = (others[..., :2] - query[..., :2]) / POSITION_SCALE
    vel_o = others[..., V, None] * torch.stack([torch.cos(others[..., PSI]),
                                                torch.sin(others[..., PSI])], -1)
    vel_q = query[..., V, None] * torch.stack([torch.cos(query[..., PSI]),
                                               torch.sin(query[..., PSI])], -1)
    return torch.cat([rel, (vel_o - vel_q) / SPEED_SCALE], -1)
