"""``iann-mppi demo``: one closed-loop merge episode, summarized, with a PNG of it.

What it runs today: the IANN-MPPI planner driving the simulator's ego *in one process*
(headless, no ROS transport), in the default dense-traffic scenario. The multi-process ROS
stack (sim_node, predictor_node, planner_node, bag recording) replaces this once planner_node
lands; until then this command says so rather than pretend.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import load_planner_config
from iann_mppi_ros.predictors import available_predictors, make_predictor
from iann_mppi_ros.tools.closed_loop import run_episode
from iann_mppi_ros.tools.paths import default_params
from sim_node.config import load_sim_node_config
from sim_node.plot import render_episode
from sim_node.world import TrafficWorld


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run one closed-loop merge episode and summarize it",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--behavior", default="probabilistic",
                   choices=["probabilistic", "uncooperative", "cooperative"])
    p.add_argument("--predictor", default="cv", choices=available_predictors())
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--planner-params", type=Path, default=None)
    p.add_argument("--sim-params", type=Path, default=None)
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    planner_config = load_planner_config(args.planner_params or default_params("planner.yaml"))
    sim = load_sim_node_config(args.sim_params or default_params("sim.yaml"))
    world = TrafficWorld(sim.scenario)
    planner = IannMppiPlanner(planner_config, make_predictor(args.predictor))
    print("iann-mppi demo: headless closed loop (planner + simulator in one process, "
          "no ROS transport)")
    print(f"  scenario: {args.behavior} IDM traffic, seed {args.seed}; predictor "
          f"'{args.predictor}'; K={planner_config.sampling.num_samples}, "
          f"H={planner_config.horizon}, device {planner.device}")
    start = time.perf_counter()
    episode = run_episode(world, planner, args.seed, args.behavior)
    wall = time.perf_counter() - start
    m = episode.metrics
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / f"episode_{args.behavior}_{args.predictor}_seed{args.seed}.png"
    render_episode(episode.log, png, title=f"{args.behavior} IDM, {args.predictor} predictor, "
                                           f"seed {args.seed}")
    merge = f"{m.merge_time:.1f} s" if not math.isnan(m.merge_time) else "-"
    print(f"  result: {episode.status.termination_reason}; merged: {m.success}; "
          f"merge time: {merge}; collision: {m.collision}")
    print(f"  {m.steps} steps ({m.steps * world.config.episode.dt:.1f} s simulated) in "
          f"{wall:.1f} s wall; mean planning step {episode.mean_plan_time_ms:.1f} ms")
    print(f"  mean |a| {m.mean_abs_acceleration:.3f} m/s^2, mean |steering rate| "
          f"{m.mean_abs_steering_rate:.4f} rad/s, mean planning cost {m.planning_cost:.2f}")
    print(f"  plot: {png}")
    print("  (the multi-process ROS node stack is not part of this demo yet: planner_node and "
          "the bag recorder are still to land)")
    return 0
