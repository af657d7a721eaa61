"""``iann-mppi data generate`` / ``iann-mppi data report``: training data sets as files.

    iann-mppi data generate --policy scripted --episodes 420 -o build/data/scripted.pt
    iann-mppi data generate --policy scripted --push-abort-share 1 --traffic sticky \\
        --episodes 100 -o build/data/push_abort.pt
    iann-mppi data generate --policy planner --predictor cv --traffic sticky \\
        --explore-steer 0.03 --explore-accel 0.2 --explore-speed 0.3 \\
        --episodes 200 --workers 2 -o build/data/planner_cv.pt
    iann-mppi data generate --policy planner --predictor student --weights build/training/weights \\
        ...                                   # a DAgger round: the previous round's student
    iann-mppi data report build/data/*.pt     # the interaction-state shares, markdown
    iann-mppi train --from-episodes build/data/planner_cv.pt ...

Episode ``i`` uses seed ``--seed + i`` and behavior ``i mod 3`` of ``--behaviors`` (cycled, as
the scripted training data); each episode depends only on its seed and the settings, never on
the worker that ran it, and the file lists them in seed order. Sources:

- ``scripted``: ``training_data.ScriptedMergePolicy`` with its ``PolicyMix``;
  ``--push-abort-share`` is the share of its attempts that push, watch the follower and abort
  without a yield (``PushAbortAttempt``);
- ``planner``: the closed-loop planner (``params/planner.yaml`` with ``--set`` overrides) with
  predictor ``cv``, ``idm``, ``idm_oracle`` (IDM given the zones and yield cap of each
  episode's own behavior in the configured traffic, as ``scripts/calibrate_sticky_yield.py``;
  the registry's ``idm_oracle`` is fixed at the sticky zones) or a neural one (``--weights``
  a directory of ``iann-mppi train``), its executed commands and reference speed perturbed
  (``planner_episodes.Exploration``).

``--traffic`` picks the traffic: ``params`` (default) the sim params file as it is,
``sticky`` the calibrated sticky-yield traffic of ``results/calibration`` (``yield_model:
sticky`` for probabilistic and uncooperative drivers, uncooperative ``gap_draw_max`` 6.4 m),
``per_step`` the previous scenario (``sim_node.config.per_step_scenario``, the data of the
previous weights); ``--sim-set`` adds simulator overrides on top. The file (``-o``) is the
episodes format of ``iann-mppi data commonroad -o`` (``episode_file.load_episodes`` reads it) plus,
per episode, the drivers' yield decisions (``vehicle_yielding [S, M]``), the world's zone
geometry and the episode's source; ``FILE.json`` beside it holds the command, git revision,
settings and the report.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from iann_mppi_ros.core.config import (
    ConfigError,
    parse_assignments,
)
from iann_mppi_ros.core.yield_zones import YieldZoneGeometry
from iann_mppi_ros.output_path import claim_output
from iann_mppi_ros.predictors.dataset import EpisodeTracks
from iann_mppi_ros.tools.data.data_report import DataReport, data_report, markdown_table
from iann_mppi_ros.tools.data.episode_file import episodes_to_blob, load_episodes
from iann_mppi_ros.tools.data.planner_episodes import (
    ORACLE,
    Exploration,
    exploration_dict,
    oracle_predictor,
    run_planner_episode,
)
from iann_mppi_ros.tools.data.training_data import PolicyMix, run_scripted_episode
from iann_mppi_ros.tools.paths import default_params
from iann_mppi_ros.tools.provenance import git_revision, utc_now

BEHAVIOR_CYCLE = ("probabilistic", "uncooperative", "cooperative")
# The frozen sticky-yield traffic as calibrated (results/calibration/README.md): the params
# file's interactive traffic, the uncooperative drivers' zone also the sticky one (what the
# IDM oracle there predicts and the report's "push" there is).
STICKY_TRAFFIC = (("scenario.behaviors.probabilistic.yield_model", "sticky"),
                  ("scenario.behaviors.uncooperative.yield_model", "sticky"),
                  ("scenario.behaviors.uncooperative.gap_draw_max", 6.4))
# The previous scenario (sim_node.config.per_step_scenario): the previous weights' data.
PER_STEP_TRAFFIC = (("scenario.behaviors.probabilistic.yield_model", "per_step"),
                    ("scenario.behaviors.uncooperative.gap_draw_max", 0.0))
TRAFFIC = {"params": (), "sticky": STICKY_TRAFFIC, "per_step": PER_STEP_TRAFFIC}
SOURCES = ("scripted", "planner")


@dataclass(frozen=True)
class GenerationTask:
    """One data episode to run: everything a worker needs, picklable."""

    seed: int
    behavior: str
    source: str  # "scripted" | "planner"
    sim_params: str
    sim_overrides: tuple[tuple[str, Any], ...] = ()
    mix: PolicyMix = field(default_factory=PolicyMix)  # scripted
    predictor: str = "cv"  # planner
    weights: str | None = None
    planner: dict[str, Any] = field(default_factory=dict)  # nested PlannerConfig values
    exploration: Exploration = field(default_factory=Exploration)


@dataclass
class GeneratedEpisode:
    """An episode of a data set: tracks (with their yield labels ``vehicle_yielding``), the
    world's zone geometry and what produced it."""

    tracks: EpisodeTracks
    zones: YieldZoneGeometry
    info: dict[str, Any]


def scenario_config(sim_params: str, overrides: tuple[tuple[str, Any], ...]):
    """``SimConfig`` of a sim params file with ``--sim-set`` style overrides."""
    from sim_node.config import load_sim_node_config

    return load_sim_node_config(sim_params, dict(overrides)).scenario


_CACHE: dict[Any, Any] = {}


def _world(task: GenerationTask):
    from sim_node.world import TrafficWorld

    key = ("world", task.sim_params, task.sim_overrides)
    if key not in _CACHE:
        _CACHE[key] = TrafficWorld(scenario_config(task.sim_params, task.sim_overrides))
    return _CACHE[key]


def _planner(task: GenerationTask, sim):
    from iann_mppi_ros.core.config import build_config
    from iann_mppi_ros.core.planner import IannMppiPlanner
    from iann_mppi_ros.core.planner_config import PlannerConfig
    from iann_mppi_ros.predictors import make_predictor

    # The oracle depends on the behavior's zones; the others are one predictor for all.
    behavior = task.behavior if task.predictor == ORACLE else ""
    key = ("planner", task.predictor, task.weights, behavior, repr(task.planner),
           task.sim_params, task.sim_overrides)
    if key not in _CACHE:
        if task.predictor == ORACLE:
            predictor = oracle_predictor(sim, task.behavior)
        elif task.weights:
            predictor = make_predictor(task.predictor, weights=task.weights)
        else:
            predictor = make_predictor(task.predictor)
        config = build_config(PlannerConfig, task.planner, prefix="planner")
        _CACHE[key] = IannMppiPlanner(config, predictor)
    return _CACHE[key]


def run_task(task: GenerationTask) -> GeneratedEpisode:
    """Run one data episode in this process (world and planner cached per process)."""
    if not _CACHE.get("threads_set"):
        torch.set_num_threads(1)  # episodes run in parallel processes
        _CACHE["threads_set"] = True
    start = time.perf_counter()
    world = _world(task)
    sim = world.config
    info: dict[str, Any] = {"source": task.source}
    if task.source == "scripted":
        tracks, policy = run_scripted_episode(world, task.seed, task.behavior, task.mix)
        info["push_outcomes"] = list(policy.push_outcomes)
    else:
        episode = run_planner_episode(world, _planner(task, sim), task.seed, task.behavior,
                                      task.exploration)
        tracks = episode.tracks
        info.update(predictor=task.predictor, speed_factor=episode.speed_factor,
                    mean_abs_perturbation=list(episode.mean_abs_perturbation))
    info["wall_s"] = time.perf_counter() - start
    zones = sim.behaviors.get(task.behavior).zone_geometry(sim.zones)
    return GeneratedEpisode(tracks, zones, info)


def generate(tasks: list[GenerationTask], workers: int = 1) -> Iterator[GeneratedEpisode]:
    """The tasks' episodes, in task order, over ``workers`` local processes."""
    if workers <= 1:
        for task in tasks:
            yield run_task(task)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        yield from pool.map(run_task, tasks)


# -- files --------------------------------------------------------------------------------------
def episodes_blob(episodes: list[GeneratedEpisode]) -> list[dict]:
    blob = episodes_to_blob([e.tracks for e in episodes])
    for entry, episode in zip(blob, episodes, strict=True):
        entry["yield_zones"] = asdict(episode.zones)
        entry["source"] = json.dumps(episode.info)
    return blob


def load_generated(path: str | Path) -> list[GeneratedEpisode]:
    """The episodes of a file written by ``iann-mppi data generate``."""
    tracks = load_episodes(path)
    blob = torch.load(path, weights_only=True)
    out = []
    for t, entry in zip(tracks, blob, strict=True):
        if t.vehicle_yielding is None or "yield_zones" not in entry:
            raise ValueError(f"{path}: episodes without yield labels or zones (not written by "
                             "iann-mppi data generate)")
        out.append(GeneratedEpisode(t, YieldZoneGeometry(**entry["yield_zones"]),
                                    json.loads(entry["source"])))
    return out


def report_of(episodes: list[GeneratedEpisode]) -> DataReport:
    report = data_report([e.tracks for e in episodes], [e.zones for e in episodes])
    push = [o for e in episodes for o in e.info.get("push_outcomes", [])]
    if push:
        report.terminations.update({f"push_{o}": push.count(o) for o in set(push)})
    return report


# -- command line -------------------------------------------------------------------------------
def data_report_doc() -> str:
    from iann_mppi_ros.tools.data import data_report as module

    return module.__doc__ or ""


def add_parsers(data: argparse._SubParsersAction) -> None:
    g = data.add_parser("generate", help="simulate a training data set (scripted or planner)",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    g.add_argument("-o", "--out", type=Path, required=True, help="episodes file (.pt)")
    g.add_argument("--policy", choices=SOURCES, default="scripted",
                   help="who drives the ego: the scripted data policy or the planner")
    g.add_argument("--episodes", type=int, default=20)
    g.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    g.add_argument("--behaviors", default=",".join(BEHAVIOR_CYCLE),
                   help="comma list, cycled over the episodes")
    g.add_argument("--traffic", choices=tuple(TRAFFIC), default="params",
                   help="params: the sim params file as it is; sticky: the calibrated "
                        "sticky-yield traffic of results/calibration; per_step: the previous "
                        "scenario (per-step yields, equal uncooperative gaps)")
    g.add_argument("--sim-set", action="append", default=[], metavar="KEY=VALUE",
                   help="simulator override (a sim_node key, YAML value), repeatable")
    g.add_argument("--sim-params", type=Path, default=None)
    g.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="parallel processes")
    g.add_argument("--force", action="store_true", help="replace an existing --out")
    s = g.add_argument_group("scripted policy")
    s.add_argument("--push-abort-share", type=float, default=0.0,
                   help="share of attempts that push, watch the follower, abort without yield")
    p = g.add_argument_group("planner")
    p.add_argument("--predictor", default="cv",
                   help=f"cv, idm, {ORACLE}, student, student_stochastic, teacher")
    p.add_argument("--weights", type=Path, default=None,
                   help="weights directory of a neural predictor (default: the shipped ones)")
    p.add_argument("--set", action="append", default=[], metavar="planner.KEY=VALUE",
                   help="planner parameter override (YAML value), repeatable")
    p.add_argument("--planner-params", type=Path, default=None)
    p.add_argument("--explore-steer", type=float, default=0.0,
                   help="std [rad] of the executed steering's AR(1) perturbation")
    p.add_argument("--explore-accel", type=float, default=0.0,
                   help="std [m/s^2] of the executed acceleration's AR(1) perturbation")
    p.add_argument("--explore-correlation", type=float, default=1.0,
                   help="time constant [s] of the perturbation")
    p.add_argument("--explore-speed", type=float, default=0.0,
                   help="reference speed x (1 + U(-s, s)) per episode")
    g.set_defaults(func=run_generate)
    r = data.add_parser("report", help="interaction-state shares of generated data sets",
                        description=data_report_doc(),
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("files", type=Path, nargs="+", metavar="FILE")
    r.add_argument("--by-behavior", action="store_true",
                   help="also one row per behavior model of each file")
    r.set_defaults(func=run_report)


def build_tasks(args: argparse.Namespace) -> list[GenerationTask]:
    """The episodes the arguments ask for (a bad setting: SystemExit naming it)."""
    from iann_mppi_ros.core.planner_config import load_planner_config
    from iann_mppi_ros.predictors import available_predictors
    from iann_mppi_ros.tools.eval.evaluate import parse_overrides

    behaviors = [b for b in args.behaviors.split(",") if b]
    for behavior in behaviors:
        if behavior not in BEHAVIOR_CYCLE:
            raise SystemExit(f"unknown behavior '{behavior}' (known: {', '.join(BEHAVIOR_CYCLE)})")
    if args.episodes < 1:
        raise SystemExit("--episodes must be >= 1")
    sim_params = str((args.sim_params or default_params("sim.yaml")).resolve())
    values = dict(TRAFFIC[args.traffic])
    try:
        values.update(parse_assignments(args.sim_set))
        overrides = tuple(sorted((k, tuple(v) if isinstance(v, list) else v)
                                 for k, v in values.items()))
        scenario_config(sim_params, overrides)  # a bad override stops here
        planner: dict[str, Any] = {}
        if args.policy == "planner":
            from iann_mppi_ros.core.config import config_to_dict

            params = args.planner_params or default_params("planner.yaml")
            planner = config_to_dict(load_planner_config(params, parse_overrides(args.set)))
        mix = PolicyMix(push_abort_share=args.push_abort_share)
        exploration = Exploration(args.explore_steer, args.explore_accel,
                                  args.explore_correlation, args.explore_speed)
    except (ConfigError, ValueError) as err:
        raise SystemExit(f"iann-mppi data generate: {err}") from None
    if args.policy == "planner" and args.predictor not in {*available_predictors(), ORACLE}:
        raise SystemExit(f"unknown predictor '{args.predictor}' (available: "
                         f"{', '.join([*available_predictors(), ORACLE])})")
    if args.weights is not None and (args.policy != "planner"
                                     or args.predictor in ("cv", "idm", ORACLE)):
        raise SystemExit("iann-mppi data generate: --weights is for a neural predictor of "
                         "--policy planner (student, student_stochastic, teacher, ...)")
    weights = str(args.weights) if args.weights else None
    return [GenerationTask(args.seed + i, behaviors[i % len(behaviors)], args.policy,
                           sim_params, overrides, mix, args.predictor, weights, planner,
                           exploration) for i in range(args.episodes)]


def run_generate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    tasks = build_tasks(args)
    out = claim_output(args.out, kind="file", force=args.force)
    if args.policy == "planner" and args.predictor != ORACLE:
        _planner(tasks[0], scenario_config(tasks[0].sim_params, tasks[0].sim_overrides))
    start = time.perf_counter()
    episodes = list(tqdm(generate(tasks, args.workers), total=len(tasks), unit="episode",
                         dynamic_ncols=True, mininterval=1.0))
    wall = time.perf_counter() - start
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(episodes_blob(episodes), out)
    report = report_of(episodes)
    command = "iann-mppi " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    meta = {"command": command, "git_revision": git_revision(), "finished": utc_now(),
            "wall_s": wall, "workers": args.workers, "policy": args.policy,
            "sim_overrides": dict(tasks[0].sim_overrides),
            "push_abort_share": args.push_abort_share,
            "predictor": args.predictor if args.policy == "planner" else None,
            "weights": tasks[0].weights,
            "exploration": exploration_dict(tasks[0].exploration),
            "report": report.as_dict()}
    Path(f"{out}.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(f"wrote {out} ({len(episodes)} episodes, {wall:.0f} s, {args.workers} workers)")
    print(markdown_table({out.stem: report}))
    return 0


def run_report(args: argparse.Namespace) -> int:
    reports = {}
    for path in args.files:
        try:
            episodes = load_generated(path)
            reports[path.stem] = report_of(episodes)
            behaviors = sorted({e.tracks.behavior for e in episodes})
            for behavior in behaviors if args.by_behavior else ():
                reports[f"{path.stem} / {behavior}"] = report_of(
                    [e for e in episodes if e.tracks.behavior == behavior])
        except (OSError, ValueError, KeyError) as err:
            print(f"iann-mppi data report: error: {path}: {err}", file=sys.stderr)
            return 1
    print(markdown_table(reports))
    return 0
