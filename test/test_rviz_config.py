"""rviz/iann_mppi.rviz against the messages it names: every topic a display subscribes to is
one the nodes publish (sim_node, planner_node, predictor_node built from params/*.yaml and
asked on the ROS graph which publishers they made), with the message type of that display's
class and a QoS that matches the publisher's; every MarkerArray, Path and Odometry topic the
stack publishes has a display; the fixed frame is the nodes' frame_id and the view follows the
ego's TF frame."""

from __future__ import annotations

from pathlib import Path

import pytest
from rviz_config import (
    DISPLAY_MESSAGE_TYPES,
    TF_MESSAGE_TYPE,
    TOPICLESS_DISPLAYS,
    TopicDisplay,
    displays,
    global_options,
    load,
    topic_displays,
    views,
)

ROOT = Path(__file__).resolve().parents[1]
SMALL_PREDICTOR = {"model": "cv", "warmup_candidates": 16, "warmup_requests": 1,
                   "torch_threads": 0}


def test_every_display_is_an_rviz_default_display_and_enabled() -> None:
    config = load()
    classes = [d["Class"] for d in displays(config)]
    assert set(classes) <= set(DISPLAY_MESSAGE_TYPES) | TOPICLESS_DISPLAYS, classes
    assert classes.count("rviz_default_plugins/TF") == 1
    assert all(d["Enabled"] for d in displays(config))
    topics = [d.topic for d in topic_displays(config)]
    assert len(topics) == len(set(topics)), "a topic shown twice"
    for display in topic_displays(config):
        assert display.topic.startswith("/"), f"{display.name}: a relative topic"
        assert display.reliability in ("Reliable", "Best Effort")
        assert display.durability in ("Volatile", "Transient Local")
        assert display.history == "Keep Last" and display.depth >= 1


def test_views_follow_the_ego_frame_in_the_fixed_frame() -> None:
    from sim_node.messages import EGO_FRAME

    config = load()
    current, saved = views(config)
    assert current["Class"] == "rviz_default_plugins/TopDownOrtho"
    assert current["Target Frame"] == EGO_FRAME
    assert [v["Target Frame"] for v in saved] == ["<Fixed Frame>"]
    tf = next(d for d in displays(config) if d["Class"] == "rviz_default_plugins/TF")
    assert tf["Frames"]["All Enabled"] is True


def _qos(display: TopicDisplay):
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )

    # RViz leaves liveliness, deadline and lifespan at the middleware's defaults (automatic)
    return QoSProfile(
        depth=display.depth, history=HistoryPolicy.KEEP_LAST,
        liveliness=LivelinessPolicy.AUTOMATIC,
        reliability={"Reliable": ReliabilityPolicy.RELIABLE,
                     "Best Effort": ReliabilityPolicy.BEST_EFFORT}[display.reliability],
        durability={"Volatile": DurabilityPolicy.VOLATILE,
                    "Transient Local": DurabilityPolicy.TRANSIENT_LOCAL}[display.durability])


@pytest.fixture
def stack_publishers(ros_context):
    """``{topic: [publisher info]}`` of sim_node (curved road: it publishes reference_path
    too), planner_node and predictor_node, each built from its params file, active; and the
    three nodes."""
    pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from ros_helpers import SMALL_PLANNER, parameters, spin_until

    from iann_mppi_ros.nodes.planner_node import PlannerNode
    from iann_mppi_ros.nodes.predictor_node import PredictorNode
    from sim_node.node import SimNode

    def args(name: str) -> list[str]:
        return ["--ros-args", "--params-file", str(ROOT / "params" / name)]

    nodes = [
        SimNode(context=ros_context, use_global_arguments=False, cli_args=args("sim.yaml"),
                parameter_overrides=parameters({"curved_road.enabled": True})),
        PlannerNode(context=ros_context, use_global_arguments=False,
                    cli_args=args("planner.yaml"),
                    parameter_overrides=parameters({**SMALL_PLANNER,
                                                    "node.publish_ackermann": True})),
        PredictorNode(context=ros_context, use_global_arguments=False,
                      cli_args=args("predictor.yaml"),
                      parameter_overrides=parameters(SMALL_PREDICTOR)),
    ]
    observer = Node("rviz_config_observer", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(observer)
    names = {n.get_name() for n in nodes}

    def published() -> dict[str, list]:
        out: dict[str, list] = {}
        for topic, _ in observer.get_topic_names_and_types():
            infos = [i for i in observer.get_publishers_info_by_topic(topic)
                     if i.node_name in names]
            if infos:
                out[topic] = infos
        return out

    try:
        assert [n.lifecycle_state for n in nodes[1:]] == ["active", "active"]
        # every node's publishers discovered: the planner's markers, the predictor's markers
        assert spin_until(executor, lambda: {"/sim_markers", "/planner_markers",
                                             "/predictor_markers"} <= set(published()), 10.0)
        yield published(), nodes
    finally:
        executor.shutdown()
        observer.destroy_node()
        for node in reversed(nodes):
            if hasattr(node, "close"):
                node.close()
            node.destroy_node()


def test_every_topic_is_published_with_the_displays_type_and_a_matching_qos(
        stack_publishers) -> None:
    from rclpy.qos import QoSCompatibility, qos_check_compatible

    published, _ = stack_publishers
    shown = topic_displays(load())
    assert shown
    for display in shown:
        assert display.topic in published, f"{display.name}: nothing publishes {display.topic}"
        for info in published[display.topic]:
            assert info.topic_type == display.message_type, (display.name, info.node_name)
            compatibility, reason = qos_check_compatible(info.qos_profile, _qos(display))
            assert compatibility == QoSCompatibility.OK, (display.name, info.node_name, reason)
    # The other way round: what the stack publishes that RViz can draw has a display.
    drawable = {topic for topic, infos in published.items()
                if {i.topic_type for i in infos} & set(DISPLAY_MESSAGE_TYPES.values())}
    assert drawable == {d.topic for d in shown}
    assert drawable == {"/sim_markers", "/planner_markers", "/predictor_markers",
                        "/planned_path", "/reference_path", "/ego_odom"}
    # The TF display's frames: sim_node's map -> ego on /tf.
    assert {i.topic_type for i in published["/tf"]} == {TF_MESSAGE_TYPE}


def test_the_fixed_frame_is_the_nodes_frame(stack_publishers) -> None:
    _, (sim, planner, predictor) = stack_publishers
    frames = {sim.config.frame_id, planner.config.node.frame_id, predictor.config.frame_id}
    assert frames == {global_options(load())["Fixed Frame"]} == {"map"}
