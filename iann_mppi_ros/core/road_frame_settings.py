"""``road_frame.*`` of planner_node: where the reference line comes from and the ego's
reference point (what ``ros/road_frame.py`` does with them: its module docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from iann_mppi_ros.core.config import bounded, check, check_fields
from iann_mppi_ros.core.observation import MAX_ABS_POSITION_M


@dataclass(frozen=True)
class RoadFrameSettings:
    """``road_frame.*``: where the reference line comes from and the ego's reference point."""

    # none: inputs in a road-aligned node.frame_id (lanes along +x); points: the line through
    # points_x/points_y; path_topic: a nav_msgs/Path on reference_path (transient local);
    # lanelet2: the centre line of lanelet2_route in the Lanelet2 map lanelet2_map
    reference_line: Literal["none", "points", "path_topic", "lanelet2"] = "none"
    points_x: tuple[float, ...] = ()  # [m] reference-line points in node.frame_id
    points_y: tuple[float, ...] = ()  # [m]
    knot_spacing_m: float = bounded(  # [m] spline knots along the line (what smooths it)
        5.0, 0.1, 1000.0)
    lanelet2_map: str = ""  # a Lanelet2 OSM map file
    lanelet2_route: tuple[int, ...] = ()  # lanelet ids of the ego's lane, in driving order
    lanelet2_origin_lat: float = bounded(0.0, -90.0, 90.0)  # [deg] the map's projection origin
    lanelet2_origin_lon: float = bounded(0.0, -180.0, 180.0)  # [deg]
    # center: ego_odom's pose is the box centre; rear_axle: REP 105's base_link (rear axle)
    ego_reference: Literal["center", "rear_axle"] = "center"
    rear_axle_to_center_m: float = bounded(  # [m] rear_axle: centre ahead of it (0: planner's l_r)
        0.0, 0, 20.0)

    def __post_init__(self) -> None:
        check_fields(self)
        source = self.reference_line
        if source == "points":
            check(len(self.points_x) == len(self.points_y) >= 2, "points_x",
                  f"needs at least 2 points and as many as points_y, got {len(self.points_x)} "
                  f"and {len(self.points_y)}")
            check(all(math.isfinite(v) and abs(v) <= MAX_ABS_POSITION_M
                      for v in (*self.points_x, *self.points_y)), "points_x",
                  f"points must be finite and within +-{MAX_ABS_POSITION_M} m")
        else:
            check(not self.points_x and not self.points_y, "points_x",
                  "applies only with reference_line: points")
        if source == "lanelet2":
            check(bool(self.lanelet2_map), "lanelet2_map", "is required with reference_line: "
                  "lanelet2")
            check(bool(self.lanelet2_route), "lanelet2_route", "is required with "
                  "reference_line: lanelet2")
        else:
            check(not self.lanelet2_map and not self.lanelet2_route, "lanelet2_map",
                  "applies only with reference_line: lanelet2")

    @property
    def frenet(self) -> bool:
        return self.reference_line != "none"
