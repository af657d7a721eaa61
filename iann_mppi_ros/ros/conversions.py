"""Messages <-> core types for the planner side of the stack (planner_node, predictor_node).

In: ``TrafficState`` messages (with ``node.input: odometry`` their ego replaced by the latest
``nav_msgs/Odometry``, :func:`ego_from_odometry`, :func:`with_ego`) accumulate in a
:class:`TrafficHistory` that yields the core
:class:`~iann_mppi_ros.core.observation.Observation` (histories padded exactly like the
simulator's own observation); ``RoadGeometry`` messages become the core ``RoadGeometry`` plus
the episode's reference speed. Everything that comes in is validated first: a message that
cannot be planned on raises :class:`MessageRejected` with a reason and changes nothing.

Out: a :class:`~iann_mppi_ros.core.planner.PlanResult` becomes the ``ControlCommand``, the
``PlannerDiagnostics``, a ``nav_msgs/Path`` of the executed plan and a ``MarkerArray`` (the
plan, a cost-coloured subset of the sampled trajectories, the predicted vehicle futures).
"""

from __future__ import annotations

import copy
import functools
import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from ackermann_msgs.msg import AckermannDrive, AckermannDriveStamped
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, PoseStamped, Vector3
from iann_mppi_msgs.msg import ControlCommand, PlannerDiagnostics, TrafficState, VehicleState
from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from iann_mppi_ros.core.observation import Observation, RoadGeometry, padded_history

if TYPE_CHECKING:  # the planner (and torch) are not needed to convert messages
    from iann_mppi_ros.core.planner import PlanResult

# Plausibility bounds: finite but absurd values (1e300 m) would overflow the cost to inf and
# leave MPPI with no finite sample, so they are rejected at the door with a clear reason.
MAX_ABS_POSITION_M = 1e6
MAX_ABS_YAW_RAD = 100.0
MAX_ABS_SPEED_MPS = 100.0
MAX_SIZE_M = 100.0
RESTART_AFTER_DISORDERED = 3

PLAN_RGBA = (0.1, 0.8, 0.2, 1.0)
PREDICTION_RGBA = (1.0, 0.55, 0.0, 0.9)
PLAN_WIDTH_M, SAMPLE_WIDTH_M, PREDICTION_WIDTH_M = 0.15, 0.04, 0.1
MARKER_Z_M = 0.1  # drawn just above the road plane


class MessageRejected(ValueError):
    """An input message failed validation; ``reason`` says why (for logs and diagnostics)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


# -- time ---------------------------------------------------------------------------------------
def stamp_to_seconds(stamp: Time) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def seconds_to_stamp(seconds: float) -> Time:
    nanoseconds = int(round(seconds * 1e9))
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def _offset(stamp: Time, seconds: float) -> Time:
    return seconds_to_stamp(stamp_to_seconds(stamp) + seconds)


# -- raw payloads -------------------------------------------------------------------------------
MAX_FRAME_ID_CHARS = 256
MAX_ROAD_GEOMETRY_BYTES = 64 * 1024  # a few hundred lanes: far beyond any road


@functools.lru_cache(maxsize=8)
def max_traffic_state_bytes(max_vehicles: int) -> int:
    """The serialized size of the largest TrafficState a node with ``max_vehicles`` accepts."""
    largest = TrafficState(header=Header(frame_id="x" * MAX_FRAME_ID_CHARS),
                           vehicles=[VehicleState() for _ in range(max_vehicles)])
    return len(serialize_message(largest))


def decode_message(data: bytes, msg_type: type, max_bytes: int) -> Any:
    """Deserialize one raw (CDR) message; MessageRejected when it is larger than ``max_bytes``
    (checked before any work, so 300k vehicles cost nothing) or undecodable. Nodes subscribe
    with ``raw=True`` and call this, so a bad payload is counted and answered instead of being
    dropped inside rclpy."""
    name = msg_type.__name__
    if len(data) > max_bytes:
        raise MessageRejected(f"{name} payload of {len(data)} bytes exceeds the {max_bytes} "
                              "bytes allowed")
    try:
        return deserialize_message(data, msg_type)
    except Exception as err:  # noqa: BLE001 - rclpy raises RMWError and kin for bad CDR
        reason = str(err).splitlines()[0][:120] if str(err) else type(err).__name__
        raise MessageRejected(f"undecodable {name} payload ({len(data)} bytes): {reason}") \
            from None


# -- road ---------------------------------------------------------------------------------------
def road_from_msg(msg: RoadGeometryMsg) -> tuple[RoadGeometry, float]:
    """``(road, reference_speed)``; a reference speed of 0 means the publisher did not know it."""
    centres = tuple(float(y) for y in msg.lane_centers_y)
    numbers = (*centres, msg.lane_width, msg.boundary_low_y, msg.boundary_high_y,
               msg.reference_speed)
    if not all(math.isfinite(v) for v in numbers):
        raise MessageRejected("RoadGeometry contains NaN or inf")
    if not 0.0 <= msg.reference_speed <= MAX_ABS_SPEED_MPS:
        raise MessageRejected(f"RoadGeometry.reference_speed {msg.reference_speed} out of range")
    try:
        road = RoadGeometry(
            lane_centers_y=centres,
            lane_width=float(msg.lane_width),
            boundary_low_y=float(msg.boundary_low_y),
            boundary_high_y=float(msg.boundary_high_y),
            source_lane=int(msg.source_lane),
            target_lane=int(msg.target_lane),
        )
    except ValueError as err:
        raise MessageRejected(f"RoadGeometry: {err}") from None
    return road, float(msg.reference_speed)


def road_geometry_to_msg(
    road: RoadGeometry, reference_speed: float, header: Header | None = None
) -> RoadGeometryMsg:
    return RoadGeometryMsg(
        header=header or Header(),
        lane_centers_y=[float(y) for y in road.lane_centers_y],
        lane_width=float(road.lane_width),
        boundary_low_y=float(road.boundary_low_y),
        boundary_high_y=float(road.boundary_high_y),
        source_lane=int(road.source_lane),
        target_lane=int(road.target_lane),
        reference_speed=float(reference_speed),
    )


# -- ego odometry -------------------------------------------------------------------------------
MAX_ODOMETRY_BYTES = 2048 + 2 * MAX_FRAME_ID_CHARS  # the message is ~700 bytes plus frame ids
UNIT_QUATERNION_TOLERANCE = 1e-3  # |q| may differ from 1 by this much (float32 round-trips)
# The planner plans forward driving (its model never reverses): a reversing ego is refused, but
# a standing one's sensor noise around 0 is not; such a speed is passed on unchanged.
MIN_ODOMETRY_SPEED_MPS = -0.5


@dataclass(frozen=True)
class EgoOdometry:
    """The ego's planar state from one accepted Odometry message."""

    stamp_s: float
    x: float
    y: float
    yaw: float
    speed: float


def ego_from_odometry(msg: Odometry, frame_id: str | None) -> EgoOdometry:
    """Validate a localization ``nav_msgs/Odometry`` and read the planar ego state from it.

    Pose in ``header.frame_id`` (must be ``frame_id``, the planner's road frame): x, y and the
    yaw of the orientation quaternion (which must be a unit quaternion; roll and pitch are
    ignored: the road is flat). Speed: ``twist.twist.linear.x``, the forward speed in the body
    frame ``child_frame_id`` (REP 105), at least ``MIN_ODOMETRY_SPEED_MPS``. NaN/inf, absurd
    values, a reversing ego, a bad stamp or another frame raise MessageRejected.
    """
    if frame_id is not None and msg.header.frame_id != frame_id:
        raise MessageRejected(f"Odometry frame_id '{msg.header.frame_id[:64]}' is not "
                              f"'{frame_id}'")
    stamp = msg.header.stamp
    if not (stamp.sec >= 0 and stamp.nanosec < 1_000_000_000):
        raise MessageRejected(f"Odometry stamp {stamp.sec}.{stamp.nanosec} is invalid")
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    speed = msg.twist.twist.linear.x
    values = (p.x, p.y, p.z, q.x, q.y, q.z, q.w, speed)
    if not all(math.isfinite(v) for v in values):
        raise MessageRejected("Odometry pose or twist has NaN or inf")
    if max(abs(p.x), abs(p.y)) > MAX_ABS_POSITION_M or abs(speed) > MAX_ABS_SPEED_MPS:
        raise MessageRejected("Odometry has a position or speed out of range")
    if speed < MIN_ODOMETRY_SPEED_MPS:
        raise MessageRejected(f"Odometry speed {speed:.3g} m/s is reversing: the planner plans "
                              f"forward driving (speeds from {MIN_ODOMETRY_SPEED_MPS} m/s)")
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
        raise MessageRejected(f"Odometry orientation is not a unit quaternion (|q| = {norm:.6g})")
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return EgoOdometry(stamp_to_seconds(stamp), float(p.x), float(p.y), yaw, float(speed))


class OdometryTrack:
    """The latest accepted ego odometry. One older than it (a delayed or re-sent message) is
    refused and never replaces it; ``RESTART_AFTER_DISORDERED`` older ones in a row (a
    restarted localization, a clock set back) start the track again from the last of them,
    so nothing can lock the planner out for good, as in :class:`TrafficHistory`."""

    def __init__(self) -> None:
        self.latest: EgoOdometry | None = None
        self._older = 0  # older odometries in a row

    def add(self, odometry: EgoOdometry) -> bool:
        """Take ``odometry``; True when it restarted the track. MessageRejected (the track
        unchanged) for one older than the latest."""
        latest = self.latest
        if latest is not None and odometry.stamp_s < latest.stamp_s:
            self._older += 1
            if self._older < RESTART_AFTER_DISORDERED:
                raise MessageRejected(
                    f"Odometry stamp {odometry.stamp_s:.9f} s is older than the one held "
                    f"({latest.stamp_s:.9f} s) ({self._older} in a row; "
                    f"{RESTART_AFTER_DISORDERED} restart the odometry)")
        restarted = self._older >= RESTART_AFTER_DISORDERED
        self._older = 0
        self.latest = odometry
        return restarted

    def drop(self) -> None:
        """Forget the latest odometry (it was refused when matched to a state)."""
        self.latest = None
        self._older = 0


def with_ego(msg: TrafficState, ego: EgoOdometry, size: tuple[float, float],
             road: RoadGeometry) -> TrafficState:
    """A copy of ``msg`` whose ego is the odometry's state, with footprint ``size`` (length,
    width) and its lane on ``road``; the ego id is kept (it must differ from the vehicles')."""
    out = copy.copy(msg)
    out.ego = VehicleState(id=int(msg.ego.id), x=ego.x, y=ego.y, yaw=ego.yaw, speed=ego.speed,
                           length=float(size[0]), width=float(size[1]),
                           lane_index=road.lane_of(ego.y))
    return out


# -- traffic state ------------------------------------------------------------------------------
def _vehicle_row(v: VehicleState) -> tuple[float, float, float, float, float, float]:
    return (v.x, v.y, v.yaw, v.speed, v.length, v.width)


def validate_traffic_state(
    msg: TrafficState, max_vehicles: int, num_lanes: int | None = None
) -> np.ndarray:
    """Check a TrafficState; returns ``[1 + N, 6]`` rows (ego first) of x, y, yaw, v, L, W."""
    if len(msg.vehicles) > max_vehicles:
        raise MessageRejected(
            f"TrafficState has {len(msg.vehicles)} vehicles, more than max_vehicles="
            f"{max_vehicles}")
    everyone = [msg.ego, *msg.vehicles]
    rows = np.array([_vehicle_row(v) for v in everyone], dtype=np.float64).reshape(-1, 6)
    if not np.isfinite(rows).all():
        bad = int(np.flatnonzero(~np.isfinite(rows).all(axis=1))[0])
        raise MessageRejected(f"TrafficState vehicle id {everyone[bad].id} has NaN or inf")
    limits = np.array([MAX_ABS_POSITION_M, MAX_ABS_POSITION_M, MAX_ABS_YAW_RAD,
                       MAX_ABS_SPEED_MPS])
    if (np.abs(rows[:, :4]) > limits).any():
        raise MessageRejected("TrafficState has a position, yaw or speed out of range")
    sizes = rows[:, 4:]
    if not ((sizes > 0.0) & (sizes <= MAX_SIZE_M)).all():
        raise MessageRejected("TrafficState has a vehicle length or width <= 0 or absurd")
    ids = [v.id for v in msg.vehicles]
    if len(set(ids)) != len(ids):
        raise MessageRejected("TrafficState has duplicate vehicle ids")
    if msg.ego.id in ids:
        raise MessageRejected(f"TrafficState uses the ego id {msg.ego.id} for another vehicle")
    if num_lanes is not None:
        for v in everyone:
            if not -1 <= v.lane_index < num_lanes:
                raise MessageRejected(
                    f"vehicle id {v.id} has lane_index {v.lane_index}, not in [-1, {num_lanes})")
    return rows


# A stamp within this of a history row's time is that row's sample, taken as is: stamps are
# whole nanoseconds, and the simulator's k * dt carries a nanosecond of rounding.
STAMP_MATCH_S = 1e-6
# States may come up to this fraction of dt later than the history period: publishers' timers
# and transports jitter by a few milliseconds (3 % of 0.3 s at 10 ms), a dropped message
# doubles the gap. Interpolating across a gap of 1.1 dt misses at most a g^2 / 8 = 7 mm of
# curvature at 0.5 m/s^2; a longer gap would give the predictor motion it was never shown.
MAX_GAP_FRACTION = 0.1


def _wrapped(angle: float) -> float:
    """``angle`` [rad] wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def interpolated_row(a: np.ndarray, b: np.ndarray, w: float) -> np.ndarray:
    """The state ``[x, y, yaw, v]`` a fraction ``w`` of the way from ``a`` to ``b``: linear in
    x, y and v, along the shorter turn in yaw."""
    out = a + w * (b - a)
    out[2] = a[2] + w * _wrapped(b[2] - a[2])
    return out


class TrafficHistory:
    """Per-vehicle histories (keyed by id) from consecutive TrafficState messages, at the
    predictor's period ``dt`` by their header stamps.

    ``observation()`` gives each vehicle ``history_steps`` rows at the times ``t - i dt`` (t: the
    latest stamp): a state whose stamp is one of those times (within ``STAMP_MATCH_S``) is that
    row as it is, any other row is interpolated linearly between the two states around it
    (yaw along the shorter turn). So a stream at the period (the simulator's: one state per
    dt) gives exactly its states, and a faster one (10 Hz perception for a 0.3 s planner) is
    resampled to the period; rows older than a vehicle's first state are padded like the
    simulator does (its oldest row extrapolated backwards at its own speed and heading), so
    the planner and the predictors see the same input as in the headless loop. A state more
    than ``(1 + MAX_GAP_FRACTION) dt`` after the previous one that arrived (a slower stream, a
    dropped message) is rejected, since rows in the gap would be made up, and the history
    restarts from it (it is kept, unplanned, as the first state of the new stretch; ``gaps``
    counts them). States that arrived in time but could not be used (rejected for their
    content here, or passed to :meth:`arrived` by a node that could not use them) leave a hole
    instead: the next usable state restarts the history and is accepted (``restarts`` counts
    them, ``restarted`` says so for the latest). A later step with the stamp of the latest
    state replaces it (the same instant).

    Step 0 after a later step starts a new episode (everything is forgotten; the simulator
    numbers every episode from 0); any other step that goes back is rejected, as is a later
    step with an older stamp, until ``RESTART_AFTER_DISORDERED`` such messages in a row start a
    new episode. The same step again replaces the latest entry (a re-sent message); a jump
    forward in steps is accepted when the stamps are in time. With ``frame_id`` set, a message
    in another frame is rejected. Vehicles missing from the latest message leave the
    observation and lose their history.
    """

    def __init__(self, history_steps: int = 8, dt: float = 0.3, max_vehicles: int = 64,
                 frame_id: str | None = None) -> None:
        if history_steps < 1 or dt <= 0.0 or max_vehicles < 0:
            raise ValueError("history_steps >= 1, dt > 0 and max_vehicles >= 0 are required")
        self.history_steps = history_steps
        self.dt = dt
        self.max_gap_s = (1.0 + MAX_GAP_FRACTION) * dt
        self.max_vehicles = max_vehicles
        self.frame_id = frame_id
        self.episodes = 0  # resets seen (new episodes after the first)
        self.gaps = 0  # states rejected for coming too late after the previous one
        self.restarts = 0  # histories restarted after a hole of unusable states
        self.restarted = False  # the latest accepted state restarted the history
        self._disorder = 0  # out-of-order messages in a row
        self.reset()

    def reset(self) -> None:
        self.last_step: int | None = None
        self.stamp_s = math.nan
        self._arrived_s = -math.inf  # stamp of the latest state that arrived, used or not
        # The states kept, oldest first: their stamps, the ego's rows and each vehicle's rows
        # (a vehicle's are those of the latest len(rows) stamps: it is in every message since
        # it appeared).
        self._stamps: deque[float] = deque()
        self._ego: deque[np.ndarray] = deque()
        self._ego_size = (0.0, 0.0)
        self._vehicles: dict[int, deque[np.ndarray]] = {}
        self._order: list[int] = []
        self._sizes = np.zeros((0, 2))

    def __len__(self) -> int:
        """The states kept (those the history rows are taken from)."""
        return len(self._ego)

    @property
    def ego_speed(self) -> float | None:
        """The ego's speed in the latest accepted state (None before the first)."""
        return float(self._ego[-1][3]) if self._ego else None

    def add(self, msg: TrafficState, road: RoadGeometry | None = None) -> bool:
        """Validate and append ``msg``; True when it started a new episode.

        Raises MessageRejected (history unchanged) for NaN/inf, absurd values, non-positive
        sizes, duplicate ids, lane indices outside ``road``, more than ``max_vehicles``, or
        disordered steps and stamps; and, with the history restarted from ``msg``, for a state
        that comes more than ``max_gap_s`` after the previous one (see the class doc).
        """
        try:
            rows = validate_traffic_state(
                msg, self.max_vehicles, None if road is None else len(road.lane_centers_y))
        except MessageRejected:
            self.arrived(msg)  # its slot is a hole in the history, not a slower stream
            raise
        step, stamp = int(msg.step), msg.header.stamp
        if self.frame_id is not None and msg.header.frame_id != self.frame_id:
            raise MessageRejected(f"TrafficState frame_id '{msg.header.frame_id[:64]}' is not "
                                  f"'{self.frame_id}'")
        if not (stamp.sec >= 0 and stamp.nanosec < 1_000_000_000):
            raise MessageRejected(f"TrafficState stamp {stamp.sec}.{stamp.nanosec} is invalid")
        stamp_s = stamp_to_seconds(stamp)
        disorder = ""
        if self.last_step is not None and step < self.last_step and step != 0:
            disorder = (f"TrafficState step {step} after step {self.last_step}: steps only go "
                        "back to 0, at a new episode")
        elif self.last_step is not None and step > self.last_step and stamp_s < self.stamp_s:
            disorder = (f"TrafficState stamp {stamp_s:.9f} s of step {step} is older than the "
                        f"last one ({self.stamp_s:.9f} s)")
        if disorder:
            # One stray message is refused; a stream that keeps disagreeing with the history
            # (a restarted publisher, or a stray message that was accepted) is a new episode,
            # so nothing can lock the node out for the rest of an episode.
            self._disorder += 1
            if self._disorder < RESTART_AFTER_DISORDERED:
                raise MessageRejected(f"{disorder} ({self._disorder} in a row; "
                                      f"{RESTART_AFTER_DISORDERED} start a new episode)")
        self._disorder = 0
        new_episode = self.last_step is not None and (bool(disorder) or step < self.last_step)
        if new_episode:
            self.reset()
            self.episodes += 1
        # The state this one follows: the latest, or the one before a state it replaces (the
        # same step re-sent, or a state of the same instant).
        replaces = bool(self._stamps) and (step == self.last_step
                                           or stamp_s == self._stamps[-1])
        previous = self._stamps[-2 if replaces else -1] if len(self._stamps) > replaces else None
        if previous is not None and stamp_s <= previous:  # only a replacing state can be
            raise MessageRejected(f"TrafficState stamp {stamp_s:.9f} s of step {step} is not "
                                  f"newer than the state before it ({previous:.9f} s)")
        arrived = max(self._arrived_s, -math.inf if previous is None else previous)
        self._arrived_s = max(self._arrived_s, stamp_s)
        gap = stamp_s - arrived
        if previous is not None and gap > self.max_gap_s:
            self.reset()
            self.gaps += 1
            self.restarted = True
            self._append(step, stamp_s, rows, msg)
            raise MessageRejected(
                f"TrafficState step {step} comes {gap:.3f} s after the previous state, more "
                f"than the {self.dt} s history period allows ({self.max_gap_s:.3f} s): a "
                "slower or interrupted stream; its history restarts from this state")
        self.restarted = previous is not None and stamp_s - previous > self.max_gap_s
        if self.restarted:  # states in between arrived but were unusable: a hole
            self.reset()
            self.restarts += 1
        elif replaces:
            self._drop_latest()
        self._append(step, stamp_s, rows, msg)
        return new_episode

    def arrived(self, msg: TrafficState) -> None:
        """Note a state that came but is not added (rejected for its content, or a node could
        not use it, e.g. no odometry for it): the stream was on time, so the next usable
        state restarts the history rather than being refused as a slower stream. Only a
        state in this frame, with a valid stamp not older than the latest, counts."""
        stamp = msg.header.stamp
        if (self.frame_id is not None and msg.header.frame_id != self.frame_id) or not (
                stamp.sec >= 0 and stamp.nanosec < 1_000_000_000):
            return
        stamp_s = stamp_to_seconds(stamp)
        if not self._stamps or stamp_s >= self._stamps[-1]:
            self._arrived_s = max(self._arrived_s, stamp_s)

    def _append(self, step: int, stamp_s: float, rows: np.ndarray, msg: TrafficState) -> None:
        self.last_step = step
        self.stamp_s = stamp_s
        self._stamps.append(stamp_s)
        self._ego.append(rows[0, :4].copy())
        self._ego_size = (float(rows[0, 4]), float(rows[0, 5]))
        order = [int(v.id) for v in msg.vehicles]
        for vid, row in zip(order, rows[1:], strict=True):
            if vid not in self._vehicles:
                self._vehicles[vid] = deque()
            self._vehicles[vid].append(row[:4].copy())
        for vid in set(self._vehicles) - set(order):
            del self._vehicles[vid]
        self._order = order
        self._sizes = rows[1:, 4:].copy()
        # Forget the states no row needs: all before the last one at or before the oldest
        # row's time (the earlier end of its interpolation).
        oldest = stamp_s - (self.history_steps - 1) * self.dt + STAMP_MATCH_S
        stamps = self._stamps
        while len(stamps) >= 2 and stamps[1] <= oldest:
            stamps.popleft()
            self._ego.popleft()
        for history in self._vehicles.values():
            while len(history) > len(stamps):
                history.popleft()

    def _drop_latest(self) -> None:
        self._stamps.pop()
        self._ego.pop()
        for history in self._vehicles.values():
            history.pop()
        for vid in [vid for vid, history in self._vehicles.items() if not history]:
            del self._vehicles[vid]

    def _row_sources(self) -> list[tuple[int, int, float]]:
        """For each history row that lies within the states kept, newest first: ``(i, j, w)``,
        the row is state i (``w`` 0, ``j`` = i) or a fraction ``w`` of the way from state i
        to state j = i + 1 (indices into the kept states, oldest first)."""
        stamps = self._stamps
        latest = len(stamps) - 1
        sources = []
        i = latest
        for k in range(self.history_steps):
            t = stamps[latest] - k * self.dt
            while i > 0 and stamps[i] > t + STAMP_MATCH_S:
                i -= 1
            if abs(stamps[i] - t) <= STAMP_MATCH_S:
                sources.append((i, i, 0.0))
            elif stamps[i] < t:
                sources.append((i, i + 1, (t - stamps[i]) / (stamps[i + 1] - stamps[i])))
            else:
                break  # older than the first state kept: padded
        return sources

    def _rows(self, states: deque[np.ndarray], sources: list[tuple[int, int, float]] | None
              ) -> np.ndarray:
        """``history_steps`` rows of one vehicle's ``states`` (the latest len(states) kept);
        ``sources`` None: every state kept is a row (a stream at the period)."""
        if sources is None:
            return padded_history(list(states), self.history_steps, self.dt)
        offset = len(self._stamps) - len(states)
        rows = []
        for i, j, w in sources:
            if i < offset:
                break  # before this vehicle appeared: padded
            rows.append(states[i - offset] if i == j else
                        interpolated_row(states[i - offset], states[j - offset], w))
        return padded_history(rows[::-1], self.history_steps, self.dt)

    def observation(self, road: RoadGeometry, reference_speed: float | None) -> Observation:
        """The observation at the latest step (ValueError before the first message);
        ``reference_speed`` None: not known (the planner's configured one applies)."""
        if self.last_step is None:
            raise ValueError("no TrafficState received yet")
        length = self.history_steps
        n = len(self._order)
        sources: list[tuple[int, int, float]] | None = self._row_sources()
        if len(sources) == len(self._stamps) and all(w == 0.0 for _, _, w in sources):
            sources = None  # each state kept is its row, as they come: no lookup per row
        vehicle_history = (
            np.stack([self._rows(self._vehicles[vid], sources) for vid in self._order])
            if n else np.zeros((0, length, 4)))
        return Observation(
            time=self.stamp_s,
            step=self.last_step,
            dt=self.dt,
            ego_history=self._rows(self._ego, sources),
            vehicle_ids=np.asarray(self._order, dtype=np.int64),
            vehicle_history=vehicle_history,
            vehicle_size=self._sizes.copy(),
            road=road,
            reference_speed=reference_speed,
            ego_size=self._ego_size,
        )


# -- outputs ------------------------------------------------------------------------------------
def control_command(
    step: int, steering: float, acceleration: float, status: int = ControlCommand.STATUS_OK,
    text: str = "", stamp: Time | None = None,
) -> ControlCommand:
    return ControlCommand(
        header=Header(stamp=stamp or Time()),
        step=int(step),
        steering_angle=float(steering),
        acceleration=float(acceleration),
        status=int(status),
        status_text=text,
    )


def ackermann_command(command: ControlCommand, ego_speed: float | None, dt: float,
                      frame_id: str) -> AckermannDriveStamped:
    """``command`` as ``ackermann_msgs/AckermannDriveStamped`` (float32 fields): the steering
    angle [rad], the acceleration [m/s^2], and as the speed the one the command reaches after
    one planning period, ``max(0, v + a * dt)`` [m/s] (``ego_speed`` None, no state yet: 0,
    stop). steering_angle_velocity and jerk are 0: "as fast as possible" in AckermannDrive."""
    acceleration = float(command.acceleration)
    speed = 0.0 if ego_speed is None else max(0.0, ego_speed + acceleration * dt)
    return AckermannDriveStamped(
        header=Header(stamp=command.header.stamp, frame_id=frame_id),
        drive=AckermannDrive(steering_angle=float(command.steering_angle), speed=speed,
                             acceleration=acceleration))


def is_finite_command(msg: ControlCommand) -> bool:
    return math.isfinite(msg.steering_angle) and math.isfinite(msg.acceleration)


def planner_diagnostics(
    result: PlanResult | None, step: int, status: int, text: str, rejected: int,
    stamp: Time | None = None, predictor_name: str = "",
) -> PlannerDiagnostics:
    """Diagnostics of one step; without a result (fallback steps) the costs are NaN."""
    msg = PlannerDiagnostics(
        header=Header(stamp=stamp or Time()), step=int(step), status=int(status),
        status_text=text, rejected_messages=int(rejected), predictor_name=predictor_name,
    )
    if result is None:
        msg.best_cost = msg.planning_cost = math.nan
        return msg
    msg.solve_time_ms = float(result.solve_time_ms)
    msg.prediction_time_ms = float(result.prediction_time_ms)
    msg.cost_term_names = list(result.cost_breakdown)
    msg.cost_term_values = [float(v) for v in result.cost_breakdown.values()]
    msg.best_cost = float(result.best_sample_cost)
    msg.planning_cost = float(result.planning_cost)
    msg.effective_sample_size = float(result.effective_sample_size)
    share = result.mode_weight_share
    msg.weight_share_left_spline = float(share.get("left_spline", 0.0))
    msg.weight_share_right_spline = float(share.get("right_spline", 0.0))
    msg.weight_share_nominal = float(share.get("nominal", 0.0))
    msg.predictor_name = predictor_name or result.predictor_name
    return msg


def _yaw_quaternion(yaw: float) -> tuple[float, float]:
    return math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def plan_states(result: PlanResult, ego_state: np.ndarray) -> np.ndarray:
    """``[H + 1, 4]``: the current ego state, then the executed plan's rollout."""
    return np.concatenate([np.asarray(ego_state, dtype=np.float64)[None, :4],
                           np.asarray(result.trajectory, dtype=np.float64)])


def planned_path(
    result: PlanResult, ego_state: np.ndarray, stamp: Time, dt: float, frame_id: str
) -> Path:
    """The executed plan as a Path; pose k is stamped ``stamp + k * dt`` (pose 0 = now)."""
    msg = Path(header=Header(stamp=stamp, frame_id=frame_id))
    t0 = stamp_to_seconds(stamp)
    for k, (x, y, yaw, _) in enumerate(plan_states(result, ego_state)):
        pose = PoseStamped(header=Header(stamp=seconds_to_stamp(t0 + k * dt), frame_id=frame_id))
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        pose.pose.orientation.z, pose.pose.orientation.w = _yaw_quaternion(float(yaw))
        msg.poses.append(pose)
    return msg


def path_to_states(msg: Path, dt: float) -> np.ndarray:
    """``[P, 4]`` x, y, yaw, speed from a planned Path (inverse of :func:`planned_path`).

    A Path carries no speed: it is the distance to the next pose over ``dt`` (exact for the
    forward-Euler bicycle rollout), the last pose repeating the previous speed.
    """
    poses = msg.poses
    out = np.zeros((len(poses), 4))
    for k, pose in enumerate(poses):
        q = pose.pose.orientation
        out[k, 0], out[k, 1] = pose.pose.position.x, pose.pose.position.y
        out[k, 2] = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y**2 + q.z**2))
    if len(poses) > 1:
        step = np.hypot(np.diff(out[:, 0]), np.diff(out[:, 1])) / dt
        out[:-1, 3] = step
        out[-1, 3] = step[-1]
    return out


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
