"""Reads rviz/iann_mppi.rviz: its displays (groups flattened), the topic and QoS each one
subscribes with, and the message type an RViz display of that class takes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

CONFIG = Path(__file__).resolve().parents[1] / "rviz" / "iann_mppi.rviz"
GROUP = "rviz_common/Group"
# The message type each topic display subscribes to (rviz_default_plugins'
# plugins_description.xml); the displays without a topic of their own.
DISPLAY_MESSAGE_TYPES = {
    "rviz_default_plugins/MarkerArray": "visualization_msgs/msg/MarkerArray",
    "rviz_default_plugins/Marker": "visualization_msgs/msg/Marker",
    "rviz_default_plugins/Path": "nav_msgs/msg/Path",
    "rviz_default_plugins/Odometry": "nav_msgs/msg/Odometry",
    "rviz_default_plugins/Pose": "geometry_msgs/msg/PoseStamped",
    "rviz_default_plugins/PoseArray": "geometry_msgs/msg/PoseArray",
}
TOPICLESS_DISPLAYS = {"rviz_default_plugins/Grid", "rviz_default_plugins/TF",
                      "rviz_default_plugins/Axes"}
TF_MESSAGE_TYPE = "tf2_msgs/msg/TFMessage"  # what the TF display reads, from /tf


@dataclass(frozen=True)
class TopicDisplay:
    """One display that subscribes to a topic, with the QoS RViz subscribes with."""

    name: str
    display_class: str
    topic: str
    reliability: str  # RViz's words: "Reliable" | "Best Effort"
    durability: str  # "Volatile" | "Transient Local"
    history: str  # "Keep Last" | "Keep All"
    depth: int
    enabled: bool

    @property
    def message_type(self) -> str:
        return DISPLAY_MESSAGE_TYPES[self.display_class]


def load() -> dict[str, Any]:
    return yaml.safe_load(CONFIG.read_text())


def displays(config: dict[str, Any]) -> list[dict[str, Any]]:
    """Every display of the config, the ones inside groups included (groups left out)."""
    out: list[dict[str, Any]] = []
    pending = list(config["Visualization Manager"]["Displays"])
    while pending:
        display = pending.pop(0)
        if display["Class"] == GROUP:
            pending = list(display.get("Displays") or []) + pending
        else:
            out.append(display)
    return out


def topic_displays(config: dict[str, Any]) -> list[TopicDisplay]:
    """The displays that subscribe to a topic, in the config's order."""
    out = []
    for display in displays(config):
        if display["Class"] in TOPICLESS_DISPLAYS:
            continue
        topic = display["Topic"]
        out.append(TopicDisplay(display["Name"], display["Class"], topic["Value"],
                                topic["Reliability Policy"], topic["Durability Policy"],
                                topic["History Policy"], int(topic["Depth"]),
                                bool(display["Enabled"])))
    return out


def global_options(config: dict[str, Any]) -> dict[str, Any]:
    return config["Visualization Manager"]["Global Options"]


def views(config: dict[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``(current view, saved views)``."""
    manager_views = config["Visualization Manager"]["Views"]
    return manager_views["Current"], list(manager_views.get("Saved") or [])
