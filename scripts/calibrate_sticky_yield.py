"""Calibration grid of the sticky yield (``yield_model: sticky``) against the paper's
non-learned rows: constant velocity and the IDM predictor given the simulator's zone
definition (the "IDM oracle"), in one behavior's traffic. Protocol, loss and choice:
``results/calibration/README.md``.

    .venv/bin/python scripts/calibrate_sticky_yield.py --p 0.15,0.3,0.5 --t 0.1,0.2,0.4 \\
        --runs 40 --workers 2 --out results/calibration/sticky_grid

Every (p, T, predictor, seed) episode is one CSV row of ``episodes.csv`` in ``--out``; a rerun
skips the rows already there (same options), so a grid can be resumed. ``summary.json`` holds
each point's rates and loss. ``--sim-set KEY=VALUE`` adds simulator overrides (a sim_node key,
YAML value) on top of the sticky point's, e.g. for the uncooperative gap change.
No neural predictor runs here: only ``cv`` and ``idm_oracle`` (``--predictors`` picks).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
PAPER = {  # Table I, success / collision [%]
    "probabilistic": {"cv": (45.0, 0.0), "idm_oracle": (87.5, 0.0)},
    "uncooperative": {"cv": (10.0, 0.0), "idm_oracle": (40.0, 32.5)},
}
COLLISION_WEIGHT = 2.0
PREDICTORS = ("cv", "idm_oracle")
FIELDS = ["p", "t", "predictor", "seed", "success", "collision", "termination_reason", "steps"]


@dataclass(frozen=True)
class Task:
    p: float
    t: float
    predictor: str
    seed: int
    behavior: str
    sim_set: tuple[tuple[str, Any], ...]


def sim_overrides(task: Task) -> dict[str, Any]:
    prefix = f"scenario.behaviors.{task.behavior}"
    values: dict[str, Any] = {
        f"{prefix}.yield_model": "sticky",
        f"{prefix}.sticky.p_yield": task.p,
        f"{prefix}.sticky.lateral_speed_threshold": task.t,
    }
    values.update(dict(task.sim_set))
    return values


def scenario(task: Task):
    """The task's ``SimConfig``: ``params/sim.yaml`` with the point's overrides."""
    from sim_node.config import load_sim_node_config

    return load_sim_node_config(ROOT / "params" / "sim.yaml", sim_overrides(task)).scenario


_CACHE: dict[Any, Any] = {}


def run_task(task: Task) -> dict[str, Any]:
    import torch

    from iann_mppi_ros.closed_loop import run_episode
    from iann_mppi_ros.core.planner_config import load_planner_config
    from iann_mppi_ros.core.predictor import ConstantVelocityPredictor
    from iann_mppi_ros.planning import planner_from_config
    from iann_mppi_ros.predictors.idm_predictor import IdmPredictor
    from sim_node.world import TrafficWorld

    torch.set_num_threads(1)  # one intra-op thread per worker process
    key = (task.p, task.t, task.predictor, task.behavior, task.sim_set)
    if key not in _CACHE:
        _CACHE.clear()
        sim = scenario(task)
        behavior = sim.behaviors.get(task.behavior)
        if task.predictor == "cv":
            predictor = ConstantVelocityPredictor()
        else:  # the IDM predictor given the simulator's zone definition and yield cap
            predictor = IdmPredictor(zones=behavior.zone_geometry(sim.zones),
                                     yield_decel_limit=behavior.yield_decel_limit)
        config = load_planner_config(ROOT / "params" / "planner.yaml",
                                     {"sampling": {"use_spline_prior": True}})
        _CACHE[key] = (TrafficWorld(sim), planner_from_config(config, predictor))
    world, planner = _CACHE[key]
    episode = run_episode(world, planner, task.seed, task.behavior)
    m = episode.metrics
    return {"p": task.p, "t": task.t, "predictor": task.predictor, "seed": task.seed,
            "success": int(m.success), "collision": int(m.collision),
            "termination_reason": episode.status.termination_reason, "steps": m.steps}


def loss(rates: dict[str, tuple[float, float]], behavior: str) -> float:
    """Summed |success - paper| + 2 |collision - paper| over the predictors run [points]."""
    return sum(abs(rates[name][0] - PAPER[behavior][name][0])
               + COLLISION_WEIGHT * abs(rates[name][1] - PAPER[behavior][name][1])
               for name in rates)


def summarize(rows: list[dict[str, Any]], behavior: str,
              predictors: tuple[str, ...] = PREDICTORS) -> list[dict[str, Any]]:
    points: dict[tuple[float, float], dict[str, list[dict[str, Any]]]] = {}
    for row in rows:
        points.setdefault((float(row["p"]), float(row["t"])), {}).setdefault(
            row["predictor"], []).append(row)
    out = []
    for (p, t), by_predictor in sorted(points.items()):
        if set(by_predictor) != set(predictors):
            continue
        rates = {name: (100.0 * sum(int(r["success"]) for r in rs) / len(rs),
                        100.0 * sum(int(r["collision"]) for r in rs) / len(rs))
                 for name, rs in by_predictor.items()}
        out.append({"p": p, "t": t, "runs": {n: len(rs) for n, rs in by_predictor.items()},
                    **{f"{n}_success": rates[n][0] for n in predictors},
                    **{f"{n}_collision": rates[n][1] for n in predictors},
                    "loss": loss(rates, behavior)})
    return out


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--p", required=True, help="comma list of sticky.p_yield values")
    parser.add_argument("--t", required=True,
                        help="comma list of sticky.lateral_speed_threshold values [m/s]")
    parser.add_argument("--runs", type=int, default=40, help="seeds 0 .. runs-1 per point")
    parser.add_argument("--behavior", default="probabilistic", choices=sorted(PAPER))
    parser.add_argument("--predictors", default=",".join(PREDICTORS),
                        help=f"comma list out of {', '.join(PREDICTORS)}")
    parser.add_argument("--sim-set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    try:
        ps, ts = _floats(args.p), _floats(args.t)
        predictors = tuple(n for n in args.predictors.split(",") if n)
        unknown = set(predictors) - set(PREDICTORS)
        if unknown or not predictors:
            raise ValueError(f"--predictors: unknown {sorted(unknown)} (known: {PREDICTORS})")
        bad = [item for item in args.sim_set if "=" not in item]
        if bad:
            raise ValueError(f"--sim-set {bad[0]!r}: expected KEY=VALUE")
        sim_set = tuple(sorted((k, yaml.safe_load(v)) for k, v in
                               (item.split("=", 1) for item in args.sim_set)))
    except ValueError as err:
        print(f"calibrate_sticky_yield: bad option: {err}", file=sys.stderr)
        return 2
    from iann_mppi_ros.core.config import ConfigError

    try:  # a bad point or override stops here, before any episode runs
        for p in ps:
            for t in ts:
                scenario(Task(p, t, "cv", 0, args.behavior, sim_set))
    except ConfigError as err:
        print(f"calibrate_sticky_yield: {err}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = args.out / "episodes.csv"
    options = {"behavior": args.behavior, "sim_set": dict(sim_set)}
    options_path = args.out / "options.json"
    if options_path.exists() and json.loads(options_path.read_text()) != options:
        print(f"calibrate_sticky_yield: {csv_path} holds another configuration's episodes "
              f"({options_path}); use a new --out", file=sys.stderr)
        return 2
    options_path.write_text(json.dumps(options, indent=1) + "\n")
    rows = list(csv.DictReader(csv_path.open())) if csv_path.exists() else []
    done = {(float(r["p"]), float(r["t"]), r["predictor"], int(r["seed"])) for r in rows}
    tasks = [Task(p, t, name, seed, args.behavior, sim_set)
             for p in ps for t in ts for name in predictors for seed in range(args.runs)
             if (p, t, name, seed) not in done]
    print(f"calibrate_sticky_yield: {len(tasks)} episodes to run, {len(done)} done",
          flush=True)
    new_file = not csv_path.exists()
    with csv_path.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=FIELDS)
        if new_file:
            writer.writeheader()
        with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
            for future in as_completed([pool.submit(run_task, task) for task in tasks]):
                row = future.result()
                writer.writerow(row)
                handle.flush()
                rows.append(row)
    summary = summarize(rows, args.behavior, predictors)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    for point in sorted(summary, key=lambda s: s["loss"]):
        print(json.dumps(point))
    return 0


if __name__ == "__main__":
    sys.exit(main())
