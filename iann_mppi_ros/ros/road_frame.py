"""planner_node's road frame: the ego reference point and, on a curved road, the Frenet frame.

``road_frame.*`` parameters (:class:`RoadFrameSettings`). With ``reference_line: none`` (the
default) the planner's inputs must already be in a road-aligned frame ``node.frame_id`` with
the lanes along ``+x``, and nothing here touches a message. With a reference line (``points``,
``path_topic`` or ``lanelet2``) inputs in ``node.frame_id`` (``map``) are transformed into the
Frenet frame of that line (x = arc length s, y = lateral offset d, yaw relative to the line's
tangent; :mod:`iann_mppi_ros.core.reference_line`) before the planner sees them, and its
outputs go back: ``planned_path`` and ``planner_markers`` in ``map``, the steering with the
curvature feedforward the straight-road model lacks
(:func:`~iann_mppi_ros.core.reference_line.curvature_steering`). An input in another frame is
transformed into ``map`` through tf2_ros where it is importable (a ROS install; the PyPI
wheels have none) and refused with its frame named otherwise.

The ego reference point (``ego_reference``): the planner's ego state is the box centre (its
bicycle model's centre of mass). ``rear_axle`` reads ``ego_odom`` as the pose of REP 105's
``base_link`` at the rear axle, the centre ``rear_axle_to_center_m`` ahead of it (0: the
planner's ``l_r``), and publishes ``planned_path`` for the rear axle too.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import numpy as np
from geometry_msgs.msg import Point
from iann_mppi_msgs.msg import TrafficState, VehicleState
from nav_msgs.msg import Path
from visualization_msgs.msg import MarkerArray

from iann_mppi_ros.core.bicycle_model import BicycleParams
from iann_mppi_ros.core.lanelet2_road import Lanelet2Road, route_road
from iann_mppi_ros.core.observation import RoadGeometry
from iann_mppi_ros.core.reference_line import (
    ReferenceLine,
    ReferenceLineError,
    check_road_fits,
    curvature_steering,
)
from iann_mppi_ros.core.road_frame_settings import RoadFrameSettings
from iann_mppi_ros.ros.inputs import MAX_ABS_POSITION_M, EgoOdometry, MessageRejected

MAX_PATH_POSES = 100_000
MAX_PATH_BYTES = 128 * MAX_PATH_POSES  # a PoseStamped with a short frame id is ~90 bytes


def reference_line_error(err: ReferenceLineError) -> str:
    return f"no reference line: {err}"


def points_line(settings: RoadFrameSettings, frame_id: str) -> ReferenceLine:
    """The line of ``reference_line: points`` (ReferenceLineError: no line there)."""
    points = np.stack([settings.points_x, settings.points_y], 1)
    return ReferenceLine(points, settings.knot_spacing_m, frame_id)


def path_line(msg: Path, frame_id: str, knot_spacing: float) -> ReferenceLine:
    """The line through a ``nav_msgs/Path``'s positions (MessageRejected: not usable)."""
    if msg.header.frame_id != frame_id:
        raise MessageRejected(f"reference_path frame_id '{msg.header.frame_id[:64]}' is not "
                              f"'{frame_id}'")
    if not 2 <= len(msg.poses) <= MAX_PATH_POSES:
        raise MessageRejected(f"reference_path has {len(msg.poses)} poses (2 to "
                              f"{MAX_PATH_POSES} allowed)")
    points = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses])
    if not np.isfinite(points).all() or np.abs(points).max() > MAX_ABS_POSITION_M:
        raise MessageRejected("reference_path has a NaN, inf or absurd position")
    try:
        return ReferenceLine(points, knot_spacing, frame_id)
    except ReferenceLineError as err:
        raise MessageRejected(f"reference_path: {err}") from None


def lanelet2_road(settings: RoadFrameSettings) -> Lanelet2Road:
    """The road of ``reference_line: lanelet2`` (Lanelet2RoadError: none there)."""
    return route_road(settings.lanelet2_map, settings.lanelet2_route,
                      (settings.lanelet2_origin_lat, settings.lanelet2_origin_lon),
                      settings.knot_spacing_m)


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class TransformLookup:
    """Planar transforms between frames through tf2_ros, where it is importable; without it
    every frame but the target one is refused, naming the frame."""

    def __init__(self, node: Any) -> None:
        try:
            import tf2_ros  # noqa: PLC0415 - optional: a ROS install has it, the wheels do not
        except ImportError:
            self.buffer = None
            return
        self.buffer = tf2_ros.Buffer()
        self._listener = tf2_ros.TransformListener(self.buffer, node)

    def planar(self, target: str, source: str, what: str) -> tuple[float, float, float]:
        """``(x, y, yaw)`` of ``source`` in ``target`` (the latest transform)."""
        if self.buffer is None:
            raise MessageRejected(f"{what} frame_id '{source[:64]}' is not '{target}', and "
                                  "tf2_ros is not importable here to transform it")
        from rclpy.time import Time  # noqa: PLC0415 - only with tf2_ros

        try:
            stamped = self.buffer.lookup_transform(target, source, Time())
        except Exception as err:  # noqa: BLE001 - tf2's LookupException and kin
            raise MessageRejected(f"{what} frame_id '{source[:64]}': no transform to "
                                  f"'{target}': {err}") from None
        t = stamped.transform
        return t.translation.x, t.translation.y, _yaw(t.rotation)


def _apply_planar(transform: tuple[float, float, float], x: float, y: float,
                  yaw: float) -> tuple[float, float, float]:
    tx, ty, tyaw = transform
    c, s = math.cos(tyaw), math.sin(tyaw)
    return tx + c * x - s * y, ty + s * x + c * y, yaw + tyaw


class RoadFrame:
    """The conversions of :class:`RoadFrameSettings` for one node (module doc). ``line`` is
    None until a ``path_topic`` line came; ``road`` is the road whose lane indices the
    converted states get (set by the node)."""

    def __init__(self, settings: RoadFrameSettings, frame_id: str, params: BicycleParams,
                 lookup: TransformLookup | None = None) -> None:
        self.settings = settings
        self.frame_id = frame_id
        self.params = params
        self.lookup = lookup
        self.line: ReferenceLine | None = None
        self.rear_offset = (settings.rear_axle_to_center_m or params.l_r
                            if settings.ego_reference == "rear_axle" else 0.0)

    def set_line(self, line: ReferenceLine, road: RoadGeometry | None) -> None:
        if road is not None:
            try:
                check_road_fits(line, road.boundary_low_y, road.boundary_high_y)
            except ReferenceLineError as err:
                raise MessageRejected(str(err)) from None
        self.line = line

    # -- inputs ---------------------------------------------------------------------------------
    def _to_target(self, frame: str, what: str) -> tuple[float, float, float] | None:
        if frame == self.frame_id:
            return None
        if self.lookup is None:
            raise MessageRejected(f"{what} frame_id '{frame[:64]}' is not '{self.frame_id}'")
        return self.lookup.planar(self.frame_id, frame, what)

    def state_to_frenet(self, msg: TrafficState, road: RoadGeometry | None) -> TrafficState:
        """A copy of ``msg`` in the Frenet frame (stamped ``frame_id``, lane indices on
        ``road``); MessageRejected for another frame that cannot be transformed, or NaN. With
        odometry input the node converts the state after its ego was replaced by the
        odometry's (in ``frame_id``), so both go through here once."""
        assert self.line is not None
        transform = self._to_target(msg.header.frame_id, "TrafficState")
        everyone = [msg.ego, *msg.vehicles]
        rows = np.array([[v.x, v.y, v.yaw, v.speed] for v in everyone], dtype=np.float64)
        if not np.isfinite(rows).all():
            raise MessageRejected("TrafficState has NaN or inf")
        if np.abs(rows[:, :2]).max() > MAX_ABS_POSITION_M:
            raise MessageRejected("TrafficState has a position out of range")
        if transform is not None:
            for row in rows:
                row[:3] = _apply_planar(transform, *row[:3])
        frenet = self.line.to_frenet(rows)
        out = copy.copy(msg)
        out.header = copy.copy(msg.header)
        out.header.frame_id = self.frame_id

        def moved(v: VehicleState, state: np.ndarray) -> VehicleState:
            lane = road.lane_of(float(state[1])) if road is not None else int(v.lane_index)
            return VehicleState(id=int(v.id), x=float(state[0]), y=float(state[1]),
                                yaw=float(state[2]), speed=float(state[3]), length=v.length,
                                width=v.width, lane_index=lane)

        out.ego = moved(msg.ego, frenet[0])
        out.vehicles = [moved(v, s) for v, s in zip(msg.vehicles, frenet[1:], strict=True)]
        return out

    def odometry_in_frame(self, odometry: EgoOdometry, frame: str) -> EgoOdometry:
        """An accepted odometry (in ``frame``) as the box centre in ``frame_id``: through tf2
        from another frame (Frenet only), from the rear axle with ``ego_reference:
        rear_axle``. MessageRejected for a frame that cannot be transformed."""
        x, y, yaw = odometry.x, odometry.y, odometry.yaw
        transform = self._to_target(frame, "Odometry")
        if transform is not None:
            x, y, yaw = _apply_planar(transform, x, y, yaw)
        if self.rear_offset:
            x, y = x + self.rear_offset * math.cos(yaw), y + self.rear_offset * math.sin(yaw)
        return dataclasses.replace(odometry, x=x, y=y, yaw=yaw)

    # -- outputs --------------------------------------------------------------------------------
    def steering(self, planned: float, ego_frenet: np.ndarray) -> float:
        """The planned steering plus the line's curvature feedforward at the ego."""
        if self.line is None:
            return planned
        kappa = float(self.line.curvature(np.asarray(ego_frenet[0], dtype=float)))
        return float(curvature_steering(planned, np.asarray(ego_frenet, dtype=float), kappa,
                                        self.params))

    def path_to_map(self, msg: Path) -> Path:
        """``planned_path`` (box centre, planner frame) in place: in the map frame with a
        line, shifted to the rear axle with ``ego_reference: rear_axle``."""
        if not msg.poses or (self.line is None and not self.rear_offset):
            return msg
        states = np.array([[p.pose.position.x, p.pose.position.y, _yaw(p.pose.orientation),
                            0.0] for p in msg.poses])
        if self.line is not None:
            states = self.line.to_map(states)
        if self.rear_offset:
            states[:, 0] -= self.rear_offset * np.cos(states[:, 2])
            states[:, 1] -= self.rear_offset * np.sin(states[:, 2])
        for pose, (x, y, yaw, _) in zip(msg.poses, states, strict=True):
            pose.pose.position.x, pose.pose.position.y = float(x), float(y)
            pose.pose.orientation.z = math.sin(0.5 * yaw)
            pose.pose.orientation.w = math.cos(0.5 * yaw)
        return msg

    def markers_to_map(self, msg: MarkerArray) -> MarkerArray:
        """The planner's line-strip markers (points in the planner frame, identity poses) in
        the map frame, in place."""
        if self.line is None:
            return msg
        for marker in msg.markers:
            if not marker.points:
                continue
            # The templates share one pose and point objects are rebuilt, never mutated.
            xy = np.array([[p.x, p.y] for p in marker.points])
            mapped = self.line.to_map_xy(xy[:, 0], xy[:, 1])
            marker.points = [Point(x=float(x), y=float(y), z=p.z)
                             for (x, y), p in zip(mapped, marker.points, strict=True)]
        return msg
