"""Simulator state -> ROS messages (the only place sim_node touches message types).

Stamps are the simulator's /clock time, which keeps running across episodes so ROS time never
jumps back; episode-relative times live in the message fields.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped, TransformStamped
from iann_mppi_msgs.msg import ControlCommand, EpisodeStatus, TrafficState, VehicleState
from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg
from nav_msgs.msg import Odometry, Path
from std_msgs.msg import ColorRGBA, Header
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from iann_mppi_ros.core.observation import Observation, RoadGeometry
from iann_mppi_ros.core.reference_line import ReferenceLine
from iann_mppi_ros.ros.inputs import road_geometry_to_msg
from sim_node.metrics import EpisodeLog, fallback_counts
from sim_node.world import EGO_ID
from sim_node.world import EpisodeStatus as WorldStatus

EGO_RGBA = (0.85, 0.15, 0.15, 0.9)
TRAFFIC_RGBA = (0.15, 0.4, 0.85, 0.8)
LANE_RGBA = (0.6, 0.6, 0.6, 1.0)
BOUNDARY_RGBA = (0.1, 0.1, 0.1, 1.0)
MARKER_HEIGHT = 1.5  # [m], boxes are drawn this tall
LANE_MARKER_BEHIND, LANE_MARKER_AHEAD = 60.0, 120.0  # road drawn around the ego [m]


EGO_FRAME = "ego"


def frame_prefix(namespace: str) -> str:
    """The tf prefix of a node namespace: ``/car1`` -> ``car1/``, the root ``/`` -> ``""``
    (frame ids carry no leading slash in ROS 2)."""
    stripped = namespace.strip("/")
    return f"{stripped}/" if stripped else ""


def stamp(seconds: float) -> Time:
    nanoseconds = int(round(seconds * 1e9))
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def header(seconds: float, frame_id: str) -> Header:
    return Header(stamp=stamp(seconds), frame_id=frame_id)


def vehicle_state(
    vehicle_id: int, state: np.ndarray, size: tuple[float, float], road: RoadGeometry
) -> VehicleState:
    return VehicleState(
        id=int(vehicle_id),
        x=float(state[0]),
        y=float(state[1]),
        yaw=float(state[2]),
        speed=float(state[3]),
        length=float(size[0]),
        width=float(size[1]),
        lane_index=road.lane_of(float(state[1])),
    )


def _vehicles(obs: Observation) -> zip:
    return zip(obs.vehicle_ids, obs.vehicle_states, obs.vehicle_size, strict=True)


def traffic_state(obs: Observation, clock_s: float, frame_id: str) -> TrafficState:
    return TrafficState(
        header=header(clock_s, frame_id),
        step=obs.step,
        ego=vehicle_state(EGO_ID, obs.ego_state, obs.ego_size, obs.road),
        vehicles=[vehicle_state(i, s, tuple(size), obs.road) for i, s, size in _vehicles(obs)],
    )


def road_geometry(
    road: RoadGeometry, clock_s: float, frame_id: str, reference_speed: float
) -> RoadGeometryMsg:
    """The episode's road and its v_ref (the one conversion the planner side reads back)."""
    return road_geometry_to_msg(road, reference_speed, header(clock_s, frame_id))


def episode_status(
    status: WorldStatus, episode: int, seed: int, behavior: str, clock_s: float,
    log: EpisodeLog | None = None,
) -> EpisodeStatus:
    """The status message; the fallback counts from ``log`` (none: zero)."""
    planner, predictor = fallback_counts(log.command_status) if log is not None else (0, 0)
    return EpisodeStatus(
        header=header(clock_s, ""),
        episode=episode,
        step=status.step,
        time=float(status.time),
        seed=seed,
        merged=status.merged,
        collided=status.collided,
        done=status.done,
        merge_time=float(status.merge_time),
        behavior_model=behavior,
        termination_reason=status.termination_reason,
        sim_fallback_steps=int(sum(log.fallback)) if log is not None else 0,
        planner_fallback_steps=planner,
        predictor_fallback_steps=predictor,
    )


def applied_command(
    step: int, steering: float, acceleration: float, status: int, text: str, clock_s: float
) -> ControlCommand:
    return ControlCommand(
        header=header(clock_s, ""),
        step=step,
        steering_angle=float(steering),
        acceleration=float(acceleration),
        status=status,
        status_text=text,
    )


def odometry(obs: Observation, yaw_rate: float, clock_s: float, frame_id: str,
             child_frame_id: str = EGO_FRAME) -> Odometry:
    x, y, yaw, speed = (float(v) for v in obs.ego_state)
    msg = Odometry(header=header(clock_s, frame_id), child_frame_id=child_frame_id)
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation.z = math.sin(0.5 * yaw)
    msg.pose.pose.orientation.w = math.cos(0.5 * yaw)
    msg.twist.twist.linear.x = speed  # body frame: along the heading
    msg.twist.twist.angular.z = float(yaw_rate)
    return msg


def ego_transform(obs: Observation, clock_s: float, frame_id: str,
                  child_frame_id: str = EGO_FRAME) -> TFMessage:
    """``frame_id -> child_frame_id`` (``map -> car1/ego``) at the ego's pose, for ``/tf``."""
    x, y, yaw, _ = (float(v) for v in obs.ego_state)
    transform = TransformStamped(header=header(clock_s, frame_id), child_frame_id=child_frame_id)
    transform.transform.translation.x, transform.transform.translation.y = x, y
    transform.transform.rotation.z = math.sin(0.5 * yaw)
    transform.transform.rotation.w = math.cos(0.5 * yaw)
    return TFMessage(transforms=[transform])


def _rgba(rgba: tuple[float, float, float, float]) -> ColorRGBA:
    return ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _box(
    namespace: str, marker_id: int, state: np.ndarray, size: tuple[float, float], rgba, hdr
) -> Marker:
    marker = Marker(header=hdr, ns=namespace, id=int(marker_id), type=Marker.CUBE)
    marker.action = Marker.ADD
    marker.pose.position.x, marker.pose.position.y = float(state[0]), float(state[1])
    marker.pose.position.z = 0.5 * MARKER_HEIGHT
    marker.pose.orientation.z = math.sin(0.5 * float(state[2]))
    marker.pose.orientation.w = math.cos(0.5 * float(state[2]))
    marker.scale.x, marker.scale.y, marker.scale.z = float(size[0]), float(size[1]), MARKER_HEIGHT
    marker.color = _rgba(rgba)
    return marker


def markers(obs: Observation, clock_s: float, frame_id: str, prefix: str = "") -> MarkerArray:
    """DELETEALL first, then the vehicle boxes (ns ``ego``/``vehicles``, id = vehicle id) and
    lane lines (ns ``road``): a vehicle that is gone (another episode's, another count) does
    not stay drawn, as planner_markers and predictor_markers do it. ``prefix`` (the stack's
    :func:`frame_prefix`, ``car1/``) goes before each marker namespace, so the stacks of
    several vehicles drawn in one ``map`` keep apart (``car1/ego``, ``car2/vehicles``)."""
    hdr = header(clock_s, frame_id)
    out = [Marker(header=hdr, action=Marker.DELETEALL),
           _box(f"{prefix}ego", EGO_ID, obs.ego_state, obs.ego_size, EGO_RGBA, hdr)]
    out += [_box(f"{prefix}vehicles", i, s, tuple(size), TRAFFIC_RGBA, hdr)
            for i, s, size in _vehicles(obs)]
    road = obs.road
    x0 = float(obs.ego_state[0]) - LANE_MARKER_BEHIND
    x1 = float(obs.ego_state[0]) + LANE_MARKER_AHEAD
    lane_lines = [0.5 * (a + b) for a, b in itertools.pairwise(road.lane_centers_y)]
    for marker_id, (ys, rgba, width) in enumerate(
        [
            ((road.boundary_low_y, road.boundary_high_y), BOUNDARY_RGBA, 0.2),
            (tuple(lane_lines), LANE_RGBA, 0.1),
        ]
    ):
        line = Marker(header=hdr, ns=f"{prefix}road", id=marker_id, type=Marker.LINE_LIST)
        line.action = Marker.ADD
        line.pose.orientation.w = 1.0
        line.scale.x = width
        line.color = _rgba(rgba)
        line.points = [p for y in ys for p in (Point(x=x0, y=float(y)), Point(x=x1, y=float(y)))]
        out.append(line)
    return MarkerArray(markers=out)


# -- the curved road (sim_node/curved_road.py): the world's coordinates through its line --------
def map_observation(obs: Observation, line: ReferenceLine) -> Observation:
    """``obs`` with every state in the map frame of ``line`` (heading from the map's +x)."""
    return dataclasses.replace(obs, ego_history=line.to_map(obs.ego_history),
                               vehicle_history=line.to_map(obs.vehicle_history))


def traffic_state_in_map(obs: Observation, line: ReferenceLine, clock_s: float,
                         frame_id: str) -> TrafficState:
    """The TrafficState of ``obs`` in the map frame; lane indices from the world's lanes."""
    msg = traffic_state(obs, clock_s, frame_id)
    in_map = map_observation(obs, line)
    for vehicle, state in zip([msg.ego, *msg.vehicles],
                              [in_map.ego_state, *in_map.vehicle_states], strict=True):
        vehicle.x, vehicle.y, vehicle.yaw = (float(v) for v in state[:3])
    return msg


def reference_path(line: ReferenceLine, clock_s: float, frame_id: str, spacing: float,
                   margin: float) -> Path:
    """The line as a nav_msgs/Path, a pose every ``spacing`` metres from ``margin`` before its
    start to ``margin`` after its end."""
    s = np.arange(-margin, line.length + margin + 0.5 * spacing, spacing)
    states = line.to_map(np.stack([s, np.zeros_like(s), np.zeros_like(s), np.zeros_like(s)], 1))
    msg = Path(header=header(clock_s, frame_id))
    for x, y, yaw, _ in states:
        pose = PoseStamped(header=msg.header)
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        pose.pose.orientation.z, pose.pose.orientation.w = math.sin(0.5 * yaw), math.cos(0.5 * yaw)
        msg.poses.append(pose)
    return msg


def markers_in_map(obs: Observation, line: ReferenceLine, clock_s: float, frame_id: str,
                   prefix: str = "") -> MarkerArray:
    """:func:`markers` in the map frame: the boxes at their map poses, the lane lines and
    edges as strips along the line (a point a metre)."""
    msg = markers(map_observation(obs, line), clock_s, frame_id, prefix)
    s = np.arange(float(obs.ego_state[0]) - LANE_MARKER_BEHIND,
                  float(obs.ego_state[0]) + LANE_MARKER_AHEAD + 0.5, 1.0)
    for marker in msg.markers:
        if marker.type != Marker.LINE_LIST:
            continue
        offsets = sorted({round(p.y, 9) for p in marker.points})
        points = []
        for d in offsets:
            xy = line.to_map_xy(s, np.full_like(s, d))
            points += [Point(x=float(x), y=float(y)) for pair in itertools.pairwise(xy)
                       for x, y in pair]
        marker.points = points
    return msg
