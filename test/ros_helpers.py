"""Helpers for the node tests: a scripted simulator peer, spinning, small planner parameters."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from iann_mppi_msgs.msg import (
    ControlCommand,
    PlannerDiagnostics,
    PredictedTrajectories,
    TrafficState,
)
from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg
from nav_msgs.msg import Path
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import MarkerArray

from sim_node import messages

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Small but real: K = 64 keeps a planning step around a millisecond or two on this CPU.
SMALL_PLANNER = {
    "planner.device": "cpu",
    "planner.sampling.num_samples": 64,
    "planner.sampling.samples_per_spline": 8,
    "node.marker_samples": 5,
    "node.torch_threads": 0,  # leave the test process's torch threads alone
    "predictor.model": "cv",  # node plumbing tests: the cheapest predictor, stated explicitly
}


def parameters(values: dict) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in values.items()]


def spin_until(executor: Executor, done: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    return done()


class Peer(Node):
    """Plays the simulator side: publishes road and states, records the planner's outputs."""

    def __init__(self, context, name: str = "test_peer") -> None:
        super().__init__(name, context=context)
        self.road_pub = self.create_publisher(RoadGeometryMsg, "road_geometry", LATCHED)
        self.state_pub = self.create_publisher(TrafficState, "traffic_state", RELIABLE)
        self.commands: list[ControlCommand] = []
        self.diagnostics: list[PlannerDiagnostics] = []
        self.paths: list[Path] = []
        self.markers: list[MarkerArray] = []
        self.predictions: list[PredictedTrajectories] = []
        self.create_subscription(ControlCommand, "control_command", self.commands.append,
                                 RELIABLE)
        self.create_subscription(PlannerDiagnostics, "planner_diagnostics",
                                 self.diagnostics.append, RELIABLE)
        self.create_subscription(Path, "planned_path", self.paths.append, RELIABLE)
        self.create_subscription(MarkerArray, "planner_markers", self.markers.append, RELIABLE)
        self.create_subscription(PredictedTrajectories, "predicted_trajectories",
                                 self.predictions.append, RELIABLE)

    def publish_road(self, road, reference_speed: float) -> None:
        self.road_pub.publish(messages.road_geometry(road, 0.0, "map", reference_speed))

    def publish_state(self, obs) -> TrafficState:
        msg = messages.traffic_state(obs, 0.3 * obs.step, "map")
        self.state_pub.publish(msg)
        return msg

    def commands_for(self, step: int) -> list[ControlCommand]:
        return [c for c in self.commands if c.step == step]

    def wait_for_subscribers(self, executor: Executor, count: int = 1,
                             timeout_s: float = 10.0) -> None:
        assert spin_until(executor, lambda: self.state_pub.get_subscription_count() >= count
                          and self.road_pub.get_subscription_count() >= count, timeout_s)


class BackgroundSpin:
    """Spin ``executor`` in a thread (a second 'process' side inside the test process)."""

    def __init__(self, executor: Executor) -> None:
        self.executor = executor
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.02)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.executor.shutdown()


class DelayedProxy:
    """Serves PredictBatch as ``serve_as`` and forwards each request to the real predictor at
    ``forward_to``, holding the i-th answer back ``delays_s[i]`` seconds (later ones: none): a
    slow but correct predictor. Spins in its own thread; ``answered`` counts the answers."""

    def __init__(self, context, serve_as: str, forward_to: str, delays_s: list[float]) -> None:
        from iann_mppi_msgs.srv import PredictBatch
        from rclpy.executors import SingleThreadedExecutor

        from iann_mppi_ros.ros.service_predictor import ServicePolicy, ServicePredictor

        self.delays_s = list(delays_s)
        self.answered = 0
        self.node = Node("delayed_proxy", context=context)
        self.forward = ServicePredictor(forward_to, context=context,
                                        node_name="delayed_proxy_client",
                                        policy=ServicePolicy("wait", 30.0))
        self.node.create_service(PredictBatch, serve_as, self._handle)
        self.spin = BackgroundSpin(SingleThreadedExecutor(context=context))
        self.spin.executor.add_node(self.node)

    def _handle(self, request, response):
        answer = self.forward.call(request)
        if self.answered < len(self.delays_s):
            time.sleep(self.delays_s[self.answered])
        self.answered += 1
        return answer

    def close(self) -> None:
        self.spin.stop()
        self.forward.close()
        self.node.destroy_node()


# The scenario's 24 platoon vehicles (+ the optional lead): a planner that must accept them all.
MAX_SCENARIO_VEHICLES = 25


class Spy:
    """Stands in for a publisher: keeps what the node publishes."""

    def __init__(self) -> None:
        self.messages: list = []

    def publish(self, msg) -> None:
        self.messages.append(msg)


def spied_planner(ros_context):
    """A small planner_node with the road of episode 0 received and its command publisher
    replaced by a Spy: ``(node, world, obs)``, closed after the ``yield``."""
    from iann_mppi_ros.nodes.planner_node import PlannerNode
    from sim_node.config import SimConfig
    from sim_node.world import TrafficWorld

    node = PlannerNode(context=ros_context, use_global_arguments=False,
                       parameter_overrides=parameters({**SMALL_PLANNER,
                                                       "node.max_vehicles": MAX_SCENARIO_VEHICLES}))
    world = TrafficWorld(SimConfig())
    obs = world.reset(0, "probabilistic")
    node._on_road(messages.road_geometry(world.road, 0.0, "map", obs.reference_speed))
    node.command_pub = Spy()
    yield node, world, obs
    node.close()
    node.destroy_node()
