"""A Lanelet2 map and a route as the planner's road (core/lanelet2_road.py), on the committed
test map that scripts/make_lanelet2_test_map.py writes (two 4 m lanes, 20 m straight, a left
bend of 100 m radius over 100 m, 100 m straight)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("lanelet2")

from iann_mppi_ros.core.lanelet2_road import Lanelet2RoadError, route_road  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "test/data/curved_two_lanes.osm"
ORIGIN = (49.0, 8.4)
RIGHT_LANE = (1673, 1674, 1675)
LEFT_LANE = (1676, 1677, 1678)


def test_route_in_the_right_lane_gives_its_line_and_both_lanes():
    road = route_road(MAP, RIGHT_LANE, ORIGIN)
    assert road.lane_centers_d == pytest.approx((0.0, 4.0), abs=0.02)
    assert road.lane_width == pytest.approx(4.0, abs=0.02)
    assert (road.boundary_low_d, road.boundary_high_d) == pytest.approx((-2.0, 6.0), abs=0.02)
    assert road.route_lane == 0
    line = road.line
    assert line.length == pytest.approx(20.0 + 100.0 + 100.0, abs=0.1)
    # The bend: curvature 1/100 in its middle, none on the straights.
    assert line.curvature(np.array([70.0]))[0] == pytest.approx(1 / 100.0, rel=0.02)
    assert abs(line.curvature(np.array([5.0]))[0]) < 1e-3
    assert abs(line.curvature(np.array([180.0]))[0]) < 1e-3
    # It starts at the projection origin heading east and ends turned by one radian.
    assert np.allclose(line.point(np.array([0.0]))[0], [0.0, 0.0], atol=0.01)
    assert line.heading(np.array([line.length]))[0] == pytest.approx(1.0, abs=0.01)
    geometry = road.geometry(0, 1)
    assert geometry.lane_of(3.4) == 1 and geometry.lane_of(1.9) == 0
    # Which lane a route's lanelet names: the route's own 0, its left neighbours 1.
    assert [road.lane_of_lanelet(i) for i in (*RIGHT_LANE, *LEFT_LANE)] == [0] * 3 + [1] * 3
    assert road.lane_of_lanelet(999) is None


def test_route_in_the_left_lane_puts_the_other_lane_to_its_right():
    road = route_road(MAP, LEFT_LANE, ORIGIN)
    assert road.lane_centers_d == pytest.approx((-4.0, 0.0), abs=0.02)
    assert road.route_lane == 1
    assert [road.lane_of_lanelet(i) for i in (*RIGHT_LANE, *LEFT_LANE)] == [0] * 3 + [1] * 3
    assert road.line.curvature(np.array([70.0]))[0] == pytest.approx(1 / (100.0 - 4.0),
                                                                    rel=0.02)


@pytest.mark.parametrize(("route", "match"), [
    ((1673, 1675), "does not continue lanelet 1673"),
    ((1673, 999), "lanelet 999 is not in the map"),
    ((), "needs 1 to"),
])
def test_bad_routes_are_refused_naming_the_lanelet(route, match):
    with pytest.raises(Lanelet2RoadError, match=match):
        route_road(MAP, route, ORIGIN)


def test_missing_map_is_refused(tmp_path):
    with pytest.raises(Lanelet2RoadError, match="no such map file"):
        route_road(tmp_path / "none.osm", RIGHT_LANE, ORIGIN)


def test_the_committed_map_is_what_the_script_writes(tmp_path):
    out = tmp_path / "map.osm"
    subprocess.run([sys.executable, str(ROOT / "scripts/make_lanelet2_test_map.py"), str(out)],
                   check=True, capture_output=True, cwd=ROOT)
    assert out.read_text() == MAP.read_text()
    assert math.isfinite(route_road(out, RIGHT_LANE, ORIGIN).lane_width)
