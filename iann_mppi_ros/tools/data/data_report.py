"""What a training data set holds of the states that matter for interaction.

Per window of ``build_windows`` (the planner-view windows ``iann-mppi train`` learns on; at
step ``t``, future steps ``t+1 .. t+H``, ``H`` = 8 = 2.4 s):

- **hover**: at ``t`` the ego's centre is within ``HOVER_DISTANCE`` (0.5 m) of the lane line
  between the source and target lanes and its lateral speed ``|v sin psi|`` is below
  ``HOVER_LATERAL_SPEED`` (0.05 m/s): at the line, not pushing;
- **forced**: at ``t`` the ego is in some driver's forced zone (its centre in the driver's lane
  corridor, ahead of it: ``core.yield_zones``);
- **real yield**: one of the window's vehicles yields at some step of the future
  (``t .. t+H-1``: the decision of step k acts over k -> k+1) and its mean deceleration over
  the future, ``(v_t - v_{t+H}) / (H dt)``, is at least ``REAL_YIELD_DECELERATION``
  (0.5 m/s^2): the audit's "real yield" over 2.4 s, not a one-step pulse;
- **push, no yield**: at some step of the future the ego has been in the probabilistic zone
  of one of the window's vehicles for at least ``PUSH_WITHOUT_YIELD_S`` (1 s: 4 steps of
  0.3 s) in a row, the driver yielding on none of those steps. The zone is the world's for
  the episode's behavior (the sticky reading's is entered by a push only: lateral speed
  toward the lane above its threshold), evaluated whether or not the behavior lets its drivers
  yield there (uncooperative drivers never do: every push there gets none).

Shares are of all windows; the table adds the episodes' merge and collision rates.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from iann_mppi_ros.core.bicycle_model import PSI, V, Y
from iann_mppi_ros.core.yield_zones import YieldZoneGeometry, yield_zone_masks
from iann_mppi_ros.predictors.dataset import EpisodeTracks, build_windows

HOVER_DISTANCE = 0.5  # [m] ego centre to the lane line
HOVER_LATERAL_SPEED = 0.05  # [m/s]
REAL_YIELD_DECELERATION = 0.5  # [m/s^2] mean over the window's future
PUSH_WITHOUT_YIELD_S = 1.0  # [s]
FLAGS = ("hover", "forced", "real_yield", "push_no_yield")
HEADERS = {"hover": "hover at line", "forced": "forced zone", "real_yield": "real yield",
           "push_no_yield": "push, no yield"}


@dataclass
class DataReport:
    """Counts of one data set (see the module doc for the flags)."""

    episodes: int = 0
    windows: int = 0
    counts: dict[str, int] = field(default_factory=lambda: {k: 0 for k in FLAGS})
    terminations: Counter = field(default_factory=Counter)
    by_behavior: dict[str, dict[str, int]] = field(default_factory=dict)

    def share(self, flag: str) -> float:
        return self.counts[flag] / self.windows if self.windows else math.nan

    def as_dict(self) -> dict:
        return {"episodes": self.episodes, "windows": self.windows, "counts": dict(self.counts),
                "shares": {k: self.share(k) for k in FLAGS},
                "terminations": dict(self.terminations), "by_behavior": self.by_behavior}


def episode_step_flags(tracks: EpisodeTracks,
                       zones: YieldZoneGeometry) -> dict[str, np.ndarray]:
    """Per step of one episode: ``hover [S]``, ``forced [S]``, and per vehicle
    ``push_run [S, M]`` (steps in a row, up to and including k, that the ego has been in the
    driver's probabilistic zone without a yield from it)."""
    ego, vehicles = tracks.ego_states, tracks.vehicle_states
    road = tracks.road
    line = 0.5 * (road.lane_centers_y[road.source_lane] + road.lane_centers_y[road.target_lane])
    lateral_speed = ego[:, V] * np.sin(ego[:, PSI])
    hover = (np.abs(ego[:, Y] - line) <= HOVER_DISTANCE) & (
        np.abs(lateral_speed) < HOVER_LATERAL_SPEED)
    with np.errstate(invalid="ignore"):  # unobserved vehicles (NaN) are in no zone
        forced, probabilistic = yield_zone_masks(ego, vehicles, tracks.vehicle_sizes[:, 0],
                                                 road.lane_width, zones)
    pushed = probabilistic & (yields_of(tracks) != 1)
    run = np.zeros(pushed.shape, dtype=int)
    for k in range(len(pushed)):
        run[k] = np.where(pushed[k], (run[k - 1] if k else 0) + 1, 0)
    return {"hover": hover, "forced": forced.any(-1), "push_run": run}


def yields_of(tracks: EpisodeTracks) -> np.ndarray:
    """The episode's yield labels ``[S, M]`` (1 / 0 / -1 unknown); ValueError without."""
    if tracks.vehicle_yielding is None:
        raise ValueError(f"episode {tracks.seed} ({tracks.behavior}) has no yield labels")
    return tracks.vehicle_yielding


def data_report(episodes: list[EpisodeTracks], zones: list[YieldZoneGeometry],
                horizon: int = 8, stride: int = 1) -> DataReport:
    """The report of ``episodes`` (with their yield labels, ``vehicle_yielding``; the world's
    zone geometry of each), over the windows ``build_windows(episodes, horizon=horizon,
    stride=stride)`` cuts."""
    report = DataReport(episodes=len(episodes))
    report.terminations.update(e.termination for e in episodes)
    if not episodes:
        return report
    windows = build_windows(episodes, horizon=horizon, stride=stride)
    episode_index = windows["episode"].numpy()
    steps = windows["step"].numpy()
    columns = windows["vehicle_index"].numpy()
    report.windows = len(windows)
    dt = episodes[0].dt
    need = math.ceil(PUSH_WITHOUT_YIELD_S / dt - 1e-9)
    for e, tracks in enumerate(episodes):
        rows = np.flatnonzero(episode_index == e)
        if not len(rows):
            continue
        flags = episode_step_flags(tracks, zones[e])
        speed = tracks.vehicle_states[..., V]
        yields = yields_of(tracks) == 1
        counts = report.by_behavior.setdefault(tracks.behavior,
                                               {"windows": 0, **{k: 0 for k in FLAGS}})
        for row in rows:
            t = int(steps[row])
            chosen = columns[row][columns[row] >= 0]
            decel = (speed[t, chosen] - speed[t + horizon, chosen]) / (horizon * dt)
            window = {
                "hover": bool(flags["hover"][t]),
                "forced": bool(flags["forced"][t]),
                "real_yield": bool(np.any(yields[t:t + horizon, chosen].any(0)
                                          & (decel >= REAL_YIELD_DECELERATION))),
                "push_no_yield": bool(np.any(flags["push_run"][t:t + horizon, chosen] >= need)),
            }
            counts["windows"] += 1
            for key, value in window.items():
                report.counts[key] += value
                counts[key] += value
    return report


def markdown_table(reports: dict[str, DataReport]) -> str:
    """One row per data set: sizes, outcomes and the four shares (% of windows)."""
    head = ["data set", "episodes", "windows", "merged %", "collision %",
            *[f"{HEADERS[k]} %" for k in FLAGS]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, report in reports.items():
        n = max(report.episodes, 1)
        cells = [name, str(report.episodes), str(report.windows),
                 f"{100.0 * report.terminations['merged'] / n:.1f}",
                 f"{100.0 * report.terminations['collision'] / n:.1f}",
                 *[f"{100.0 * report.share(k):.1f}" for k in FLAGS]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
