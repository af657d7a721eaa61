"""How much sampled futures raise the safety cost of the plans the deterministic planner drives.

Table III's analysis (results/README.md): runs the deterministic student planner closed loop
(the Table I episodes: same seeds, params), and at every step scores the plan it executed
twice more, with the stochastic student's S sampled futures (fresh noise per step from a fixed
seed) under the expectation and the worst-case aggregate. Prints, over the steps where the
deterministic safety cost (weighted risk + collision) is above --threshold, the median ratio
of each aggregate to it, split by whether the ego is still in the source lane or has crossed
the lane line.

    .venv/bin/python scripts/risk_inflation.py --seeds 0-19 --samples 4
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch

from iann_mppi_ros.core.bicycle_model import Y
from iann_mppi_ros.core.cost import MergeObjective
from iann_mppi_ros.core.planner_config import RiskConfig, load_planner_config
from iann_mppi_ros.planning import PlannerSetup, PredictorSettings, planner_from_config
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.tools.eval.episodes import EpisodeTask, sim_config
from iann_mppi_ros.tools.paths import default_params
from sim_node.world import TrafficWorld


def seeds_of(text: str) -> list[int]:
    low, _, high = text.partition("-")
    return list(range(int(low), int(high or low) + 1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="0-19")
    parser.add_argument("--behavior", default="probabilistic")
    parser.add_argument("--samples", type=int, default=4)
    parser.add_argument("--threshold", type=float, default=0.1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = load_planner_config(default_params("planner.yaml"), {"device": "cpu"})
    planner = planner_from_config(PlannerSetup(config, PredictorSettings(model="student")))
    stochastic = make_predictor("student_stochastic")
    objectives = {name: MergeObjective(config.cost, risk=RiskConfig(args.samples, name))
                  for name in ("expectation", "worst")}
    weights = config.cost.weights
    task = EpisodeTask(0, "", "", True, {}, str(default_params("sim.yaml")), ())
    world = TrafficWorld(sim_config(task).scenario)
    noise_rng = torch.Generator().manual_seed(12345)
    ratios: dict[tuple[str, str], list[float]] = {}
    for seed in seeds_of(args.seeds):
        obs = world.reset(seed, args.behavior)
        planner.reset(seed)
        status = world.status
        while not status.done:
            result = planner.plan(obs)
            # The step's own inputs: the vehicles it considered, the predictor's input, J's
            # context (with S futures per vehicle).
            selected, context, cost_ctx = planner.contexts(obs)
            n = len(selected)
            det = result.cost_breakdown["risk"] + result.cost_breakdown["collision"]
            if n and det > args.threshold:
                plan = torch.as_tensor(result.trajectory[None], dtype=torch.float32)
                noise = torch.randn(args.samples, n, stochastic.capabilities.noise_size,
                                    generator=noise_rng)
                futures = stochastic.predict_scenarios(
                    context, plan[:, : config.prediction_horizon], noise)
                ctx = cost_ctx.for_scenarios(args.samples)
                target = obs.road.lane_centers_y[obs.road.target_lane]
                source = obs.road.lane_centers_y[obs.road.source_lane]
                crossed = abs(obs.ego_state[Y] - target) < abs(obs.ego_state[Y] - source)
                phase = "crossed" if crossed else "source lane"
                for name, objective in objectives.items():
                    risk, collision = objective.safety(plan, futures, ctx, screen=False,
                                                       scenarios=args.samples)
                    value = weights.risk * float(risk[0]) + weights.collision * float(collision[0])
                    ratios.setdefault((name, phase), []).append(value / det)
            obs, status = world.step((result.steering, result.acceleration))
    print(f"seeds {args.seeds}, {args.behavior}, S = {args.samples}: the deterministic plan's "
          f"safety cost under the sampled futures / under its own prediction "
          f"(steps with a deterministic safety cost > {args.threshold})")
    for (name, phase), values in sorted(ratios.items()):
        q = np.quantile(values, [0.1, 0.5, 0.9])
        print(f"  {name:>11}, {phase:>11}: {len(values):4d} steps, ratio median "
              f"{statistics.median(values):.3f} (10-90 %: {q[0]:.3f} - {q[2]:.3f}), "
              f"share > 1: {np.mean(np.asarray(values) > 1):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
