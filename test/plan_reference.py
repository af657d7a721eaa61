"""Stored closed-loop planner traces, and the machine each was made on.

``trace(case)`` drives the simulator with the planner for a few steps and records every step's
command and diagnostics as ``float.hex`` strings (exact). A reference file in
``test/data/plan_references/`` holds one trace per case, the machine that made it
(``machine()``: CPU vendor and model, torch's CPU capability and BLAS, numpy's SIMD targets) and
the open-loop tolerance measured for it (``measure_tolerance``). Two tests use them:

- **bit for bit** (a command differing in its last bit changes the next observation, so a trace
  compares the whole loop): only against a reference made on a machine like this one; float32
  kernels round differently on other CPUs (AVX2 against AVX-512, MKL's code paths by vendor), so
  elsewhere that test skips with the reason;
- **open loop, on any machine**: the reference's own observations are rebuilt by replaying its
  commands through the simulator, the planner plans on each, and its commands and controls must
  agree within the reference's measured tolerance.

Make a reference for this machine with ``python test/plan_reference.py`` (on the revision
before the planner change under test); ``--tolerance FILE`` (re)measures an existing file's
tolerance.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from iann_mppi_ros.core.config import build_config, config_to_dict
from iann_mppi_ros.core.observation import Observation
from iann_mppi_ros.core.planner import IannMppiPlanner, PlanResult
from iann_mppi_ros.core.planner_config import PlannerConfig, load_planner_config
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.tools.paths import default_params
from sim_node.config import per_step_scenario
from sim_node.world import TrafficWorld

REFERENCES = Path(__file__).parent / "data" / "plan_references"
# The student the stored traces were made with (the weights shipped at the time, kept here so
# that a retrained student changes no trace), in the previous scenario (per_step_scenario).
REFERENCE_WEIGHTS = REFERENCES / "weights"
MANIFEST = REFERENCE_WEIGHTS / "manifest.json"
# (predictor, planner overrides, steps, world seed)
CASES = {
    "cv": ("cv", {}, 30, 3),
    "student": ("student", {}, 20, 4),
    "importance_cv": ("cv", {"sampling": {"use_spline_prior": False,
                                          "weighting": "importance"}}, 15, 5),
}
# Open-loop tolerance: the planner's spread under random input perturbations of this relative
# size (4 float32 ulps), over this many draws, times the margin (see measure_tolerance).
PERTURBATION = 4 * 2.0 ** -24
DRAWS = 8
MARGIN = 2.0


def student_weights_sha256() -> str:
    """The reference student weights' sha256 (from their manifest): the student trace holds for
    these weights only."""
    return json.loads(MANIFEST.read_text())["models"]["student"]["sha256"]


def _cpu() -> tuple[str, str]:
    """(vendor, model name) from /proc/cpuinfo where there is one."""
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    vendor = fields.get("vendor_id") or fields.get("CPU implementer") or platform.machine()
    model = fields.get("model name") or fields.get("CPU part") or platform.processor()
    return vendor, model


def _torch_blas() -> str:
    for line in torch.__config__.show().splitlines():
        if "Math Kernel Library Version" in line:
            return "mkl " + line.split("Version")[1].split("-")[0].strip()
    info = torch.__config__.show().split("BLAS_INFO=")
    return info[1].split(",")[0] if len(info) > 1 else "none"


def machine() -> dict[str, str]:
    """What decides the float32 kernels the planner and the simulator run here."""
    from numpy._core import _multiarray_umath as umath

    vendor, model = _cpu()
    return {
        "cpu_vendor": vendor, "cpu_model": model, "arch": platform.machine(),
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_blas": _torch_blas(), "mkl_cbwr": os.environ.get("MKL_CBWR", ""),
        "numpy": np.__version__,
        "numpy_simd": ",".join(f for f in umath.__cpu_dispatch__ if umath.__cpu_features__.get(f)),
    }


def mismatches(recorded: dict[str, str], here: dict[str, str] | None = None) -> dict:
    """The recorded machine fields that differ here (a reference records only what was known
    of its machine; each recorded field must match)."""
    here = here or machine()
    return {k: (v, here.get(k)) for k, v in recorded.items() if here.get(k) != v}


def references() -> dict[str, dict]:
    """Every stored reference, by file name."""
    return {p.name: json.loads(p.read_text()) for p in sorted(REFERENCES.glob("*.json"))}


def planner_for(case: str, device: str = "cpu") -> IannMppiPlanner:
    """The case's planner (a predictor of its own) on ``device``."""
    predictor, overrides, _, _ = CASES[case]
    config = load_planner_config(default_params("planner.yaml"), {"device": device})
    merged = config_to_dict(config)
    for key, value in overrides.items():
        merged[key] = {**merged[key], **value} if isinstance(value, dict) else value
    weights = {"weights": REFERENCE_WEIGHTS} if predictor == "student" else {}
    return IannMppiPlanner(build_config(PlannerConfig, merged),
                           make_predictor(predictor, **weights))


def _row(result: PlanResult) -> dict[str, object]:
    return {
        "steering": result.steering.hex(), "acceleration": result.acceleration.hex(),
        "best_sample_cost": result.best_sample_cost.hex(),
        "effective_sample_size": result.effective_sample_size.hex(),
        "mode_weight_share": {k: v.hex() for k, v in sorted(result.mode_weight_share.items())},
        "controls": [float(c).hex() for c in result.controls.ravel()],
        "total_cost": result.total_cost.hex(),
    }


def trace(case: str, planner: IannMppiPlanner | None = None) -> list[dict[str, object]]:
    """Every step of one closed-loop run: command, best cost, ESS, mode shares, total J."""
    _, _, steps, seed = CASES[case]
    planner = planner or planner_for(case)
    world = TrafficWorld(per_step_scenario())
    obs = world.reset(seed, "probabilistic")
    planner.reset(seed)
    out: list[dict[str, object]] = []
    for _ in range(steps):
        result = planner.plan(obs)
        out.append(_row(result))
        obs, status = world.step((result.steering, result.acceleration))
        if status.done:
            break
    return out


def replayed_observations(case: str, stored: list[dict]) -> list[Observation]:
    """The observations the stored trace's planner saw: its commands replayed through the
    simulator (float64 numpy, the same on every machine up to float64 rounding)."""
    seed = CASES[case][3]
    world = TrafficWorld(per_step_scenario())
    out = [world.reset(seed, "probabilistic")]
    for row in stored[:-1]:
        obs, _ = world.step((float.fromhex(row["steering"]), float.fromhex(row["acceleration"])))
        out.append(obs)
    return out


def open_loop(case: str, observations: list[Observation],
              planner: IannMppiPlanner | None = None) -> list[PlanResult]:
    """The planner on each observation in turn (keeping its own warm start), as in the run."""
    planner = planner or planner_for(case)
    planner.reset(CASES[case][3])
    return [planner.plan(obs) for obs in observations]


def deviation(results: list[PlanResult], stored: list[dict]) -> dict[str, float]:
    """The largest differences from the stored rows: per control column over every step's
    whole control sequence (the command is its first row), and the best cost's, relative."""
    worst = {"steering": 0.0, "acceleration": 0.0, "best_sample_cost_rel": 0.0}
    for result, row in zip(results, stored, strict=True):
        controls = np.array([float.fromhex(c) for c in row["controls"]]).reshape(
            result.controls.shape)
        gap = np.abs(result.controls - controls).max(axis=0)
        worst["steering"] = max(worst["steering"], float(gap[0]))
        worst["acceleration"] = max(worst["acceleration"], float(gap[1]))
        best = float.fromhex(row["best_sample_cost"])
        worst["best_sample_cost_rel"] = max(worst["best_sample_cost_rel"],
                                            abs(result.best_sample_cost - best) / abs(best))
    return worst


def measure_tolerance(case: str, stored: list[dict]) -> dict[str, float]:
    """How far float32 rounding moves this case's plans: each observation's histories perturbed
    by independent uniform relative noise of +-PERTURBATION (a few float32 ulps, what another
    CPU's kernels change in the step's intermediates), DRAWS times; the largest deviation from
    the unperturbed open-loop plans, per quantity, times MARGIN."""
    observations = replayed_observations(case, stored)
    baseline = [_row(r) for r in open_loop(case, observations)]
    spread = {"steering": 0.0, "acceleration": 0.0, "best_sample_cost_rel": 0.0}
    for draw in range(DRAWS):
        rng = np.random.default_rng(draw)

        def perturbed(a: np.ndarray, rng=rng) -> np.ndarray:
            return a * (1.0 + PERTURBATION * rng.uniform(-1.0, 1.0, a.shape))
        inputs = [dataclasses.replace(o, ego_history=perturbed(o.ego_history),
                                      vehicle_history=perturbed(o.vehicle_history))
                  for o in observations]
        for key, value in deviation(open_loop(case, inputs), baseline).items():
            spread[key] = max(spread[key], value)
    return {key: MARGIN * value for key, value in spread.items()}


def tolerance_record(traces: dict[str, list[dict]]) -> dict[str, object]:
    return {"measured_on": machine(), "method": (
        f"{MARGIN} x the largest open-loop deviation under {DRAWS} draws of uniform relative "
        f"input noise +-{PERTURBATION:.3g} (test/plan_reference.py: measure_tolerance)"),
        "cases": {case: measure_tolerance(case, rows) for case, rows in traces.items()}}


def _revision() -> str:
    root = Path(__file__).parents[1]
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                         text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                           capture_output=True, text=True).stdout.strip()
    return rev + ("-dirty" if dirty else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tolerance", type=Path, help="(re)measure this reference's tolerance")
    parser.add_argument("--force", action="store_true", help="replace an existing reference")
    args = parser.parse_args()
    torch.set_num_threads(1)  # the references are made (and compared) with one thread
    if args.tolerance:
        data = json.loads(args.tolerance.read_text())
        data["tolerance"] = tolerance_record(data["traces"])
        args.tolerance.write_text(json.dumps(data, indent=1) + "\n")
        print(f"measured the tolerance of {args.tolerance}")
        return
    here = machine()
    name = "-".join(s.split()[0].lower() for s in (here["cpu_vendor"],
                                                   here["torch_cpu_capability"])) + ".json"
    path = REFERENCES / name
    if path.exists() and not args.force:
        sys.exit(f"{path} exists (a reference of this kind of machine): --force replaces it")
    traces = {case: trace(case) for case in CASES}
    data = {"machine": here, "revision": _revision(), "student_sha256": student_weights_sha256(),
            "traces": traces, "tolerance": tolerance_record(traces)}
    path.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
