"""docs/foxglove/merge_layout.json (issue 14 item 4): a well-formed layout whose 3D panels show
the marker topics, planned_path and ego_odom in ``map`` and following the ego, whose plot
paths name fields that exist in the messages, and whose diagnostics panels show /diagnostics.
That its topics are in a recorded demo bag:
test_e2e_stack.py (the bag of the demo's stack)."""

from __future__ import annotations

import pytest
from foxglove_layout import DIAGNOSTIC_PANELS, load, message_paths, panel_ids, topics

TYPES = {  # the README's node table: topic -> message type
    "/planner_diagnostics": "iann_mppi_msgs.msg:PlannerDiagnostics",
    "/ego_odom": "nav_msgs.msg:Odometry",
    "/applied_command": "iann_mppi_msgs.msg:ControlCommand",
    "/episode_status": "iann_mppi_msgs.msg:EpisodeStatus",
}


def _type(topic: str) -> type:
    module, name = TYPES[topic].split(":")
    return getattr(pytest.importorskip(module), name)


def test_every_panel_of_the_tree_is_configured() -> None:
    layout = load()
    assert sorted(panel_ids(layout["layout"])) == sorted(layout["configById"])


def test_3d_panels_show_the_markers_path_and_odometry_in_map_and_on_the_ego() -> None:
    layout = load()
    panels = {k: v for k, v in layout["configById"].items() if k.startswith("3D!")}
    assert {(p["followTf"], p["followMode"]) for p in panels.values()} == {
        ("map", "follow-none"), ("ego", "follow-position")}
    for panel in panels.values():
        assert set(panel["topics"]) == {"/sim_markers", "/planner_markers", "/predictor_markers",
                                        "/planned_path", "/ego_odom"}
        assert all(t["visible"] for t in panel["topics"].values())


def test_plot_paths_name_message_fields() -> None:
    layout = load()
    paths = message_paths(layout)
    assert {p.split(".", 1)[0] for p in paths} <= set(TYPES)
    diagnostics = [p for p in paths if p.startswith("/planner_diagnostics.")]
    assert len(diagnostics) >= 8
    for path in paths:
        topic, *fields = path.split(".")
        value = _type(topic)()
        for name in fields:
            assert hasattr(value, name), f"{path}: no field '{name}'"
            value = getattr(value, name)
        if fields:
            assert isinstance(value, int | float), f"{path} is not a number"
    assert topics(layout) == {"/sim_markers", "/planner_markers", "/predictor_markers",
                              "/planned_path", "/ego_odom", "/planner_diagnostics",
                              "/applied_command", "/episode_status", "/diagnostics"}


def test_diagnostics_panels_show_the_nodes_checks() -> None:
    """A summary of every node's /diagnostics checks and the planner's predictor check in
    detail: the name it selects is one planner_node publishes (its check names come from
    core/health.py, prefixed with the node's name as ros/diagnostics.py does)."""
    from iann_mppi_ros.core.health import PlannerHealth, PlannerHealthConfig

    layout = load()
    panels = {k: v for k, v in layout["configById"].items() if k.startswith(DIAGNOSTIC_PANELS)}
    assert {k.split("!")[0] for k in panels} == {"DiagnosticSummary", "DiagnosticStatusPanel"}
    assert {p["topicToRender"] for p in panels.values()} == {"/diagnostics"}
    summary = next(p for k, p in panels.items() if k.startswith("DiagnosticSummary!"))
    assert summary["minLevel"] == 0 and summary["hardwareIdFilter"] == ""  # every check
    detail = next(p for k, p in panels.items() if k.startswith("DiagnosticStatusPanel!"))
    names = {f"planner_node: {c.name}"
             for c in PlannerHealth(PlannerHealthConfig(), 300.0, "cv").checks(0.0)}
    assert detail["selectedName"] in names and detail["selectedHardwareId"] == ""
