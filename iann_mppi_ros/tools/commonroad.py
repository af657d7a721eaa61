"""CommonRoad scenarios (XML) as the project's episodes, on the planner's straight road.

Read with the standard library (``xml.etree.ElementTree``): the import needs only the
lanelets' bound polylines and the dynamic obstacles' rectangles and states, so it does not
pull in ``commonroad-io`` and its geometry stack (shapely, matplotlib, protobuf, ...) for a
few dozen lines of parsing; the elements read are those of the CommonRoad 2020a format.

Road frame (curvilinear). The driving direction is the mean direction of the lanelets' bounds
(first to last point). A cubic ``v(u)`` in that rotated frame is fitted by least squares
through all lanelets' centre-line points, with one lateral offset per lanelet fitted jointly,
so it follows the road's bend (the NGSIM US-101 segments turn by about 0.1 rad over 130 m,
which a plain rotation would leave as 1.5 m of lateral drift); the planner's x is the arc
length along it, y the signed lateral offset from it (left = +y, as in the planner), shifted
so that the lowest road edge is y = 0 and the first lanelet point x = 0. Headings are relative
to the curve's local direction. Lanelets are grouped into lanes by their centre lines' mean
offset (closer than half a lane width: one lane); a lane's centre is the mean offset of its
lanelets' centre-line points, lanes ascending in y; the lane width is the median of the
lanelets' mean widths.

"Straight enough" (frozen before any prediction result was looked at): every centre-line point
of every lanelet lies, in that frame, within ``STRAIGHT_TOLERANCE_LANES`` (a quarter) of a lane
width of its lane's straight centre, and the frame's curvature times the largest lateral offset
(how much it stretches distances at the road edge) is at most ``MAX_STRETCH`` (5 %). With that,
a vehicle driving on a real lane centre is assigned to the right straight lane by the planner's
nearest-centre rule with a margin of at least a quarter lane width, the planner's lane-
centering cost is off by at most that much, and gaps are within 5 % of the recorded ones. A
scenario that fails is refused with a :class:`ScenarioError` naming the file, the lanelet and
the deviation; so is one with no lanelets, no vehicles, a time step the planner's ``dt`` is not
a whole multiple of, or a vehicle without a rectangle shape.

Vehicles. States ``[x, y, psi, v]`` of the shape centre (the project's reference point, see
``core.footprint``) in the road frame, heading relative to the frame's local direction (wrapped to
``(-pi, pi]``); sampled every ``dt / timeStepSize``-th time step of the recording (the planner's
0.3 s grid on the scenario's 0.1 s steps: t = 0, 0.3, 0.6, ...); a vehicle is NaN on the grid
where it was not recorded. Sizes (rectangle length, width) are kept per vehicle.

Lane changes (frozen before any result was looked at): on a vehicle's 0.3 s track, its lane is
the nearest lane centre (``RoadGeometry.lane_of``); a lane change is a step where that lane
differs from the previous one and both the old lane held for the ``LANE_HOLD_STEPS`` steps
before and the new one for the ``LANE_HOLD_STEPS`` steps from it (0.9 s each), so a vehicle
wavering on a lane line is counted only once it holds a lane. A vehicle below the road's lowest
edge is on an entry ramp (lane code ``RAMP``); a change from the ramp into the lowest lane is a
ramp merge. Entry ramps (lanelets with a successor but neither a predecessor nor a lateral
neighbour: the NGSIM US-101 on-ramp) are left out of the road frame and its straightness check;
vehicles on them lie below the road's edge where the ramp is more than half a lane below the
lowest lane. A lane change's "cut-in" vehicle is the nearest vehicle in the new lane behind the
changer (centre to centre, within ``CUT_IN_RANGE`` m) at the change step: the driver the
changer cuts in front of. (A first version mapped the road by a plain rotation and refused 8 of
the 9 US-101 files for their bend; no prediction had been run then.)"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from iann_mppi_ros.core.bicycle_model import PSI, X, Y
from iann_mppi_ros.core.observation import RoadGeometry
from iann_mppi_ros.predictors.dataset import EpisodeTracks

PLANNER_DT = 0.3  # [s]
STRAIGHT_TOLERANCE_LANES = 0.25  # max lateral deviation of a lanelet centre line [lane widths]
LANE_HOLD_STEPS = 3  # planner steps a lane must hold before and after a lane change
MAX_STRETCH = 0.05  # largest |curvature x lateral offset| of the curvilinear frame
CUT_IN_RANGE = 40.0  # [m] the planner's vehicle_range


class ScenarioError(ValueError):
    """A CommonRoad file that cannot be imported; the message names the file and the reason."""


@dataclass(frozen=True)
class Lanelet:
    id: str
    left: np.ndarray  # [P, 2] world frame
    right: np.ndarray  # [Q, 2]
    has_predecessor: bool = False
    has_successor: bool = False
    has_neighbour: bool = False  # an adjacentLeft or adjacentRight

    @property
    def is_ramp(self) -> bool:
        """An entry ramp: leads into a lane but has no predecessor and no lateral neighbour."""
        return self.has_successor and not self.has_predecessor and not self.has_neighbour


@dataclass(frozen=True)
class RecordedVehicle:
    id: str
    kind: str
    length: float
    width: float
    steps: np.ndarray  # [S] int time steps of the recording
    states: np.ndarray  # [S, 4] x, y, orientation, velocity (world frame)


@dataclass(frozen=True)
class RawScenario:
    path: Path
    benchmark_id: str
    source: str
    time_step: float
    lanelets: list[Lanelet]
    vehicles: list[RecordedVehicle]


@dataclass(frozen=True)
class LaneChange:
    vehicle: int  # column in ImportedScenario.vehicle_states
    step: int  # planner step at which the new lane is first held
    from_lane: int
    to_lane: int
    cut_in: int | None  # column of the vehicle cut in front of, if any


@dataclass
class ImportedScenario:
    """One scenario in the road frame at ``dt``: ``vehicle_states [S, M, 4]`` (NaN where not
    recorded), ``vehicle_sizes [M, 2]``, ``vehicle_ids [M]`` (CommonRoad obstacle ids)."""

    path: Path
    benchmark_id: str
    source: str
    dt: float
    road: RoadGeometry
    vehicle_ids: list[str]
    vehicle_states: np.ndarray
    vehicle_sizes: np.ndarray
    max_deviation: float  # [m] the straightness check's largest lateral deviation

    @property
    def num_steps(self) -> int:
        return int(self.vehicle_states.shape[0])

    def lane_changes(self) -> list[LaneChange]:
        return detect_lane_changes(self)

    def recorded_steps(self, vehicle: int) -> tuple[int, int]:
        """(first, last) grid step at which ``vehicle`` (a column) is recorded."""
        seen = np.flatnonzero(np.isfinite(self.vehicle_states[:, vehicle]).all(-1))
        if len(seen) == 0:
            raise ScenarioError(f"{self.path}: vehicle {self.vehicle_ids[vehicle]} has no "
                                f"state on the {self.dt} s grid")
        return int(seen[0]), int(seen[-1])

    def episode(self, ego: int, source_lane: int | None = None,
                target_lane: int | None = None) -> EpisodeTracks:
        """The scenario with vehicle ``ego`` (a column) as the ego, the others around it. The
        ego's track is cut to its recorded steps; the road's source / target lanes default to
        the ego's first and last lane. Episode step ``t`` is scenario step ``t + first`` of
        :meth:`recorded_steps`; the other vehicles keep their order without the ego."""
        first, last = self.recorded_steps(ego)
        ego_states = self.vehicle_states[first:last + 1, ego]
        if not np.isfinite(ego_states).all():
            raise ScenarioError(f"{self.path}: vehicle {self.vehicle_ids[ego]} has gaps in its "
                                "recording")
        lanes = [self.road.lane_of(float(y)) for y in ego_states[:, Y]]
        source = lanes[0] if source_lane is None else source_lane
        target = lanes[-1] if target_lane is None else target_lane
        if source < 0 or target < 0:
            raise ScenarioError(f"{self.path}: vehicle {self.vehicle_ids[ego]} starts or ends "
                                "off the road")
        road = RoadGeometry(self.road.lane_centers_y, self.road.lane_width,
                            self.road.boundary_low_y, self.road.boundary_high_y, source, target)
        others = [m for m in range(self.vehicle_states.shape[1]) if m != ego]
        return EpisodeTracks(
            dt=self.dt, road=road, ego_states=ego_states.copy(),
            ego_size=(float(self.vehicle_sizes[ego, 0]), float(self.vehicle_sizes[ego, 1])),
            vehicle_states=self.vehicle_states[first:last + 1][:, others].copy(),
            vehicle_sizes=self.vehicle_sizes[others].copy(), behavior="unknown",
            seed=ego, termination=f"commonroad:{self.benchmark_id}:{self.vehicle_ids[ego]}")


# -- parsing ------------------------------------------------------------------------------------
def _float(element: ET.Element | None, tag: str, path: Path, what: str) -> float:
    node = None if element is None else element.find(tag)
    if node is None or node.text is None:
        raise ScenarioError(f"{path}: {what}: missing <{tag}>")
    try:
        return float(node.text)
    except ValueError:
        raise ScenarioError(f"{path}: {what}: <{tag}> is not a number: {node.text!r}") from None


def _polyline(bound: ET.Element | None, path: Path, what: str) -> np.ndarray:
    if bound is None:
        raise ScenarioError(f"{path}: {what}: missing bound")
    points = [(_float(p, "x", path, what), _float(p, "y", path, what))
              for p in bound.findall("point")]
    if len(points) < 2:
        raise ScenarioError(f"{path}: {what}: a bound needs at least 2 points")
    return np.asarray(points, dtype=float)


def _exact(state: ET.Element, tag: str, path: Path, what: str) -> float:
    """A state attribute given as ``<exact>`` (recorded trajectories have exact values)."""
    node = state.find(tag)
    if node is None:
        raise ScenarioError(f"{path}: {what}: missing <{tag}>")
    return _float(node, "exact", path, f"{what} <{tag}>")


def _state(state: ET.Element, path: Path, what: str) -> tuple[int, tuple[float, ...]]:
    point = state.find("position/point")
    if point is None:
        raise ScenarioError(f"{path}: {what}: missing <position><point>")
    step = _exact(state, "time", path, what)
    if step != int(step):
        raise ScenarioError(f"{path}: {what}: time step {step} is not an integer")
    return int(step), (_float(point, "x", path, what), _float(point, "y", path, what),
                       _exact(state, "orientation", path, what),
                       _exact(state, "velocity", path, what))


def parse_scenario(path: str | Path) -> RawScenario:
    """The lanelets and dynamic obstacles of a CommonRoad XML file (world frame)."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise ScenarioError(f"{path}: not valid XML ({err})") from None
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read ({err.strerror})") from None
    if root.tag != "commonRoad":
        raise ScenarioError(f"{path}: root element is <{root.tag}>, not <commonRoad>")
    try:
        time_step = float(root.get("timeStepSize", ""))
    except ValueError:
        raise ScenarioError(f"{path}: missing or bad timeStepSize attribute") from None
    lanelets = []
    for element in root.findall("lanelet"):
        lid = element.get("id", "?")
        what = f"lanelet {lid}"
        lanelets.append(Lanelet(
            lid, _polyline(element.find("leftBound"), path, what),
            _polyline(element.find("rightBound"), path, what),
            has_predecessor=element.find("predecessor") is not None,
            has_successor=element.find("successor") is not None,
            has_neighbour=(element.find("adjacentLeft") is not None
                           or element.find("adjacentRight") is not None)))
    vehicles = []
    for element in root.findall("dynamicObstacle"):
        vid = element.get("id", "?")
        what = f"vehicle {vid}"
        rectangle = element.find("shape/rectangle")
        if rectangle is None:
            raise ScenarioError(f"{path}: {what}: shape is not a rectangle")
        initial = element.find("initialState")
        if initial is None:
            raise ScenarioError(f"{path}: {what}: missing <initialState>")
        rows = [_state(initial, path, what)]
        rows += [_state(s, path, what) for s in element.findall("trajectory/state")]
        rows.sort(key=lambda r: r[0])
        steps = np.asarray([r[0] for r in rows], dtype=int)
        if np.any(np.diff(steps) <= 0):
            raise ScenarioError(f"{path}: {what}: repeated time steps")
        vehicles.append(RecordedVehicle(
            vid, element.findtext("type", "unknown"),
            _float(rectangle, "length", path, what), _float(rectangle, "width", path, what),
            steps, np.asarray([r[1] for r in rows], dtype=float)))
    return RawScenario(path, root.get("benchmarkID", path.stem), root.get("source", ""),
                       time_step, lanelets, vehicles)


# -- road frame ---------------------------------------------------------------------------------
def _wrap(angle: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(angle), np.cos(angle))


def _centre_line(lanelet: Lanelet) -> np.ndarray:
    """Mid points of the two bounds, both resampled to the longer one's point count."""
    count = max(len(lanelet.left), len(lanelet.right))
    def resample(line: np.ndarray) -> np.ndarray:
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
        where = np.linspace(0.0, arc[-1], count)
        return np.stack([np.interp(where, arc, line[:, 0]), np.interp(where, arc, line[:, 1])], 1)
    return 0.5 * (resample(lanelet.left) + resample(lanelet.right))


class CurvilinearFrame:
    """Arc length ``s`` along a reference curve and signed lateral offset ``d`` (left = +d):
    the reference is a dense polyline in the world frame."""

    def __init__(self, points: np.ndarray, arc_origin: float = 0.0,
                 lateral_origin: float = 0.0) -> None:
        self.points = points  # [P, 2]
        self.arc_origin = arc_origin  # [m] s of the planner's x = 0
        self.lateral_origin = lateral_origin  # [m] d of the planner's y = 0
        seg = np.diff(points, axis=0)
        self.seg = seg
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.arc = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.seg_heading = np.arctan2(seg[:, 1], seg[:, 0])

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``xy [N, 2]`` -> (s - arc_origin [N], d [N], reference heading at s [N]); points
        beyond the ends are extrapolated along the end segments."""
        rel = xy[:, None, :] - self.points[None, :-1, :]  # [N, P-1, 2]
        t = (rel * self.seg[None]).sum(-1) / self.seg_len[None] ** 2
        t_clip = np.clip(t, 0.0, 1.0)
        foot = self.points[None, :-1] + t_clip[..., None] * self.seg[None]
        dist = np.hypot(*(xy[:, None, :] - foot).transpose(2, 0, 1))
        k = np.argmin(dist, axis=1)
        rows = np.arange(len(xy))
        tk = t[rows, k]
        # Only the end segments extrapolate; inside, the foot stays on the segment.
        tk = np.where((k == 0) & (tk < 0.0) | (k == len(self.seg) - 1) & (tk > 1.0), tk,
                      np.clip(tk, 0.0, 1.0))
        along = self.arc[k] + tk * self.seg_len[k] - self.arc_origin
        r = rel[rows, k]
        cross = (self.seg[k, 0] * r[:, 1] - self.seg[k, 1] * r[:, 0]) / self.seg_len[k]
        return along, cross, self.seg_heading[k]


def _reference_curve(heading: float,
                     centres: dict[str, np.ndarray]) -> tuple[CurvilinearFrame, float]:
    """A cubic through the lanelets' centre lines (one lateral offset per lanelet fitted
    jointly), sampled every metre, and its largest curvature [1/m]."""
    c, s = math.cos(heading), math.sin(heading)
    ids = list(centres)
    u_parts, v_parts, which = [], [], []
    for i, lid in enumerate(ids):
        p = centres[lid]
        u_parts.append(c * p[:, 0] + s * p[:, 1])
        v_parts.append(-s * p[:, 0] + c * p[:, 1])
        which.append(np.full(len(p), i))
    u, v, lanelet = np.concatenate(u_parts), np.concatenate(v_parts), np.concatenate(which)
    u0, scale = float(u.min()), max(float(np.ptp(u)), 1.0)
    un = (u - u0) / scale
    design = np.concatenate([np.stack([un, un ** 2, un ** 3], 1),
                             np.eye(len(ids))[lanelet]], 1)
    coef = np.linalg.lstsq(design, v, rcond=None)[0][:3]
    margin = 50.0  # [m] vehicles can be recorded a little beyond the mapped lanelets
    grid_u = np.arange(u0 - margin, u0 + scale + margin + 1.0, 1.0)
    gn = (grid_u - u0) / scale
    grid_v = coef[0] * gn + coef[1] * gn ** 2 + coef[2] * gn ** 3
    dv = (coef[0] + 2 * coef[1] * gn + 3 * coef[2] * gn ** 2) / scale
    ddv = (2 * coef[1] + 6 * coef[2] * gn) / scale ** 2
    inside = (grid_u >= u0) & (grid_u <= u0 + scale)
    curvature = float(np.max(np.abs(ddv[inside]) / (1.0 + dv[inside] ** 2) ** 1.5))
    world = np.stack([c * grid_u - s * grid_v, s * grid_u + c * grid_v], 1)
    return CurvilinearFrame(world), curvature


def road_frame(raw: RawScenario) -> tuple[RoadGeometry, CurvilinearFrame, float]:
    """(road, the curvilinear frame with its origin at the road's start and lowest edge, the
    largest lateral deviation [m]); raises ScenarioError where the road is not straight enough
    (see the module doc)."""
    lanelets = [ll for ll in raw.lanelets if not ll.is_ramp]
    if not lanelets:
        raise ScenarioError(f"{raw.path}: no lanelets (other than entry ramps)")
    direction = np.zeros(2)
    for lanelet in lanelets:
        direction += (lanelet.left[-1] - lanelet.left[0]) + (lanelet.right[-1] - lanelet.right[0])
    heading = math.atan2(direction[1], direction[0])
    world_centres = {ll.id: _centre_line(ll) for ll in lanelets}
    frame, curvature = _reference_curve(heading, world_centres)
    def lateral(points: np.ndarray) -> np.ndarray:
        return frame.project(points)[1]
    centres = {lid: np.stack(frame.project(p)[:2], 1) for lid, p in world_centres.items()}
    widths = {ll.id: float(np.mean(lateral(ll.left)) - np.mean(lateral(ll.right)))
              for ll in lanelets}
    bad = [lid for lid, w in widths.items() if w <= 0.0]
    if bad:
        raise ScenarioError(f"{raw.path}: lanelet {bad[0]} runs against the driving direction "
                            "(its left bound is right of its right bound): not a one-way road")
    lane_width = float(np.median(list(widths.values())))
    offsets = sorted((float(np.mean(p[:, 1])), lid) for lid, p in centres.items())
    groups: list[list[tuple[float, str]]] = [[offsets[0]]]
    for item in offsets[1:]:
        if item[0] - groups[-1][-1][0] < 0.5 * lane_width:
            groups[-1].append(item)
        else:
            groups.append([item])
    lane_y = [float(np.mean(np.concatenate([centres[lid][:, 1] for _, lid in g])))
              for g in groups]
    tolerance = STRAIGHT_TOLERANCE_LANES * lane_width
    worst = 0.0
    for lane, group in zip(lane_y, groups, strict=True):
        for _, lid in group:
            deviation = float(np.max(np.abs(centres[lid][:, 1] - lane)))
            if deviation > tolerance:
                raise ScenarioError(
                    f"{raw.path}: road not straight enough for the planner's frame: lanelet "
                    f"{lid}'s centre line is {deviation:.2f} m from its lane's straight centre "
                    f"(limit {tolerance:.2f} m = {STRAIGHT_TOLERANCE_LANES} lane widths of "
                    f"{lane_width:.2f} m)")
            worst = max(worst, deviation)
    low = float(np.min([np.mean(lateral(ll.right)) for ll in lanelets]))
    high = float(np.max([np.mean(lateral(ll.left)) for ll in lanelets]))
    stretch = curvature * max(abs(low), abs(high))
    if stretch > MAX_STRETCH:
        raise ScenarioError(
            f"{raw.path}: road too curved for the planner's frame: curvature {curvature:.2e} "
            f"1/m stretches distances at the road edge by {100 * stretch:.1f} % "
            f"(limit {100 * MAX_STRETCH:.0f} %)")
    frame.arc_origin = float(min(np.min(p[:, 0]) for p in centres.values()))
    frame.lateral_origin = low
    road = RoadGeometry(tuple(y - low for y in lane_y), lane_width, 0.0, high - low, 0, 0)
    return road, frame, worst


def import_scenario(path: str | Path, dt: float = PLANNER_DT) -> ImportedScenario:
    """A CommonRoad file on the planner's straight road at ``dt`` (see the module doc)."""
    raw = parse_scenario(path)
    if not raw.vehicles:
        raise ScenarioError(f"{raw.path}: no dynamic obstacles (vehicles)")
    ratio = dt / raw.time_step
    stride = round(ratio)
    if stride < 1 or abs(ratio - stride) > 1e-6:
        raise ScenarioError(f"{raw.path}: the planner's dt = {dt} s is not a whole multiple of "
                            f"the scenario's time step {raw.time_step} s")
    road, frame, worst = road_frame(raw)
    last = max(int(v.steps[-1]) for v in raw.vehicles)
    num_steps = last // stride + 1
    states = np.full((num_steps, len(raw.vehicles), 4), np.nan)
    for m, vehicle in enumerate(raw.vehicles):
        on_grid = vehicle.steps % stride == 0
        rows = vehicle.steps[on_grid] // stride
        world = vehicle.states[on_grid]
        along, across, reference = frame.project(world[:, :2])
        states[rows, m, X] = along
        states[rows, m, Y] = across - frame.lateral_origin
        states[rows, m, PSI] = _wrap(world[:, 2] - reference)
        states[rows, m, 3] = world[:, 3]
    sizes = np.asarray([[v.length, v.width] for v in raw.vehicles], dtype=float)
    return ImportedScenario(raw.path, raw.benchmark_id, raw.source, dt, road,
                            [v.id for v in raw.vehicles], states, sizes, worst)


# -- lane changes -------------------------------------------------------------------------------
RAMP = -2  # lane code of a vehicle below the road's lowest edge (on an entry ramp)


def lane_codes(road: RoadGeometry, y: np.ndarray) -> np.ndarray:
    """Per lateral position: the lane index, :data:`RAMP` below the road, -1 above it."""
    return np.asarray([RAMP if v < road.boundary_low_y else road.lane_of(float(v)) for v in y],
                      dtype=int)


def detect_lane_changes(scenario: ImportedScenario) -> list[LaneChange]:
    """Every lane change and ramp merge (``from_lane == RAMP``) of every vehicle (see the
    module doc for the rule)."""
    states = scenario.vehicle_states
    changes = []
    for m in range(states.shape[1]):
        rows = np.flatnonzero(np.isfinite(states[:, m]).all(-1))
        lanes = lane_codes(scenario.road, states[rows, m, Y])
        for i in range(LANE_HOLD_STEPS, len(rows) - LANE_HOLD_STEPS + 1):
            before = lanes[i - LANE_HOLD_STEPS:i]
            after = lanes[i:i + LANE_HOLD_STEPS]
            contiguous = rows[i + LANE_HOLD_STEPS - 1] - rows[i - LANE_HOLD_STEPS] == (
                2 * LANE_HOLD_STEPS - 1)
            if (contiguous and lanes[i] != lanes[i - 1] and (before == before[0]).all()
                    and (after == after[0]).all() and before[0] != -1 and after[0] >= 0):
                step = int(rows[i])
                changes.append(LaneChange(m, step, int(before[0]), int(after[0]),
                                          _cut_in(scenario, m, step, int(after[0]))))
    return changes


def _cut_in(scenario: ImportedScenario, changer: int, step: int, lane: int) -> int | None:
    now = scenario.vehicle_states[step]
    best, best_gap = None, CUT_IN_RANGE
    for m in range(now.shape[0]):
        if m == changer or not np.isfinite(now[m]).all():
            continue
        if scenario.road.lane_of(float(now[m, Y])) != lane:
            continue
        gap = float(now[changer, X] - now[m, X])
        if 0.0 < gap <= best_gap:
            best, best_gap = m, gap
    return best
