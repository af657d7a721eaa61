"""``iann-mppi eval``: Monte Carlo evaluation over (behavior model x predictor) cells.

Runs closed-loop episodes headless (the planner and simulator code the nodes use, no ROS
transport) and writes, under ``--out``:

- ``episodes.csv``: one row per episode (seed, behavior, predictor, spline prior, success,
  collision, planning cost, merge time, mean |a|, mean steering rate, steps, mean planning-step
  time, ...). Rows are appended as episodes finish, so an interrupted run resumes where it
  stopped: a rerun skips every (behavior, predictor, spline prior, seed) already in the file.
- ``summary.md``: the paper's Table I format (mean +- std per cell), with the paper's numbers
  side by side; Table II (spline prior on/off) when both settings were run; planning-step time.
- ``plots/`` (``--plots``): success/collision bars, merge-time distributions, one example
  episode per cell, and same-seed comparisons of two predictors.

Episode ``i`` of every cell uses seed ``--seed + i``, so cells are paired: the same traffic
draw meets every predictor. Results depend only on the seed and the configuration, never on
which worker ran an episode, so ``--backend ray`` gives the same table as local processes.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import math
import os
import shlex
import statistics
import sys
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from iann_mppi_ros.core.config import (
    ConfigError,
    build_config,
    config_to_dict,
    flatten,
    parse_assignments,
    read_ros_params,
    unflatten,
)
from iann_mppi_ros.core.planner_config import PlannerConfig, load_planner_config
from iann_mppi_ros.tools.paths import default_params
from iann_mppi_ros.tools.provenance import cpu_model, git_revision, utc_now

BEHAVIORS = ("probabilistic", "uncooperative", "cooperative")
CSV_COLUMNS = (
    "seed", "behavior", "predictor", "spline_prior", "success", "collision", "planning_cost",
    "merge_time", "mean_abs_acceleration", "mean_abs_steering_rate", "steps",
    "mean_plan_time_ms", "termination_reason", "fallback_steps", "wall_s",
)

# The paper's Table I (result_summary): success %, collision %, planning cost, merge time [s],
# acceleration, steering rate (mean, std). Facts quoted for comparison only.
PAPER_TABLE_I: dict[tuple[str, str], dict[str, Any]] = {
    ("probabilistic", "student"): dict(success=67.5, collision=0.0, cost=(6.09, 2.35),
                                       merge=(24.35, 16.13), accel=(2.27, 0.40),
                                       steer=(0.35, 0.08)),
    ("probabilistic", "cv"): dict(success=45.0, collision=0.0, cost=(7.08, 2.22),
                                  merge=(32.94, 15.26), accel=(2.32, 0.24), steer=(0.31, 0.06)),
    ("probabilistic", "idm"): dict(success=87.5, collision=0.0, cost=(5.03, 2.08),
                                   merge=(13.63, 12.48), accel=(1.76, 0.37),
                                   steer=(0.33, 0.06)),
    ("uncooperative", "student"): dict(success=32.5, collision=0.0, cost=(7.76, 1.97),
                                       merge=(34.74, 14.33), accel=(2.35, 0.40),
                                       steer=(0.33, 0.11)),
    ("uncooperative", "cv"): dict(success=10.0, collision=0.0, cost=(8.58, 1.55),
                                  merge=(41.14, 11.01), accel=(2.46, 0.33), steer=(0.31, 0.12)),
    ("uncooperative", "idm"): dict(success=40.0, collision=32.5, cost=(5.85, 2.29),
                                   merge=(8.69, 15.57), accel=(2.23, 0.35), steer=(0.45, 0.14)),
    ("cooperative", "student"): dict(success=100.0, collision=0.0, cost=(4.47, 1.62),
                                     merge=(8.10, 1.89), accel=(1.82, 0.22), steer=(0.38, 0.00)),
    ("cooperative", "cv"): dict(success=100.0, collision=0.0, cost=(4.59, 1.72),
                                merge=(8.90, 2.14), accel=(1.85, 0.26), steer=(0.38, 0.08)),
    ("cooperative", "idm"): dict(success=100.0, collision=0.0, cost=(4.40, 1.48),
                                 merge=(7.05, 1.72), accel=(1.62, 0.21), steer=(0.35, 0.07)),
}
# Table II (spline-curve): success rate, merge time, planning cost; with and without the prior.
PAPER_TABLE_II = {
    "on": dict(success=0.80, merge=(21.40, 11.33), cost=(5.90, 2.48)),
    "off": dict(success=0.75, merge=(31.83, 8.23), cost=(9.49, 3.47)),
}
# Computation time per planning step [s], K = 1500, laptop RTX 3080 Ti.
PAPER_TIMING_S = {"student": (0.10, 0.02), "teacher": (0.34, 0.02), "cv": (0.026, 0.003)}


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to run: everything a worker needs, picklable."""

    seed: int
    behavior: str
    predictor: str
    spline_prior: bool
    planner: dict[str, Any]  # nested PlannerConfig values
    sim_params: str  # path of the sim params file
    sim_overrides: tuple[tuple[str, Any], ...] = ()  # (dotted sim_node key, value), sorted

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.behavior, self.predictor, _onoff(self.spline_prior), self.seed)


def _onoff(flag: bool) -> str:
    return "on" if flag else "off"


# -- running episodes -------------------------------------------------------------------------
_WORKER_CACHE: dict[Any, Any] = {}


def simulate_episode(task: EpisodeTask):
    """Run ``task``'s episode with this process's cached planner and world: an
    ``EpisodeResult``. Deterministic: the planner and the world are reset from the seed."""
    from iann_mppi_ros.core.planner import IannMppiPlanner
    from iann_mppi_ros.predictors import make_predictor
    from iann_mppi_ros.tools.closed_loop import run_episode
    from sim_node.world import TrafficWorld

    planner_key = ("planner", task.predictor, repr(sorted(_flat_items(task.planner))))
    if planner_key not in _WORKER_CACHE:
        config = build_config(PlannerConfig, task.planner, prefix="planner")
        _WORKER_CACHE[planner_key] = IannMppiPlanner(config, make_predictor(task.predictor))
    world_key = ("world", task.sim_params, task.sim_overrides)
    if world_key not in _WORKER_CACHE:
        _WORKER_CACHE[world_key] = TrafficWorld(sim_config(task).scenario)
    return run_episode(_WORKER_CACHE[world_key], _WORKER_CACHE[planner_key], task.seed,
                       task.behavior)


def sim_config(task: EpisodeTask):
    """The task's ``SimNodeConfig``: its params file with ``--sim-set`` overrides applied."""
    from sim_node.config import NODE_NAME, sim_node_config

    values = flatten(read_ros_params(task.sim_params, NODE_NAME))
    values.update(dict(task.sim_overrides))
    return sim_node_config(unflatten(values))


def run_task(task: EpisodeTask) -> dict[str, Any]:
    """Run one episode (in whatever process) and return its CSV row."""
    import torch

    if not _WORKER_CACHE.get("threads_set"):
        # Episodes run in parallel processes: one intra-op thread each avoids oversubscription.
        torch.set_num_threads(1)
        _WORKER_CACHE["threads_set"] = True
    start = time.perf_counter()
    episode = simulate_episode(task)
    m = episode.metrics
    return {
        "seed": task.seed, "behavior": task.behavior, "predictor": task.predictor,
        "spline_prior": _onoff(task.spline_prior), "success": int(m.success),
        "collision": int(m.collision), "planning_cost": m.planning_cost,
        "merge_time": m.merge_time, "mean_abs_acceleration": m.mean_abs_acceleration,
        "mean_abs_steering_rate": m.mean_abs_steering_rate, "steps": m.steps,
        "mean_plan_time_ms": episode.mean_plan_time_ms,
        "termination_reason": episode.status.termination_reason,
        "fallback_steps": m.fallback_steps, "wall_s": time.perf_counter() - start,
    }


def _flat_items(nested: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, value in nested.items():
        if isinstance(value, dict):
            yield from _flat_items(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", repr(value)


def run_local(tasks: list[EpisodeTask], workers: int) -> Iterator[dict[str, Any]]:
    """Episodes over local processes (``workers`` = 1 runs in this process)."""
    if workers <= 1:
        for task in tasks:
            yield run_task(task)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_task, task) for task in tasks]
        for future in as_completed(futures):
            yield future.result()


def run_ray(tasks: list[EpisodeTask], address: str | None,
            num_cpus: int | None) -> Iterator[dict[str, Any]]:
    """Episodes as Ray tasks on an existing cluster (``address``) or a local one."""
    try:
        import ray
    except ImportError:
        raise SystemExit("--backend ray needs Ray: pip install '.[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = {"address": address} if address else {"num_cpus": num_cpus}
        kwargs["include_dashboard"] = False
        # Workers import this package from the same source tree.
        kwargs["runtime_env"] = {"env_vars": {"PYTHONPATH": os.pathsep.join(sys.path)}}
        ray.init(**kwargs, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_task)
    pending = [remote.remote(task) for task in tasks]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started_here:
            ray.shutdown()


# -- CSV and resume ---------------------------------------------------------------------------
def read_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of an episodes CSV with numeric fields parsed."""
    if not path.exists():
        return []
    rows = []
    with path.open(newline="") as f:
        for raw in csv.DictReader(f):
            rows.append(_parse_row(raw))
    return rows


def _parse_row(raw: dict[str, str]) -> dict[str, Any]:
    row: dict[str, Any] = dict(raw)
    for name in ("seed", "success", "collision", "steps", "fallback_steps"):
        row[name] = int(raw[name])
    for name in ("planning_cost", "merge_time", "mean_abs_acceleration",
                 "mean_abs_steering_rate", "mean_plan_time_ms", "wall_s"):
        row[name] = float(raw[name])
    return row


def row_key(row: dict[str, Any]) -> tuple[str, str, str, int]:
    return (row["behavior"], row["predictor"], row["spline_prior"], int(row["seed"]))


class CsvAppender:
    """Appends rows and flushes each, so a crash loses at most the running episodes."""

    def __init__(self, path: Path) -> None:
        new = not path.exists() or path.stat().st_size == 0
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = path.open("a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=CSV_COLUMNS)
        if new:
            self._writer.writeheader()

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow({k: row[k] for k in CSV_COLUMNS})
        self._file.flush()

    def close(self) -> None:
        self._file.close()


# -- summary ----------------------------------------------------------------------------------
def _mean_std(values: Iterable[float]) -> tuple[float, float] | None:
    finite = [v for v in values if not math.isnan(v)]
    if not finite:
        return None
    return statistics.fmean(finite), statistics.pstdev(finite) if len(finite) > 1 else 0.0


def _fmt(stat: tuple[float, float] | None, digits: int = 2) -> str:
    if stat is None:
        return "-"
    return f"{stat[0]:.{digits}f} ± {stat[1]:.{digits}f}"


@dataclass
class CellSummary:
    behavior: str
    predictor: str
    spline_prior: str
    runs: int
    success_pct: float
    collision_pct: float
    planning_cost: tuple[float, float] | None
    merge_time: tuple[float, float] | None  # over successful episodes
    acceleration: tuple[float, float] | None
    steering_rate: tuple[float, float] | None
    plan_time_ms: tuple[float, float] | None


def summarize_cells(rows: list[dict[str, Any]]) -> list[CellSummary]:
    """Per-cell statistics. Merge time is averaged over the episodes that merged."""
    cells: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for row in rows:
        cells.setdefault((row["behavior"], row["predictor"], row["spline_prior"]), []).append(row)
    order = {b: i for i, b in enumerate(BEHAVIORS)}
    out = []
    for (behavior, predictor, spline), group in sorted(
            cells.items(), key=lambda kv: (order.get(kv[0][0], 99), kv[0][1], kv[0][2])):
        n = len(group)
        merged = [r for r in group if r["success"]]
        out.append(CellSummary(
            behavior=behavior, predictor=predictor, spline_prior=spline, runs=n,
            success_pct=100.0 * sum(r["success"] for r in group) / n,
            collision_pct=100.0 * sum(r["collision"] for r in group) / n,
            planning_cost=_mean_std(r["planning_cost"] for r in group),
            merge_time=_mean_std(r["merge_time"] for r in merged),
            acceleration=_mean_std(r["mean_abs_acceleration"] for r in group),
            steering_rate=_mean_std(r["mean_abs_steering_rate"] for r in group),
            plan_time_ms=_mean_std(r["mean_plan_time_ms"] for r in group),
        ))
    return out


def _paper(stat: tuple[float, float]) -> str:
    return f"{stat[0]:.2f} ± {stat[1]:.2f}"


def summary_markdown(rows: list[dict[str, Any]], header: str = "") -> str:
    """Table I (and Table II, timing) in the paper's format, ours next to the paper's."""
    cells = summarize_cells(rows)
    lines = [header] if header else []
    lines += [
        "## Table I: closed-loop results (ours | paper)",
        "",
        "Merge time is over the episodes that merged; planning cost is the per-step mean of J "
        "without the safety terms, along the executed plans.",
        "",
        "| behavior | predictor | spline | runs | success % | collision % | planning cost | "
        "merge time [s] | acceleration | steering rate | "
        "paper success % | paper collision % | paper planning cost | paper merge time |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        paper = PAPER_TABLE_I.get((c.behavior, c.predictor))
        p = ["-"] * 4
        if paper is not None and c.spline_prior == "on":
            p = [f"{paper['success']:.1f}", f"{paper['collision']:.1f}", _paper(paper["cost"]),
                 _paper(paper["merge"])]
        lines.append(
            f"| {c.behavior} | {c.predictor} | {c.spline_prior} | {c.runs} | "
            f"{c.success_pct:.1f} | {c.collision_pct:.1f} | {_fmt(c.planning_cost)} | "
            f"{_fmt(c.merge_time)} | {_fmt(c.acceleration, 3)} | {_fmt(c.steering_rate, 3)} | "
            + " | ".join(p) + " |")
    lines.append("")
    lines.append("The paper's \"SGAN\" rows are its Student-SGAN, compared here with `student`.")
    on = [c for c in cells if c.spline_prior == "on"]
    off = [c for c in cells if c.spline_prior == "off"]
    if on and off:
        lines += ["", "## Table II: spline prior (all cells pooled)", "",
                  "| MPPI | runs | success | merge time [s] | planning cost | paper success | "
                  "paper merge time | paper planning cost |", "|---|---|---|---|---|---|---|---|"]
        for flag in ("on", "off"):
            group = [r for r in rows if r["spline_prior"] == flag]
            merged = [r for r in group if r["success"]]
            success = sum(r["success"] for r in group) / len(group)
            paper = PAPER_TABLE_II[flag]
            lines.append(
                f"| {'with' if flag == 'on' else 'without'} spline prior | {len(group)} | "
                f"{success:.2f} | {_fmt(_mean_std(r['merge_time'] for r in merged))} | "
                f"{_fmt(_mean_std(r['planning_cost'] for r in group))} | "
                f"{paper['success']:.2f} | {_paper(paper['merge'])} | {_paper(paper['cost'])} |")
    lines += ["", "## Computation time per planning step", "",
              "| predictor | spline | steps | mean ± std [ms] | paper [ms] (RTX 3080 Ti) |",
              "|---|---|---|---|---|"]
    by_predictor: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        by_predictor.setdefault((row["predictor"], row["spline_prior"]), []).append(row)
    for (predictor, flag), group in sorted(by_predictor.items()):
        steps = sum(r["steps"] for r in group)
        # Step-weighted mean of the per-episode means; std across episodes.
        mean = sum(r["mean_plan_time_ms"] * r["steps"] for r in group) / max(steps, 1)
        spread = _mean_std(r["mean_plan_time_ms"] for r in group)
        paper = PAPER_TIMING_S.get(predictor)
        paper_text = f"{1e3 * paper[0]:.0f} ± {1e3 * paper[1]:.0f}" if paper else "-"
        lines.append(f"| {predictor} | {flag} | {steps} | {mean:.1f} ± "
                     f"{spread[1] if spread else 0.0:.1f} | {paper_text} |")
    return "\n".join(lines) + "\n"


# -- command line -----------------------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="Monte Carlo evaluation (paper Table I, II, timing)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--behaviors", default=",".join(BEHAVIORS), help="comma list")
    p.add_argument("--predictors", default="cv", help="comma list, e.g. student,cv,idm")
    p.add_argument("--runs", type=int, default=40, help="episodes per cell")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode of a cell")
    p.add_argument("--spline-prior", default="on", choices=["on", "off", "both"])
    p.add_argument("--set", action="append", default=[], metavar="planner.KEY=VALUE",
                   help="planner parameter override (YAML value), repeatable, e.g. "
                        "--set planner.sampling.num_samples=500")
    p.add_argument("--sim-set", action="append", default=[], metavar="KEY=VALUE",
                   help="simulator parameter override (a sim_node key, YAML value), repeatable, "
                        "e.g. --sim-set scenario.behaviors.probabilistic.p_yield=0.2")
    p.add_argument("--planner-params", type=Path, default=None)
    p.add_argument("--sim-params", type=Path, default=None)
    p.add_argument("--out", type=Path, default=Path("out/eval"), help="output folder")
    p.add_argument("--backend", default="local", choices=["local", "ray"])
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="local backend: parallel processes")
    p.add_argument("--address", default=None, help="ray backend: cluster address ('auto')")
    p.add_argument("--plots", action="store_true", help="also draw plots/")
    p.set_defaults(func=run)


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``planner.a.b=VALUE`` items -> nested dict for the planner config (YAML values)."""
    flat = parse_assignments(items)
    for key in flat:
        if not key.startswith("planner."):
            raise ConfigError(key, "overrides look like planner.KEY=VALUE")
    return unflatten({key.removeprefix("planner."): value for key, value in flat.items()})


def build_tasks(args: argparse.Namespace) -> list[EpisodeTask]:
    behaviors = [b for b in args.behaviors.split(",") if b]
    for behavior in behaviors:
        if behavior not in BEHAVIORS:
            raise SystemExit(f"unknown behavior '{behavior}' (known: {', '.join(BEHAVIORS)})")
    predictors = [p for p in args.predictors.split(",") if p]
    from iann_mppi_ros.predictors import available_predictors

    for name in predictors:
        if name not in available_predictors():
            raise SystemExit(f"unknown predictor '{name}' "
                             f"(available: {', '.join(available_predictors())})")
    planner = load_planner_config(args.planner_params or default_params("planner.yaml"),
                                  parse_overrides(args.set))
    sim_params = str((args.sim_params or default_params("sim.yaml")).resolve())
    sim_overrides = tuple(sorted((key, tuple(value) if isinstance(value, list) else value)
                                 for key, value in parse_assignments(args.sim_set).items()))
    probe = EpisodeTask(0, "", "", True, {}, sim_params, sim_overrides)
    sim_config(probe)  # a bad override stops here, before any episode runs
    flags = {"on": [True], "off": [False], "both": [True, False]}[args.spline_prior]
    tasks = []
    for flag in flags:
        values = config_to_dict(planner)
        values["sampling"]["use_spline_prior"] = flag
        for behavior in behaviors:
            for predictor in predictors:
                for i in range(args.runs):
                    tasks.append(EpisodeTask(args.seed + i, behavior, predictor, flag, values,
                                             sim_params, sim_overrides))
    return tasks


def config_fingerprint(tasks: list[EpisodeTask]) -> str:
    """Hash of what decides an episode besides its cell and seed: the planner configuration
    (the spline-prior switch is part of the cell) and the simulator params file."""
    if not tasks:
        return ""
    planner = {**tasks[0].planner, "sampling": {
        k: v for k, v in tasks[0].planner["sampling"].items() if k != "use_spline_prior"}}
    text = (yaml.safe_dump(planner, sort_keys=True) + Path(tasks[0].sim_params).read_text()
            + repr(tasks[0].sim_overrides))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _check_same_configuration(config_path: Path, fingerprint: str, csv_path: Path) -> None:
    """Resuming must not mix episodes of two configurations in one table."""
    if not csv_path.exists() or not config_path.exists():
        return
    previous = (yaml.safe_load(config_path.read_text()) or {}).get("fingerprint")
    if previous and previous != fingerprint:
        raise SystemExit(
            f"iann-mppi eval: {csv_path} holds episodes of another configuration "
            f"(fingerprint {previous}, now {fingerprint}: planner overrides, params files or "
            f"the simulator changed); use a new --out folder")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    try:
        tasks = build_tasks(args)
    except ConfigError as err:
        raise SystemExit(f"iann-mppi eval: {err}") from None
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = args.out / "episodes.csv"
    fingerprint = config_fingerprint(tasks)
    _check_same_configuration(args.out / "config.yaml", fingerprint, csv_path)
    done = {row_key(r) for r in read_rows(csv_path)}
    todo = [t for t in tasks if t.key not in done]
    print(f"iann-mppi eval: {len(tasks)} episodes in the grid, {len(tasks) - len(todo)} "
          f"already in {csv_path}, {len(todo)} to run ({args.backend} backend)", flush=True)
    command = "iann-mppi " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    revision = git_revision()
    (args.out / "config.yaml").write_text(yaml.safe_dump({
        "command": command,
        "git_revision": revision,
        "machine": cpu_model(),
        "fingerprint": fingerprint,
        "planner": tasks[0].planner if tasks else {},
        "sim_params": tasks[0].sim_params if tasks else "",
        "sim_overrides": dict(tasks[0].sim_overrides) if tasks else {},
    }, sort_keys=False))
    start = time.perf_counter()
    if todo:
        appender = CsvAppender(csv_path)
        stream = (run_ray(todo, args.address, args.workers) if args.backend == "ray"
                  else run_local(todo, args.workers))
        succeeded = 0
        with tqdm(total=len(todo), unit="episode", dynamic_ncols=True) as bar:
            for n, row in enumerate(stream, 1):
                appender.write(row)
                succeeded += row["success"]
                bar.set_postfix(success=f"{100.0 * succeeded / n:.0f}%", refresh=False)
                bar.update(1)
        appender.close()
    wall = time.perf_counter() - start
    rows = [r for r in read_rows(csv_path) if r and row_key(r) in {t.key for t in tasks}]
    rate = 60.0 * len(todo) / wall if wall > 0 and todo else 0.0
    header = (f"# iann-mppi eval summary\n\nCommand: `{command}`\n\nGrid: behaviors "
              f"{args.behaviors}; predictors {args.predictors}; {args.runs} runs per cell from "
              f"seed {args.seed}; spline prior {args.spline_prior}. This invocation ran "
              f"{len(todo)} episodes in {wall:.0f} s ({rate:.1f} episodes/min) with the "
              f"{args.backend} backend, {args.workers} workers, on {cpu_model()}; git revision "
              f"{revision}; finished {utc_now()}.\n")
    summary = summary_markdown(rows, header)
    (args.out / "summary.md").write_text(summary)
    print(summary)
    if args.plots:
        from iann_mppi_ros.tools.eval_plots import draw_all

        draw_all(rows, tasks, args.out / "plots")
        print(f"plots in {args.out / 'plots'}")
    return 0

