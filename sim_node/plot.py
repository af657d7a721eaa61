"""Top-down PNG of one episode: road, vehicles at a few snapshots, the ego path over time."""

from __future__ import annotations

import itertools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: no display on CI or in the nodes

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from sim_node.metrics import EpisodeLog  # noqa: E402

EGO_COLOUR = "tab:red"
TRAFFIC_COLOUR = "tab:blue"


def _box_corners(state: np.ndarray, length: float, width: float) -> np.ndarray:
    x, y, psi = state[0], state[1], state[2]
    local = 0.5 * np.array([[length, width], [-length, width], [-length, -width], [length, -width]])
    rotation = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])
    return local @ rotation.T + np.array([x, y])


def render_episode(
    log: EpisodeLog, path: str | Path, title: str | None = None, snapshots: int = 5
) -> Path:
    """Write the episode plot to ``path`` (PNG) and return the path.

    Older snapshots are drawn fainter; the ego's path is coloured by time.
    """
    return render_episodes([log], path, [title], snapshots)


def render_episodes(
    logs: list[EpisodeLog], path: str | Path, titles: list[str | None] | None = None,
    snapshots: int = 5,
) -> Path:
    """Several episodes stacked on a shared x axis (e.g. one seed under two predictors)."""
    path = Path(path)
    titles = titles or [None] * len(logs)
    road = logs[0].road
    x_all = np.concatenate(
        [np.concatenate([log.ego_array()[:, 0], log.vehicle_array()[..., 0].ravel()])
         for log in logs])
    x_low, x_high = float(x_all.min()) - 5.0, float(x_all.max()) + 5.0
    y_span = road.boundary_high_y - road.boundary_low_y + 2.0
    # Equal axes on a long thin road: size the figure to the road so it is not mostly margin.
    row_height = max(2.5, 11.0 * y_span / (x_high - x_low) + 1.6)
    fig, axes = plt.subplots(len(logs), 1, figsize=(12.0, row_height * len(logs)),
                             squeeze=False)
    for ax, log, title in zip(axes[:, 0], logs, titles, strict=True):
        points = draw_episode(ax, log, (x_low, x_high), title, snapshots)
        fig.colorbar(points, ax=ax, label="time [s]", pad=0.01)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def draw_episode(
    ax: plt.Axes, log: EpisodeLog, x_range: tuple[float, float], title: str | None = None,
    snapshots: int = 5,
):
    """Draw lanes, vehicle snapshots and the ego path on ``ax``; returns the path scatter."""
    ego = log.ego_array()
    vehicles = log.vehicle_array()
    times = np.asarray(log.times, dtype=float)
    road = log.road
    x_low, x_high = x_range
    for y in (road.boundary_low_y, road.boundary_high_y):
        ax.plot([x_low, x_high], [y, y], color="black", linewidth=1.5)
    for left, right in itertools.pairwise(road.lane_centers_y):
        line_y = 0.5 * (left + right)
        ax.plot([x_low, x_high], [line_y, line_y], color="grey", linestyle="--", linewidth=1.0)
    target_y = road.lane_centers_y[road.target_lane]
    ax.plot([x_low, x_high], [target_y, target_y], color="green", linewidth=0.5, alpha=0.5)

    indices = np.unique(np.linspace(0, len(times) - 1, max(snapshots, 1)).round().astype(int))
    for rank, k in enumerate(indices):
        alpha = 0.15 + 0.75 * (rank + 1) / len(indices)
        for state, (length, width) in zip(vehicles[k], log.vehicle_sizes, strict=True):
            ax.add_patch(
                Polygon(
                    _box_corners(state, length, width),
                    closed=True,
                    facecolor=TRAFFIC_COLOUR,
                    edgecolor="black",
                    linewidth=0.5,
                    alpha=alpha,
                )
            )
        ax.add_patch(
            Polygon(
                _box_corners(ego[k], *log.ego_size),
                closed=True,
                facecolor=EGO_COLOUR,
                edgecolor="black",
                linewidth=0.5,
                alpha=alpha,
            )
        )
    points = ax.scatter(ego[:, 0], ego[:, 1], c=times, cmap="viridis", s=6, zorder=3)
    ax.set_xlim(x_low, x_high)
    ax.set_ylim(road.boundary_low_y - 1.0, road.boundary_high_y + 1.0)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    default_title = f"{log.behavior} seed {log.seed}: {log.termination_reason or 'running'}"
    ax.set_title(title or default_title)
    return points
