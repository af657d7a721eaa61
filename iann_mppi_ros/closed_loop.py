"""Headless closed loop: the planner drives the simulator's ego, no ROS transport.

The same planner and simulator code the nodes run; used by ``iann-mppi demo --headless``, the
benchmark and the Monte Carlo evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from iann_mppi_ros.core.planner import IannMppiPlanner
from sim_node.metrics import EpisodeLog, EpisodeMetrics
from sim_node.world import EpisodeStatus, TrafficWorld


@dataclass
class EpisodeResult:
    metrics: EpisodeMetrics
    status: EpisodeStatus
    log: EpisodeLog
    plan_times_ms: list[float] = field(default_factory=list)

    @property
    def mean_plan_time_ms(self) -> float:
        return float(np.mean(self.plan_times_ms)) if self.plan_times_ms else float("nan")


def run_episode(
    world: TrafficWorld, planner: IannMppiPlanner, seed: int, behavior: str,
    max_steps: int | None = None,
) -> EpisodeResult:
    """Reset both with ``seed`` and run one episode to its end (or ``max_steps``)."""
    obs = world.reset(seed, behavior)
    planner.reset(seed)
    times: list[float] = []
    status = world.status
    steps = 0
    while not status.done and (max_steps is None or steps < max_steps):
        result = planner.plan(obs)
        times.append(result.solve_time_ms)
        world.record_planning_cost(result.planning_cost)
        obs, status = world.step((result.steering, result.acceleration))
        steps += 1
    return EpisodeResult(world.metrics(), status, world.log, times)
