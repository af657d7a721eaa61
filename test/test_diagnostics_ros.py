"""/diagnostics and the qos.* parameters over ROS: real nodes paired in process.

- a killed predictor is an ERROR of ``planner_node: predictor`` on /diagnostics before the next
  state goes out (within the planning step that saw it); rejected states WARN, three braking
  fallbacks in a row an ERROR, a planned step OK again; predictor_node's and sim_node's own
  checks are published (a failed request, a lockstep wait);
- every qos.<topic> option reaches its endpoint (reliability, durability, history, depth), a
  bad value stops the node naming the key, and one key changed keeps the topic's other
  defaults (road_geometry stays transient local);
- a best-effort (sensor-data) traffic_state publisher: by default an ERROR naming
  qos.traffic_state.reliability (and no command); with ``best_effort`` planned commands;
- planned_path is latched: a subscriber that joins later gets the last plan;
- a managed planner's /diagnostics follow its lifecycle: none before configure, every check a
  WARN while inactive, the live checks while active, none after cleanup.
"""

from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("diagnostic_msgs.msg")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from iann_mppi_msgs.msg import ControlCommand, TrafficState  # noqa: E402
from iann_mppi_msgs.srv import PredictBatch  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from ros_helpers import SMALL_PLANNER, BackgroundSpin, Peer, parameters, spin_until  # noqa: E402

from iann_mppi_ros.core.config import ConfigError  # noqa: E402
from iann_mppi_ros.core.health import ERROR, OK, WARN  # noqa: E402
from iann_mppi_ros.nodes.planner_node import PlannerNode  # noqa: E402
from iann_mppi_ros.nodes.predictor_node import PredictorNode  # noqa: E402
from iann_mppi_ros.ros.lifecycle import SUCCESS  # noqa: E402
from sim_node import messages  # noqa: E402
from sim_node.config import SimConfig  # noqa: E402
from sim_node.node import SimNode  # noqa: E402
from sim_node.world import TrafficWorld  # noqa: E402

PREDICTOR_FALLBACK = ControlCommand.STATUS_FALLBACK_PREDICTOR


class DiagnosticsListener(Node):
    """Collects /diagnostics; ``latest(name)`` is the newest status of that name."""

    def __init__(self, context) -> None:
        super().__init__("diagnostics_listener", context=context)
        self.arrays: list[DiagnosticArray] = []
        self.create_subscription(DiagnosticArray, "/diagnostics", self.arrays.append,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def statuses(self, name: str) -> list:
        return [s for a in self.arrays for s in a.status if s.name == name]

    def latest(self, name: str):
        found = self.statuses(name)
        return found[-1] if found else None


def level(status) -> int:
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


def values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _step(world, peer, executor, state) -> ControlCommand:
    obs = state["obs"]
    peer.publish_state(obs)
    assert spin_until(executor, lambda s=obs.step: peer.commands_for(s), 15.0), obs.step
    command = peer.commands_for(obs.step)[-1]
    state["obs"], _ = world.step((command.steering_angle, command.acceleration))
    return command


def test_a_killed_predictor_is_an_error_on_diagnostics_within_the_step(ros_context) -> None:
    predictor = PredictorNode(context=ros_context, use_global_arguments=False,
                              parameter_overrides=parameters({
                                  "model": "cv", "warmup_requests": 0,
                                  "diagnostics.answer_warn_ms": 30000.0,
                                  "diagnostics.answer_error_ms": 60000.0}))
    predictor_spin = BackgroundSpin(SingleThreadedExecutor(context=ros_context))
    predictor_spin.executor.add_node(predictor)
    planner = PlannerNode(context=ros_context, use_global_arguments=False,
                          parameter_overrides=parameters({
                              **SMALL_PLANNER, "predictor.mode": "service",
                              "predictor.lockstep_timeout_s": 1.0,
                              # levels by failures only, never by how fast this machine is
                              "diagnostics.predictor_answer_warn_ms": 30000.0,
                              "diagnostics.predictor_answer_error_ms": 60000.0}))
    peer, listener = Peer(ros_context), DiagnosticsListener(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (planner, peer, listener):
        executor.add_node(node)
    killed = False
    try:
        peer.wait_for_subscribers(executor, count=2)
        assert spin_until(executor, lambda: planner._service.service_is_ready(), 10.0)
        world = TrafficWorld(SimConfig())
        state = {"obs": world.reset(0, "probabilistic")}
        peer.publish_road(world.road, state["obs"].reference_speed)
        limit = time.monotonic() + 10.0
        while predictor.road is None and time.monotonic() < limit:
            time.sleep(0.01)
        answered = [_step(world, peer, executor, state) for _ in range(3)]
        assert [c.status for c in answered] == [0, 0, 0], [c.status_text for c in answered]
        # predictor_node's own checks reach /diagnostics too (its period, 1 s)
        assert spin_until(executor, lambda: listener.latest("predictor_node: service"), 5.0)
        service = listener.latest("predictor_node: service")
        assert level(service) == OK and int(values(service)["requests"]) >= 3
        before = listener.latest("planner_node: predictor")
        assert before is not None and level(before) == OK
        assert values(before)["predictor"] == "service"

        predictor_spin.stop()
        predictor.destroy_node()
        killed = True
        command = _step(world, peer, executor, state)  # the step that finds it gone
        assert command.status == PREDICTOR_FALLBACK
        # Before the next state is sent: the ERROR was published right after the command.
        step = str(command.step)

        def error_seen() -> bool:
            planning = listener.latest("planner_node: planning")
            predicted = listener.latest("planner_node: predictor")
            return (predicted is not None and level(predicted) == ERROR
                    and planning is not None and values(planning)["step"] == step)

        assert spin_until(executor, error_seen, 2.0)
        error = listener.latest("planner_node: predictor")
        assert "constant velocity" in error.message
        assert (values(error)["failures"], values(error)["timeouts"]) == ("1", "1")
        fallback = listener.latest("planner_node: fallback")
        assert level(fallback) == WARN and values(fallback)["state"] == "predictor"
    finally:
        if not killed:
            predictor_spin.stop()
            predictor.destroy_node()
        executor.shutdown()
        planner.close()
        for node in (planner, peer, listener):
            node.destroy_node()


def test_rejected_states_warn_then_the_braking_fallback_is_an_error(ros_context) -> None:
    """NaN states: each one rejected (inputs WARN) and answered by the invalid-input fallback
    (fallback WARN, ERROR from diagnostics.fallback_error_steps = 3 in a row); a good state
    afterwards: fallback OK again at once, the rejections still WARN within the window."""
    planner = _make("planner", ros_context, {})
    peer, listener = Peer(ros_context), DiagnosticsListener(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (planner, peer, listener):
        executor.add_node(node)
    try:
        peer.wait_for_subscribers(executor)
        world = TrafficWorld(SimConfig())
        obs = world.reset(0, "probabilistic")
        peer.publish_road(world.road, obs.reference_speed)
        peer.publish_state(obs)
        assert spin_until(executor, lambda: peer.commands_for(0), 10.0)
        fallback_levels = []
        for step in (1, 2, 3):
            obs, _ = world.step((0.0, 0.0))
            bad = messages.traffic_state(obs, 0.3 * obs.step, "map")
            bad.ego.x = float("nan")
            peer.state_pub.publish(bad)
            assert spin_until(executor, lambda s=step: peer.commands_for(s), 10.0)
            assert spin_until(executor, lambda s=step: (f := listener.latest(
                "planner_node: fallback")) is not None and values(f)["consecutive"] == str(s),
                5.0), step
            fallback_levels.append(level(listener.latest("planner_node: fallback")))
        assert fallback_levels == [WARN, WARN, ERROR]
        fallback = listener.latest("planner_node: fallback")
        assert values(fallback)["state"] == "invalid_input" and "rejected input" in \
            values(fallback)["reason"]
        inputs = listener.latest("planner_node: inputs")
        assert level(inputs) == WARN and values(inputs)["rejected_recent"] == "3"
        obs, _ = world.step((0.0, 0.0))
        peer.publish_state(obs)  # a good one: the history restarts from it, planned
        assert spin_until(executor, lambda: peer.commands_for(obs.step), 10.0)
        assert peer.commands_for(obs.step)[-1].status == ControlCommand.STATUS_OK
        assert spin_until(executor, lambda: level(listener.latest(
            "planner_node: fallback")) == OK, 5.0)
        assert level(listener.latest("planner_node: inputs")) == WARN  # still in the window
    finally:
        executor.shutdown()
        planner.close()
        for node in (planner, peer, listener):
            node.destroy_node()


def test_a_failed_request_shows_on_the_predictor_nodes_diagnostics(ros_context) -> None:
    predictor = PredictorNode(context=ros_context, use_global_arguments=False,
                              parameter_overrides=parameters({"model": "cv",
                                                              "warmup_requests": 0}))
    client_node = rclpy.create_node("bad_client", context=ros_context)
    client = client_node.create_client(PredictBatch, "predict_batch")
    listener = DiagnosticsListener(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (predictor, client_node, listener):
        executor.add_node(node)
    try:
        assert spin_until(executor, client.service_is_ready, 10.0)
        request = PredictBatch.Request(step=5)  # no candidates: a bad request
        future = client.call_async(request)
        assert spin_until(executor, future.done, 10.0)
        assert not future.result().success
        assert spin_until(executor, lambda: (s := listener.latest("predictor_node: service"))
                          is not None and level(s) == WARN, 5.0)
        service = listener.latest("predictor_node: service")
        assert values(service)["failed"] == "1" and values(service)["last_failure"]
        queue = listener.latest("predictor_node: queue")
        assert level(queue) == OK and values(queue)["pending"] == "0"
    finally:
        executor.shutdown()
        for node in (predictor, client_node, listener):
            node.destroy_node()


def test_sim_node_reports_a_lockstep_wait_for_the_command(ros_context) -> None:
    """No planner answers: the wait grows past command_wait_warn_s, then _error_s."""
    sim = SimNode(context=ros_context, use_global_arguments=False,
                  parameter_overrides=parameters({
                      "wait_for_peers_s": 0.0, "diagnostics.period_s": 0.1,
                      "diagnostics.command_wait_warn_s": 0.3,
                      "diagnostics.command_wait_error_s": 0.8}))
    listener = DiagnosticsListener(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (sim, listener):
        executor.add_node(node)
    try:
        name = "sim_node: stepping"
        assert spin_until(executor, lambda: (s := listener.latest(name)) is not None
                          and level(s) == ERROR, 10.0)
        levels = [level(s) for s in listener.statuses(name)]
        assert WARN in levels and levels.index(WARN) < levels.index(ERROR)
        stepping = listener.latest(name)
        assert float(values(stepping)["command_wait_s"]) >= 0.8
        assert values(stepping)["mode"] == "lockstep" and values(stepping)["steps"] == "0"
    finally:
        executor.shutdown()
        for node in (sim, listener):
            node.destroy_node()


# -- QoS -------------------------------------------------------------------------------------
NON_DEFAULT = {"reliability": "best_effort", "durability": "transient_local",
               "history": "keep_last", "depth": 3}
KEEP_ALL = {"reliability": "reliable", "durability": "volatile", "history": "keep_all"}


def endpoint_qos(node: Node) -> dict[str, QoSProfile]:
    found = {p.topic_name: p.qos_profile for p in node.publishers}
    found.update({s.topic_name: s.qos_profile for s in node.subscriptions})
    return found


def qos_overrides(topics: list[str], settings: dict) -> dict:
    return {f"qos.{topic}.{key}": value for topic in topics for key, value in settings.items()}


def assert_profile(profile: QoSProfile, settings: dict) -> None:
    assert profile.reliability == {"reliable": ReliabilityPolicy.RELIABLE,
                                   "best_effort": ReliabilityPolicy.BEST_EFFORT}[
        settings["reliability"]]
    assert profile.durability == {"volatile": DurabilityPolicy.VOLATILE,
                                  "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}[
        settings["durability"]]
    if settings["history"] == "keep_all":
        assert profile.history == HistoryPolicy.KEEP_ALL
    else:
        assert profile.history == HistoryPolicy.KEEP_LAST and profile.depth == settings["depth"]


PLANNER_TOPICS = {"traffic_state": "/traffic_state", "road_geometry": "/road_geometry",
                  "control_command": "/control_command", "ackermann_cmd": "/ackermann_cmd",
                  "planned_path": "/planned_path", "planner_diagnostics": "/planner_diagnostics",
                  "planner_markers": "/planner_markers", "diagnostics": "/diagnostics",
                  "speed_limit": "/speed_limit"}
PREDICTOR_TOPICS = {"traffic_state": "/traffic_state", "road_geometry": "/road_geometry",
                    "planned_path": "/planned_path",
                    "predicted_trajectories": "/predicted_trajectories",
                    "predictor_markers": "/predictor_markers", "diagnostics": "/diagnostics"}
SIM_TOPICS = {"control_command": "/control_command", "clock": "/clock", "tf": "/tf",
              "traffic_state": "/traffic_state", "road_geometry": "/road_geometry",
              "episode_status": "/episode_status", "ego_odom": "/ego_odom",
              "sim_markers": "/sim_markers", "applied_command": "/applied_command",
              "diagnostics": "/diagnostics"}


def _make(kind: str, ros_context, overrides: dict) -> Node:
    if kind == "planner":
        return PlannerNode(context=ros_context, use_global_arguments=False,
                           parameter_overrides=parameters({**SMALL_PLANNER,
                                                           "node.publish_ackermann": True,
                                                           **overrides}))
    if kind == "predictor":
        return PredictorNode(context=ros_context, use_global_arguments=False,
                             parameter_overrides=parameters({"model": "cv",
                                                             "warmup_requests": 0, **overrides}))
    return SimNode(context=ros_context, use_global_arguments=False,
                   parameter_overrides=parameters({"wait_for_peers_s": 30.0, **overrides}))


@pytest.mark.parametrize("settings", [NON_DEFAULT, KEEP_ALL], ids=["best_effort_latched_3",
                                                                   "keep_all"])
@pytest.mark.parametrize(("kind", "topics"), [("planner", PLANNER_TOPICS),
                                              ("predictor", PREDICTOR_TOPICS),
                                              ("sim", SIM_TOPICS)])
def test_every_qos_option_reaches_its_endpoint(ros_context, kind, topics, settings) -> None:
    node = _make(kind, ros_context, qos_overrides(list(topics), settings))
    try:
        found = endpoint_qos(node)
        for key, topic in topics.items():
            assert topic in found, (key, sorted(found))
            assert_profile(found[topic], settings)
        assert node.describe_parameter(f"qos.{next(iter(topics))}.depth").read_only
    finally:
        node.destroy_node()


def test_planner_odometry_input_qos(ros_context) -> None:
    node = _make("planner", ros_context, {
        "node.input": "odometry", "road.lane_centers_y": [0.0, 4.0],
        **qos_overrides(["ego_odom"], NON_DEFAULT)})
    try:
        assert_profile(endpoint_qos(node)["/ego_odom"], NON_DEFAULT)
    finally:
        node.destroy_node()


def test_qos_defaults_are_todays_and_one_key_keeps_the_topics_others(ros_context) -> None:
    node = _make("planner", ros_context, {"qos.road_geometry.depth": 4})
    try:
        found = endpoint_qos(node)
        assert_profile(found["/road_geometry"], {"reliability": "reliable", "history": "keep_last",
                                                 "durability": "transient_local", "depth": 4})
        for topic in ("/traffic_state", "/control_command", "/planner_diagnostics"):
            assert_profile(found[topic], {"reliability": "reliable", "durability": "volatile",
                                          "history": "keep_last", "depth": 10})
        assert_profile(found["/planned_path"], {"reliability": "reliable", "depth": 10,
                                                "durability": "transient_local",
                                                "history": "keep_last"})
    finally:
        node.destroy_node()


@pytest.mark.parametrize(("key", "value", "named"), [
    ("qos.traffic_state.reliability", "sometimes", "qos.traffic_state.reliability"),
    ("qos.planned_path.depth", 0, "qos.planned_path.depth"),
    ("qos.control_command.history", "keep_some", "qos.control_command.history"),
    ("qos.no_such_topic.depth", 3, "qos.no_such_topic"),  # the unknown part is named
    ("diagnostics.solve_error_fraction", 0.1, "diagnostics.solve_error_fraction")])
def test_bad_qos_and_threshold_values_stop_the_planner_naming_the_key(ros_context, key, value,
                                                                       named) -> None:
    with pytest.raises(ConfigError) as err:
        _make("planner", ros_context, {key: value})
    assert err.value.key == named


class SensorPublisher(Node):
    """A sensor-data style (best-effort) traffic_state publisher, with the latched road."""

    def __init__(self, context) -> None:
        super().__init__("sensor_peer", context=context)
        self.state_pub = self.create_publisher(TrafficState, "traffic_state", QoSProfile(
            depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.road_pub = self.create_publisher(
            type(messages.road_geometry(TrafficWorld().road, 0.0, "map", 2.5)), "road_geometry",
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.commands: list[ControlCommand] = []
        self.create_subscription(ControlCommand, "control_command", self.commands.append,
                                 QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))


@pytest.fixture
def sensor_pair(ros_context):
    """``make(overrides) -> (planner, sensor peer, listener, executor)``, torn down after."""
    made = []

    def make(overrides: dict):
        planner = _make("planner", ros_context, overrides)
        peer, listener = SensorPublisher(ros_context), DiagnosticsListener(ros_context)
        executor = SingleThreadedExecutor(context=ros_context)
        for node in (planner, peer, listener):
            executor.add_node(node)
        made.append((executor, planner, peer, listener))
        world = TrafficWorld(SimConfig())
        obs = world.reset(0, "probabilistic")
        peer.road_pub.publish(messages.road_geometry(world.road, 0.0, "map",
                                                     obs.reference_speed))
        return planner, peer, listener, executor, world, obs

    yield make
    for executor, planner, *nodes in made:
        executor.shutdown()
        planner.close()
        for node in (planner, *nodes):
            node.destroy_node()


def test_a_best_effort_traffic_state_is_an_error_naming_the_key_by_default(sensor_pair) -> None:
    _, peer, listener, executor, _, obs = sensor_pair({})

    def inputs_error() -> bool:
        inputs = listener.latest("planner_node: inputs")
        return inputs is not None and level(inputs) == ERROR

    # The middleware reports the mismatch; the planner names the key to change.
    assert spin_until(executor, inputs_error, 10.0)
    inputs = listener.latest("planner_node: inputs")
    assert "qos.traffic_state.reliability: best_effort" in inputs.message
    assert values(inputs)["incompatible_qos"] == "traffic_state"
    peer.state_pub.publish(messages.traffic_state(obs, 0.0, "map"))
    spin_until(executor, lambda: peer.commands, 1.0)
    assert peer.commands == []  # nothing arrives: no plan, no command


def test_a_best_effort_traffic_state_is_planned_with_best_effort_qos(sensor_pair) -> None:
    planner, peer, listener, executor, world, obs = sensor_pair(
        {"qos.traffic_state.reliability": "best_effort"})
    assert spin_until(executor, lambda: peer.state_pub.get_subscription_count() > 0
                      and planner.road is not None, 10.0)
    for _ in range(4):
        step = obs.step
        peer.state_pub.publish(messages.traffic_state(obs, 0.3 * step, "map"))
        assert spin_until(executor, lambda s=step: peer_commands(peer, s), 5.0), step
        command = peer_commands(peer, step)[-1]
        assert command.status == ControlCommand.STATUS_OK, command.status_text
        obs, _ = world.step((command.steering_angle, command.acceleration))
    assert spin_until(executor, lambda: listener.latest("planner_node: inputs"), 3.0)
    assert level(listener.latest("planner_node: inputs")) == OK
    assert values(listener.latest("planner_node: inputs"))["incompatible_qos"] == ""


def peer_commands(peer, step: int) -> list[ControlCommand]:
    return [c for c in peer.commands if c.step == step]


def test_planned_path_is_latched_for_a_late_subscriber(ros_context) -> None:
    planner = _make("planner", ros_context, {})
    peer = Peer(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(planner)
    executor.add_node(peer)
    late = None
    try:
        peer.wait_for_subscribers(executor)
        world = TrafficWorld(SimConfig())
        state = {"obs": world.reset(0, "probabilistic")}
        peer.publish_road(world.road, state["obs"].reference_speed)
        for _ in range(2):
            _step(world, peer, executor, state)
        assert spin_until(executor, lambda: len(peer.paths) >= 2, 5.0)
        # Joins after the plans went out; transient local: it still gets the latest ones.
        late = rclpy.create_node("late_viewer", context=ros_context)
        received: list[Path] = []
        late.create_subscription(Path, "planned_path", received.append, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        executor.add_node(late)
        assert spin_until(executor, lambda: received, 10.0)
        assert received[-1].header.stamp == peer.paths[-1].header.stamp
        assert len(received[-1].poses) == len(peer.paths[-1].poses)
    finally:
        executor.shutdown()
        planner.close()
        for node in (planner, peer, *([late] if late else [])):
            node.destroy_node()


def test_diagnostics_follow_the_lifecycle_inactive_warns_active_is_live(ros_context) -> None:
    """A managed planner: no /diagnostics before configure; inactive, every check a WARN
    saying so; active, the live checks (planning OK after a step); deactivated, WARN again at
    once; after cleanup its /diagnostics publisher is gone."""
    planner = PlannerNode(context=ros_context, use_global_arguments=False,
                          parameter_overrides=parameters({**SMALL_PLANNER,
                                                          "node.autostart": False}))
    peer, listener = Peer(ros_context), DiagnosticsListener(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (planner, peer, listener):
        executor.add_node(node)
    planning = "planner_node: planning"
    try:
        spin_until(executor, lambda: False, 0.3)
        assert listener.statuses(planning) == []  # unconfigured: nothing published
        assert planner.trigger_configure() == SUCCESS
        assert spin_until(executor, lambda: listener.latest(planning) is not None, 5.0)
        names = {s.name for s in listener.arrays[-1].status}
        assert names == {f"planner_node: {c}" for c in
                         ("planning", "fallback", "inputs", "predictor", "goal")}
        for status in listener.arrays[-1].status:
            assert level(status) == WARN and status.message.startswith("inactive")
            assert values(status)["lifecycle_state"] == "inactive"

        assert planner.trigger_activate() == SUCCESS
        peer.wait_for_subscribers(executor)
        world = TrafficWorld(SimConfig())
        state = {"obs": world.reset(0, "probabilistic")}
        peer.publish_road(world.road, state["obs"].reference_speed)
        assert _step(world, peer, executor, state).status == ControlCommand.STATUS_OK
        assert spin_until(executor, lambda: (s := listener.latest(planning)) is not None
                          and "lifecycle_state" not in values(s) and values(s)["step"] == "0",
                          5.0)

        published = planner.diagnostics.published
        assert planner.trigger_deactivate() == SUCCESS
        # published within the transition, not at the next period
        assert planner.diagnostics.published > published
        assert not planner.diagnostics.active
        assert spin_until(executor, lambda: values(listener.latest(planning)).get(
            "lifecycle_state") == "inactive", 5.0)
        assert level(listener.latest("planner_node: fallback")) == WARN

        assert peer.count_publishers("/diagnostics") == 1  # the planner's, while inactive
        assert planner.trigger_cleanup() == SUCCESS
        assert spin_until(executor, lambda: peer.count_publishers("/diagnostics") == 0, 5.0)
    finally:
        executor.shutdown()
        planner.close()
        for node in (planner, peer, listener):
            node.destroy_node()
