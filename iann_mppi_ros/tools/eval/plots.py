"""Plots for ``iann-mppi eval --plots``: the results as bars and distributions, and episodes.

Example and comparison episodes are re-simulated from their seeds (episodes are deterministic),
so the CSV stays the single record of a run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from iann_mppi_ros.tools.eval.episodes import EpisodeTask, simulate_episode  # noqa: E402
from iann_mppi_ros.tools.eval.results import BEHAVIORS, summarize_cells  # noqa: E402


def draw_all(rows: list[dict[str, Any]], tasks: list[EpisodeTask], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [success_collision_bars(rows, out / "success_collision.png"),
             merge_time_distributions(rows, out / "merge_time.png")]
    paths += example_episodes(rows, tasks, out)
    paths += predictor_comparisons(rows, tasks, out)
    return paths


def success_collision_bars(rows: list[dict[str, Any]], path: Path) -> Path:
    """Success and collision rate per cell with their Wilson 95 % intervals, one panel per
    behavior, predictors side by side."""
    cells = summarize_cells(rows)
    behaviors = [b for b in BEHAVIORS if any(c.behavior == b for c in cells)]
    behaviors += sorted({c.behavior for c in cells} - set(behaviors))
    fig, axes = plt.subplots(1, len(behaviors), sharey=True, squeeze=False,
                             figsize=(max(6.0, 3.2 * len(behaviors)), 4.2))
    for ax, behavior in zip(axes[0], behaviors, strict=True):
        group = [c for c in cells if c.behavior == behavior]
        x = np.arange(len(group))
        for offset, rate, interval, name, colour in (
                (-0.2, "success_pct", "success_ci_pct", "success", "tab:green"),
                (0.2, "collision_pct", "collision_ci_pct", "collision", "tab:red")):
            values = np.array([getattr(c, rate) for c in group])
            bounds = np.array([getattr(c, interval) for c in group]).reshape(-1, 2)
            errors = np.stack([values - bounds[:, 0], bounds[:, 1] - values])
            ax.bar(x + offset, values, 0.4, yerr=errors, capsize=3, label=f"{name} %",
                   color=colour, ecolor="black")
        labels = [c.predictor if c.spline_prior == "on" else f"{c.predictor}\nno spline"
                  for c in group]
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_title(f"{behavior} IDM (n = {group[0].runs} per bar)", fontsize=9)
        ax.set_ylim(0, 105)
    axes[0][0].set_ylabel("% of episodes (Wilson 95 % interval)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def merge_time_distributions(rows: list[dict[str, Any]], path: Path) -> Path:
    cells = summarize_cells(rows)
    data, labels = [], []
    for c in cells:
        times = [r["merge_time"] for r in rows if (r["behavior"], r["predictor"],
                 r["spline_prior"]) == (c.behavior, c.predictor, c.spline_prior) and r["success"]]
        data.append(times or [np.nan])
        labels.append(f"{c.behavior[:5]}\n{c.predictor}\n{c.spline_prior}")
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(cells) + 2), 4.0))
    ax.boxplot(data, showfliers=True)
    for i, times in enumerate(data, 1):
        ax.scatter(np.full(len(times), i) + np.linspace(-0.15, 0.15, len(times)), times, s=8,
                   alpha=0.6, color="tab:blue")
    ax.set_xticks(np.arange(1, len(cells) + 1), labels, fontsize=8)
    ax.set_ylabel("merge time [s] (merged episodes)")
    ax.set_title("Merge-time distributions")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _simulate(task: EpisodeTask):
    return simulate_episode(task).log


def example_episodes(rows: list[dict[str, Any]], tasks: list[EpisodeTask],
                     out: Path) -> list[Path]:
    from sim_node.plot import render_episode

    paths = []
    seen = set()
    for task in tasks:
        cell = (task.behavior, task.predictor, task.spline_prior)
        if cell in seen:
            continue
        seen.add(cell)
        log = _simulate(task)
        name = f"episode_{task.behavior}_{task.predictor}_spline-{task.key[2]}_seed{task.seed}"
        paths.append(render_episode(
            log, out / f"{name}.png",
            title=f"{task.behavior} IDM, {task.predictor}, spline {task.key[2]}, "
                  f"seed {task.seed}: {log.termination_reason}"))
    return paths


def predictor_comparisons(rows: list[dict[str, Any]], tasks: list[EpisodeTask],
                          out: Path) -> list[Path]:
    """The paper's Fig. "SGAN vs CV" (probabilistic) and "SGAN vs IDM" (uncooperative): the same
    seed under two predictors, picking a seed where their outcomes differ when there is one."""
    from sim_node.plot import render_episodes

    outcome = {(r["behavior"], r["predictor"], r["spline_prior"], r["seed"]): r for r in rows}
    paths = []
    for behavior, other in (("probabilistic", "cv"), ("uncooperative", "idm")):
        seeds = sorted({t.seed for t in tasks if t.behavior == behavior})
        pairs = [(outcome.get((behavior, "student", "on", s)), outcome.get((behavior, other,
                                                                             "on", s)))
                 for s in seeds]
        pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
        if not pairs:
            continue
        differing = [p for p in pairs if p[0]["termination_reason"] != p[1]["termination_reason"]]
        seed = (differing or pairs)[0][0]["seed"]
        logs, titles = [], []
        for predictor in (other, "student"):
            task = next(t for t in tasks if t.key == (behavior, predictor, "on", seed))
            log = _simulate(task)
            logs.append(log)
            titles.append(f"{behavior} IDM, seed {seed}, {predictor}: {log.termination_reason}")
        paths.append(render_episodes(logs, out / f"compare_{behavior}_student_vs_{other}.png",
                                     titles))
    return paths


__all__ = ["BEHAVIORS", "draw_all"]
