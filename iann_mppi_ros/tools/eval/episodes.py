"""Episodes of ``iann-mppi eval``: what one episode is (``EpisodeTask``) and how it runs, in
this process, in local worker processes or as Ray tasks. Deterministic: an episode's row
depends only on its task (seed, cell, configuration), never on the worker that ran it.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

from iann_mppi_ros.core.config import build_config
from iann_mppi_ros.core.planner_config import PlannerConfig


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
    weights: str | None = None  # the neural predictors' weights directory (None: shipped)

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.behavior, self.predictor, _onoff(self.spline_prior), self.seed)


def _onoff(flag: bool) -> str:
    return "on" if flag else "off"


_WORKER_CACHE: dict[Any, Any] = {}


def planner_for_task(task: EpisodeTask):
    """This process's cached planner for ``task`` (its predictor, weights and configuration)."""
    from iann_mppi_ros.planning import (
        PlannerSetup,
        PredictorSettings,
        make_configured_predictor,
        planner_from_config,
    )
    from iann_mppi_ros.predictors import WEIGHTED_PREDICTORS

    planner_key = ("planner", task.predictor, task.weights,
                   repr(sorted(_flat_items(task.planner))))
    if planner_key not in _WORKER_CACHE:
        config = build_config(PlannerConfig, task.planner, prefix="planner")
        setup = PlannerSetup(config, PredictorSettings(model=task.predictor))
        predictor = None
        if task.weights is not None and task.predictor in WEIGHTED_PREDICTORS:
            predictor = make_configured_predictor(setup.predictor, weights=task.weights)
        _WORKER_CACHE[planner_key] = planner_from_config(setup, predictor)
    return _WORKER_CACHE[planner_key]


def simulate_episode(task: EpisodeTask):
    """Run ``task``'s episode with this process's cached planner and world: an
    ``EpisodeResult``. Deterministic: the planner and the world are reset from the seed."""
    from iann_mppi_ros.closed_loop import run_episode
    from sim_node.world import TrafficWorld

    planner = planner_for_task(task)
    world_key = ("world", task.sim_params, task.sim_overrides)
    if world_key not in _WORKER_CACHE:
        _WORKER_CACHE[world_key] = TrafficWorld(sim_config(task).scenario)
    return run_episode(_WORKER_CACHE[world_key], planner, task.seed, task.behavior)


def sim_config(task: EpisodeTask):
    """The task's ``SimNodeConfig``: its params file with ``--sim-set`` overrides applied."""
    from sim_node.config import load_sim_node_config

    return load_sim_node_config(task.sim_params, dict(task.sim_overrides))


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
        "fallback_steps": m.fallback_steps,
        # The headless runner plans in process: a predictor that fails raises, never falls
        # back, so these are 0 here; ROS-run rows carry the node's counts.
        "planner_fallback_steps": m.planner_fallback_steps,
        "predictor_fallback_steps": m.predictor_fallback_steps,
        "wall_s": time.perf_counter() - start,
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


