"""docs/integration.md against the code, where a claim can be checked mechanically: the topics
of its input and output tables are the ones planner_node and predictor_node subscribe to and
publish (asked on the ROS graph), with the types it names; every parameter it names in its ROS
part is a key of a node's config; and the table of its "-p trap" section is what rcl does here,
row by row, with the project's nodes letting a later -p win."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "integration.md"
LIBRARY_PART = "## The planner without ROS"
PARAMETER_SPAN = re.compile(
    r"((?:planner|node|predictor|road|road_frame|qos|diagnostics|curved_road)"
    r"(?:\.[a-z0-9_]+)+)(?:\s*(?::=|:)\s*\S.*)?")
# Named as parameters that no longer exist (what replaced them is said beside them).
REMOVED_PARAMETERS = {"node.odometry_reliability"}
# Every node has these; they are the middleware's, not the stack's interface.
ROS_OWN_TOPICS = {"/rosout", "/parameter_events"}


def _text() -> str:
    return DOC.read_text()


def _section(heading: str) -> str:
    """The text under ``heading`` up to the next heading of the same or a higher level."""
    text = _text()
    start = text.index(heading + "\n")
    level = heading.split(" ", 1)[0]
    rest = text[start + len(heading):]
    ends = [m.start() for m in re.finditer(rf"^#{{1,{len(level)}}} ", rest, re.MULTILINE)]
    return rest[: ends[0]] if ends else rest


def _table_rows(section: str) -> list[list[str]]:
    rows = [line for line in section.splitlines() if line.startswith("|")]
    return [[cell.strip() for cell in row.strip("|").split("|")] for row in rows[2:]]


def _spans(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


def _topic_types(heading: str) -> dict[str, str]:
    """``{topic: ros type}`` of a topic table (its first two columns)."""
    out = {}
    for row in _table_rows(_section(heading)):
        topic, message = _spans(row[0])[0], _spans(row[1])[0]
        package, name = message.split("/")
        out[topic] = f"{package}/msg/{name}"
    return out


def test_the_tables_list_each_topic_once() -> None:
    inputs = _topic_types("### Input topics (relative names: a namespace `-r __ns:=/car1` or "
                          "remaps apply)")
    outputs = _topic_types("### Output topics")
    assert set(inputs) == {"traffic_state", "road_geometry", "ego_odom", "reference_path",
                           "speed_limit"}
    assert {"control_command", "ackermann_cmd", "planned_path", "/diagnostics"} <= set(outputs)


def _config_keys() -> set[str]:
    pytest.importorskip("rclpy")
    from iann_mppi_ros.core.config import config_to_dict, flatten
    from iann_mppi_ros.nodes.planner_node import PlannerNodeConfig
    from iann_mppi_ros.nodes.predictor_node import PredictorNodeConfig
    from sim_node.config import SimNodeConfig

    keys: set[str] = set()
    for config in (PlannerNodeConfig(), PredictorNodeConfig(), SimNodeConfig()):
        keys |= set(flatten(config_to_dict(config)))
    return keys


def test_every_parameter_the_ros_part_names_is_a_config_key() -> None:
    keys = _config_keys()
    prefixes = {k.rsplit(".", i)[0] for k in keys for i in range(1, k.count(".") + 1)}
    ros_part = _text().split(LIBRARY_PART, 1)[0]
    named = set()
    for span in re.findall(r"`([^`\n]+)`", ros_part):
        match = PARAMETER_SPAN.fullmatch(span)
        if match:
            named.add(match.group(1))
    assert len(named) > 30, sorted(named)
    assert not REMOVED_PARAMETERS & keys
    unknown = sorted(name for name in named - REMOVED_PARAMETERS
                     if name not in keys and name not in prefixes)
    assert not unknown, f"docs/integration.md names parameters no node has: {unknown}"


@pytest.fixture
def planner_graph(ros_context):
    """planner_node in /a (defaults, ackermann on) with predictor_node, and planner_node in /b
    (odometry input, the reference line from reference_path): ``(topics, observer)`` where
    topics is ``{"pub"/"sub": {topic: {type}}}`` of the planners' (and, for "pub", the
    predictor's) own endpoints, names relative to their namespace."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from ros_helpers import SMALL_PLANNER, parameters, spin_until

    from iann_mppi_ros.nodes.planner_node import PlannerNode
    from iann_mppi_ros.nodes.predictor_node import PredictorNode

    road = {"node.input": "odometry", "road.lane_centers_y": [0.0, 4.0], "road.lane_width": 4.0,
            "road.source_lane": 0, "road.target_lane": 1,
            "road_frame.reference_line": "path_topic"}
    small_predictor = {"model": "cv", "warmup_candidates": 16, "warmup_requests": 1,
                       "torch_threads": 0}
    nodes = [
        PlannerNode(context=ros_context, use_global_arguments=False, namespace="/a",
                    parameter_overrides=parameters({**SMALL_PLANNER,
                                                    "node.publish_ackermann": True})),
        PredictorNode(context=ros_context, use_global_arguments=False, namespace="/a",
                      parameter_overrides=parameters(small_predictor)),
        PlannerNode(context=ros_context, use_global_arguments=False, namespace="/b",
                    parameter_overrides=parameters({**SMALL_PLANNER, **road})),
    ]
    observer = Node("integration_doc_observer", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(observer)

    def endpoints() -> dict[str, dict[str, set[str]]]:
        out: dict[str, dict[str, set[str]]] = {"pub": {}, "sub": {}}
        for node in nodes:
            name, ns = node.get_name(), node.get_namespace()
            found = [("pub", observer.get_publisher_names_and_types_by_node(name, ns))]
            if isinstance(node, PlannerNode):
                found.append(("sub", observer.get_subscriber_names_and_types_by_node(name, ns)))
            for kind, topics in found:
                for topic, types in topics:
                    if topic in ROS_OWN_TOPICS or topic.endswith("/transition_event"):
                        continue
                    relative = topic.removeprefix(f"{ns}/")
                    out[kind].setdefault(relative, set()).update(types)
        return out

    try:
        assert spin_until(executor, lambda: {"ego_odom", "reference_path", "road_geometry"}
                          <= set(endpoints()["sub"]), 10.0)
        yield endpoints()
    finally:
        executor.shutdown()
        observer.destroy_node()
        for node in reversed(nodes):
            node.close()
            node.destroy_node()


def test_the_topic_tables_are_what_the_nodes_subscribe_and_publish(planner_graph) -> None:
    inputs = _topic_types("### Input topics (relative names: a namespace `-r __ns:=/car1` or "
                          "remaps apply)")
    outputs = _topic_types("### Output topics")
    subscribed = {t: types for t, types in planner_graph["sub"].items()}
    published = {t: types for t, types in planner_graph["pub"].items()}
    assert set(subscribed) == set(inputs)
    for topic, message in inputs.items():
        assert subscribed[topic] == {message}, topic
    assert set(published) == set(outputs)
    for topic, message in outputs.items():
        assert published[topic] == {message}, topic


# -- the -p trap -----------------------------------------------------------------------------
def _trap_rows() -> list[tuple[list[tuple[str, str | None, int | None]], int]]:
    """Each row of the trap table as ``([(argument, section, value)], expected x)``:
    ``--params-file NAME`` arguments carry the section and value the row gives the file."""
    section = _section("### Order on the command line: the `-p` trap")
    rows = []
    for cells in _table_rows(section):
        arguments: list[tuple[str, str | None, int | None]] = []
        for match in re.finditer(r"`([^`]+)`(?::\s*(\d+)\))?", cells[0]):
            span, value = match.group(1), match.group(2)
            if span.startswith("/"):  # the section and value of the file before it
                argument, _, _ = arguments.pop()
                arguments.append((argument, span, int(value)))
            else:
                arguments += [(a, None, None) for a in _split_arguments(span)]
        expected = int(re.search(r"\d+", cells[1]).group(0))
        rows.append((arguments, expected))
    return rows


def _split_arguments(span: str) -> list[str]:
    words, out = span.split(), []
    while words:
        out.append(f"{words[0]} {words[1]}")
        words = words[2:]
    return out


def _argv(arguments, tmp_path: Path) -> list[str]:
    argv = ["--ros-args"]
    for argument, section, value in arguments:
        flag, operand = argument.split(" ", 1)
        if flag == "--params-file":
            path = tmp_path / operand
            path.write_text(f"{section}:\n  ros__parameters:\n    x: {value}\n")
            operand = str(path)
        argv += [flag, operand]
    return argv


def test_the_trap_table_is_what_rcl_does_here(tmp_path: Path) -> None:
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context
    from rclpy.node import Node

    rows = _trap_rows()
    assert len(rows) == 6
    for arguments, expected in rows:
        context = Context()
        rclpy.init(args=_argv(arguments, tmp_path), context=context)
        try:
            node = Node("probe", context=context)
            assert node.declare_parameter("x", 0).value == expected, arguments
            node.destroy_node()
        finally:
            context.try_shutdown()


def test_the_projects_nodes_let_a_later_p_win_over_a_node_named_file(tmp_path: Path) -> None:
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context

    from iann_mppi_ros.ros.params import register_command_line
    from sim_node.node import SimNode

    named = tmp_path / "named.yaml"
    named.write_text("/sim_node:\n  ros__parameters:\n    seed: 3\n")
    wildcard = tmp_path / "later.yaml"
    wildcard.write_text("/**:\n  ros__parameters:\n    seed: 7\n")
    shipped = str(ROOT / "params" / "sim.yaml")
    for tail, expected in (([str(named), "-p", "seed:=9"], 9),
                           ([str(named), "--params-file", str(wildcard)], 3)):
        argv = ["--ros-args", "--params-file", shipped, "--params-file", *tail]
        context = Context()
        rclpy.init(args=argv, context=context)
        register_command_line(context, argv)
        try:
            node = SimNode(context=context)
            assert (node.config.seed, node.get_parameter("seed").value) == (expected, expected)
            node.destroy_node()
        finally:
            context.try_shutdown()


def _merged(base: dict, extra: dict) -> dict:
    out = dict(base)
    for key, value in extra.items():
        out[key] = (_merged(out[key], value) if isinstance(value, dict)
                    and isinstance(out.get(key), dict) else value)
    return out


def test_the_odometry_parameters_example_is_a_valid_planner_config() -> None:
    """The YAML of "Two input modes" over params/planner.yaml is a config planner_node takes."""
    pytest.importorskip("rclpy")
    import yaml

    from iann_mppi_ros.core.config import read_ros_params
    from iann_mppi_ros.nodes.planner_node import planner_node_config

    section = _section("### Two input modes (`node.input`)")
    block = re.search(r"```yaml\n(.*?)```", section, re.DOTALL).group(1)
    example = yaml.safe_load(block)["/**"]["ros__parameters"]
    shipped = read_ros_params(ROOT / "params" / "planner.yaml", "planner_node")
    config = planner_node_config(_merged(shipped, example))
    assert config.node.input == "odometry" and config.node.publish_ackermann
    assert config.qos.ego_odom.reliability == "best_effort"
    assert tuple(config.road.lane_centers_y) == (0.0, 4.0)
    assert (config.road.source_lane, config.road.target_lane) == (0, 1)


def test_the_qos_topic_lists_are_the_nodes_qos_keys() -> None:
    """"QoS parameters" lists each node's ``qos.<topic>`` keys: its typed QoS config's fields."""
    import dataclasses

    from iann_mppi_ros.core.qos import PlannerQos, PredictorQos, SimQos

    section = _section("### QoS parameters")
    listing = section.split("The topics: ", 1)[1].split(". The PredictBatch", 1)[0]
    listed = {}
    for part in listing.split(";"):
        node, rest = part.strip().split(" ", 1)
        # `clock` (`/clock`): the key, then the topic it sets
        listed[node] = {s for s in _spans(rest) if not s.startswith("/")}
    assert listed == {name: {f.name for f in dataclasses.fields(qos)} for name, qos in (
        ("planner_node", PlannerQos), ("predictor_node", PredictorQos), ("sim_node", SimQos))}


def test_the_diagnostics_table_is_the_nodes_checks() -> None:
    """"/diagnostics": one row per check the nodes publish (core/health.py, named as
    ros/diagnostics.py names them), its keys those the check reports, in order, and every
    threshold it names a field of that node's ``diagnostics.*`` config."""
    import dataclasses

    from iann_mppi_ros.core.health import (
        PlannerHealth,
        PlannerHealthConfig,
        PredictorHealth,
        PredictorHealthConfig,
        PredictorQueue,
        SimHealth,
        SimHealthConfig,
    )

    checks = {
        "planner_node": (PlannerHealth(PlannerHealthConfig(), 300.0, "cv").checks(0.0),
                         PlannerHealthConfig),
        "predictor_node": (PredictorHealth(PredictorHealthConfig(), "cv").checks(
            0.0, PredictorQueue()), PredictorHealthConfig),
        "sim_node": (SimHealth(SimHealthConfig(), "lockstep", 10.0).checks(0.0),
                     SimHealthConfig),
    }
    published = {f"{node}: {c.name}": [k for k, _ in c.values]
                 for node, (found, _) in checks.items() for c in found}
    identifier = re.compile(r"[a-z_]+")
    rows = _table_rows(_section("## /diagnostics"))
    assert [_spans(row[0])[0] for row in rows] == list(published)
    for row in rows:
        name = _spans(row[0])[0]
        # a key's values or meaning in parentheses: `predictor` (model or `service`)
        keys = [s for s in _spans(re.sub(r"\([^()]*\)", "", row[2]))
                if identifier.fullmatch(s)]
        assert keys == published[name], name
        fields = {f.name for f in dataclasses.fields(checks[name.split(":")[0]][1])}
        thresholds = {s for s in _spans(row[1]) if identifier.fullmatch(s)}
        assert thresholds and thresholds <= fields, (name, thresholds - fields)
