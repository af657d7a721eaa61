"""A Lanelet2 map and a route of lanelet ids as the planner's road: a reference line, lane
centres and a lane width in its Frenet frame.

Read with the ``lanelet2`` package (its PyPI wheel; imported only here, on first use). The
route is the ego's lane: lanelet ids in driving order, each one's bounds continuing the one
before (ends within ``MAX_ROUTE_GAP_M``). The reference line is the spline
(:class:`~iann_mppi_ros.core.reference_line.ReferenceLine`) through the route's centre lines,
so the route's lane is ``d = 0``. The other lanes are the route lanelets' neighbours in the
same driving direction: Lanelet2 maps share a linestring between two adjacent lanelets (the
left bound of one is the right bound of the other, not inverted), and the neighbours of those
are walked on to the road's edges. A lane's centre is the mean offset of its lanelets'
centre-line points; the lane width the median of the lanelets' mean bound-to-bound widths; the
road's edges the outermost bounds' mean offsets. The planner's road has every lane along its
whole length, so a neighbour lane that exists along only part of the route is taken as one
along all of it (an on-ramp that ends is not modelled).

Coordinates: the map's points projected with a local Cartesian projection about
``origin = (lat, lon)`` (``lanelet2.projection.LocalCartesianProjector``), or, when every point
carries ``local_x`` / ``local_y`` attributes (Autoware's maps), those. That plane is the
planner's ``map`` frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from iann_mppi_ros.core.observation import RoadGeometry
from iann_mppi_ros.core.reference_line import ReferenceLine, check_road_fits

MAX_ROUTE_GAP_M = 0.5
MAX_ROUTE_LANELETS = 10_000
MAX_LANES = 16


class Lanelet2RoadError(ValueError):
    """The map or the route gives no road (message names the file, the lanelet and why)."""


@dataclass(frozen=True)
class Lanelet2Road:
    """A route's road: its line and, in that line's Frenet frame, the lanes (ascending ``d``,
    ``route_lane`` the route's own) and the road's edges."""

    line: ReferenceLine
    lane_centers_d: tuple[float, ...]
    lane_width: float
    boundary_low_d: float
    boundary_high_d: float
    route_lane: int
    # (lanelet id, lane index) of every lanelet of the road: which lane a route names
    lanelet_lanes: tuple[tuple[int, int], ...] = ()

    def lane_of_lanelet(self, lanelet_id: int) -> int | None:
        """The lane (index into ``lane_centers_d``) lanelet ``lanelet_id`` belongs to, or None
        when it is not on this road."""
        return dict(self.lanelet_lanes).get(int(lanelet_id))

    def geometry(self, source_lane: int, target_lane: int) -> RoadGeometry:
        return RoadGeometry(self.lane_centers_d, self.lane_width, self.boundary_low_d,
                            self.boundary_high_d, source_lane, target_lane)


def _import_lanelet2() -> Any:
    try:
        import lanelet2  # noqa: PLC0415 - optional at import time of the package
        import lanelet2.io  # noqa: PLC0415, F401
        import lanelet2.projection  # noqa: PLC0415, F401
    except ImportError as err:
        raise Lanelet2RoadError(f"the lanelet2 package is not importable ({err}); "
                                "pip install lanelet2") from None
    return lanelet2


def _xy(linestring: Any, local: bool) -> np.ndarray:
    if local:
        return np.array([[float(p.attributes["local_x"]), float(p.attributes["local_y"])]
                         for p in linestring])
    return np.array([[p.x, p.y] for p in linestring])


def load_map(path: str | Path, origin: tuple[float, float]) -> tuple[Any, bool]:
    """``(map, local)``: the map and whether its points' ``local_x/local_y`` are used."""
    lanelet2 = _import_lanelet2()
    path = Path(path)
    if not path.is_file():
        raise Lanelet2RoadError(f"{path}: no such map file")
    projector = lanelet2.projection.LocalCartesianProjector(lanelet2.io.Origin(*origin))
    lanelet_map, errors = lanelet2.io.loadRobust(str(path), projector)
    if errors:
        raise Lanelet2RoadError(f"{path}: {len(errors)} errors reading the map, the first: "
                                f"{errors[0]}")
    if len(lanelet_map.laneletLayer) == 0:
        raise Lanelet2RoadError(f"{path}: the map has no lanelets")
    local = all("local_x" in p.attributes and "local_y" in p.attributes
                for p in lanelet_map.pointLayer)
    return lanelet_map, local


def _route(lanelet_map: Any, route: tuple[int, ...], path: Path, local: bool) -> list[Any]:
    if not 1 <= len(route) <= MAX_ROUTE_LANELETS:
        raise Lanelet2RoadError(f"{path}: the route needs 1 to {MAX_ROUTE_LANELETS} lanelet ids")
    lanelets = []
    for lid in route:
        if not lanelet_map.laneletLayer.exists(int(lid)):
            raise Lanelet2RoadError(f"{path}: route lanelet {lid} is not in the map")
        lanelets.append(lanelet_map.laneletLayer[int(lid)])
    for before, after in zip(lanelets, lanelets[1:], strict=False):
        gap = max(float(np.hypot(*(_xy(getattr(before, b), local)[-1]
                                    - _xy(getattr(after, b), local)[0])))
                  for b in ("leftBound", "rightBound"))
        if gap > MAX_ROUTE_GAP_M:
            raise Lanelet2RoadError(f"{path}: route lanelet {after.id} does not continue "
                                    f"lanelet {before.id} (bounds {gap:.2f} m apart)")
    return lanelets


def _bound_key(linestring: Any) -> tuple[int, bool]:
    return int(linestring.id), bool(linestring.inverted())


def _lanes(lanelet_map: Any, route_lanelets: list[Any]) -> dict[int, list[Any]]:
    """Lanelets by lane, relative to the route's (0; +1 its left neighbour, -1 its right)."""
    by_right = {_bound_key(ll.rightBound): ll for ll in lanelet_map.laneletLayer}
    by_left = {_bound_key(ll.leftBound): ll for ll in lanelet_map.laneletLayer}
    lanes: dict[int, list[Any]] = {0: list(route_lanelets)}
    for lanelet in route_lanelets:
        for side, table, bound in ((1, by_right, "leftBound"), (-1, by_left, "rightBound")):
            current, lane = lanelet, 0
            while len(lanes) <= MAX_LANES:
                neighbour = table.get(_bound_key(getattr(current, bound)))
                if neighbour is None:
                    break
                lane += side
                group = lanes.setdefault(lane, [])
                if all(other.id != neighbour.id for other in group):
                    group.append(neighbour)
                current = neighbour
    return lanes


def route_road(path: str | Path, route: tuple[int, ...], origin: tuple[float, float],
               knot_spacing: float = 5.0) -> Lanelet2Road:
    """The road of ``route`` in the Lanelet2 map at ``path`` (module doc)."""
    path = Path(path)
    lanelet_map, local = load_map(path, origin)
    route_lanelets = _route(lanelet_map, tuple(route), path, local)
    centre = np.concatenate([_xy(ll.centerline, local) for ll in route_lanelets])
    try:
        line = ReferenceLine(centre, knot_spacing, "map")
    except ValueError as err:
        raise Lanelet2RoadError(f"{path}: the route's centre line: {err}") from None
    lanes = _lanes(lanelet_map, route_lanelets)
    if len(lanes) > MAX_LANES:
        raise Lanelet2RoadError(f"{path}: more than {MAX_LANES} lanes beside the route")

    def offsets(linestring: Any) -> np.ndarray:
        return line.project(_xy(linestring, local)).d

    order = sorted(lanes)
    centres = [float(np.mean(np.concatenate([offsets(ll.centerline) for ll in lanes[k]])))
               for k in order]
    widths = [float(np.mean(offsets(ll.leftBound)) - np.mean(offsets(ll.rightBound)))
              for k in order for ll in lanes[k]]
    low = float(np.min([np.mean(offsets(ll.rightBound)) for ll in lanes[order[0]]]))
    high = float(np.max([np.mean(offsets(ll.leftBound)) for ll in lanes[order[-1]]]))
    width = float(np.median(widths))
    if not (width > 0.0 and all(b > a for a, b in zip(centres, centres[1:], strict=False))):
        raise Lanelet2RoadError(f"{path}: the lanes beside the route are not side by side "
                                f"(centres {[round(c, 2) for c in centres]}, width {width:.2f})")
    try:
        check_road_fits(line, low, high)
    except ValueError as err:
        raise Lanelet2RoadError(f"{path}: {err}") from None
    lanelet_lanes = tuple(sorted((int(ll.id), order.index(k)) for k in order for ll in lanes[k]))
    return Lanelet2Road(line, tuple(centres), width, low, high, order.index(0), lanelet_lanes)


def write_map(path: str | Path, lanes: list[list[np.ndarray]], origin: tuple[float, float],
              first_id: int = 1000) -> list[list[int]]:
    """Write lanes side by side as a Lanelet2 OSM map: ``lanes[k][i]`` is the ``[P, 2]`` right
    bound of lanelet ``i`` of lane ``k`` (lanes from right to left; ``lanes[k + 1]``'s right
    bounds are ``lanes[k]``'s left bounds, the last lane's left bounds ``lanes[-1]`` itself:
    give one more list than lanes). Shared linestrings, as Lanelet2 maps adjoin lanelets, and
    lanelets of one lane share their end points. Returns the lanelet ids by lane."""
    lanelet2 = _import_lanelet2()
    from lanelet2.core import AttributeMap, Lanelet, LaneletMap, LineString3d, Point3d  # noqa: PLC0415

    next_id = [first_id]

    def new_id() -> int:
        next_id[0] += 1
        return next_id[0]

    points: dict[tuple[float, float], Any] = {}

    def point(xy: np.ndarray) -> Any:
        key = (round(float(xy[0]), 6), round(float(xy[1]), 6))
        if key not in points:
            points[key] = Point3d(new_id(), key[0], key[1], 0.0)
        return points[key]

    lines = [[LineString3d(new_id(), [point(p) for p in bound],
                           AttributeMap({"type": "line_thin", "subtype": "dashed"}))
              for bound in row] for row in lanes]
    lanelet_map = LaneletMap()
    ids: list[list[int]] = []
    for k in range(len(lanes) - 1):
        ids.append([])
        for right, left in zip(lines[k], lines[k + 1], strict=True):
            lanelet = Lanelet(new_id(), left, right, AttributeMap(
                {"type": "lanelet", "subtype": "road", "location": "urban",
                 "one_way": "yes"}))
            lanelet_map.add(lanelet)
            ids[-1].append(int(lanelet.id))
    projector = lanelet2.projection.LocalCartesianProjector(lanelet2.io.Origin(*origin))
    errors = lanelet2.io.writeRobust(str(path), lanelet_map, projector)
    if errors:
        raise Lanelet2RoadError(f"{path}: writing the map: {errors[0]}")
    return ids


def offset_polyline(points: np.ndarray, offset: float) -> np.ndarray:
    """``points [P, 2]`` shifted ``offset`` metres to their left (the map writer's lanes)."""
    tangent = np.gradient(points, axis=0)
    tangent /= np.hypot(tangent[:, 0], tangent[:, 1])[:, None]
    return points + offset * np.stack([-tangent[:, 1], tangent[:, 0]], 1)


def split_polyline(points: np.ndarray, pieces: int) -> list[np.ndarray]:
    """``points`` in ``pieces`` consecutive parts sharing their end points."""
    cuts = np.linspace(0, len(points) - 1, pieces + 1).round().astype(int)
    return [points[a:b + 1] for a, b in zip(cuts, cuts[1:], strict=False)]
