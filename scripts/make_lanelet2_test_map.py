"""Write the Lanelet2 test map ``test/data/curved_two_lanes.osm`` (test_lanelet2_road.py).

    .venv/bin/python scripts/make_lanelet2_test_map.py [OUTPUT]

Two one-way lanes 4 m wide, side by side, along the simulator's curved road shape with a
longer start (20 m straight, a left bend of 100 m radius over 100 m, 100 m straight): the
right lane's centre is that line, three lanelets per lane, neighbours sharing their bound
linestrings as Lanelet2 maps do; projected about (49.0 N, 8.4 E) with lanelet2's local
Cartesian projector. The lanelet ids (points and linestrings are numbered first, from 1001)
are printed at the end: lane 0 (right) 1673-1675, lane 1 1676-1678.
"""

from __future__ import annotations

import sys
from pathlib import Path

from iann_mppi_ros.core.lanelet2_road import offset_polyline, split_polyline, write_map
from iann_mppi_ros.core.reference_line import arc_road_points

ORIGIN = (49.0, 8.4)
LANE_WIDTH = 4.0
LANELETS_PER_LANE = 3
SHAPE = (20.0, 100.0, 100.0, 100.0)  # straight, radius, arc length, straight [m]


def main(argv: list[str]) -> int:
    default = Path(__file__).resolve().parents[1] / "test/data/curved_two_lanes.osm"
    out = Path(argv[0]) if argv else default
    centre = arc_road_points(*SHAPE, spacing=1.0)
    bounds = [split_polyline(offset_polyline(centre, (k - 0.5) * LANE_WIDTH), LANELETS_PER_LANE)
              for k in range(3)]  # right edge, the lane line, left edge
    ids = write_map(out, bounds, ORIGIN)
    print(f"{out}: lanes (right to left) {ids}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
