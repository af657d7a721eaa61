"""In-process A/B: the planning step as shipped (inference mode inside ``plan``) against the same
step with autograd bookkeeping on, taking turns on the same observations (issue 16).

    .venv/bin/python docs/benchmarks/inference_mode_ab.py [RUNS] [PREDICTOR]

The "before" planner runs its step body (``IannMppiPlanner._step``) directly, outside inference
mode, which is what ``plan`` did before; commands and plans are asserted equal at every step.
One torch thread; the observations of one closed-loop episode (up to 210, cut at the first
episode's end: 200 with the shipped params), the first 10 untimed; prints each run's medians and
their ratio, then one JSON line with all runs.
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import numpy as np
import torch

from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import load_planner_config
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.tools.bench.timers import collect_observations
from iann_mppi_ros.tools.paths import default_params

WARMUP, STEPS = 10, 200


def plan_with_autograd_bookkeeping(planner: IannMppiPlanner, obs):
    """``plan`` minus its inference mode (the episode checks are moot: one episode in order)."""
    planner._validate(obs)
    planner._previous = (float(obs.time), obs.ego_state.astype(np.float64))
    return planner._step(obs, 0, None)


def one_run(observations, predictor: str) -> dict[str, float]:
    cfg = load_planner_config(default_params("planner.yaml"), {"device": "cpu"})
    shipped = IannMppiPlanner(cfg, make_predictor(predictor))
    before = IannMppiPlanner(cfg, make_predictor(predictor))
    shipped.reset()
    before.reset()
    times: dict[str, list[float]] = {"before": [], "shipped": []}
    for i, obs in enumerate(observations):
        results = {}
        for name in (("before", "shipped") if i % 2 else ("shipped", "before")):
            start = time.perf_counter()
            results[name] = (shipped.plan(obs) if name == "shipped"
                             else plan_with_autograd_bookkeeping(before, obs))
            if i >= WARMUP:
                times[name].append(1e3 * (time.perf_counter() - start))
        a, b = results["shipped"], results["before"]
        assert (a.steering, a.acceleration) == (b.steering, b.acceleration), f"step {i}"
        assert np.array_equal(a.controls, b.controls), f"step {i}"
    before_ms, shipped_ms = (statistics.median(times[n]) for n in ("before", "shipped"))
    return {"before_ms": round(before_ms, 3), "shipped_ms": round(shipped_ms, 3),
            "speed_up": round(before_ms / shipped_ms, 3)}


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    predictor = sys.argv[2] if len(sys.argv) > 2 else "cv"
    torch.set_num_threads(1)
    cfg = load_planner_config(default_params("planner.yaml"), {"device": "cpu"})
    # One closed-loop episode in order, so that neither planner starts a new episode.
    observations = collect_observations(cfg, WARMUP + STEPS)
    episodes = [o.step for o in observations]
    if any(b <= a for a, b in zip(episodes, episodes[1:], strict=False)):
        observations = observations[:next(i + 1 for i, (a, b) in enumerate(
            zip(episodes, episodes[1:], strict=False)) if b <= a)]
    out = []
    for _ in range(runs):
        result = one_run(observations, predictor)
        print(f"{predictor}: autograd bookkeeping on {result['before_ms']:.3f} ms, inference "
              f"mode {result['shipped_ms']:.3f} ms, {result['speed_up']:.3f}x", flush=True)
        out.append(result)
    print(json.dumps({"predictor": predictor, "steps": len(observations) - WARMUP,
                      "runs": out}))


if __name__ == "__main__":
    main()
