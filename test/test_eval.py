import argparse
import csv
import math
import statistics

import pytest

from iann_mppi_ros.tools import evaluate
from iann_mppi_ros.tools.cli import build_parser

FAST = ["--set", "planner.sampling.num_samples=200", "--set",
        "planner.sampling.samples_per_spline=40"]


def _args(tmp_path, *extra):
    return build_parser().parse_args(
        ["eval", "--behaviors", "cooperative", "--predictors", "cv", "--runs", "2",
         "--workers", "1", "--out", str(tmp_path), *FAST, *extra])


def test_two_episode_grid_writes_csv_and_a_summary_that_matches_it(tmp_path, capsys):
    assert evaluate.run(_args(tmp_path)) == 0
    with (tmp_path / "episodes.csv").open() as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        assert tuple(reader.fieldnames) == evaluate.CSV_COLUMNS
    assert [int(r["seed"]) for r in sorted(rows, key=lambda r: int(r["seed"]))] == [0, 1]
    for column in ("seed", "behavior", "predictor", "success", "collision", "planning_cost",
                   "merge_time", "mean_abs_acceleration", "mean_abs_steering_rate", "steps",
                   "mean_plan_time_ms"):
        assert all(r[column] != "" for r in rows), column
    summary = (tmp_path / "summary.md").read_text()
    success = 100.0 * sum(int(r["success"]) for r in rows) / 2
    costs = [float(r["planning_cost"]) for r in rows]
    cost_text = f"{statistics.fmean(costs):.2f} ± {statistics.pstdev(costs):.2f}"
    line = next(x for x in summary.splitlines() if x.startswith("| cooperative | cv | on | 2 |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert float(cells[4]) == pytest.approx(success)
    assert cells[6] == cost_text
    merged = [float(r["merge_time"]) for r in rows if int(r["success"])]
    if merged:
        assert cells[7] == f"{statistics.fmean(merged):.2f} ± {statistics.pstdev(merged):.2f}"
    # The paper's numbers are side by side.
    assert cells[10:14] == ["100.0", "0.0", "4.59 ± 1.72", "8.90 ± 2.14"]


def test_rerun_skips_finished_episodes(tmp_path, capsys):
    evaluate.run(_args(tmp_path))
    first = (tmp_path / "episodes.csv").read_text()
    capsys.readouterr()
    evaluate.run(_args(tmp_path))
    assert "2 already in" in capsys.readouterr().out and "0 to run" not in ""
    assert (tmp_path / "episodes.csv").read_text() == first  # nothing appended
    # A bigger grid runs only the new seed.
    evaluate.run(build_parser().parse_args(
        ["eval", "--behaviors", "cooperative", "--predictors", "cv", "--runs", "3",
         "--workers", "1", "--out", str(tmp_path), *FAST]))
    rows = evaluate.read_rows(tmp_path / "episodes.csv")
    assert sorted(r["seed"] for r in rows) == [0, 1, 2]


def test_overrides_are_validated_and_applied():
    args = argparse.Namespace(set=["planner.sampling.num_samples=300"])
    assert evaluate.parse_overrides(args.set) == {"sampling": {"num_samples": 300}}
    from iann_mppi_ros.core.config import ConfigError

    with pytest.raises(ConfigError):
        evaluate.parse_overrides(["sampling.num_samples=3"])


def test_summary_statistics_of_hand_made_rows():
    def row(seed, success, collision, cost, merge, predictor="cv", spline="on"):
        return {"seed": seed, "behavior": "probabilistic", "predictor": predictor,
                "spline_prior": spline, "success": success, "collision": collision,
                "planning_cost": cost, "merge_time": merge, "mean_abs_acceleration": 0.1,
                "mean_abs_steering_rate": 0.02, "steps": 10, "mean_plan_time_ms": 5.0,
                "termination_reason": "", "fallback_steps": 0, "wall_s": 1.0}

    rows = [row(0, 1, 0, 4.0, 10.0), row(1, 0, 1, 6.0, math.nan), row(2, 1, 0, 5.0, 20.0),
            row(0, 0, 0, 9.0, math.nan, spline="off")]
    cells = {(c.predictor, c.spline_prior): c for c in evaluate.summarize_cells(rows)}
    on = cells[("cv", "on")]
    assert on.runs == 3 and on.success_pct == pytest.approx(200 / 3)
    assert on.collision_pct == pytest.approx(100 / 3)
    assert on.merge_time == pytest.approx((15.0, 5.0))
    assert on.planning_cost == pytest.approx((5.0, statistics.pstdev([4.0, 6.0, 5.0])))
    text = evaluate.summary_markdown(rows)
    assert "## Table II" in text
    assert "| with spline prior | 3 | 0.67 |" in text
    assert "| without spline prior | 1 | 0.00 |" in text


def test_ray_backend_gives_the_same_rows_as_local(tmp_path):
    pytest.importorskip("ray")
    local = tmp_path / "local"
    remote = tmp_path / "ray"
    evaluate.run(_args(local))
    evaluate.run(build_parser().parse_args(
        ["eval", "--behaviors", "cooperative", "--predictors", "cv", "--runs", "2",
         "--backend", "ray", "--workers", "2", "--out", str(remote), *FAST]))
    deterministic = [c for c in evaluate.CSV_COLUMNS if c not in ("mean_plan_time_ms", "wall_s")]

    def table(path):
        rows = evaluate.read_rows(path / "episodes.csv")
        return sorted(tuple(str(r[c]) for c in deterministic) for r in rows)

    assert table(local) == table(remote)


def test_resume_refuses_a_folder_of_another_configuration(tmp_path, capsys):
    evaluate.run(_args(tmp_path))
    other = build_parser().parse_args(
        ["eval", "--behaviors", "cooperative", "--predictors", "cv", "--runs", "2",
         "--workers", "1", "--out", str(tmp_path), "--set",
         "planner.sampling.num_samples=150", "--set", "planner.sampling.samples_per_spline=40"])
    with pytest.raises(SystemExit, match="another configuration"):
        evaluate.run(other)
    assert len(evaluate.read_rows(tmp_path / "episodes.csv")) == 2
