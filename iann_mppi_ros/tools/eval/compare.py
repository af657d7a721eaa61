"""``iann-mppi eval-compare``: one results table from several ``iann-mppi eval`` folders.

Each folder holds one planner configuration (its ``config.yaml``); the episodes of every cell
use seed i for run i, so the same seed in two folders is the same traffic and the comparison
is paired. Every variant is labelled, and each is tested against the reference (the first
variant) with McNemar's exact test per behavior, for success and for collision, on the seeds
both ran. Used for Table III (the stochastic student's risk over sampled futures against the
deterministic student of Table I; ``scripts/reproduce_results.sh table3``).

    iann-mppi eval-compare --out results/table3/summary.md \\
        "student (S = 1)=results/table1:student" \\
        "S = 4, expectation=results/table3/s4_expectation:student_stochastic"
"""

from __future__ import annotations

import argparse
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from iann_mppi_ros.tools.eval.results import (
    BEHAVIORS,
    _merge,
    _pct_ci,
    _tests_markdown,
    paired_tests,
    read_rows,
    summarize_cells,
)
from iann_mppi_ros.tools.provenance import utc_now


@dataclass(frozen=True)
class Variant:
    label: str
    folder: Path
    predictor: str | None  # the rows of this predictor only (None: all)


def parse_variant(text: str) -> Variant:
    """``LABEL=FOLDER[:PREDICTOR]`` (split at the last "=")."""
    label, sep, rest = text.rpartition("=")  # a label may hold "=", a folder rarely
    if not sep or not label or not rest:
        raise SystemExit(f"eval-compare: '{text}' is not LABEL=FOLDER[:PREDICTOR]")
    folder, _, predictor = rest.partition(":")
    return Variant(label, Path(folder), predictor or None)


def variant_rows(variant: Variant) -> list[dict[str, Any]]:
    """The folder's spline-prior-on rows (of its predictor), relabelled as the variant."""
    csv_path = variant.folder / "episodes.csv"
    if not csv_path.exists():
        raise SystemExit(f"eval-compare: {csv_path} does not exist (run iann-mppi eval first)")
    rows = [r for r in read_rows(csv_path) if r["spline_prior"] == "on"
            and (variant.predictor is None or r["predictor"] == variant.predictor)]
    if not rows:
        raise SystemExit(f"eval-compare: no spline-prior-on rows of predictor "
                         f"'{variant.predictor}' in {csv_path}")
    return [{**r, "predictor": variant.label} for r in rows]


def _provenance(variant: Variant) -> str:
    config = variant.folder / "config.yaml"
    if not config.exists():
        return "no config.yaml"
    meta = yaml.safe_load(config.read_text()) or {}
    risk = (meta.get("planner") or {}).get("risk", {})
    return (f"git {str(meta.get('git_revision', '?'))[:12]}, fingerprint "
            f"{meta.get('fingerprint', '?')}, risk {risk or 'default'}")


def compare_markdown(variants: list[Variant], command: str) -> str:
    rows = [row for v in variants for row in variant_rows(v)]
    reference = variants[0].label
    cells = {(c.behavior, c.predictor): c for c in summarize_cells(rows)}
    lines = [f"Command: `{command}` ({utc_now()}).", "", "Variants (folder, provenance):", ""]
    lines += [f"- **{v.label}**: `{v.folder}`{f' ({v.predictor} rows)' if v.predictor else ''};"
              f" {_provenance(v)}" for v in variants]
    lines += ["", "Success and collision: % of runs [Wilson 95 % interval]. Merge time: mean "
              "over the merged episodes [bootstrap 95 % interval] (n merged). Planning step: "
              "the mean of the episodes' mean step time [ms] (as each was run; machine load "
              "varies between folders).", "",
              "| behavior | variant | runs | success % | collision % | merge time [s] | "
              "planning step [ms] |", "|---|---|---|---|---|---|---|"]
    for behavior in BEHAVIORS:
        for v in variants:
            c = cells.get((behavior, v.label))
            if c is None:
                continue
            step = f"{c.plan_time_ms[0]:.1f}" if c.plan_time_ms else "-"
            lines.append(f"| {behavior} | {v.label} | {c.runs} | "
                         f"{_pct_ci(c.success_pct, c.success_ci_pct)} | "
                         f"{_pct_ci(c.collision_pct, c.collision_ci_pct)} | {_merge(c)} | "
                         f"{step} |")
    tests = [t for t in paired_tests(rows) if reference in (t.a, t.b)]
    lines += _tests_markdown(tests, f"### Paired tests against {reference}")
    return "\n".join(lines) + "\n"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval-compare", help="one paired results table from eval folders",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("variants", nargs="+", metavar="LABEL=FOLDER[:PREDICTOR]",
                   help="the first is the reference of the paired tests")
    p.add_argument("--out", type=Path, default=None, help="write the markdown here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    variants = [parse_variant(v) for v in args.variants]
    labels = [v.label for v in variants]
    if len(set(labels)) != len(labels):
        raise SystemExit(f"eval-compare: labels must differ, got {labels}")
    command = "iann-mppi eval-compare " + " ".join(
        ([f"--out {shlex.quote(str(args.out))}"] if args.out else [])
        + [shlex.quote(v) for v in args.variants])
    text = compare_markdown(variants, command)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text)
    return 0
