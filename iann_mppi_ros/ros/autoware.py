"""Autoware and Nav2 messages to and from the planner's (``nodes/autoware_adapter.py``).

In: ``autoware_perception_msgs/TrackedObjects`` as the planner's ``TrafficState`` (each usable
object a vehicle with an id of its own, the others refused with their reasons). Out: the
planner's ``ControlCommand`` as ``autoware_control_msgs/Control`` and Nav2's
``geometry_msgs/TwistStamped``, its ``planned_path`` as ``autoware_planning_msgs/Trajectory``.
The arithmetic is ROS-free (``core/av_interfaces.py``).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from autoware_control_msgs.msg import Control, Lateral, Longitudinal
from autoware_perception_msgs.msg import ObjectClassification, TrackedObject, TrackedObjects
from autoware_planning_msgs.msg import Trajectory, TrajectoryPoint
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import TwistStamped
from iann_mppi_msgs.msg import TrafficState, VehicleState
from nav_msgs.msg import Path
from std_msgs.msg import Header

from iann_mppi_ros.core import av_interfaces as av
from iann_mppi_ros.ros.inputs import (
    EgoOdometry,
    MessageRejected,
    is_valid_stamp,
    stamp_to_seconds,
)
from iann_mppi_ros.ros.outputs import path_to_states

# A path whose pose stamps are not planner.dt apart (by more than this) was not planned with
# the planner parameters the adapter read.
PATH_STAMP_TOLERANCE_S = 1e-6


def object_label(obj: TrackedObject) -> str:
    """The most probable classification's label name ("unknown" without any)."""
    if not obj.classification:
        return "unknown"
    best: ObjectClassification = max(obj.classification, key=lambda c: c.probability)
    label = int(best.label)
    return av.OBJECT_LABELS[label] if label < len(av.OBJECT_LABELS) else f"label {label}"


def object_reading(obj: TrackedObject) -> av.ObjectReading:
    kinematics = obj.kinematics
    pose = kinematics.pose_with_covariance.pose
    q = pose.orientation
    return av.ObjectReading(
        label=object_label(obj),
        existence_probability=float(obj.existence_probability),
        x=float(pose.position.x), y=float(pose.position.y),
        quaternion=(float(q.x), float(q.y), float(q.z), float(q.w)),
        forward_speed=float(kinematics.twist_with_covariance.twist.linear.x),
        orientation_availability=int(kinematics.orientation_availability),
        shape_type=int(obj.shape.type),
        dimensions=(float(obj.shape.dimensions.x), float(obj.shape.dimensions.y)),
        footprint=tuple((float(p.x), float(p.y)) for p in obj.shape.footprint.points))


class ObjectIds:
    """The planner's vehicle ids (int32) for Autoware's object UUIDs: a new UUID gets the next
    id, which it keeps while it is seen; one not seen for ``forget_after_s`` is forgotten (a
    returning object then gets a new id: its history starts again). Ids start after the ego's."""

    def __init__(self, ego_id: int, forget_after_s: float) -> None:
        self._next = ego_id + 1
        self._forget_after_s = forget_after_s
        self._ids: dict[bytes, tuple[int, float]] = {}

    def id_of(self, uuid: bytes, stamp_s: float) -> int:
        known = self._ids.get(uuid)
        number = known[0] if known is not None else self._next
        if known is None:
            self._next = self._next + 1 if self._next < 2**31 - 1 else 1
        self._ids[uuid] = (number, stamp_s)
        return number

    def forget_older_than(self, stamp_s: float) -> None:
        horizon = stamp_s - self._forget_after_s
        self._ids = {u: v for u, v in self._ids.items() if v[1] >= horizon}


@dataclass
class Conversion:
    """One TrackedObjects message as a TrafficState, with what was refused."""

    state: TrafficState
    refused: Counter = field(default_factory=Counter)  # refusal kind -> count
    reasons: list[str] = field(default_factory=list)  # the first few, for the log
    dropped_far: int = 0  # usable objects beyond the max_vehicles nearest to the ego


@dataclass(frozen=True)
class ObjectFilter:
    frame_id: str
    vehicle_labels: tuple[str, ...]
    min_existence: float
    max_vehicles: int


def traffic_state(msg: TrackedObjects, step: int, ids: ObjectIds, rules: ObjectFilter,
                  ego: EgoOdometry | None, ego_id: int, ego_size: tuple[float, float],
                  ) -> Conversion:
    """The planner's TrafficState (``step``) of ``msg``: stamp and frame kept, every usable
    object a vehicle (lane_index -1: the adapter knows no lanes; the planner does not read
    it), the ego from the latest odometry (planner_node's ``node.input: odometry`` replaces it
    with its own). MessageRejected for a message in another frame or with a bad stamp."""
    if msg.header.frame_id != rules.frame_id:
        raise MessageRejected(f"TrackedObjects frame_id '{msg.header.frame_id[:64]}' is not "
                              f"'{rules.frame_id}'")
    if not is_valid_stamp(msg.header.stamp):
        raise MessageRejected("TrackedObjects stamp is invalid")
    stamp_s = stamp_to_seconds(msg.header.stamp)
    out = Conversion(TrafficState(header=Header(stamp=msg.header.stamp, frame_id=rules.frame_id),
                                  step=step))
    usable: list[tuple[bytes, av.VehicleReading]] = []
    for obj in msg.objects:
        try:
            usable.append((bytes(obj.object_id.uuid), av.vehicle_from_object(
                object_reading(obj), rules.vehicle_labels, rules.min_existence)))
        except av.ObjectRefused as err:
            out.refused[err.kind] += 1
            if len(out.reasons) < 3:
                out.reasons.append(err.reason)
    if len({uuid for uuid, _ in usable}) != len(usable):
        raise MessageRejected("TrackedObjects has duplicate object ids")
    ex, ey = (ego.x, ego.y) if ego is not None else (0.0, 0.0)
    keep = av.nearest([v for _, v in usable], ex, ey, rules.max_vehicles)
    out.dropped_far = len(usable) - len(keep)
    for i in keep:
        uuid, v = usable[i]
        out.state.vehicles.append(VehicleState(
            id=ids.id_of(uuid, stamp_s), x=v.x, y=v.y, yaw=v.yaw, speed=v.speed,
            length=v.length, width=v.width, lane_index=-1))
    ids.forget_older_than(stamp_s)
    out.state.ego = VehicleState(id=ego_id, length=ego_size[0], width=ego_size[1], lane_index=-1)
    if ego is not None:
        out.state.ego.x, out.state.ego.y = ego.x, ego.y
        out.state.ego.yaw, out.state.ego.speed = ego.yaw, ego.speed
    return out


def _nanoseconds(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _later(stamp: Time, seconds: float) -> Time:
    """``stamp`` + ``seconds`` in integer nanoseconds (a float of today's epoch seconds
    resolves only about 0.2 us)."""
    total = _nanoseconds(stamp) + round(seconds * 1e9)
    return Time(sec=total // 1_000_000_000, nanosec=total % 1_000_000_000)


def control(command: av.DriveCommand, stamp: Time, dt: float) -> Control:
    """Autoware's Control: the steering now, the velocity to reach one period later (its
    ``control_time``), the acceleration; jerk not given."""
    reach = _later(stamp, dt)
    lateral = Lateral(stamp=stamp, control_time=stamp, steering_tire_angle=command.steering,
                      steering_tire_rotation_rate=command.steering_rate or 0.0,
                      is_defined_steering_tire_rotation_rate=command.steering_rate is not None)
    longitudinal = Longitudinal(stamp=stamp, control_time=reach, velocity=command.velocity,
                                acceleration=command.acceleration, jerk=0.0,
                                is_defined_acceleration=True, is_defined_jerk=False)
    return Control(stamp=stamp, control_time=reach, lateral=lateral, longitudinal=longitudinal)


def twist(command: av.DriveCommand, stamp: Time, frame_id: str) -> TwistStamped:
    """Nav2's cmd_vel: forward velocity and yaw rate in ``frame_id`` (base_link)."""
    msg = TwistStamped(header=Header(stamp=stamp, frame_id=frame_id))
    msg.twist.linear.x = command.velocity
    msg.twist.angular.z = command.yaw_rate
    return msg


def check_path_stamps(path: Path, dt: float) -> None:
    """MessageRejected unless pose k is stamped ``header.stamp + k dt`` (planner_node's)."""
    t0 = _nanoseconds(path.header.stamp)
    for k, pose in enumerate(path.poses):
        gap = 1e-9 * (_nanoseconds(pose.header.stamp) - t0 - round(k * dt * 1e9))
        if abs(gap) > PATH_STAMP_TOLERANCE_S:
            raise MessageRejected(f"planned_path pose {k} is stamped {gap:+.3g} s off "
                                  f"header + {k} * {dt} s: planner.dt differs from the "
                                  "adapter's planner_params")


def trajectory(path: Path, params: av.PlannerGeometry) -> Trajectory:
    """The planned path as Autoware's Trajectory: the path's poses, ``time_from_start`` k dt,
    the speeds, accelerations, yaw rates and front-wheel angles along it
    (:func:`~iann_mppi_ros.core.av_interfaces.path_profile`)."""
    if not path.poses:
        raise MessageRejected("planned_path has no poses")
    dt = params.dt
    check_path_stamps(path, dt)
    states = path_to_states(path, dt)
    if not math.isfinite(float(abs(states).sum())):
        raise MessageRejected("planned_path has NaN or inf")
    profile = av.path_profile(states, params)
    out = Trajectory(header=Header(stamp=path.header.stamp, frame_id=path.header.frame_id))
    for k, pose in enumerate(path.poses):
        elapsed = int(round(k * dt * 1e9))
        out.points.append(TrajectoryPoint(
            time_from_start=Duration(sec=elapsed // 1_000_000_000,
                                     nanosec=elapsed % 1_000_000_000),
            pose=pose.pose,
            longitudinal_velocity_mps=float(profile.speed[k]),
            lateral_velocity_mps=float(profile.lateral_speed[k]),
            acceleration_mps2=float(profile.acceleration[k]),
            heading_rate_rps=float(profile.yaw_rate[k]),
            front_wheel_angle_rad=float(profile.steering[k]),
            rear_wheel_angle_rad=0.0))
    return out
