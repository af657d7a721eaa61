"""Timers on the steady clock, for the nodes' own pacing and liveness limits.

Those are wall-clock by design (README: "the wall clock enters only as liveness limits"), so
they must not follow ``use_sim_time``: a ROS-time timer does not fire before the first
``/clock`` message, and sim_node is the one that publishes ``/clock`` (it would wait for
itself forever). Message stamps still come from the node's clock, i.e. simulated time.
"""

from __future__ import annotations

from collections.abc import Callable

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.timer import Timer


def steady_timer(node: Node, period_s: float, callback: Callable[[], None]) -> Timer:
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))
