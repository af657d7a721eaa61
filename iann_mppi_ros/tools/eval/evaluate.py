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
import hashlib
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from iann_mppi_ros.core.config import (
    ConfigError,
    config_to_dict,
    parse_assignments,
)
from iann_mppi_ros.core.planner_config import load_planner_config
from iann_mppi_ros.tools.eval.episodes import EpisodeTask, run_local, run_ray, sim_config
from iann_mppi_ros.tools.eval.results import (
    BEHAVIORS,
    CSV_COLUMNS,
    CsvAppender,
    read_rows,
    row_key,
    summarize_cells,
    summary_markdown,
)
from iann_mppi_ros.tools.paths import default_params
from iann_mppi_ros.tools.provenance import cpu_model, git_revision, utc_now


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
    p.add_argument("--weights", type=Path, default=None, metavar="DIR",
                   help="the neural predictors' weights (a directory written by `iann-mppi "
                        "train`; default: the shipped ones); recorded in config.yaml")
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
    """``planner.a.b=VALUE`` items -> dotted overrides of the planner config (YAML values)."""
    flat = parse_assignments(items)
    for key in flat:
        if not key.startswith("planner."):
            raise ConfigError(key, "overrides look like planner.KEY=VALUE")
    return {key.removeprefix("planner."): value for key, value in flat.items()}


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
    flags = {"on": [True], "off": [False], "both": [True, False]}[args.spline_prior]
    params = args.planner_params or default_params("planner.yaml")
    overrides = parse_overrides(args.set)
    # Each spline setting is validated as it runs (plain MPPI weights need the prior off).
    configs = {flag: load_planner_config(params, {**overrides,
                                                  "sampling.use_spline_prior": flag})
               for flag in flags}
    sim_params = str((args.sim_params or default_params("sim.yaml")).resolve())
    sim_overrides = tuple(sorted((key, tuple(value) if isinstance(value, list) else value)
                                 for key, value in parse_assignments(args.sim_set).items()))
    weights = None if args.weights is None else str(args.weights.resolve())
    probe = EpisodeTask(0, "", "", True, {}, sim_params, sim_overrides)
    sim_config(probe)  # a bad override stops here, before any episode runs
    tasks = []
    for flag in flags:
        values = config_to_dict(configs[flag])  # its use_spline_prior is the flag already
        for behavior in behaviors:
            for predictor in predictors:
                for i in range(args.runs):
                    tasks.append(EpisodeTask(args.seed + i, behavior, predictor, flag, values,
                                             sim_params, sim_overrides, weights))
    return tasks


def _weights_digest(directory: str) -> str:
    """The weights directory's manifest (its files' sha256): other weights, other episodes."""
    return (Path(directory) / "manifest.json").read_text()


def config_fingerprint(tasks: list[EpisodeTask]) -> str:
    """Hash of what decides an episode besides its cell and seed: the planner configuration
    (the spline-prior switch is part of the cell) and the simulator params file."""
    if not tasks:
        return ""
    planner = {**tasks[0].planner, "sampling": {
        k: v for k, v in tasks[0].planner["sampling"].items() if k != "use_spline_prior"}}
    text = (yaml.safe_dump(planner, sort_keys=True) + Path(tasks[0].sim_params).read_text()
            + repr(tasks[0].sim_overrides))
    if tasks[0].weights is not None:  # (absent: the fingerprints of earlier folders hold)
        text += _weights_digest(tasks[0].weights)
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
    from iann_mppi_ros.predictors import make_predictor

    # Each predictor built once here: unusable weights (a WeightsError, one line and exit 2
    # from the CLI) stop the run before any episode, not as a worker's traceback.
    modes = bool(tasks) and bool(tasks[0].planner.get("modes", {}).get("enabled"))
    for name in sorted({t.predictor for t in tasks}):
        predictor = make_predictor(name)
        if modes and not predictor.capabilities.modes:  # the planner would refuse it
            raise SystemExit(f"iann-mppi eval: planner.modes.enabled: predictor '{name}' "
                             "gives one future per candidate (two-mode predictors: "
                             "idm_modes); run it without --set planner.modes.enabled=true")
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
        "weights": (tasks[0].weights if tasks else None) or "shipped",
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
        # The command draws them; eval_plots itself imports only the results and episodes.
        from iann_mppi_ros.tools.eval.plots import draw_all

        draw_all(rows, tasks, args.out / "plots")
        print(f"plots in {args.out / 'plots'}")
    return 0


__all__ = ["BEHAVIORS", "CSV_COLUMNS", "EpisodeTask", "add_parser", "build_tasks",
           "parse_overrides", "read_rows", "run", "summarize_cells", "summary_markdown"]

