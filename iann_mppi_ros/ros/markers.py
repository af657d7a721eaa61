"""The planner's ``MarkerArray``: the plan, a cost-coloured subset of the sampled trajectories
and the predicted vehicle futures."""

from __future__ import annotations

import copy
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from iann_mppi_ros.ros.outputs import plan_states

if TYPE_CHECKING:  # the planner (and torch) are not needed to convert messages
    from iann_mppi_ros.core.planner import PlanResult

PLAN_RGBA = (0.1, 0.8, 0.2, 1.0)
PREDICTION_RGBA = (1.0, 0.55, 0.0, 0.9)
PLAN_WIDTH_M, SAMPLE_WIDTH_M, PREDICTION_WIDTH_M = 0.15, 0.04, 0.1
MARKER_Z_M = 0.1  # drawn just above the road plane


def _rgba(r: float, g: float, b: float, a: float) -> ColorRGBA:
    return ColorRGBA(r=float(r), g=float(g), b=float(b), a=float(a))


def _line_strip_template() -> Marker:
    marker = Marker(type=Marker.LINE_STRIP, action=Marker.ADD, lifetime=Duration())
    marker.pose.orientation.w = 1.0
    return marker


# Building a Marker from scratch makes every default sub-message; a shallow copy of this
# template is several times cheaper. Copies share the template's pose, which is never mutated.
_LINE_STRIP = _line_strip_template()


def _line_strip(
    header: Header, ns: str, marker_id: int, xy: Iterable[Sequence[float]], width: float,
    rgba: tuple[float, float, float, float],
) -> Marker:
    marker = copy.copy(_LINE_STRIP)
    marker.header = header
    marker.ns = ns
    marker.id = int(marker_id)
    marker.scale = Vector3(x=float(width))
    marker.color = _rgba(*rgba)
    marker.points = [Point(x=float(x), y=float(y), z=MARKER_Z_M) for x, y in xy]
    return marker


def cost_colour(costs: np.ndarray) -> np.ndarray:
    """``[S, 4]`` RGBA per sample: lowest cost green, highest red (rank-free, min-max scaled)."""
    costs = np.nan_to_num(np.asarray(costs, dtype=np.float64), nan=np.inf)
    finite = np.isfinite(costs)
    t = np.ones_like(costs)
    if finite.any():
        low, high = costs[finite].min(), costs[finite].max()
        t[finite] = (costs[finite] - low) / (high - low) if high > low else 0.0
    return np.stack([t, 1.0 - t, np.full_like(t, 0.2), np.full_like(t, 0.35)], axis=1)


def plan_markers(
    result: PlanResult, ego_state: np.ndarray, stamp: Time, frame_id: str, max_samples: int,
) -> MarkerArray:
    """DELETEALL first (the sample count varies), then ns ``plan`` (id 0), ``samples`` (id =
    rank in the kept subset) and ``predictions`` (id = vehicle id)."""
    header = Header(stamp=stamp, frame_id=frame_id)
    markers = [Marker(header=header, action=Marker.DELETEALL)]
    markers.append(_line_strip(header, "plan", 0, plan_states(result, ego_state)[:, :2].tolist(),
                               PLAN_WIDTH_M, PLAN_RGBA))
    if result.sample_trajectories is not None and result.sample_costs is not None:
        samples = result.sample_trajectories[:max_samples]
        colours = cost_colour(result.sample_costs[:max_samples])
        start = np.asarray(ego_state[:2], dtype=np.float64)
        for i, (trajectory, rgba) in enumerate(zip(samples, colours, strict=True)):
            xy = np.concatenate([start[None], trajectory[:, :2]]).tolist()
            markers.append(_line_strip(header, "samples", i, xy, SAMPLE_WIDTH_M,
                                       tuple(rgba.tolist())))
    if result.predicted_vehicles is not None:
        markers += prediction_markers(result.vehicle_ids, result.predicted_vehicles, header)
    return MarkerArray(markers=markers)


def prediction_markers(
    vehicle_ids: Sequence[int] | np.ndarray, futures: np.ndarray, header: Header
) -> list[Marker]:
    """One ``predictions`` line strip per vehicle of ``futures [N, H, >=2]``."""
    return [_line_strip(header, "predictions", int(vid), future[:, :2].tolist(),
                        PREDICTION_WIDTH_M, PREDICTION_RGBA)
            for vid, future in zip(vehicle_ids, futures, strict=True)]
