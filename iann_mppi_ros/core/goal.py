"""The planner's goal at run time: which lane to merge into or keep, and a speed limit.

ROS-free; planner_node owns one :class:`GoalState` and feeds it the road, the ego and the
requests of its ``set_lane_goal`` service and ``speed_limit`` topic. Goals:

- ``merge`` into lane L: the paper's objective with L as its target lane (J's goal and lane
  centering terms aim at L's centre). A new road (a new episode) starts as ``merge`` into the
  road's ``target_lane``, so a run without requests plans exactly as before; or, with the
  initial goal ``keep_lane`` (planner_node's ``node.initial_goal``: a stack whose mission
  planner asks for the lane change), as ``keep_lane`` of its ``source_lane``.
- ``keep_lane`` L: the same objective with L as the target, plus the ``lane_keeping`` term
  (``CostWeights.lane_keeping``) that holds the ego on L's centre line. A merge becomes
  ``keep_lane`` of its lane once it is complete by the simulator's rule (the ego within
  ``MERGE_TOLERANCE_Y`` of the centre, heading within ``MERGE_TOLERANCE_YAW``, for
  ``MERGE_HOLD_S``; sim_node's ``merge_*`` defaults), so after the merge the ego is centred
  instead of settling off-centre behind a slower car, and everything up to the merge a
  simulator counts is the paper's planner.

A request names a lane by its index in ``RoadGeometry.lane_centers_y`` (ascending y, as the
road message and ``road.*`` name them) or asks to keep the ego's current lane. A request the
road cannot serve is refused with the reason (:class:`GoalRefused`) and changes nothing.

The speed limit clamps the reference speed v_ref (the velocity term's target and the local
goal's distance ``v_ref H dt``), as a ``nav2_msgs/SpeedLimit`` does for a Nav2 controller:
absolute in m/s, or a percentage of the unlimited v_ref; 0 removes it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

from iann_mppi_ros.core.health import OK, WARN, HealthCheck, fmt
from iann_mppi_ros.core.observation import RoadGeometry

GoalKind = Literal["merge", "keep_lane"]
MAX_SPEED_LIMIT_MPS = 100.0  # above any road vehicle: a larger value is a unit or sign fault
MAX_SOURCE_CHARS = 64  # a requester's name is echoed into /diagnostics
# When a merge is complete: the simulator's merge rule, whose defaults these are
# (sim_node.config.EpisodeConfig: merge_tolerance_y, merge_tolerance_yaw, merge_hold_s), so
# lane keeping never starts before the merge a default simulator counts (the episode ends
# there).
MERGE_TOLERANCE_Y = 0.5  # [m]
MERGE_TOLERANCE_YAW = 0.05  # [rad]
MERGE_HOLD_S = 1.0  # [s]


class GoalRefused(ValueError):
    """A goal or speed-limit request that cannot be served; the message says why."""


@dataclass(frozen=True)
class LaneGoal:
    """The active goal: its kind, its lane (index into ``lane_centers_y``), who set it
    (``road``: the road's own target lane; ``merge completed``; else the requester's name) and
    when (the caller's clock, seconds)."""

    kind: GoalKind
    lane: int
    source: str
    time_s: float

    def describe(self) -> str:
        return f"{'merge into' if self.kind == 'merge' else 'keep'} lane {self.lane}"


@dataclass(frozen=True)
class GoalRequest:
    """A lane-change (``keep_lane`` false, ``target_lane`` the lane) or keep-lane request."""

    keep_lane: bool
    target_lane: int = -1
    source: str = ""


@dataclass(frozen=True)
class SpeedLimit:
    """An active speed limit: ``value`` m/s, or percent of the unlimited v_ref."""

    value: float
    percentage: bool
    source: str
    time_s: float

    def limit_mps(self, reference_speed: float) -> float:
        return self.value * 0.01 * reference_speed if self.percentage else self.value

    def describe(self) -> str:
        return f"{self.value:g} % of v_ref" if self.percentage else f"{self.value:g} m/s"


def _source(name: str) -> str:
    name = " ".join(str(name).split())
    return (name or "unnamed")[:MAX_SOURCE_CHARS]


class GoalState:
    """The goal and the speed limit, their transitions and their ``goal`` health check."""

    def __init__(self, initial: GoalKind = "merge") -> None:
        if initial not in ("merge", "keep_lane"):
            raise ValueError(f"initial goal {initial!r} is neither 'merge' nor 'keep_lane'")
        self.initial: GoalKind = initial  # what a new road starts with
        self.goal: LaneGoal | None = None
        self.speed_limit: SpeedLimit | None = None
        self.accepted = 0
        self.refused = 0
        self.last_refusal = ""
        self._road_key: tuple | None = None
        self._merge_since: float | None = None  # state time the merge rule has held since
        self._last_clamp: tuple[float, float] | None = None  # (v_ref, limited) of the last step

    # -- transitions --------------------------------------------------------------------------
    def start(self, road: RoadGeometry, time_s: float) -> LaneGoal:
        """A new road or episode: merge into the road's target lane, or keep its source lane
        with the initial goal ``keep_lane`` (the goal without any request; a speed limit stays,
        it is the road's rule, not the episode's)."""
        lane = road.target_lane if self.initial == "merge" else road.source_lane
        self.goal = LaneGoal(self.initial, lane, "road", time_s)
        self._road_key = _road_key(road)
        self._merge_since = None
        return self.goal

    def request(self, request: GoalRequest, road: RoadGeometry | None, ego_y: float | None,
                time_s: float) -> LaneGoal:
        """Serve ``request`` on ``road`` with the ego at lateral position ``ego_y``; the new
        goal, or :class:`GoalRefused` (nothing changes) with the reason."""
        try:
            goal = self._requested_goal(request, road, ego_y, time_s)
        except GoalRefused as err:
            raise self.refuse(request.source, str(err)) from None
        self._road_key = _road_key(road)  # so update() keeps it on this road
        self._merge_since = None
        self.goal = goal
        self.accepted += 1
        return goal

    def _requested_goal(self, request: GoalRequest, road: RoadGeometry | None,
                        ego_y: float | None, time_s: float) -> LaneGoal:
        if road is None:
            raise GoalRefused("no road yet (road_geometry or road.* not received)")
        source = _source(request.source)
        lanes = len(road.lane_centers_y)
        if request.keep_lane:
            if ego_y is None or not math.isfinite(ego_y):
                raise GoalRefused("keep lane: no ego state yet")
            lane = road.lane_of(float(ego_y))
            if lane < 0:
                raise GoalRefused(f"keep lane: the ego (y = {ego_y:.2f} m) is off the road")
            return LaneGoal("keep_lane", lane, source, time_s)
        lane = request.target_lane
        if isinstance(lane, bool) or not isinstance(lane, int):
            raise GoalRefused(f"target lane {lane!r} is not a lane index")
        if not 0 <= lane < lanes:
            raise GoalRefused(f"lane {lane} does not exist on this road (lanes 0-{lanes - 1})")
        if ego_y is not None and math.isfinite(ego_y) and road.lane_of(float(ego_y)) == lane:
            return LaneGoal("keep_lane", lane, source, time_s)  # already there
        return LaneGoal("merge", lane, source, time_s)

    def update(self, road: RoadGeometry, ego_state: Sequence[float], state_time_s: float,
               time_s: float) -> LaneGoal:
        """The goal for a planning step on ``road`` with the ego at ``ego_state`` (x, y, psi,
        v) at ``state_time_s`` (the state's own time, for the merge rule's hold): a changed
        road starts over (:meth:`start`); a merge complete by the merge rule becomes keep lane
        (``time_s``: the caller's clock, reported)."""
        if self.goal is None or self._road_key != _road_key(road):
            self.start(road, time_s)
        goal = self.goal
        assert goal is not None
        if goal.kind != "merge":
            return goal
        centre = road.lane_centers_y[goal.lane]
        if (abs(float(ego_state[1]) - centre) < MERGE_TOLERANCE_Y
                and abs(float(ego_state[2])) < MERGE_TOLERANCE_YAW):
            if self._merge_since is None:
                self._merge_since = state_time_s
        else:
            self._merge_since = None
        if (self._merge_since is not None
                and state_time_s - self._merge_since >= MERGE_HOLD_S - 1e-9):
            goal = self.goal = LaneGoal("keep_lane", goal.lane, "merge completed", time_s)
        return goal

    def set_speed_limit(self, value: float, percentage: bool, source: str,
                        time_s: float) -> SpeedLimit | None:
        """A new speed limit (0: none); :class:`GoalRefused` for a value that is not one."""
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise self.refuse(source, f"speed limit {value!r} is not a number") from None
        if not math.isfinite(value) or value < 0.0:
            raise self.refuse(source, f"speed limit {value} must be finite and >= 0 "
                                      "(0: no limit)")
        high = 100.0 if percentage else MAX_SPEED_LIMIT_MPS
        if value > high:
            unit = "%" if percentage else "m/s"
            raise self.refuse(source, f"speed limit {value:g} {unit} is above {high:g}")
        self.speed_limit = (None if value == 0.0
                            else SpeedLimit(value, bool(percentage), _source(source), time_s))
        return self.speed_limit

    def refuse(self, source: str, reason: str) -> GoalRefused:
        """Count a refused request (goal or limit) of ``source`` and return its error."""
        self.refused += 1
        self.last_refusal = f"{_source(source)}: {reason}"
        return GoalRefused(reason)

    # -- what the planner uses ----------------------------------------------------------------
    def road_for_planning(self, road: RoadGeometry) -> RoadGeometry:
        """``road`` with the goal's lane as its target lane (the road itself without a goal)."""
        if self.goal is None or self.goal.lane == road.target_lane:
            return road
        return replace(road, target_lane=self.goal.lane)

    @property
    def lane_keeping(self) -> bool:
        return self.goal is not None and self.goal.kind == "keep_lane"

    def reference_speed(self, reference_speed: float) -> float:
        """v_ref under the speed limit (the smaller of the two); the last clamp is reported in
        the ``goal`` check."""
        if self.speed_limit is None:
            self._last_clamp = None
            return reference_speed
        limited = min(reference_speed, self.speed_limit.limit_mps(reference_speed))
        self._last_clamp = (reference_speed, limited)
        return limited

    # -- /diagnostics -------------------------------------------------------------------------
    def check(self) -> HealthCheck:
        """The ``goal`` check: OK with the goal and the limit; WARN while a speed limit stops
        the ego (a limit of 0 % or below 0.05 m/s holds it still, which a monitor should see)."""
        goal, limit, clamp = self.goal, self.speed_limit, self._last_clamp
        message = "no road yet" if goal is None else goal.describe()
        level = OK
        if limit is not None:
            message += f"; speed limit {limit.describe()}"
            if clamp is not None and clamp[1] < clamp[0]:
                message += f" (v_ref {clamp[0]:.2f} -> {clamp[1]:.2f} m/s)"
            if clamp is not None and clamp[1] < 0.05:
                level = WARN
        return HealthCheck("goal", level, message, (
            ("goal", "" if goal is None else goal.kind),
            ("target_lane", "" if goal is None else str(goal.lane)),
            ("lane_keeping", str(self.lane_keeping).lower()),
            ("source", "" if goal is None else goal.source),
            ("since_s", "" if goal is None else fmt(goal.time_s, 3)),
            ("speed_limit", "" if limit is None else limit.describe()),
            ("speed_limit_source", "" if limit is None else limit.source),
            ("reference_speed_mps", "" if clamp is None else fmt(clamp[1])),
            ("requests_accepted", str(self.accepted)),
            ("requests_refused", str(self.refused)),
            ("last_refusal", self.last_refusal)))


def _road_key(road: RoadGeometry | None) -> tuple | None:
    """What identifies a road for the goal: its lanes and its own target (a new episode of the
    simulator republishes it)."""
    if road is None:
        return None
    return (tuple(road.lane_centers_y), road.lane_width, road.source_lane, road.target_lane)
