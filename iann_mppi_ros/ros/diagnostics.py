"""``/diagnostics`` (diagnostic_msgs/DiagnosticArray) from a node's health checks.

The checks themselves are ROS-free (:mod:`iann_mppi_ros.core.health`); this publishes them as
diagnostic_updater does: one DiagnosticStatus per check, named ``<node>: <check>`` with the
node's fully qualified name (``planner_node: predictor``, ``car1/planner_node: predictor``),
on the absolute ``/diagnostics`` topic that diagnostic_aggregator and Foxglove read. A node
publishes every ``period_s`` on its steady clock and, through :meth:`publish_if_changed`,
at once when a check's level differs from the last published one (a node calls it after
each step, so a failure shows within the step that saw it). A managed node creates it in
configure, inactive, and switches it with :meth:`set_active` in activate / deactivate: while
inactive every check is published as a WARN saying so (``core.health.while_inactive``);
cleanup closes it (:meth:`close`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from iann_mppi_ros.core.health import HealthCheck, while_inactive
from iann_mppi_ros.core.qos import TopicQos
from iann_mppi_ros.ros.clock import steady_timer
from iann_mppi_ros.ros.qos import publisher_events, qos_profile

DIAGNOSTICS_TOPIC = "/diagnostics"


def status_prefix(node: Node) -> str:
    """``planner_node`` at the root, ``car1/planner_node`` under ``/car1``."""
    return node.get_fully_qualified_name().lstrip("/")


def diagnostic_status(check: HealthCheck, prefix: str, hardware_id: str = "") -> DiagnosticStatus:
    return DiagnosticStatus(level=bytes([check.level]), name=f"{prefix}: {check.name}",
                            message=check.message, hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=v) for k, v in check.values])


def diagnostic_array(checks: Sequence[HealthCheck], prefix: str, stamp) -> DiagnosticArray:
    array = DiagnosticArray(status=[diagnostic_status(c, prefix) for c in checks])
    array.header.stamp = stamp
    return array


class DiagnosticsPublisher:
    """Publishes ``checks(now)`` on ``/diagnostics`` every ``period_s`` and on level changes.
    ``checks`` gets the steady clock's time (``time.monotonic``)."""

    def __init__(self, node: Node, checks: Callable[[float], list[HealthCheck]],
                 period_s: float, qos: TopicQos, qos_key: str = "qos.diagnostics",
                 active: bool = True) -> None:
        self._node = node
        self.active = active
        self._checks = checks
        self._prefix = status_prefix(node)
        self._levels: tuple[tuple[str, int], ...] | None = None
        self.published = 0
        self._pub = node.create_publisher(
            DiagnosticArray, DIAGNOSTICS_TOPIC, qos_profile(qos),
            event_callbacks=publisher_events(DIAGNOSTICS_TOPIC, qos, qos_key, node.get_logger()))
        self._timer = steady_timer(node, period_s, self.publish)

    def set_active(self, active: bool, publish: bool = True) -> None:
        """The node's lifecycle state changed: publish at once in the new mode (not when the
        process ends: ``publish`` false). The next :meth:`publish_if_changed` publishes too
        (a node's first step after activate), for the subscribers that matched only after."""
        self.active = active
        if publish:
            self.publish()
        self._levels = None

    def close(self) -> None:
        """Stop publishing (a managed node's cleanup)."""
        self._node.destroy_timer(self._timer)
        self._node.destroy_publisher(self._pub)

    def current_checks(self) -> list[HealthCheck]:
        checks = self._checks(time.monotonic())
        return checks if self.active else while_inactive(checks)

    def publish(self) -> list[HealthCheck]:
        """Publish the checks now (the timer's call); returns them."""
        checks = self.current_checks()
        self._send(checks)
        return checks

    def publish_if_changed(self) -> None:
        """Publish now when any level differs from the last published one."""
        checks = self.current_checks()
        if tuple((c.name, c.level) for c in checks) != self._levels:
            self._send(checks)

    def _send(self, checks: list[HealthCheck]) -> None:
        self._levels = tuple((c.name, c.level) for c in checks)
        self._pub.publish(diagnostic_array(checks, self._prefix,
                                           self._node.get_clock().now().to_msg()))
        self.published += 1
