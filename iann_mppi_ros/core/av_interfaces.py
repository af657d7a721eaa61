"""The arithmetic behind the Autoware and Nav2 adapter (``nodes/autoware_adapter.py``), free of
ROS: which tracked objects the planner can use and as which vehicle, the command as a
steering / velocity / yaw-rate command, and the speeds and accelerations along a planned path.

Tracked objects: the planner knows vehicles on a road (position, heading, forward speed, a
box), so an object becomes a vehicle only with a vehicle label, a heading and a finite, sane
state; every other object is refused with its reason (:class:`ObjectRefused`) and counted,
never passed on.

Routes (Autoware's mission planner: ``autoware_planning_msgs/LaneletRoute``): the lane a route
asks for is the lane of its last preferred lanelet on the planner's road; the adapter forwards
it as a lane-change request (:class:`RouteRequests`) once the planner plans.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from iann_mppi_ros.core.health import ERROR, OK, WARN, HealthCheck

# autoware_perception_msgs/ObjectClassification labels, by the names the parameters use.
OBJECT_LABELS = ("unknown", "car", "truck", "bus", "trailer", "motorcycle", "bicycle",
                 "pedestrian", "animal", "hazard", "over_drivable", "under_drivable")
VEHICLE_LABELS = ("car", "truck", "bus", "trailer", "motorcycle")
# autoware_perception_msgs/Shape.type and TrackedObjectKinematics.orientation_availability
SHAPE_BOUNDING_BOX, SHAPE_CYLINDER, SHAPE_POLYGON = 0, 1, 2
ORIENTATION_UNAVAILABLE, ORIENTATION_SIGN_UNKNOWN, ORIENTATION_AVAILABLE = 0, 1, 2
MAX_OBJECT_SIZE_M = 100.0
MAX_OBJECT_SPEED_MPS = 100.0
MAX_ABS_POSITION_M = 1e6
UNIT_QUATERNION_TOLERANCE = 1e-3
# Below this speed a path's yaw change says nothing about the steering (0 is reported).
MIN_SPEED_FOR_STEERING_MPS = 0.1


@dataclass(frozen=True)
class PlannerGeometry:
    """What the adapter needs of the planner's parameters: the planning period and the
    bicycle model's axle distances from the centre of mass (planner.dt, planner.bicycle.l_f,
    l_r) and the ego's box (planner.ego_length, ego_width). Plain numbers: reading them needs
    neither the planner nor torch."""

    dt: float = 0.3
    l_f: float = 1.4
    l_r: float = 1.4
    ego_length: float = 4.5
    ego_width: float = 2.0

    def __post_init__(self) -> None:
        for name in ("dt", "l_f", "l_r", "ego_length", "ego_width"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")

    @property
    def wheelbase(self) -> float:
        return self.l_f + self.l_r


class ObjectRefused(ValueError):
    """A tracked object the planner cannot use; ``kind`` groups the reasons for diagnostics
    (``label``, ``existence``, ``orientation``, ``invalid``, ``shape``)."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind
        self.reason = reason


@dataclass(frozen=True)
class ObjectReading:
    """One tracked object's fields, as read from its message (map frame, SI units)."""

    label: str  # the most probable classification's label ("unknown" without any)
    existence_probability: float
    x: float
    y: float
    quaternion: tuple[float, float, float, float]  # x, y, z, w
    forward_speed: float  # twist.linear.x, in the object's frame
    orientation_availability: int
    shape_type: int
    dimensions: tuple[float, float]  # x, y
    footprint: tuple[tuple[float, float], ...] = ()  # polygon points in the object's frame


@dataclass(frozen=True)
class VehicleReading:
    """A tracked object as a planner vehicle: x, y, heading, forward speed and its box."""

    x: float
    y: float
    yaw: float
    speed: float
    length: float
    width: float


def footprint_size(shape_type: int, dimensions: tuple[float, float],
                   footprint: tuple[tuple[float, float], ...]) -> tuple[float, float]:
    """(length, width) [m] of a Shape: a box's dimensions x, y; a cylinder's diameter twice;
    a polygon's extent along and across the object's x axis."""
    if shape_type == SHAPE_BOUNDING_BOX:
        return float(dimensions[0]), float(dimensions[1])
    if shape_type == SHAPE_CYLINDER:
        return float(dimensions[0]), float(dimensions[0])
    if shape_type == SHAPE_POLYGON:
        if len(footprint) < 3:
            raise ObjectRefused("shape", f"polygon footprint with {len(footprint)} points")
        points = np.asarray(footprint, dtype=np.float64)
        extent = points.max(axis=0) - points.min(axis=0)
        return float(extent[0]), float(extent[1])
    raise ObjectRefused("shape", f"unknown shape type {shape_type}")


def yaw_of(quaternion: tuple[float, float, float, float]) -> float:
    x, y, z, w = quaternion
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def vehicle_from_object(obj: ObjectReading, vehicle_labels: tuple[str, ...],
                        min_existence: float) -> VehicleReading:
    """The planner vehicle of a tracked object; ObjectRefused with the reason otherwise.

    Heading from the pose's orientation: none available (position only) is refused (the
    planner predicts along a heading); known only up to its sign, it is turned to the
    direction of travel (a negative forward speed flips it). Speed: the forward speed in the
    object's frame (its lateral speed is not modelled)."""
    if obj.label not in vehicle_labels:
        raise ObjectRefused("label", f"label '{obj.label}' is not a vehicle label")
    if not math.isfinite(obj.existence_probability) or obj.existence_probability < min_existence:
        raise ObjectRefused("existence", f"existence probability {obj.existence_probability:.3g}"
                                         f" below {min_existence:.3g}")
    numbers = (obj.x, obj.y, *obj.quaternion, obj.forward_speed, *obj.dimensions,
               *(c for p in obj.footprint for c in p))
    if not all(math.isfinite(v) for v in numbers):
        raise ObjectRefused("invalid", "pose, twist or shape has NaN or inf")
    if max(abs(obj.x), abs(obj.y)) > MAX_ABS_POSITION_M:
        raise ObjectRefused("invalid", "position out of range")
    if abs(obj.forward_speed) > MAX_OBJECT_SPEED_MPS:
        raise ObjectRefused("invalid", f"speed {obj.forward_speed:.3g} m/s out of range")
    if obj.orientation_availability not in (ORIENTATION_SIGN_UNKNOWN, ORIENTATION_AVAILABLE):
        raise ObjectRefused("orientation", "orientation unavailable (position only)")
    norm = math.sqrt(sum(c * c for c in obj.quaternion))
    if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
        raise ObjectRefused("invalid", f"orientation is not a unit quaternion (|q| = {norm:.6g})")
    length, width = footprint_size(obj.shape_type, obj.dimensions, obj.footprint)
    if not (0.0 < length <= MAX_OBJECT_SIZE_M and 0.0 < width <= MAX_OBJECT_SIZE_M):
        raise ObjectRefused("shape", f"size {length:.3g} x {width:.3g} m is <= 0 or absurd")
    yaw, speed = yaw_of(obj.quaternion), float(obj.forward_speed)
    if obj.orientation_availability == ORIENTATION_SIGN_UNKNOWN and speed < 0.0:
        yaw, speed = math.atan2(math.sin(yaw + math.pi), math.cos(yaw + math.pi)), -speed
    return VehicleReading(float(obj.x), float(obj.y), yaw, speed, length, width)


def nearest(vehicles: list[VehicleReading], x: float, y: float, count: int) -> list[int]:
    """Indices of the ``count`` vehicles nearest to (x, y), nearest first."""
    if len(vehicles) <= count:
        return list(range(len(vehicles)))
    xy = np.array([[v.x, v.y] for v in vehicles])
    order = np.argsort(np.hypot(xy[:, 0] - x, xy[:, 1] - y), kind="stable")
    return [int(i) for i in order[:count]]


# -- commands -------------------------------------------------------------------------------
@dataclass(frozen=True)
class DriveCommand:
    """One planner command as the stacks take it."""

    steering: float  # [rad] front tyre angle, positive to the left
    steering_rate: float | None  # [rad/s] since the previous step's command (None: unknown)
    velocity: float  # [m/s] the speed after one planning period, max(0, v + a dt)
    acceleration: float  # [m/s^2]
    yaw_rate: float  # [rad/s] velocity * tan(steering) / wheelbase


def drive_command(steering: float, acceleration: float, ego_speed: float,
                  params: PlannerGeometry, previous_steering: float | None) -> DriveCommand:
    """The command the planner sent (steering, acceleration) at the ego speed ``ego_speed``.

    The yaw rate is the kinematic bicycle's at the rear axle, v tan(delta) / (l_f + l_r)
    (Nav2's base_link is there): the planner's own model, referenced to the centre of mass,
    turns by v sin(beta) / l_r, less by the factor cos(beta) (0.5 % at 0.2 rad)."""
    dt = params.dt
    velocity = max(0.0, ego_speed + acceleration * dt)
    rate = None if previous_steering is None else (steering - previous_steering) / dt
    yaw_rate = velocity * math.tan(steering) / params.wheelbase
    return DriveCommand(float(steering), rate, velocity, float(acceleration), yaw_rate)


# -- planned paths --------------------------------------------------------------------------
@dataclass(frozen=True)
class PathProfile:
    """Per point of a planned path ``[P]``: speed, acceleration, lateral speed, yaw rate and
    front-wheel angle, consistent with each other: ``speed[k+1] = speed[k] + accel[k] dt``."""

    speed: np.ndarray
    acceleration: np.ndarray
    lateral_speed: np.ndarray
    yaw_rate: np.ndarray
    steering: np.ndarray


def path_profile(states: np.ndarray, params: PlannerGeometry) -> PathProfile:
    """The motion along ``states [P, 4]`` (x, y, yaw, speed as ``ros.outputs.path_to_states``
    reads a planned Path: speed k is the distance to point k + 1 over ``params.dt``, exact for the
    planner's forward-Euler rollout, the last point repeating it).

    Acceleration k = (speed[k+1] - speed[k]) / dt, hence 0 at the last two points (a path
    carries no speed beyond its end); yaw rate k = the heading change to point k + 1 over dt
    (0 at the last).
    Steering and lateral speed invert the centre-of-mass bicycle model (yaw rate =
    v sin(beta) / l_r, beta = atan(l_r tan(delta) / (l_f + l_r)), lateral speed v sin(beta));
    0 where the speed is below ``MIN_SPEED_FOR_STEERING_MPS``."""
    dt = params.dt
    states = np.asarray(states, dtype=np.float64)
    points = states.shape[0]
    speed = states[:, 3].copy()
    acceleration = np.zeros(points)
    yaw_rate = np.zeros(points)
    if points > 1:
        acceleration[:-1] = np.diff(speed) / dt
        turn = np.diff(states[:, 2])
        yaw_rate[:-1] = np.arctan2(np.sin(turn), np.cos(turn)) / dt
    moving = speed >= MIN_SPEED_FOR_STEERING_MPS
    sin_beta = np.where(moving, yaw_rate * params.l_r / np.where(moving, speed, 1.0), 0.0)
    beta = np.arcsin(np.clip(sin_beta, -1.0, 1.0))
    steering = np.arctan((params.l_f + params.l_r) / params.l_r * np.tan(beta))
    return PathProfile(speed, acceleration, speed * np.sin(beta), yaw_rate, steering)


# -- health ---------------------------------------------------------------------------------
@dataclass
class AdapterHealth:
    """The adapter's two /diagnostics checks, from its counters (``now`` on the steady clock).

    ``inputs``: ERROR for ``window_s`` after a whole message was rejected (another frame, a
    bad stamp, undecodable); WARN for ``window_s`` after objects were refused as invalid (NaN,
    shape, orientation, existence), or before the first tracked objects; OK otherwise
    (objects refused for their label are normal: pedestrians, bicycles; counted). ``outputs``:
    ERROR for ``window_s`` after a command or path could not be converted; WARN while the
    planner's latest command is a fallback, or before the first command; OK otherwise."""

    window_s: float = 5.0
    objects_messages: int = 0
    vehicles_last: int = 0
    refused: dict[str, int] = field(default_factory=dict)  # refusal kind -> count
    dropped_far: int = 0
    rejected_messages: int = 0
    commands: int = 0
    trajectories: int = 0
    last_input_error: tuple[float, str] | None = None
    last_invalid_objects: tuple[float, str] | None = None
    last_output_error: tuple[float, str] | None = None
    planner_fallback: str = ""  # the latest command's status text when it was a fallback

    def objects(self, now: float, vehicles: int, refused: dict[str, int], dropped_far: int,
                first_reason: str) -> None:
        self.objects_messages += 1
        self.vehicles_last = vehicles
        self.dropped_far += dropped_far
        for kind, count in refused.items():
            self.refused[kind] = self.refused.get(kind, 0) + count
        if any(kind != "label" for kind in refused):
            self.last_invalid_objects = (now, first_reason)

    def input_rejected(self, now: float, reason: str) -> None:
        self.rejected_messages += 1
        self.last_input_error = (now, reason)

    def output_failed(self, now: float, reason: str) -> None:
        self.last_output_error = (now, reason)

    def command(self, fallback_text: str) -> None:
        self.commands += 1
        self.planner_fallback = fallback_text

    def _recent(self, event: tuple[float, str] | None, now: float) -> str | None:
        return event[1] if event is not None and now - event[0] <= self.window_s else None

    def checks(self, now: float) -> list[HealthCheck]:
        refused = ", ".join(f"{k} {v}" for k, v in sorted(self.refused.items())) or "none"
        inputs_values = (("tracked_objects_messages", str(self.objects_messages)),
                         ("vehicles_last", str(self.vehicles_last)),
                         ("objects_refused", refused),
                         ("objects_beyond_max_vehicles", str(self.dropped_far)),
                         ("rejected_messages", str(self.rejected_messages)))
        error, invalid = (self._recent(self.last_input_error, now),
                          self._recent(self.last_invalid_objects, now))
        if error is not None:
            inputs = HealthCheck("inputs", ERROR, f"rejected: {error}", inputs_values)
        elif invalid is not None:
            inputs = HealthCheck("inputs", WARN, f"objects refused: {invalid}", inputs_values)
        elif self.objects_messages == 0:
            inputs = HealthCheck("inputs", WARN, "no tracked objects yet", inputs_values)
        else:
            inputs = HealthCheck("inputs", OK, f"{self.vehicles_last} vehicles", inputs_values)
        outputs_values = (("commands", str(self.commands)),
                          ("trajectories", str(self.trajectories)))
        failed = self._recent(self.last_output_error, now)
        if failed is not None:
            outputs = HealthCheck("outputs", ERROR, failed, outputs_values)
        elif self.commands == 0:
            outputs = HealthCheck("outputs", WARN, "no planner command yet", outputs_values)
        elif self.planner_fallback:
            outputs = HealthCheck("outputs", WARN, f"planner fallback: {self.planner_fallback}",
                                  outputs_values)
        else:
            outputs = HealthCheck("outputs", OK, "commands forwarded", outputs_values)
        return [inputs, outputs]


class RouteRefused(ValueError):
    """A route the planner's road cannot serve; the message says why."""


def route_lane(preferred: Sequence[int], lane_of_lanelet: Callable[[int], int | None]
               ) -> tuple[int, int]:
    """``(lane, lanelet)``: the planner's lane a route asks for, from its segments' preferred
    lanelet ids in driving order: the lane of the last one on the planner's road (a mission
    runs on beyond the stretch the planner plans on; its lane there is where the ego must be).
    :class:`RouteRefused` for an empty route or one with no lanelet on the road."""
    if not preferred:
        raise RouteRefused("the route has no segments")
    for lanelet in reversed(preferred):
        lane = lane_of_lanelet(int(lanelet))
        if lane is not None:
            return lane, int(lanelet)
    shown = ", ".join(str(int(i)) for i in list(preferred)[:8])
    raise RouteRefused(f"no preferred lanelet of the route ({shown}"
                       f"{', ...' if len(preferred) > 8 else ''}) is on the planner's road")


@dataclass
class RouteRequests:
    """Routes turned into the planner's lane goal, and the ``route`` check.

    The latest usable route's lane is sent (:meth:`to_send`) once the planner plans (a goal sent
    earlier would be replaced by the new road's own when the first state comes) and once per
    route; the planner's answer is kept. ``route``: OK without a route, while one waits and once
    the planner accepted it; WARN after a route was refused (here, or by the planner) until a
    later one is accepted: the planner is not following the mission."""

    wanted: tuple[int, int] | None = None  # (lane, lanelet) of the latest usable route
    sent: bool = False
    answer: tuple[bool, str] | None = None  # (accepted, the planner's reason or its goal)
    routes: int = 0
    refused: int = 0
    last_refusal: str = ""

    def route(self, lane: int, lanelet: int) -> None:
        self.routes += 1
        self.wanted, self.sent, self.answer = (lane, lanelet), False, None

    def route_refused(self, reason: str) -> None:
        self.routes += 1
        self.refused += 1
        self.last_refusal = reason

    def to_send(self, planner_planning: bool) -> tuple[int, int] | None:
        """The (lane, lanelet) to request now, or None (nothing new, or the planner not yet
        planning); marks it sent."""
        if self.wanted is None or self.sent or not planner_planning:
            return None
        self.sent = True
        return self.wanted

    def answered(self, request: tuple[int, int], accepted: bool, text: str) -> None:
        """The planner's answer to ``request`` (a (lane, lanelet) of :meth:`to_send`); an
        answer to a route that a newer one replaced meanwhile is dropped (the newer is sent)."""
        if request != self.wanted:
            return
        self.answer = (accepted, text)
        if accepted:
            self.last_refusal = ""
        else:
            self.refused += 1
            lane = self.wanted[0] if self.wanted else "?"
            self.last_refusal = f"planner refused lane {lane}: {text}"

    def check(self) -> HealthCheck:
        values = (("routes", str(self.routes)), ("routes_refused", str(self.refused)),
                  ("lane", "" if self.wanted is None else str(self.wanted[0])),
                  ("lanelet", "" if self.wanted is None else str(self.wanted[1])),
                  ("planner_answer", "" if self.answer is None else self.answer[1]),
                  ("last_refusal", self.last_refusal))
        answer = self.answer
        if self.wanted is None:
            message = "no route yet"
        else:
            lane, lanelet = self.wanted
            state = ("waiting for the planner" if answer is None else answer[1] if answer[0]
                     else f"refused by the planner: {answer[1]}")
            message = f"lane {lane} (lanelet {lanelet}): {state}"
        if not self.last_refusal:
            return HealthCheck("route", OK, message, values)
        if self.wanted is None:
            message = self.last_refusal
        elif answer is None or answer[0]:  # an earlier refusal, not this route's answer
            message += f"; last refusal: {self.last_refusal}"
        return HealthCheck("route", WARN, message, values)
