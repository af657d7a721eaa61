"""autoware_adapter's parameters (``params/autoware_adapter.yaml``), ROS-free, and what it takes
from planner_node's params file: five numbers of the planner's geometry and, for routes, the
planner's road frame. No torch: the adapter reads those from the file rather than building the
planner's config."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from iann_mppi_ros.core import av_interfaces as av
from iann_mppi_ros.core.config import (
    ConfigError,
    bounded,
    build_config,
    check,
    check_fields,
    read_ros_params,
)
from iann_mppi_ros.core.qos import AdapterQos
from iann_mppi_ros.core.road_frame_settings import RoadFrameSettings

PLANNER_NODE = "planner_node"  # whose section of planner_params is read
MAX_VEHICLES = 1024  # planner_config.MAX_VEHICLES (not imported: it would import torch)


@dataclass(frozen=True)
class ObjectSettings:
    """``objects.*``: which tracked objects become planner vehicles."""

    # labels taken as vehicles (autoware_perception_msgs/ObjectClassification names, lower
    # case); the most probable classification decides
    vehicle_labels: tuple[str, ...] = av.VEHICLE_LABELS
    min_existence_probability: float = bounded(0.0, 0.0, 1.0)  # less likely: refused
    max_vehicles: int = bounded(64, 0, MAX_VEHICLES)  # the nearest this many to the ego
    forget_after_s: float = bounded(10.0, 0, low_open=True)  # [s] unseen this long: id lost

    def __post_init__(self) -> None:
        check_fields(self)
        check(bool(self.vehicle_labels), "objects.vehicle_labels", "must not be empty")
        for label in self.vehicle_labels:
            check(label in av.OBJECT_LABELS, "objects.vehicle_labels",
                  f"unknown label '{label}' (one of {', '.join(av.OBJECT_LABELS)})")


@dataclass(frozen=True)
class AdapterConfig:
    """autoware_adapter's parameters (``params/autoware_adapter.yaml``)."""

    # planner_node's params file, required: its planner.dt, bicycle.l_f / l_r, ego_length and
    # ego_width (each must be set there), so that adapter and planner cannot disagree
    planner_params: str = ""
    # configure and activate at start-up; false: start unconfigured for a lifecycle manager
    autostart: bool = True
    frame_id: str = "map"  # the frame of tracked_objects and ego_odom (planner node.frame_id)
    ego_id: int = bounded(0, 0, 2**31 - 2)  # TrafficState.ego.id; the objects' ids follow it
    publish_control: bool = True  # control_cmd (autoware_control_msgs/Control)
    publish_trajectory: bool = True  # trajectory (autoware_planning_msgs/Trajectory)
    publish_cmd_vel: bool = True  # cmd_vel (geometry_msgs/TwistStamped, Nav2)
    cmd_vel_frame_id: str = "base_link"  # header.frame_id of cmd_vel
    # route (autoware_planning_msgs/LaneletRoute) -> the planner's lane goal (set_lane_goal);
    # needs the planner's road_frame.reference_line: lanelet2 (the map the lanelet ids name)
    route_requests: bool = False
    diagnostics_period_s: float = bounded(  # [s] /diagnostics period (and on level changes)
        1.0, 0, low_open=True)
    diagnostics_window_s: float = bounded(  # [s] how long a fault keeps its check WARN / ERROR
        5.0, 0, low_open=True)
    objects: ObjectSettings = field(default_factory=ObjectSettings)
    qos: AdapterQos = field(default_factory=AdapterQos)

    def __post_init__(self) -> None:
        check_fields(self)
        check(bool(self.frame_id), "frame_id", "must not be empty")
        check(bool(self.cmd_vel_frame_id), "cmd_vel_frame_id", "must not be empty")
        check(bool(self.planner_params), "planner_params", "is required: planner_node's "
              "params file (planner.dt, planner.bicycle, the ego's box)")
        check(Path(self.planner_params).is_file(), "planner_params",
              f"no such file: '{self.planner_params}'")


GEOMETRY_KEYS = {"dt": ("dt",), "l_f": ("bicycle", "l_f"), "l_r": ("bicycle", "l_r"),
                 "ego_length": ("ego_length",), "ego_width": ("ego_width",)}


def _planner_section(path: str, key: str) -> dict[str, Any]:
    try:
        section = read_ros_params(path, PLANNER_NODE).get(key, {})
    except ConfigError as err:
        raise ConfigError("planner_params", str(err)) from None
    return section if isinstance(section, dict) else {}


def planner_road_frame(path: str) -> RoadFrameSettings:
    """planner_node's ``road_frame.*`` in the params file ``path`` (validated as the planner
    validates it); ConfigError (key ``route_requests``) unless it reads a Lanelet2 map, the
    only road a route's lanelet ids can name."""
    try:
        settings = build_config(RoadFrameSettings, _planner_section(path, "road_frame"),
                                "road_frame")
    except ConfigError as err:
        raise ConfigError("planner_params", f"'{path}': {err}") from None
    if settings.reference_line != "lanelet2":
        raise ConfigError("route_requests", f"needs planner_params' road_frame.reference_line: "
                                            f"lanelet2 (a route names lanelets of its map); "
                                            f"'{path}' has {settings.reference_line}")
    return settings


def planner_geometry(path: str) -> av.PlannerGeometry:
    """planner.dt, planner.bicycle.l_f / l_r and the ego's box from planner_node's section of
    the params file ``path``; ConfigError (key ``planner_params``) naming what is missing."""
    planner = _planner_section(path, "planner")
    values = {}
    for name, keys in GEOMETRY_KEYS.items():
        value: Any = planner
        for key in keys:
            value = value.get(key) if isinstance(value, dict) else None
        if value is None:
            raise ConfigError("planner_params", f"'{path}' does not set planner."
                                                f"{'.'.join(keys)}")
        values[name] = value
    try:
        return av.PlannerGeometry(**values)
    except ValueError as err:
        raise ConfigError("planner_params", f"'{path}': {err}") from None
