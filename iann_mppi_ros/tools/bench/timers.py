"""Timers shared by the benchmarks (``iann-mppi bench``, its sweep, ``bench-ros`` and the A/B
scripts in docs/benchmarks): observations from closed-loop episodes, our planning step and the
pytorch-mppi peer timed per observation, taking turns, and their summaries."""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch

from iann_mppi_ros.core.bicycle_model import BicycleParams, bicycle_step
from iann_mppi_ros.core.observation import Observation
from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import PlannerConfig
from sim_node.config import SimConfig
from sim_node.world import TrafficWorld


def collect_observations(config: PlannerConfig, count: int, seed: int = 0) -> list[Observation]:
    """Observations along closed-loop episodes (CV planner driving), restarting on episode end."""
    world = TrafficWorld(SimConfig())
    planner = IannMppiPlanner(config)
    observations: list[Observation] = []
    while len(observations) < count:
        obs = world.reset(seed, "probabilistic")
        planner.reset(seed)
        status = world.status
        while not status.done and len(observations) < count:
            observations.append(obs)
            result = planner.plan(obs)
            obs, status = world.step((result.steering, result.acceleration))
        seed += 1
    return observations


class PlannerTimer:
    """Times one planner over a sequence of observations (its warm start carries over).

    Each call returns the wall times [ms] of ``planner.plan`` (the planning step, up to the
    command) and of the same step with the executed plan's evaluation (the diagnostics a node
    publishes after the command, ``PlanResult.evaluation``)."""

    def __init__(self, planner: IannMppiPlanner) -> None:
        self.planner = planner
        planner.reset()

    def __call__(self, obs: Observation) -> tuple[float, float]:
        start = time.perf_counter()
        result = self.planner.plan(obs)
        if self.planner.device.type == "cuda":
            torch.cuda.synchronize(self.planner.device)
        planned = time.perf_counter()
        _ = result.evaluation
        done = time.perf_counter()
        return 1e3 * (planned - start), 1e3 * (done - start)


def make_peer(config: PlannerConfig, device: torch.device, obs: Observation):
    """pytorch_mppi.MPPI with our dynamics and non-risk running cost. State: [x, y, psi, v,
    u_{t-1}, u_t] so the running cost sees consecutive controls for the rate terms."""
    from pytorch_mppi import MPPI

    bicycle: BicycleParams = config.bicycle
    cost = config.cost
    w = cost.weights
    road = obs.road
    lanes = torch.tensor(road.lane_centers_y, device=device)
    ego_half_width = 0.5 * config.ego_width
    goal = {"x": 0.0, "y": float(road.lane_centers_y[road.target_lane]),
            "v": float(obs.reference_speed)}

    def dynamics(state: torch.Tensor, u: torch.Tensor, t: int) -> torch.Tensor:
        nxt = bicycle_step(state[:, :4], u, config.dt, bicycle)
        return torch.cat([nxt, state[:, 6:8], u], 1)

    def running_cost(state: torch.Tensor, u: torch.Tensor, t: int) -> torch.Tensor:
        x, y, v = state[:, 0], state[:, 1], state[:, 3]
        c = w.goal_x * ((x - goal["x"]) ** 2 >= cost.goal_epsilon_x).to(x)
        c = c + w.goal_y * ((y - goal["y"]) ** 2 >= cost.goal_epsilon_y).to(x)
        c = c + w.lane_centering * (y[:, None] - lanes).abs().amin(1) ** 2
        c = c + w.velocity * (goal["v"] - v) ** 2
        c = c + w.steering * u[:, 0] ** 2 + w.acceleration * u[:, 1] ** 2
        if t > 0:
            c = c + w.steering_rate * (state[:, 4] - u[:, 0]) ** 2
            c = c + w.jerk * (state[:, 5] - u[:, 1]) ** 2
        d_low, d_high = y - road.boundary_low_y, y - road.boundary_high_y
        c = c + w.road_boundary * (torch.log1p(torch.exp(-d_low ** 2))
                                   + torch.log1p(torch.exp(-d_high ** 2)))
        below = torch.clamp(road.boundary_low_y - (y - ego_half_width), min=0.0)
        above = torch.clamp((y + ego_half_width) - road.boundary_high_y, min=0.0)
        return c + w.off_road * (below ** 2 + above ** 2)

    s = config.sampling
    peer = MPPI(
        dynamics, running_cost, nx=8,
        noise_sigma=torch.diag(torch.tensor(s.noise_var)),
        num_samples=s.num_samples, horizon=config.horizon, device=device,
        lambda_=config.temperature,
        u_min=torch.tensor([config.steering_min, config.accel_min], device=device),
        u_max=torch.tensor([config.steering_max, config.accel_max], device=device),
        step_dependent_dynamics=True,
    )
    return peer, goal


class PeerTimer:
    """Times ``pytorch_mppi.MPPI.command`` per observation (warm start carries over)."""

    def __init__(self, config: PlannerConfig, device: torch.device, first: Observation,
                 inference_mode: bool = False) -> None:
        self.config = config
        self.device = device
        self.inference_mode = inference_mode
        self.peer, self.goal = make_peer(config, device, first)

    def __call__(self, obs: Observation) -> float:
        ego = obs.ego_state
        self.goal["x"] = float(ego[0]) + obs.reference_speed * self.config.horizon * self.config.dt
        state = torch.tensor([*ego, 0.0, 0.0, 0.0, 0.0], dtype=torch.float32, device=self.device)
        start = time.perf_counter()
        with torch.inference_mode(self.inference_mode):
            action = self.peer.command(state)
            float(action[0])  # forces completion on any device
        return 1e3 * (time.perf_counter() - start)


def interleaved(timers: list, observations: list[Observation], warmup: int) -> list[list]:
    """Each timer on each observation, taking turns per observation (the first turn rotates),
    so that a noisy neighbour slows all contenders alike: the ratios of their medians are
    then robust on a shared machine. Returns each timer's results after ``warmup``."""
    results: list[list] = [[] for _ in timers]
    for i, obs in enumerate(observations):
        for j in range(len(timers)):
            turn = (i + j) % len(timers)
            value = timers[turn](obs)
            if i >= warmup:
                results[turn].append(value)
    return results


def summarize_planner(times: list[tuple[float, float]]) -> dict[str, object]:
    """:func:`summarize` of a :class:`PlannerTimer`'s planning steps, with the same summary of
    the steps with diagnostics under ``"with_diagnostics"``."""
    return {**summarize([t[0] for t in times]),
            "with_diagnostics": summarize([t[1] for t in times])}


def summarize(times: list[float]) -> dict[str, float]:
    return {"median_ms": statistics.median(times), "p95_ms": float(np.percentile(times, 95)),
            "steps": len(times)}
