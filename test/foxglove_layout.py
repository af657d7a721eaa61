"""Reads docs/foxglove/merge_layout.json: the topics and message paths its panels use."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove" / "merge_layout.json"
# Foxglove's built-in panels for diagnostic_msgs/DiagnosticArray
DIAGNOSTIC_PANELS = ("DiagnosticSummary!", "DiagnosticStatusPanel!")


def load() -> dict[str, Any]:
    return json.loads(LAYOUT.read_text())


def panel_ids(tree: Any) -> list[str]:
    """The panel ids of a layout tree (a panel id, or a split with ``first`` and ``second``)."""
    if isinstance(tree, str):
        return [tree]
    return panel_ids(tree["first"]) + panel_ids(tree["second"])


def message_paths(layout: dict[str, Any]) -> list[str]:
    """Every ``/topic.field.field`` the plots use, and every raw-message topic."""
    paths: list[str] = []
    for panel_id, config in layout["configById"].items():
        if panel_id.startswith("Plot!"):
            paths += [p["value"] for p in config["paths"]]
        elif panel_id.startswith("RawMessages!"):
            paths.append(config["topicPath"])
    return paths


def topics(layout: dict[str, Any]) -> set[str]:
    """Every topic a panel subscribes to (3D panels' topics, plots, raw messages, the
    diagnostics panels' topic)."""
    out = {path.split(".", 1)[0] for path in message_paths(layout)}
    for panel_id, config in layout["configById"].items():
        if panel_id.startswith("3D!"):
            out |= set(config["topics"])
        elif panel_id.startswith(DIAGNOSTIC_PANELS):
            out.add(config["topicToRender"])
    return out
