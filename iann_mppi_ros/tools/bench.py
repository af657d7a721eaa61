"""``iann-mppi bench``: planning-step latency per predictor, against the pytorch-mppi peer.

Times full planning steps (sampling, spline prior, rollout, prediction, cost, update, executed
plan) in one process over the observations of real simulator episodes (probabilistic IDM,
the planner in the loop), after a warm-up. The peer, ``pytorch_mppi.MPPI``, gets the same
kinematic bicycle dynamics and the same non-risk running cost (every term of J but risk, with
the steering-rate and jerk terms fed by the previous action carried in its state), the same K,
H, lambda and noise, on the same observations. ``peer_ratio`` = peer median / our median with
the constant-velocity predictor and the risk term on: ours does strictly more work.
``peer_ratio_same_work`` times our planner doing only what the peer does (no vehicles, hence
no prediction and no safety terms, no spline prior, no executed-plan evaluation).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from iann_mppi_ros.core.bicycle_model import BicycleParams, bicycle_step
from iann_mppi_ros.core.config import build_config, config_to_dict
from iann_mppi_ros.core.observation import Observation
from iann_mppi_ros.core.planner import IannMppiPlanner, resolve_device
from iann_mppi_ros.core.planner_config import PlannerConfig, load_planner_config
from iann_mppi_ros.predictors import available_predictors, make_predictor
from iann_mppi_ros.tools.paths import default_params
from iann_mppi_ros.tools.provenance import cpu_model, git_revision, utc_now
from sim_node.config import SimConfig
from sim_node.world import TrafficWorld


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="planning-step latency per predictor and vs pytorch-mppi",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=60, help="timed steps per predictor (>= 50)")
    p.add_argument("--warmup", type=int, default=5, help="untimed steps first")
    p.add_argument("--predictors", default=",".join(available_predictors()),
                   help=f"comma list from {available_predictors()}")
    p.add_argument("--device", default="cpu", choices=["auto", "cpu", "cuda"])
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    p.add_argument("--no-peer", action="store_true", help="skip the pytorch-mppi peer")
    p.add_argument("--params", type=Path, default=None, help="planner params file")
    p.add_argument("--json", type=Path, default=None, help="write results to this JSON file")
    p.set_defaults(func=run)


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


def time_planner(planner: IannMppiPlanner, observations: list[Observation],
                 warmup: int) -> tuple[list[float], list[float]]:
    """Wall times [ms] after ``warmup`` untimed observations: of ``planner.plan`` (the planning
    step, up to the command) and of the same step with the executed plan's evaluation (the
    diagnostics a node publishes after the command, ``PlanResult.evaluation``)."""
    planner.reset()
    for obs in observations[:warmup]:
        _ = planner.plan(obs).evaluation
    step_times, with_diagnostics = [], []
    for obs in observations[warmup:]:
        start = time.perf_counter()
        result = planner.plan(obs)
        if planner.device.type == "cuda":
            torch.cuda.synchronize(planner.device)
        planned = time.perf_counter()
        _ = result.evaluation
        done = time.perf_counter()
        step_times.append(1e3 * (planned - start))
        with_diagnostics.append(1e3 * (done - start))
    return step_times, with_diagnostics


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
        noise_sigma=torch.diag(torch.tensor([s.noise_steer_var, s.noise_accel_var])),
        num_samples=s.num_samples, horizon=config.horizon, device=device,
        lambda_=config.temperature,
        u_min=torch.tensor([config.steering_min, config.accel_min], device=device),
        u_max=torch.tensor([config.steering_max, config.accel_max], device=device),
        step_dependent_dynamics=True,
    )
    return peer, goal


def time_peer(config: PlannerConfig, device: torch.device, observations: list[Observation],
              warmup: int) -> list[float]:
    peer, goal = make_peer(config, device, observations[0])
    times = []
    for i, obs in enumerate(observations):
        ego = obs.ego_state
        goal["x"] = float(ego[0]) + obs.reference_speed * config.horizon * config.dt
        state = torch.tensor([*ego, 0.0, 0.0, 0.0, 0.0], dtype=torch.float32, device=device)
        start = time.perf_counter()
        action = peer.command(state)
        float(action[0])  # forces completion on any device
        if i >= warmup:
            times.append(1e3 * (time.perf_counter() - start))
    return times


def summarize(times: list[float]) -> dict[str, float]:
    return {"median_ms": statistics.median(times), "p95_ms": float(np.percentile(times, 95)),
            "steps": len(times)}


def run(args: argparse.Namespace) -> int:
    if args.steps < 50:
        raise SystemExit("--steps must be >= 50")
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    config = load_planner_config(args.params or default_params("planner.yaml"),
                                 {"device": args.device})
    device = resolve_device(args.device)
    observations = collect_observations(
        load_planner_config(args.params or default_params("planner.yaml"), {"device": "cpu"}),
        args.warmup + args.steps)
    results: dict[str, object] = {}
    for name in [n for n in args.predictors.split(",") if n]:
        planner = IannMppiPlanner(config, make_predictor(name))
        steps, full = time_planner(planner, observations, args.warmup)
        results[name] = {**summarize(steps), "with_diagnostics": summarize(full)}
        print(f"{name:>12}: median {results[name]['median_ms']:.2f} ms, "
              f"p95 {results[name]['p95_ms']:.2f} ms; with the executed plan's evaluation "
              f"{results[name]['with_diagnostics']['median_ms']:.2f} ms", flush=True)
    if not args.no_peer:
        results["pytorch_mppi"] = summarize(time_peer(config, device, observations, args.warmup))
        peer = results["pytorch_mppi"]["median_ms"]
        print(f"pytorch_mppi: median {peer:.2f} ms, p95 {results['pytorch_mppi']['p95_ms']:.2f} ms")
        if "cv" in results:
            results["peer_ratio"] = peer / results["cv"]["median_ms"]
            results["peer_ratio_with_diagnostics"] = \
                peer / results["cv"]["with_diagnostics"]["median_ms"]
            print(f"peer_ratio (pytorch_mppi median / ours with cv): {results['peer_ratio']:.2f}"
                  f"; with our diagnostics: {results['peer_ratio_with_diagnostics']:.2f}")
        # The same work as the peer: no vehicles (no prediction, no safety terms), no spline
        # prior, no evaluation of the executed plan; every other term of J, K, H unchanged.
        same_work = build_config(PlannerConfig, {
            **config_to_dict(config), "num_vehicles": 0, "report_predictions": False,
            "sampling": {**config_to_dict(config.sampling), "use_spline_prior": False}})
        results["ours_same_work_as_peer"] = summarize(
            time_planner(IannMppiPlanner(same_work), observations, args.warmup)[0])
        ratio = peer / results["ours_same_work_as_peer"]["median_ms"]
        results["peer_ratio_same_work"] = ratio
        print(f"ours, same work as the peer: median "
              f"{results['ours_same_work_as_peer']['median_ms']:.2f} ms; ratio {ratio:.2f}")
    results["meta"] = {
        "date": utc_now(),
        "machine": cpu_model(),
        "git_revision": git_revision(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "device": str(device),
        "torch": torch.__version__,
        "K": config.sampling.num_samples, "H": config.horizon,
        "H_pred": config.prediction_horizon, "N": config.num_vehicles,
    }
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
