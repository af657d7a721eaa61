"""``iann-mppi bench --sweep``: how the planning step grows with K, N and H.

Each point of the sweep is a planner configuration (K samples, N vehicles considered, ego
horizon H; the prediction horizon stays H_pred = 8, the only one the student predicts). At each
point ours with constant velocity, ours with the student and the pytorch-mppi peer (the same
K and H, the peer of ``iann-mppi bench``) take turns on every observation of the same
closed-loop episodes, and the per-stage times of our step (``IannMppiPlanner.stage_timing``:
inputs, prior, sampling, rollout, prediction, cost, update) are recorded with it. Besides the
wall time, each step's CPU time on its thread (``time.thread_time``; the step runs on one
thread with ``--threads 1``) is recorded: it leaves out the time the process waited for a
core, so on a loaded machine it is the steadier measure of the work itself. The medians, the
stage shares and the peer ratio of every point go to JSON; the growth exponent along each axis
is fitted on log-log scale, and ``--plot`` draws it.

Load correction: a loaded machine is slower by a factor that drifts over the minutes a sweep
takes, so points measured at different times are not comparable as they are. A yardstick,
ours with constant velocity at the centre point (K = 1500, N = 5, H = 17), takes its turn at
every point too; ``load_corrected_ms`` is a median scaled by the sweep's median yardstick over
the point's own (the exponents are fitted on it, and on wall and CPU time as measured).

``--repeat R`` makes R passes over the grid and keeps each figure's median over them.

Grids: ``axes`` (default) varies one axis at a time around K = 1500, N = 5, H = 17 (13 points);
``full`` is every combination (96 points), for the "what fits in a budget" table.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from iann_mppi_ros.core.observation import Observation
from iann_mppi_ros.core.planner import STAGES, IannMppiPlanner
from iann_mppi_ros.core.planner_config import PlannerConfig
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.tools.bench.timers import PeerTimer, interleaved

K_VALUES = (250, 500, 1000, 1500, 3000, 6000, 12000, 24000)
N_VALUES = (1, 3, 5, 8)
H_VALUES = (10, 17, 30)
CENTRE = {"K": 1500, "N": 5, "H": 17}
BUDGETS_MS = (50.0, 100.0)
PREDICTORS = ("cv", "student")


def sweep_points(grid: str) -> list[dict[str, int]]:
    """The (K, N, H) points of a grid, each once, in a fixed order."""
    if grid == "full":
        return [{"K": k, "N": n, "H": h} for h in H_VALUES for n in N_VALUES for k in K_VALUES]
    points = [{**CENTRE, "K": k} for k in K_VALUES]
    points += [{**CENTRE, "N": n} for n in N_VALUES if n != CENTRE["N"]]
    points += [{**CENTRE, "H": h} for h in H_VALUES if h != CENTRE["H"]]
    return points


def point_config(config: PlannerConfig, point: dict[str, int]) -> PlannerConfig:
    """``config`` at one sweep point. The spline modes keep their share of K (M = K / 5 per
    neighbouring lane, 300 of 1500 by default), so the prior's share of the samples does
    not change along K."""
    k = point["K"]
    spline = max(1, round(config.sampling.samples_per_spline * k / config.sampling.num_samples))
    return replace(config, horizon=point["H"], num_vehicles=point["N"],
                   sampling=replace(config.sampling, num_samples=k, samples_per_spline=spline))


class StageTimer:
    """One planner's planning steps: (wall ms, stage ms, vehicles considered) per call."""

    def __init__(self, planner: IannMppiPlanner) -> None:
        self.planner = planner
        planner.stage_timing = True
        planner.reset()

    def __call__(self, obs: Observation) -> tuple[float, dict[str, float], int, float]:
        cpu = time.thread_time()
        start = time.perf_counter()
        result = self.planner.plan(obs)
        if self.planner.device.type == "cuda":
            torch.cuda.synchronize(self.planner.device)
        wall = 1e3 * (time.perf_counter() - start)
        return (wall, result.extras["stage_ms"], len(result.vehicle_ids),
                1e3 * (time.thread_time() - cpu))


class CpuTimedPeer:
    """:class:`~iann_mppi_ros.tools.bench.timers.PeerTimer` with the step's thread CPU time."""

    def __init__(self, peer: PeerTimer) -> None:
        self.peer = peer

    def __call__(self, obs: Observation) -> tuple[float, float]:
        cpu = time.thread_time()
        wall = self.peer(obs)
        return wall, 1e3 * (time.thread_time() - cpu)


def summarize_stages(times: list[tuple[float, dict[str, float], int, float]],
                     ) -> dict[str, object]:
    """Median wall time, p95, median CPU time, per-stage medians (wall) and their shares of
    the stages' sum."""
    walls = [t[0] for t in times]
    stages = {s: statistics.median(t[1][s] for t in times) for s in STAGES}
    total = sum(stages.values())
    return {
        "median_ms": statistics.median(walls), "p95_ms": float(np.percentile(walls, 95)),
        "cpu_median_ms": statistics.median(t[3] for t in times),
        "steps": len(walls), "stage_ms": stages,
        "stage_share": {s: v / total if total > 0 else 0.0 for s, v in stages.items()},
        "vehicles_considered": statistics.median(t[2] for t in times),
    }


def fit_exponent(xs: list[float], ys: list[float]) -> float | None:
    """Least-squares slope of log(y) against log(x): y ~ x^slope (None below 2 points)."""
    if len(xs) < 2:
        return None
    slope, _ = np.polyfit(np.log(xs), np.log(ys), 1)
    return float(slope)


def exponents(points: list[dict[str, object]], measure: str = "load_corrected_ms",
              ) -> dict[str, dict[str, float | None]]:
    """Growth exponent along each axis through the centre, per contender, of ``measure``
    (``load_corrected_ms``, ``median_ms``: wall as measured; ``cpu_median_ms``: thread CPU
    time). K is fitted over all K and from
    K = 1500 up (the issue's target range)."""
    out: dict[str, dict[str, float | None]] = {}
    for who in (*PREDICTORS, "pytorch_mppi"):
        fits: dict[str, float | None] = {}
        for axis, low in (("K", 0), ("K_from_1500", 1500), ("N", 0), ("H", 0)):
            name = axis[0]
            line = [p for p in points if who in p and all(
                p[a] == CENTRE[a] for a in CENTRE if a != name) and p[name] >= low]
            if who == "pytorch_mppi" and name == "N":
                continue  # the peer plans without vehicles
            line.sort(key=lambda p: p[name])
            fits[axis] = fit_exponent([p[name] for p in line],
                                      [p[who][measure] for p in line])
        out[who] = fits
    return out


def fits_in_budget(points: list[dict[str, object]], measure: str = "median_ms",
                   ) -> dict[str, dict[str, object]]:
    """Per contender, budget and (N, H) present: the largest swept K whose median is within
    the budget, and the K where the log-log line through the two neighbouring points crosses
    it (None when no swept K fits)."""
    out: dict[str, dict[str, object]] = {}
    for who in PREDICTORS:
        per: dict[str, object] = {}
        for budget in BUDGETS_MS:
            for n in N_VALUES:
                for h in H_VALUES:
                    line = sorted((p for p in points if p["N"] == n and p["H"] == h),
                                  key=lambda p: p["K"])
                    if len(line) < 2:
                        continue
                    ks = [p["K"] for p in line]
                    ms = [p[who][measure] for p in line]
                    inside = [k for k, m in zip(ks, ms, strict=True) if m <= budget]
                    crossing = None
                    for i in range(len(ks) - 1):
                        if ms[i] <= budget < ms[i + 1]:
                            t = (math.log(budget) - math.log(ms[i])) / (
                                math.log(ms[i + 1]) - math.log(ms[i]))
                            crossing = round(math.exp(math.log(ks[i]) + t * (
                                math.log(ks[i + 1]) - math.log(ks[i]))))
                    per[f"{budget:g}ms_N{n}_H{h}"] = {
                        "largest_swept_K": max(inside) if inside else None,
                        "K_at_budget": crossing if crossing is not None else (
                            f"> {ks[-1]}" if ms[-1] <= budget else None)}
        out[who] = per
    return out


def run_sweep(config: PlannerConfig, device: torch.device, observations: list[Observation],
              warmup: int, grid: str, with_peer: bool = True, passes: int = 1,
              log=print) -> dict[str, object]:
    """Every point of ``grid``, ``passes`` times over: ours (cv, student), the peer and the
    yardstick, interleaved per observation. With several passes each figure of a point is the
    median over the passes (each pass load-corrected by its own yardstick), so a burst of load
    during one pass moves it less."""
    runs = [_one_pass(config, device, observations, warmup, grid, with_peer, log)
            for _ in range(passes)]
    points = [_median_tree([run[i] for run in runs]) for i in range(len(runs[0]))]
    for point, (k, n, h) in zip(points, ((p["K"], p["N"], p["H"]) for p in runs[0]),
                                strict=True):
        point.update(K=k, N=n, H=h)
    return {"grid": grid, "passes": passes, "points": points,
            "exponents": exponents(points),
            "exponents_wall": exponents(points, "median_ms"),
            "exponents_cpu_time": exponents(points, "cpu_median_ms"),
            "fits_in_budget": fits_in_budget(points),
            "fits_in_budget_load_corrected": fits_in_budget(points, "load_corrected_ms")}


def _median_tree(trees: list) -> object:
    """The element-wise median of equally shaped nested dicts / lists of numbers."""
    first = trees[0]
    if isinstance(first, dict):
        return {key: _median_tree([t[key] for t in trees]) for key in first}
    if isinstance(first, list):
        return [_median_tree([t[i] for t in trees]) for i in range(len(first))]
    return statistics.median(trees)


def _one_pass(config: PlannerConfig, device: torch.device, observations: list[Observation],
              warmup: int, grid: str, with_peer: bool, log) -> list[dict[str, object]]:
    points: list[dict[str, object]] = []
    for point in sweep_points(grid):
        cfg = point_config(config, point)
        load = os.getloadavg()[0]
        timers = [StageTimer(IannMppiPlanner(cfg, make_predictor(name))) for name in PREDICTORS]
        if with_peer:
            timers.append(CpuTimedPeer(PeerTimer(cfg, device, observations[0])))
        timers.append(StageTimer(IannMppiPlanner(point_config(config, CENTRE),
                                                 make_predictor("cv"))))  # the yardstick
        results = interleaved(timers, observations, warmup)
        yardstick = results.pop()
        row: dict[str, object] = dict(point)
        for name, times in zip(PREDICTORS, results, strict=False):
            row[name] = summarize_stages(times)
        if with_peer:
            walls = [t[0] for t in results[-1]]
            peer = statistics.median(walls)
            row["pytorch_mppi"] = {"median_ms": peer, "p95_ms": float(np.percentile(walls, 95)),
                                   "cpu_median_ms": statistics.median(t[1] for t in results[-1])}
            row["peer_ratio_cv"] = peer / row["cv"]["median_ms"]
            row["peer_ratio_cv_cpu"] = (row["pytorch_mppi"]["cpu_median_ms"]
                                        / row["cv"]["cpu_median_ms"])
        row["yardstick_ms"] = statistics.median(t[0] for t in yardstick)
        row["load_average_1min"] = [load, os.getloadavg()[0]]
        points.append(row)
        peer_text = (f", peer {row['pytorch_mppi']['median_ms']:7.2f} ms "
                     f"(ratio {row['peer_ratio_cv']:.2f})") if with_peer else ""
        log(f"K {point['K']:>5} N {point['N']} H {point['H']:>2}: "
            f"cv {row['cv']['median_ms']:7.2f} ms (CPU {row['cv']['cpu_median_ms']:.2f}), "
            f"student {row['student']['median_ms']:7.2f} ms "
            f"(CPU {row['student']['cpu_median_ms']:.2f}){peer_text}; load {load:.2f}")
    typical = statistics.median(p["yardstick_ms"] for p in points)
    for p in points:
        p["yardstick_median_ms"] = typical  # of this pass
        for who in (*PREDICTORS, "pytorch_mppi"):
            if who in p:
                p[who]["load_corrected_ms"] = p[who]["median_ms"] * typical / p["yardstick_ms"]
    return points


def plot_sweep(sweep: dict[str, object], path: Path, title: str) -> None:
    """Log-log medians along each axis through the centre, budgets dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullLocator, ScalarFormatter

    points = sweep["points"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), sharey=True)
    styles = {"cv": ("tab:blue", "o"), "student": ("tab:red", "s"),
              "pytorch_mppi": ("tab:gray", "^")}
    for ax, axis in zip(axes, ("K", "N", "H"), strict=True):
        line = sorted((p for p in points if all(p[a] == CENTRE[a] for a in CENTRE if a != axis)),
                      key=lambda p: p[axis])
        for who, (colour, marker) in styles.items():
            if axis == "N" and who == "pytorch_mppi":
                continue
            rows = [p for p in line if who in p]
            if rows:
                slope = sweep["exponents"][who].get(axis)
                label = who if slope is None else f"{who} (slope {slope:.2f})"
                ax.plot([p[axis] for p in rows], [p[who]["load_corrected_ms"] for p in rows],
                        marker=marker, color=colour, label=label)
                ax.plot([p[axis] for p in rows], [p[who]["median_ms"] for p in rows],
                        marker=marker, color=colour, linestyle="none", alpha=0.35,
                        markerfacecolor="none")
        for budget in BUDGETS_MS:
            ax.axhline(budget, color="k", linestyle="--", linewidth=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks([p[axis] for p in line])
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_locator(NullLocator())
        ax.tick_params(axis="x", labelsize=7)
        ax.set_xlabel({"K": "K samples (N = 5, H = 17)", "N": "N vehicles (K = 1500, H = 17)",
                       "H": "H steps (K = 1500, N = 5)"}[axis])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("step median [ms], load-corrected (hollow: as measured)")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
