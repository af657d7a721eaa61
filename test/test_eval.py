import argparse
import csv
import math
import statistics
from pathlib import Path

import pytest

from iann_mppi_ros.tools.cli import build_parser
from iann_mppi_ros.tools.eval import evaluate
from iann_mppi_ros.tools.eval.results import (
    bootstrap_mean_interval,
    mcnemar_exact,
    paired_tests,
    wilson_interval,
)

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
    assert float(cells[4].split()[0]) == pytest.approx(success)
    assert cells[6] == cost_text
    merged = [float(r["merge_time"]) for r in rows if int(r["success"])]
    if merged:
        assert cells[7].startswith(f"{statistics.fmean(merged):.1f} [")
        assert cells[7].endswith(f"(n={len(merged)})")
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
    assert evaluate.parse_overrides(args.set) == {"sampling.num_samples": 300}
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
    assert on.success_ci_pct == pytest.approx(tuple(100 * v for v in wilson_interval(2, 3)))
    text = evaluate.summary_markdown(rows)
    assert "## Table II" in text
    assert "| all | with spline prior | 3 | 0.67 [" in text
    assert "| all | without spline prior | 1 | 0.00 [" in text


def test_wilson_interval_known_values():
    low, high = wilson_interval(8, 10)
    assert (low, high) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    low, high = wilson_interval(0, 100)
    assert low == 0.0 and high == pytest.approx(0.0370, abs=1e-4)
    assert wilson_interval(100, 100)[1] == 1.0


def test_mcnemar_exact_known_values():
    assert mcnemar_exact(1, 9) == pytest.approx(22 / 1024)  # 2 * (1 + 10) / 2^10
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(5, 5) == 1.0
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64)
    assert mcnemar_exact(3, 0) == pytest.approx(0.25)


def test_bootstrap_interval_is_seeded_and_brackets_the_mean():
    values = [10.0, 12.0, 30.0, 11.0, 14.0, 25.0]
    a, b = bootstrap_mean_interval(values), bootstrap_mean_interval(values)
    assert a == b
    assert a[0] < statistics.fmean(values) < a[1]
    assert all(math.isnan(v) for v in bootstrap_mean_interval([]))
    assert bootstrap_mean_interval([3.0]) == (3.0, 3.0)


def test_paired_tests_count_discordant_seeds():
    def row(seed, predictor, success, collision=0):
        return {"seed": seed, "behavior": "probabilistic", "predictor": predictor,
                "spline_prior": "on", "success": success, "collision": collision}

    rows = [row(s, "student", 1) for s in range(10)]
    rows += [row(s, "cv", int(s == 0), collision=int(s == 9)) for s in range(10)]
    rows.append(row(10, "cv", 1))  # an unpaired seed is ignored
    tests = {t.outcome: t for t in paired_tests(rows)}
    success = tests["success"]
    assert (success.a, success.b, success.pairs) == ("cv", "student", 10)
    assert (success.only_a, success.only_b) == (0, 9)
    assert success.p_value == pytest.approx(mcnemar_exact(0, 9))
    assert (tests["collision"].only_a, tests["collision"].only_b) == (1, 0)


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


def test_plain_mppi_weights_are_accepted_with_the_spline_prior_off_only():
    args = build_parser().parse_args(["eval", "--predictors", "cv", "--runs", "1",
                                      "--spline-prior", "off", "--set",
                                      "planner.sampling.weighting=importance"])
    tasks = evaluate.build_tasks(args)
    assert {t.planner["sampling"]["weighting"] for t in tasks} == {"importance"}
    assert not any(t.spline_prior for t in tasks)
    both = build_parser().parse_args(["eval", "--predictors", "cv", "--runs", "1",
                                      "--spline-prior", "both", "--set",
                                      "planner.sampling.weighting=importance"])
    from iann_mppi_ros.core.config import ConfigError

    with pytest.raises(ConfigError, match="weighting"):
        evaluate.build_tasks(both)


def test_eval_compare_pairs_variants_of_several_folders(tmp_path):
    from iann_mppi_ros.tools.cli import main as cli_main
    from iann_mppi_ros.tools.eval.results import CSV_COLUMNS, CsvAppender

    def folder(name, predictor, successes):
        out = CsvAppender(tmp_path / name / "episodes.csv")
        for seed, success in enumerate(successes):
            row = {k: 0 for k in CSV_COLUMNS}
            row.update(seed=seed, behavior="probabilistic", predictor=predictor,
                       spline_prior="on", success=int(success), collision=0, merge_time=10.0,
                       termination_reason="merged" if success else "time_limit")
            out.write(row)
        out.close()

    folder("base", "student", [1] * 5 + [0] * 15)
    folder("variant", "student_stochastic", [1] * 17 + [0] * 3)
    md = tmp_path / "summary.md"
    assert cli_main(["eval-compare", "--out", str(md), f"det={tmp_path / 'base'}:student",
                     f"S4={tmp_path / 'variant'}:student_stochastic"]) == 0
    text = md.read_text()
    assert "| probabilistic | det | 20 | 25.0 [" in text
    assert "| probabilistic | S4 | 20 | 85.0 [" in text
    # 12 seeds where only S4 merged, none the other way: p = 2 / 2^12.
    assert "| probabilistic | S4 | det | success | 20 | 12 | 0 | 0.000488 * |" in text
    with pytest.raises(SystemExit, match="no spline-prior-on rows"):
        cli_main(["eval-compare", f"det={tmp_path / 'base'}:cv"])
    with pytest.raises(SystemExit, match="LABEL=FOLDER"):
        cli_main(["eval-compare", "nolabel"])


def test_two_mode_planner_runs_as_its_own_row_and_refuses_a_single_future_predictor(tmp_path):
    """``--set planner.modes.enabled=true`` with ``idm_modes`` runs; with a single-future
    predictor in the same run it stops naming the key before any episode."""
    modes = ["--set", "planner.modes.enabled=true"]
    mixed = build_parser().parse_args(
        ["eval", "--behaviors", "cooperative", "--predictors", "cv,idm_modes", "--runs", "1",
         "--workers", "1", "--out", str(tmp_path / "mixed"), *FAST, *modes])
    with pytest.raises(SystemExit, match="planner.modes.enabled: predictor 'cv'"):
        evaluate.run(mixed)
    assert not (tmp_path / "mixed" / "episodes.csv").exists()
    alone = build_parser().parse_args(
        ["eval", "--behaviors", "cooperative", "--predictors", "idm_modes", "--runs", "1",
         "--workers", "1", "--out", str(tmp_path / "modes"), *FAST, *modes])
    assert evaluate.run(alone) == 0
    rows = evaluate.read_rows(tmp_path / "modes" / "episodes.csv")
    assert [(r["predictor"], r["collision"]) for r in rows] == [("idm_modes", 0)]


def test_weights_reach_the_episodes_planner_and_the_fingerprint(tmp_path):
    """``--weights``: the tasks carry the directory, the fingerprint changes with it, and the
    worker's planner holds the student of those weights (not the shipped one)."""
    import shutil

    import torch

    from iann_mppi_ros.predictors.weights import SHIPPED_WEIGHTS
    from iann_mppi_ros.tools.eval import episodes

    other = tmp_path / "weights"
    shutil.copytree(SHIPPED_WEIGHTS, other)
    reference = Path(__file__).parent / "data" / "plan_references" / "weights"
    for name in ("student.pt", "manifest.json"):
        shutil.copy(reference / name, other / name)  # the earlier student under the name
    base = ["eval", "--predictors", "student", "--runs", "1", "--behaviors", "probabilistic"]
    shipped = evaluate.build_tasks(build_parser().parse_args(base))
    tasks = evaluate.build_tasks(build_parser().parse_args([*base, "--weights", str(other)]))
    assert tasks[0].weights == str(other.resolve()) and shipped[0].weights is None
    assert evaluate.config_fingerprint(tasks) != evaluate.config_fingerprint(shipped)
    episodes._WORKER_CACHE.clear()
    loaded = episodes.planner_for_task(tasks[0]).predictor.net.state_dict()
    expected = torch.load(other / "student.pt", weights_only=True)
    assert all(torch.equal(loaded[k], expected[k]) for k in expected)
    episodes._WORKER_CACHE.clear()
