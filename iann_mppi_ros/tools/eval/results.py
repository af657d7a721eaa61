"""Results of ``iann-mppi eval``: the episodes CSV, per-cell statistics with intervals, paired
tests between cells, and the summary tables next to the paper's. Pure functions of the rows.

Statistics (episode ``i`` of every cell uses seed ``i``, so cells are paired):

- success and collision rates with Wilson score 95 % intervals;
- merge time: mean over the merged episodes with a seeded percentile-bootstrap 95 % interval
  of that mean (merge times are skewed; no normality assumed);
- between two predictors (or spline prior on / off) of one behavior, on the seeds both ran:
  McNemar's exact test (two-sided binomial on the discordant pairs) for success and for
  collision.
"""

from __future__ import annotations

import csv
import math
import statistics
from collections.abc import Iterable
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

BEHAVIORS = ("probabilistic", "uncooperative", "cooperative")
CSV_COLUMNS = (
    "seed", "behavior", "predictor", "spline_prior", "success", "collision", "planning_cost",
    "merge_time", "mean_abs_acceleration", "mean_abs_steering_rate", "steps",
    "mean_plan_time_ms", "termination_reason", "fallback_steps", "planner_fallback_steps",
    "predictor_fallback_steps", "wall_s",
)
Z_95 = 1.959963984540054  # standard normal 97.5 % quantile
BOOTSTRAP_RESAMPLES = 10_000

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
    for name in ("planner_fallback_steps", "predictor_fallback_steps"):  # absent: older files
        row[name] = int(raw.get(name) or 0)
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


# -- statistics -------------------------------------------------------------------------------
def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion, as fractions; (nan, nan) for n = 0."""
    if n <= 0:
        return math.nan, math.nan
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denominator
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pair counts: under H0 each discordant
    pair goes either way with probability 1/2, so p = min(1, 2 P[Bin(n, 1/2) <= min(b, c)])."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    k = min(only_a, only_b)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def bootstrap_mean_interval(values: list[float] | np.ndarray, seed: int = 0,
                            resamples: int = BOOTSTRAP_RESAMPLES,
                            clusters: list | np.ndarray | None = None) -> tuple[float, float]:
    """Percentile-bootstrap 95 % interval of the mean (seeded: the same rows, the same
    interval); (nan, nan) without values, the value itself for one. With ``clusters`` (one
    label per value) whole clusters are resampled, for values that are not independent within
    a cluster (e.g. overlapping windows of one recorded event); the mean is then over all values
    of the drawn clusters."""
    if len(values) == 0:
        return math.nan, math.nan
    data = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    if clusters is not None:
        labels, index = np.unique(np.asarray(clusters), return_inverse=True)
        if len(labels) == 1:
            return float(data.mean()), float(data.mean())
        sums = np.bincount(index, weights=data, minlength=len(labels))
        counts = np.bincount(index, minlength=len(labels)).astype(float)
        draw = rng.integers(0, len(labels), (resamples, len(labels)))
        means = sums[draw].sum(1) / counts[draw].sum(1)
        low, high = np.quantile(means, [0.025, 0.975])
        return float(low), float(high)
    if len(data) == 1:
        return float(data[0]), float(data[0])
    means = data[rng.integers(0, len(data), (resamples, len(data)))].mean(1)
    low, high = np.quantile(means, [0.025, 0.975])
    return float(low), float(high)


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
    successes: int
    collisions: int
    planning_cost: tuple[float, float] | None
    merge_time: tuple[float, float] | None  # mean, std over successful episodes
    merge_time_ci: tuple[float, float]  # bootstrap 95 % interval of that mean
    acceleration: tuple[float, float] | None
    steering_rate: tuple[float, float] | None
    plan_time_ms: tuple[float, float] | None

    @property
    def success_pct(self) -> float:
        return 100.0 * self.successes / self.runs

    @property
    def collision_pct(self) -> float:
        return 100.0 * self.collisions / self.runs

    @property
    def success_ci_pct(self) -> tuple[float, float]:
        low, high = wilson_interval(self.successes, self.runs)
        return 100.0 * low, 100.0 * high

    @property
    def collision_ci_pct(self) -> tuple[float, float]:
        low, high = wilson_interval(self.collisions, self.runs)
        return 100.0 * low, 100.0 * high


def _cells(rows: list[dict[str, Any]]) -> dict[tuple[str, str, str], list[dict[str, Any]]]:
    cells: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for row in rows:
        cells.setdefault((row["behavior"], row["predictor"], row["spline_prior"]), []).append(row)
    order = {b: i for i, b in enumerate(BEHAVIORS)}
    return dict(sorted(cells.items(), key=lambda kv: (order.get(kv[0][0], 99), kv[0][1],
                                                       kv[0][2])))


def summarize_cells(rows: list[dict[str, Any]]) -> list[CellSummary]:
    """Per-cell statistics. Merge time is averaged over the episodes that merged."""
    out = []
    for (behavior, predictor, spline), group in _cells(rows).items():
        merged = [r["merge_time"] for r in group if r["success"]]
        out.append(CellSummary(
            behavior=behavior, predictor=predictor, spline_prior=spline, runs=len(group),
            successes=sum(r["success"] for r in group),
            collisions=sum(r["collision"] for r in group),
            planning_cost=_mean_std(r["planning_cost"] for r in group),
            merge_time=_mean_std(merged),
            merge_time_ci=bootstrap_mean_interval(merged),
            acceleration=_mean_std(r["mean_abs_acceleration"] for r in group),
            steering_rate=_mean_std(r["mean_abs_steering_rate"] for r in group),
            plan_time_ms=_mean_std(r["mean_plan_time_ms"] for r in group),
        ))
    return out


@dataclass(frozen=True)
class PairedTest:
    """McNemar's exact test between cells ``a`` and ``b`` of one behavior on their common seeds:
    ``only_a`` = seeds where only a had the outcome, ``only_b`` likewise."""

    behavior: str
    a: str
    b: str
    outcome: str  # "success" or "collision"
    pairs: int
    only_a: int
    only_b: int
    p_value: float


def paired_tests(rows: list[dict[str, Any]], by: str = "predictor") -> list[PairedTest]:
    """Every pair of ``by`` values (``predictor`` within one spline setting, or
    ``spline_prior`` within one predictor) per behavior, for success and collision."""
    fixed = "spline_prior" if by == "predictor" else "predictor"
    groups: dict[tuple[str, str], dict[str, dict[int, dict[str, Any]]]] = {}
    for row in rows:
        key = (row["behavior"], row[fixed])
        groups.setdefault(key, {}).setdefault(row[by], {})[int(row["seed"])] = row
    order = {b: i for i, b in enumerate(BEHAVIORS)}
    tests = []
    for (behavior, _), by_value in sorted(groups.items(), key=lambda kv: (order.get(kv[0][0], 99),
                                                                          kv[0][1])):
        for a, b in combinations(sorted(by_value), 2):
            seeds = sorted(set(by_value[a]) & set(by_value[b]))
            for outcome in ("success", "collision"):
                only_a = sum(1 for s in seeds if by_value[a][s][outcome]
                             and not by_value[b][s][outcome])
                only_b = sum(1 for s in seeds if by_value[b][s][outcome]
                             and not by_value[a][s][outcome])
                tests.append(PairedTest(behavior, a, b, outcome, len(seeds), only_a, only_b,
                                        mcnemar_exact(only_a, only_b)))
    return tests


def _paper(stat: tuple[float, float]) -> str:
    return f"{stat[0]:.2f} ± {stat[1]:.2f}"


def _pct_ci(value: float, ci: tuple[float, float]) -> str:
    return f"{value:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"


def _merge(c: CellSummary) -> str:
    if c.merge_time is None:
        return "-"
    low, high = c.merge_time_ci
    return f"{c.merge_time[0]:.1f} [{low:.1f}, {high:.1f}] (n={c.successes})"


def _tests_markdown(tests: list[PairedTest], title: str) -> list[str]:
    lines = ["", title, "",
             "| behavior | a | b | outcome | paired seeds | only a | only b | p (exact) |",
             "|---|---|---|---|---|---|---|---|"]
    for t in tests:
        mark = " *" if t.p_value < 0.05 else ""
        lines.append(f"| {t.behavior} | {t.a} | {t.b} | {t.outcome} | {t.pairs} | {t.only_a} "
                     f"| {t.only_b} | {t.p_value:.3g}{mark} |")
    lines.append("")
    lines.append("`*`: p < 0.05 (McNemar's exact test, two-sided, no correction for the number "
                 "of tests).")
    return lines


def summary_markdown(rows: list[dict[str, Any]], header: str = "") -> str:
    """Table I (and Table II, timing) in the paper's format with intervals and paired tests,
    ours next to the paper's."""
    cells = summarize_cells(rows)
    lines = [header] if header else []
    lines += [
        "## Table I: closed-loop results (ours | paper)",
        "",
        "Success and collision: % of runs [Wilson 95 % interval]. Merge time: mean over the "
        "episodes that merged [bootstrap 95 % interval of the mean] (n merged). Planning cost: "
        "the per-step mean of J without the safety terms along the executed plans, mean ± std.",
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
            f"{_pct_ci(c.success_pct, c.success_ci_pct)} | "
            f"{_pct_ci(c.collision_pct, c.collision_ci_pct)} | {_fmt(c.planning_cost)} | "
            f"{_merge(c)} | {_fmt(c.acceleration, 3)} | {_fmt(c.steering_rate, 3)} | "
            + " | ".join(p) + " |")
    lines.append("")
    lines.append("The paper's \"SGAN\" rows are its Student-SGAN, compared here with `student`.")
    if len({c.predictor for c in cells}) > 1:
        lines += _tests_markdown(paired_tests(rows, "predictor"),
                                 "### Paired tests between predictors (same seeds)")
    on = [c for c in cells if c.spline_prior == "on"]
    off = [c for c in cells if c.spline_prior == "off"]
    if on and off:
        lines += ["", "## Table II: spline prior", "",
                  "| behavior | MPPI | runs | success | merge time [s] | planning cost | "
                  "paper success | paper merge time | paper planning cost |",
                  "|---|---|---|---|---|---|---|---|---|"]
        behaviors = [b for b in BEHAVIORS if any(r["behavior"] == b for r in rows)]
        for behavior in [*behaviors, "all"]:
            for flag in ("on", "off"):
                group = [r for r in rows if r["spline_prior"] == flag
                         and behavior in ("all", r["behavior"])]
                if not group:
                    continue
                merged = [r["merge_time"] for r in group if r["success"]]
                wins = sum(r["success"] for r in group)
                low, high = wilson_interval(wins, len(group))
                paper = PAPER_TABLE_II[flag]
                ci = bootstrap_mean_interval(merged)
                merge = (f"{statistics.fmean(merged):.1f} [{ci[0]:.1f}, {ci[1]:.1f}] "
                         f"(n={len(merged)})" if merged else "-")
                lines.append(
                    f"| {behavior} | {'with' if flag == 'on' else 'without'} spline prior | "
                    f"{len(group)} | {wins / len(group):.2f} [{low:.2f}, {high:.2f}] | {merge} | "
                    f"{_fmt(_mean_std(r['planning_cost'] for r in group))} | "
                    f"{paper['success']:.2f} | {_paper(paper['merge'])} | "
                    f"{_paper(paper['cost'])} |")
        lines += _tests_markdown(paired_tests(rows, "spline_prior"),
                                 "### Paired tests, spline prior on vs off (same seeds)")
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
