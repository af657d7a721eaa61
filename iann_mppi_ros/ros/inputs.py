"""Incoming messages checked and converted for the planner side (planner_node, predictor_node):
stamps, raw (CDR) payloads decoded under a size cap, the road, the ego odometry and the
TrafficState. A message that cannot be planned on raises :class:`MessageRejected` with a
reason and changes nothing."""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg
from iann_mppi_msgs.msg import TrafficState, VehicleState
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

from iann_mppi_ros.core.errors import first_line
from iann_mppi_ros.core.observation import (
    MAX_ABS_POSITION_M,
    MAX_ABS_SPEED_MPS,
    MAX_ABS_YAW_RAD,
    RoadGeometry,
)

MAX_SIZE_M = 100.0
RESTART_AFTER_DISORDERED = 3



class MessageRejected(ValueError):
    """An input message failed validation; ``reason`` says why (for logs and diagnostics)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


# -- time ---------------------------------------------------------------------------------------
def stamp_to_seconds(stamp: Time) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def is_valid_stamp(stamp: Time) -> bool:
    """Not before the epoch, and its nanoseconds below one second."""
    return stamp.sec >= 0 and stamp.nanosec < 1_000_000_000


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
        reason = first_line(err, 120)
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
    if not is_valid_stamp(stamp):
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
