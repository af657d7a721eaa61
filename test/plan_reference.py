"""Closed-loop planner traces, to hold the CPU planning step to a stored reference bit for bit.

``trace(case)`` drives the simulator with the planner for a few steps and records every
step's command and diagnostics as ``float.hex`` strings (exact). ``test/data/
cpu_plan_reference.json`` holds the traces of git revision 1d8a18b (before the device-resident
step of issue 16), made with ``python test/plan_reference.py`` on that revision; a test
recomputes them with this revision. A command that differs in its last bit changes the next
observation too, so a trace compares the whole loop, not one step.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from iann_mppi_ros.core.config import build_config, config_to_dict
from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import PlannerConfig, load_planner_config
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.tools.paths import default_params
from sim_node.config import SimConfig
from sim_node.world import TrafficWorld

REFERENCE = Path(__file__).parent / "data" / "cpu_plan_reference.json"
MANIFEST = Path(__file__).parents[1] / "iann_mppi_ros" / "predictors" / "weights" / "manifest.json"


def student_weights_sha256() -> str:
    """The shipped student weights' sha256 (from their manifest): the student trace holds for
    these weights only."""
    return json.loads(MANIFEST.read_text())["models"]["student"]["sha256"]
# (predictor, planner overrides, steps, world seed)
CASES = {
    "cv": ("cv", {}, 30, 3),
    "student": ("student", {}, 20, 4),
    "importance_cv": ("cv", {"sampling": {"use_spline_prior": False,
                                          "weighting": "importance"}}, 15, 5),
}


def planner_for(case: str, device: str = "cpu") -> IannMppiPlanner:
    """The case's planner (a predictor of its own) on ``device``."""
    predictor, overrides, _, _ = CASES[case]
    config = load_planner_config(default_params("planner.yaml"), {"device": device})
    merged = config_to_dict(config)
    for key, value in overrides.items():
        merged[key] = {**merged[key], **value} if isinstance(value, dict) else value
    return IannMppiPlanner(build_config(PlannerConfig, merged), make_predictor(predictor))


def trace(case: str, planner: IannMppiPlanner | None = None) -> list[dict[str, object]]:
    """Every step of one closed-loop run: command, best cost, ESS, mode shares, total J."""
    _, _, steps, seed = CASES[case]
    planner = planner or planner_for(case)
    world = TrafficWorld(SimConfig())
    obs = world.reset(seed, "probabilistic")
    planner.reset(seed)
    out: list[dict[str, object]] = []
    for _ in range(steps):
        result = planner.plan(obs)
        out.append({
            "steering": result.steering.hex(), "acceleration": result.acceleration.hex(),
            "best_sample_cost": result.best_sample_cost.hex(),
            "effective_sample_size": result.effective_sample_size.hex(),
            "mode_weight_share": {k: v.hex() for k, v in sorted(result.mode_weight_share.items())},
            "controls": [float(c).hex() for c in result.controls.ravel()],
            "total_cost": result.total_cost.hex(),
        })
        obs, status = world.step((result.steering, result.acceleration))
        if status.done:
            break
    return out


if __name__ == "__main__":
    import torch

    torch.set_num_threads(1)
    data = {"torch": torch.__version__, "student_sha256": student_weights_sha256(),
            "traces": {case: trace(case) for case in CASES}}
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else REFERENCE
    path.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {path}")
