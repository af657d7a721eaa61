"""The simulator's curved road (``curved_road.*`` of sim_node): what is curved and what is not.

The world (:class:`sim_node.world.TrafficWorld`) keeps its coordinates: ``x`` along the road,
``y`` across it, lanes at constant ``y``. With ``curved_road.enabled`` those are read as the
Frenet coordinates of a reference line (:func:`reference_line`: straight for
``straight_before_m`` from the world's origin, an arc of ``radius_m``, positive turning left,
over ``arc_length_m``, then straight on; beyond its ends straight), and sim_node publishes
everything in ``map`` through that line: traffic_state, ego_odom, /tf, sim_markers (lanes and
edges drawn along the bend) and the line itself on ``reference_path`` (nav_msgs/Path, transient
local); road_geometry keeps the lanes as offsets from that line.

Curved: the ego. Its bicycle model runs in the map plane (each substep: to map, one step, back
to the world's coordinates), so the bend acts on it as on a real car: with no steering it
leaves the lane on the outside, and a planner must steer into the bend. Not curved: the
traffic. The IDM drivers follow their lanes along ``x`` as on the straight road (they stay on
their lane centres, gaps measured in arc length along the line, speeds as ds/dt, so a car in a
lane at offset ``d`` drives ``1 - kappa d`` times its speed through the bend), and the
collision check and the yield zones compare footprints in the world's coordinates (a box bent
along the line, within ``kappa * (width / 2)`` of the true one).
"""

from __future__ import annotations

from dataclasses import dataclass

from iann_mppi_ros.core.config import bounded, check, check_fields
from iann_mppi_ros.core.reference_line import ReferenceLine, arc_road_points

PATH_SPACING_M = 1.0  # reference_path poses
PATH_MARGIN_M = 200.0  # reference_path reaches this far beyond the line's ends (straight)


@dataclass(frozen=True)
class CurvedRoadConfig:
    """``curved_road.*``: the road's reference line in ``map`` (module doc)."""

    enabled: bool = False
    straight_before_m: float = bounded(  # [m] straight from the world's origin (the ego's start)
        10.0, 0, 1e4)
    radius_m: float = bounded(  # [m] the bend's radius; positive turns left, negative right
        100.0, -1e5, 1e5)
    arc_length_m: float = bounded(100.0, 0, 1e4)  # [m] along the bend
    straight_after_m: float = bounded(100.0, 0, 1e4)  # [m] straight after the bend

    def __post_init__(self) -> None:
        check_fields(self)
        check(abs(self.radius_m) >= 20.0, "radius_m", "must be at least 20 m either way")


def reference_line(config: CurvedRoadConfig) -> ReferenceLine:
    """The road's line (knots every 2 m: the arc's curvature within a fraction of a percent)."""
    points = arc_road_points(config.straight_before_m, config.radius_m, config.arc_length_m,
                             config.straight_after_m)
    return ReferenceLine(points, knot_spacing=2.0, frame_id="map")
