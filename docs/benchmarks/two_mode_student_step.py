"""In-process A/B of the two-mode planning step against the single-future student step:
``student`` with ``params/planner.yaml`` (the paper's planner) and ``student_modes`` with
``planner.modes.enabled`` (``modes.safety`` chance, ``chance_epsilon`` 0.05: the Table I row of
results/interactive), both at the params file's K, taking turns on each observation of closed
loop episodes.

    .venv/bin/python docs/benchmarks/two_mode_student_step.py [runs] [safety] [no_yield_steps]

Prints one JSON line per run: medians [ms] of the timed steps after 5 of warm-up, the two-mode
step's ratio to the single-future one, and the 1-min load average before and after.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
from pathlib import Path

import torch

from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import load_planner_config
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.tools.bench.timers import collect_observations, interleaved
from iann_mppi_ros.tools.paths import default_params

sys.path.insert(0, str(Path(__file__).parent))
from student_decode_ab import Timer  # noqa: E402  (a planner timed per step, its command kept)


def main(runs: int, safety: str, no_yield_steps: int) -> None:
    torch.set_num_threads(1)
    single = load_planner_config(default_params("planner.yaml"), {"device": "cpu"})
    modes = load_planner_config(default_params("planner.yaml"), {
        "device": "cpu", "modes": {"enabled": True, "safety": safety, "chance_epsilon": 0.05,
                                    "no_yield_steps": no_yield_steps}})
    observations = collect_observations(single, 105)
    for _ in range(runs):
        load = os.getloadavg()[0]
        one, two = interleaved([Timer(IannMppiPlanner(single, make_predictor("student"))),
                                Timer(IannMppiPlanner(modes, make_predictor("student_modes")))],
                               observations, 5)
        a, b = (statistics.median(t for t, _ in r) for r in (one, two))
        print(json.dumps({"samples": single.sampling.num_samples, "student_ms": round(a, 3),
                          "two_mode_ms": round(b, 3), "ratio": round(b / a, 4),
                          "safety": safety, "no_yield_steps": no_yield_steps,
                          "load": [load, os.getloadavg()[0]]}), flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3,
         sys.argv[2] if len(sys.argv) > 2 else "chance",
         int(sys.argv[3]) if len(sys.argv) > 3 else 0)
