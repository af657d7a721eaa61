"""The monitor of a running stack (or several namespaced ones): what the demo and ``iann-mppi
multi`` watch while their episodes run (statuses, diagnostics, subscriptions, readiness, the
optional PredictBatch probe)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from iann_mppi_ros.tools.stack.processes import namespaced, planner_outputs_ready


class Monitor:
    """This process's window on a run: episode status, diagnostics, graph readiness, per stack.

    ``namespaces``: the stacks watched (``""``: the root, the demo's one stack; ``/car1``, ...:
    ``iann-mppi multi``'s). ``service_name`` (None: no predictor service, the stacks predict in
    process): the PredictBatch service probed for readiness and warm-up."""

    def __init__(self, context: Any, service_name: str | None = "predict_batch",
                 namespaces: Sequence[str] = ("",), node_name: str = "demo_monitor") -> None:
        import rclpy
        from iann_mppi_msgs.msg import EpisodeStatus, PlannerDiagnostics, TrafficState
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from iann_mppi_ros.ros.service_predictor import ServicePolicy, ServicePredictor

        self.node = rclpy.create_node(node_name, context=context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.namespaces = tuple(namespaces)
        self.statuses_by_namespace: dict[str, list[Any]] = {ns: [] for ns in self.namespaces}
        self.diagnostics_by_namespace: dict[str, list[Any]] = {ns: [] for ns in self.namespaces}
        self.states_seen = 0
        for ns in self.namespaces:
            self.node.create_subscription(EpisodeStatus, namespaced(ns, "episode_status"),
                                          self.statuses_by_namespace[ns].append, qos)
            self.node.create_subscription(PlannerDiagnostics,
                                          namespaced(ns, "planner_diagnostics"),
                                          self.diagnostics_by_namespace[ns].append, qos)
            # A traffic_state subscriber of its own: sim_node counts it among
            # ``min_subscribers``, so step 0 waits until this process is discovered too.
            # Without it the episode could start before the monitor's other subscriptions are
            # matched and the first statuses and commands would be lost (seen on CI: 3-7
            # leading commands missing).
            self.node.create_subscription(TrafficState, namespaced(ns, "traffic_state"),
                                          self._count_state, qos)
        # The first stack's, by their old names (the demo's one stack).
        self.statuses = self.statuses_by_namespace[self.namespaces[0]]
        self.diagnostics = self.diagnostics_by_namespace[self.namespaces[0]]
        # The warm-up probes wait (a liveness limit of 30 s), as a lockstep planner does.
        self.predictor = None if service_name is None else ServicePredictor(
            self.node.resolve_service_name(service_name), context=context,
            node_name=f"{node_name}_probe", policy=ServicePolicy("wait", 30.0))
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_once(self, timeout_s: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def _count_state(self, _msg: Any) -> None:
        self.states_seen += 1

    def ready(self, state_subscribers: int, recorded: bool = False) -> bool:
        """In every watched namespace: ``state_subscribers`` traffic_state subscribers besides
        this monitor and the planner's outputs published (with ``recorded``, and subscribed by
        the recorder); and the predictor's service, when there is one."""
        for ns in self.namespaces:
            topic = namespaced(ns, "traffic_state")
            if not (self.node.count_subscribers(topic) >= state_subscribers + 1
                    and planner_outputs_ready(self.node, ns, recorded=recorded)):
                return False
        return self.predictor is None or self.predictor.service_is_ready()

    def close(self) -> None:
        if self.predictor is not None:
            self.predictor.close()
        self.executor.shutdown()
        self.node.destroy_node()
