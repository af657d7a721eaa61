"""One PNG per log-replay event: the predictors' episodes stacked (``sim_node.plot``'s style),
the recorded changer's path dashed for comparison."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim_node.plot import draw_episode, plt

RANGE_MARGIN = 30.0  # [m] shown before and after the ego's path


def render_event(results: list, path: Path, recorded: np.ndarray | None = None) -> Path:
    """``results``: the event's ``ReplayResult``s (those with a log are drawn);
    ``recorded [S, 4]``: the replaced driver's recorded path over the same span."""
    drawn = [r for r in results if r.log is not None]
    ego_x = np.concatenate([r.log.ego_array()[:, 0] for r in drawn])
    x_range = (float(ego_x.min()) - RANGE_MARGIN, float(ego_x.max()) + RANGE_MARGIN)
    road = drawn[0].log.road
    y_span = road.boundary_high_y - road.boundary_low_y + 2.0
    row_height = max(2.5, 11.0 * y_span / (x_range[1] - x_range[0]) + 1.6)
    fig, axes = plt.subplots(len(drawn), 1, figsize=(12.0, row_height * len(drawn)),
                             squeeze=False)
    for ax, r in zip(axes[:, 0], drawn, strict=True):
        title = (f"{r.file} vehicle {r.vehicle} ({r.from_lane} -> {r.to_lane}), {r.predictor}: "
                 f"{r.outcome}" + (f" ({r.collision_kind})" if r.collision else "")
                 + f", min gap {r.min_gap_m:.2f} m")
        points = draw_episode(ax, r.log, x_range, title)
        if recorded is not None:
            ax.plot(recorded[:, 0], recorded[:, 1], color="black", linestyle=":",
                    linewidth=1.0, label="recorded driver")
            ax.legend(loc="upper left", fontsize=7)
        fig.colorbar(points, ax=ax, label="time [s]", pad=0.01)
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)
    return path
