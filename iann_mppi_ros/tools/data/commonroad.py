"""CommonRoad scenarios (XML) as the project's episodes, on the planner's straight road.

Read with the standard library (``xml.etree.ElementTree``): the import needs only the
lanelets' bound polylines and the dynamic obstacles' rectangles and states, so it does not
pull in ``commonroad-io`` and its geometry stack (shapely, matplotlib, protobuf, ...) for a
few dozen lines of parsing; the elements read are those of the CommonRoad 2020a format, and
of 2018b, whose vehicles are ``<obstacle>`` elements with ``<role>dynamic</role>`` (otherwise
laid out as 2020a's ``<dynamicObstacle>``: ``<type>``, ``<shape>``, ``<initialState>``,
``<trajectory>`` of ``<state>``). Every number must be finite and within the limits below
(``MAX_*``: file size, lanelet count and extent, vehicles, time steps, sizes, speeds, angles),
checked before anything sized by them is allocated.

Road frame (curvilinear). The driving direction is the mean direction of the lanelets' bounds
(first to last point). A cubic ``v(u)`` in that rotated frame is fitted by least squares
through all lanelets' centre-line points, with one lateral offset per lanelet fitted jointly,
so it follows the road's bend (the NGSIM US-101 segments turn by about 0.1 rad over 130 m,
which a plain rotation would leave as 1.5 m of lateral drift; the fit and the frame are
``fit_cubic_reference`` and ``CurvilinearFrame`` in ``core/reference_line.py``, beside the
planner's own reference line); the planner's x is the arc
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
neighbour: the NGSIM US-101 on-ramp) and exit ramps (no successor, no lateral neighbour,
branching off a lanelet that also continues into another: :func:`exit_ramps`) are left out of
the road frame and its straightness check; vehicles on them lie below the road's edge where the
ramp is more than half a lane below the lowest lane. A lane change's "cut-in" vehicle is the
nearest vehicle in the new lane behind the changer (centre to centre, within ``CUT_IN_RANGE``
m) at the change step: the driver the changer cuts in front of. (A first version mapped the
road by a plain rotation and refused 8 of the 9 US-101 files for their bend; no prediction had
been run then.)"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from iann_mppi_ros.core.bicycle_model import PSI, X, Y
from iann_mppi_ros.core.observation import RoadGeometry
from iann_mppi_ros.core.reference_line import CurvilinearFrame, fit_cubic_reference
from iann_mppi_ros.predictors.dataset import EpisodeTracks

PLANNER_DT = 0.3  # [s]
STRAIGHT_TOLERANCE_LANES = 0.25  # max lateral deviation of a lanelet centre line [lane widths]
LANE_HOLD_STEPS = 3  # planner steps a lane must hold before and after a lane change
MAX_STRETCH = 0.05  # largest |curvature x lateral offset| of the curvilinear frame
CUT_IN_RANGE = 40.0  # [m] the planner's vehicle_range


class ScenarioError(ValueError):
    """A CommonRoad file that cannot be imported; the message names the file and the reason."""


class NoEventsError(ValueError):
    """A set of scenario files that holds no usable lane-change event (all refused, or none
    with a lane change): nothing to benchmark or replay."""


def no_events_message(files: list[Path], refused: dict[str, str], kind: str = "") -> str:
    """One line: how many files, how many refused (the first reason), no event in the rest."""
    line = f"no {kind + ' ' if kind else ''}lane-change event in {len(files)} scenario file(s)"
    if refused:
        first = next(iter(refused.values()))
        line += f"; {len(refused)} refused (first: {first})"
    return line


@dataclass(frozen=True)
class Lanelet:
    id: str
    left: np.ndarray  # [P, 2] world frame
    right: np.ndarray  # [Q, 2]
    has_neighbour: bool = False  # an adjacentLeft or adjacentRight
    predecessors: tuple[str, ...] = ()  # lanelet ids
    successors: tuple[str, ...] = ()

    @property
    def has_predecessor(self) -> bool:
        return bool(self.predecessors)

    @property
    def has_successor(self) -> bool:
        return bool(self.successors)

    @property
    def is_ramp(self) -> bool:
        """An entry ramp: leads into a lane but has no predecessor and no lateral neighbour."""
        return self.has_successor and not self.has_predecessor and not self.has_neighbour


def exit_ramps(lanelets: list[Lanelet]) -> set[str]:
    """Ids of the exit ramps: lanelets with neither a successor nor a lateral neighbour that
    branch off a lanelet which also continues into another one (a fork), so that the last
    lanelet of a lane whose file omits its neighbours is not taken for a ramp."""
    branches: dict[str, set[str]] = {}
    for ll in lanelets:
        for p in ll.predecessors:
            branches.setdefault(p, set()).add(ll.id)
    for ll in lanelets:
        branches.setdefault(ll.id, set()).update(ll.successors)
    return {ll.id for ll in lanelets
            if ll.has_predecessor and not ll.has_successor and not ll.has_neighbour
            and any(len(branches.get(p, ())) > 1 for p in ll.predecessors)}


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

    def check_episode_budget(self, egos: list[int]) -> None:
        """Refuses (ScenarioError) a set of episodes, one per entry of ``egos`` (columns), that
        would hold more than ``MAX_EPISODE_CELLS`` vehicle states together (each episode copies
        every vehicle over its ego's recorded span)."""
        seen = np.isfinite(self.vehicle_states).all(-1)  # [S, M]
        cells = 0
        for m in egos:
            rows = np.flatnonzero(seen[:, m])
            if len(rows):
                cells += int(rows[-1] - rows[0] + 1) * self.vehicle_states.shape[1]
        if cells > MAX_EPISODE_CELLS:
            raise ScenarioError(f"{self.path}: {len(egos)} episodes would hold {cells} vehicle "
                                f"states, more than {MAX_EPISODE_CELLS}")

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
# Input limits, each far above what the NGSIM files hold, so that no file can make the import
# allocate more than a few tens of MB (or run for minutes) before it is refused. The largest
# NGSIM file (USA_US101-24_2) is 2.0 MB, 18 lanelets (Lankershim: 95) with 1260 bound points,
# 224 m x 200 m, 52 vehicles, time steps 0-129, lengths 2.7-14.6 m, widths 1.2-2.6 m, speeds
# up to 29 m/s, orientations within 2.7 rad; every vehicle state lies inside the lanelets'
# bounding box.
MAX_FILE_BYTES = 8 * 2 ** 20  # 4x the largest file; its parsed tree stays under ~200 MB
MAX_LANELETS = 300  # the frame's least-squares fit holds (centre points x lanelets) numbers
MAX_BOUND_POINTS = 10_000  # bound points of all lanelets together (each projected onto
MAX_ROAD_EXTENT = 1_000.0  # [m] ... the frame's 1 m grid, spanning the lanelets' bounding box)
MAX_XML_DEPTH = 32  # element nesting (CommonRoad's deepest element is at depth 7)
MAX_OFF_ROAD = 500.0  # [m] how far outside that box a vehicle state may lie
MAX_COORDINATE = 1e7  # [m] |x|, |y| of a lanelet point (float64 keeps them to 2 nm there)
MAX_VEHICLES = 1_000
MAX_TIME_STEP = 100_000  # largest <time><exact> (then MAX_GRID_CELLS binds first anyway)
MAX_GRID_CELLS = 1_000_000  # (time steps of the recording) x vehicles: one state array
MAX_EPISODE_CELLS = 4_000_000  # states held by one file's episodes together (--ego all)
TIME_STEP_RANGE = (1e-3, 10.0)  # [s] timeStepSize
MAX_DT = 60.0  # [s] the resampled step import_scenario is asked for
MAX_VEHICLE_LENGTH = 40.0  # [m]
MAX_VEHICLE_WIDTH = 6.0  # [m]
MAX_SPEED = 100.0  # [m/s] |velocity|
MAX_ORIENTATION = 16 * math.pi  # [rad] |orientation| (a few turns unwrapped at most)
LANE_WIDTH_RANGE = (2.0, 8.0)  # [m] the road's median lanelet width

# 2020a: <dynamicObstacle>; 2018b: <obstacle> with <role>dynamic</role> (static ones skipped).
OBSTACLE_2018B = "obstacle"
OBSTACLE_2020A = "dynamicObstacle"


def _float(element: ET.Element | None, tag: str, path: Path, what: str) -> float:
    node = None if element is None else element.find(tag)
    if node is None or node.text is None:
        raise ScenarioError(f"{path}: {what}: missing <{tag}>")
    try:
        value = float(node.text)
    except ValueError:
        raise ScenarioError(f"{path}: {what}: <{tag}> is not a number: {node.text!r}") from None
    if not math.isfinite(value):
        raise ScenarioError(f"{path}: {what}: <{tag}> is not finite: {node.text.strip()!r}")
    return value


def _bounded(value: float, low: float, high: float, path: Path, what: str) -> float:
    """``value`` where ``low < value <= high``; else a ScenarioError naming ``what``."""
    if not low < value <= high:
        raise ScenarioError(f"{path}: {what} = {value:g} is outside ({low:g}, {high:g}]")
    return value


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
        raise ScenarioError(f"{path}: {what}: time step {step:g} is not an integer")
    if not 0 <= step <= MAX_TIME_STEP:
        raise ScenarioError(f"{path}: {what}: time step {step:g} is outside "
                            f"[0, {MAX_TIME_STEP}]")
    orientation = _exact(state, "orientation", path, what)
    if abs(orientation) > MAX_ORIENTATION:
        raise ScenarioError(f"{path}: {what}: orientation {orientation:g} rad at time step "
                            f"{int(step)} is not an angle within +-{MAX_ORIENTATION:.1f} rad")
    velocity = _exact(state, "velocity", path, what)
    if abs(velocity) > MAX_SPEED:
        raise ScenarioError(f"{path}: {what}: velocity {velocity:g} m/s at time step "
                            f"{int(step)} is beyond +-{MAX_SPEED:g} m/s")
    return int(step), (_float(point, "x", path, what), _float(point, "y", path, what),
                       orientation, velocity)


def _read_root(path: Path) -> ET.Element:
    """The file's root element, size-limited and without DTDs (no entity expansion)."""
    try:
        if not path.is_file():
            raise ScenarioError(f"{path}: not a regular file")
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ScenarioError(f"{path}: {size} bytes, more than the {MAX_FILE_BYTES} bytes "
                                "a CommonRoad scenario may have here")
        with path.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read ({err.strerror})") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(f"{path}: more than the {MAX_FILE_BYTES} bytes a CommonRoad "
                            "scenario may have here")
    if b"<!DOCTYPE" in data or b"<!ENTITY" in data:
        raise ScenarioError(f"{path}: has a document type declaration (not used by CommonRoad "
                            "files; refused so that no entity is expanded)")
    parser = ET.XMLParser(target=_PrunedTree())
    try:
        for i in range(0, len(data), 1 << 16):  # in pieces: a refusal stops the parse there
            parser.feed(data[i:i + (1 << 16)])
        return parser.close()
    except (ET.ParseError, ValueError, LookupError) as err:
        raise ScenarioError(f"{path}: not valid XML ({err})") from None


# The elements the import reads, by parent tag: all others (and their contents) are dropped
# while parsing, so the tree holds only what is used whatever else a file carries.
_STATE = {"position", "orientation", "time", "velocity"}
_OBSTACLE = {"role", "type", "shape", "initialState", "trajectory"}
_KEPT_CHILDREN: dict[str, set[str]] = {
    "commonRoad": {"lanelet", OBSTACLE_2020A, OBSTACLE_2018B},
    "lanelet": {"leftBound", "rightBound", "predecessor", "successor", "adjacentLeft",
                "adjacentRight"},
    "leftBound": {"point"}, "rightBound": {"point"}, "point": {"x", "y"},
    OBSTACLE_2020A: _OBSTACLE, OBSTACLE_2018B: _OBSTACLE, "shape": {"rectangle"},
    "rectangle": {"length", "width"}, "initialState": _STATE, "state": _STATE,
    "trajectory": {"state"}, "position": {"point"}, "orientation": {"exact"},
    "time": {"exact"}, "velocity": {"exact"},
}


class _PrunedTree:
    """An ``ET.XMLParser`` target that builds only the elements of ``_KEPT_CHILDREN`` (the
    root whatever its tag, so that a wrong root is reported)."""

    def __init__(self) -> None:
        self.builder = ET.TreeBuilder()
        self.open: list[str | None] = []  # tag of each open element; None where dropped
        self.after_dropped = False  # text after a dropped child is its tail: dropped too

    def start(self, tag: str, attrib: dict[str, str]) -> None:
        if len(self.open) >= MAX_XML_DEPTH:
            raise ValueError(f"elements nested deeper than {MAX_XML_DEPTH}")
        parent = self.open[-1] if self.open else ""
        keep = not self.open or (parent is not None and tag in _KEPT_CHILDREN.get(parent, ()))
        self.open.append(tag if keep else None)
        if keep:
            self.builder.start(tag, attrib)
            self.after_dropped = False

    def end(self, tag: str) -> None:
        if self.open.pop() is not None:
            self.builder.end(tag)
            self.after_dropped = False
        else:
            self.after_dropped = True

    def data(self, text: str) -> None:
        if self.open and self.open[-1] is not None and not self.after_dropped:
            self.builder.data(text)

    def close(self) -> ET.Element:
        return self.builder.close()


def _vehicle_elements(root: ET.Element, path: Path) -> list[ET.Element]:
    """The dynamic obstacles of either format, in file order."""
    elements = []
    for element in root:
        if element.tag == OBSTACLE_2020A:
            elements.append(element)
        elif element.tag == OBSTACLE_2018B:
            role = (element.findtext("role") or "").strip()
            if role == "dynamic":
                elements.append(element)
            elif role != "static":
                raise ScenarioError(f"{path}: obstacle {element.get('id', '?')}: role "
                                    f"{role!r} is neither 'dynamic' nor 'static'")
    return elements


def _vehicle(element: ET.Element, path: Path) -> RecordedVehicle:
    vid = element.get("id", "?")
    what = f"vehicle {vid}"
    rectangle = element.find("shape/rectangle")
    if rectangle is None:
        raise ScenarioError(f"{path}: {what}: shape is not a rectangle")
    length = _bounded(_float(rectangle, "length", path, what), 0.0, MAX_VEHICLE_LENGTH, path,
                      f"{what}: rectangle length [m]")
    width = _bounded(_float(rectangle, "width", path, what), 0.0, MAX_VEHICLE_WIDTH, path,
                     f"{what}: rectangle width [m]")
    initial = element.find("initialState")
    if initial is None:
        raise ScenarioError(f"{path}: {what}: missing <initialState>")
    rows = [_state(initial, path, what)]
    rows += [_state(s, path, what) for s in element.findall("trajectory/state")]
    rows.sort(key=lambda r: r[0])
    steps = np.asarray([r[0] for r in rows], dtype=np.int64)
    if np.any(np.diff(steps) <= 0):
        raise ScenarioError(f"{path}: {what}: repeated time steps")
    return RecordedVehicle(vid, element.findtext("type", "unknown"), length, width, steps,
                           np.asarray([r[1] for r in rows], dtype=float))


def parse_scenario(path: str | Path) -> RawScenario:
    """The lanelets and dynamic obstacles of a CommonRoad XML file (world frame), CommonRoad
    2020a or 2018b; every number checked against the limits above."""
    path = Path(path)
    root = _read_root(path)
    if root.tag != "commonRoad":
        raise ScenarioError(f"{path}: root element is <{root.tag}>, not <commonRoad>")
    try:
        time_step = float(root.get("timeStepSize", ""))
    except ValueError:
        raise ScenarioError(f"{path}: missing or bad timeStepSize attribute") from None
    low, high = TIME_STEP_RANGE
    if not low <= time_step <= high:  # also NaN
        raise ScenarioError(f"{path}: timeStepSize {root.get('timeStepSize')!r} is not a time "
                            f"step in [{low:g}, {high:g}] s")
    lanelet_elements = root.findall("lanelet")
    if len(lanelet_elements) > MAX_LANELETS:
        raise ScenarioError(f"{path}: {len(lanelet_elements)} lanelets, more than "
                            f"{MAX_LANELETS}")
    lanelets, points, ids = [], 0, set()
    for element in lanelet_elements:
        lid = element.get("id", "?")
        what = f"lanelet {lid}"
        points += (len(element.findall("leftBound/point"))
                   + len(element.findall("rightBound/point")))
        if points > MAX_BOUND_POINTS:
            raise ScenarioError(f"{path}: more than {MAX_BOUND_POINTS} lanelet bound points")
        if lid in ids:
            raise ScenarioError(f"{path}: {what}: duplicate lanelet id")
        ids.add(lid)
        lanelets.append(Lanelet(
            lid, _polyline(element.find("leftBound"), path, what),
            _polyline(element.find("rightBound"), path, what),
            has_neighbour=(element.find("adjacentLeft") is not None
                           or element.find("adjacentRight") is not None),
            predecessors=tuple(e.get("ref", "") for e in element.findall("predecessor")),
            successors=tuple(e.get("ref", "") for e in element.findall("successor"))))
    if lanelets:
        corners = np.concatenate([np.concatenate([ll.left, ll.right]) for ll in lanelets])
        extent = float(np.max(np.ptp(corners, axis=0)))
        far = float(np.max(np.abs(corners)))
        if far > MAX_COORDINATE:
            raise ScenarioError(f"{path}: a lanelet point lies {far:.3g} m from the origin "
                                f"(limit {MAX_COORDINATE:g} m: a local map frame)")
        if extent > MAX_ROAD_EXTENT:
            raise ScenarioError(f"{path}: the lanelets span {extent:.3g} m, more than the "
                                f"{MAX_ROAD_EXTENT:g} m a scenario may span here")
    elements = _vehicle_elements(root, path)
    if len(elements) > MAX_VEHICLES:
        raise ScenarioError(f"{path}: {len(elements)} dynamic obstacles, more than "
                            f"{MAX_VEHICLES}")
    vehicles, seen = [], set()
    for element in elements:
        vehicle = _vehicle(element, path)
        if vehicle.id in seen:
            raise ScenarioError(f"{path}: vehicle {vehicle.id}: duplicate obstacle id")
        seen.add(vehicle.id)
        vehicles.append(vehicle)
    if vehicles:
        steps = max(int(v.steps[-1]) for v in vehicles) + 1
        if steps * len(vehicles) > MAX_GRID_CELLS:
            raise ScenarioError(f"{path}: {len(vehicles)} vehicles over {steps} time steps "
                                f"are more than {MAX_GRID_CELLS} vehicle states")
    if lanelets and vehicles:
        low_corner, high_corner = corners.min(0), corners.max(0)
        for vehicle in vehicles:
            outside = np.maximum(np.maximum(low_corner - vehicle.states[:, :2],
                                            vehicle.states[:, :2] - high_corner), 0.0)
            off = float(np.max(np.hypot(outside[:, 0], outside[:, 1])))
            if off > MAX_OFF_ROAD:
                raise ScenarioError(f"{path}: vehicle {vehicle.id}: a position lies {off:.3g} m "
                                    f"outside the lanelets (limit {MAX_OFF_ROAD:g} m)")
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


def _reference_curve(heading: float,
                     centres: dict[str, np.ndarray]) -> tuple[CurvilinearFrame, float]:
    """A cubic through the lanelets' centre lines, sampled every metre, and its largest
    curvature (:func:`iann_mppi_ros.core.reference_line.fit_cubic_reference`)."""
    return fit_cubic_reference(heading, list(centres.values()))


def road_frame(raw: RawScenario) -> tuple[RoadGeometry, CurvilinearFrame, float]:
    """(road, the curvilinear frame with its origin at the road's start and lowest edge, the
    largest lateral deviation [m]); raises ScenarioError where the road is not straight enough
    (see the module doc)."""
    exits = exit_ramps(raw.lanelets)
    lanelets = [ll for ll in raw.lanelets if not ll.is_ramp and ll.id not in exits]
    if not lanelets:
        raise ScenarioError(f"{raw.path}: no lanelets (other than entry and exit ramps)")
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
    if not LANE_WIDTH_RANGE[0] <= lane_width <= LANE_WIDTH_RANGE[1]:
        raise ScenarioError(f"{raw.path}: the lanelets' median width {lane_width:.3g} m is not "
                            f"a lane width in [{LANE_WIDTH_RANGE[0]:g}, {LANE_WIDTH_RANGE[1]:g}] m")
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
    try:
        road = RoadGeometry(tuple(y - low for y in lane_y), lane_width, 0.0, high - low, 0, 0)
    except ValueError as err:
        raise ScenarioError(f"{raw.path}: the lanelets give no road ({err})") from None
    return road, frame, worst


def import_scenario(path: str | Path, dt: float = PLANNER_DT) -> ImportedScenario:
    """A CommonRoad file on the planner's straight road at ``dt`` (see the module doc)."""
    if not 0.0 < dt <= MAX_DT:  # also NaN
        raise ValueError(f"dt must be in (0, {MAX_DT:g}] s, got {dt}")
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
    """The vehicle recorded at ``step`` in ``lane`` (nearest centre, on the road) behind the
    changer within ``CUT_IN_RANGE``, the nearest (on a tie the last column); None if none."""
    now = scenario.vehicle_states[step]
    road = scenario.road
    y = now[:, Y]
    centres = np.asarray(road.lane_centers_y)
    nearest = np.argmin(np.abs(centres[None, :] - y[:, None]), axis=1)
    gap = now[changer, X] - now[:, X]
    ok = (np.isfinite(now).all(-1) & (road.boundary_low_y <= y) & (y <= road.boundary_high_y)
          & (nearest == lane) & (gap > 0.0) & (gap <= CUT_IN_RANGE))
    ok[changer] = False
    candidates = np.flatnonzero(ok)
    if not len(candidates):
        return None
    return int(candidates[gap[candidates] == gap[candidates].min()][-1])
