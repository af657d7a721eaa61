"""``iann-mppi bench``: what it writes, and the interleaving that keeps its ratios fair."""

import json

import pytest

from iann_mppi_ros.tools.bench.timers import interleaved
from iann_mppi_ros.tools.cli import main as cli_main


def test_interleaved_gives_every_timer_every_observation_with_rotating_first_turn():
    calls = []

    def timer(name):
        def run(obs):
            calls.append((obs, name))
            return (name, obs)
        return run

    results = interleaved([timer("a"), timer("b"), timer("c")], [0, 1, 2, 3], warmup=1)
    assert results == [[("a", o) for o in (1, 2, 3)], [("b", o) for o in (1, 2, 3)],
                       [("c", o) for o in (1, 2, 3)]]
    firsts = [calls[3 * i][1] for i in range(4)]
    assert firsts == ["a", "b", "c", "a"]  # nobody always runs first (or last)
    assert [obs for obs, _ in calls] == [0] * 3 + [1] * 3 + [2] * 3 + [3] * 3


def test_bench_json_has_the_issue_fields_and_consistent_ratios(tmp_path):
    out = tmp_path / "bench.json"
    assert cli_main(["bench", "--steps", "50", "--warmup", "2", "--predictors", "cv",
                     "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    for name in ("cv", "pytorch_mppi", "ours_same_work_as_peer", "pytorch_mppi_inference_mode"):
        assert result[name]["steps"] == 50
        assert 0.0 < result[name]["median_ms"] <= result[name]["p95_ms"]
    cv = result["cv"]
    assert cv["with_diagnostics"]["median_ms"] > cv["median_ms"]  # the evaluation is extra work
    peer = result["pytorch_mppi"]["median_ms"]
    assert result["peer_ratio"] == pytest.approx(peer / cv["median_ms"])
    assert result["peer_ratio_with_diagnostics"] == pytest.approx(
        peer / cv["with_diagnostics"]["median_ms"])
    assert result["peer_ratio_same_work"] == pytest.approx(
        peer / result["ours_same_work_as_peer"]["median_ms"])
    assert result["peer_ratio_peer_in_inference_mode"] == pytest.approx(
        result["pytorch_mppi_inference_mode"]["median_ms"] / cv["median_ms"])
    assert result["meta"]["K"] == 1500 and result["meta"]["H"] == 17
    assert result["meta"]["N"] == 5 and result["meta"]["H_pred"] == 8
    with pytest.raises(SystemExit, match="--steps must be >= 50"):
        cli_main(["bench", "--steps", "10"])


def test_bench_scenarios_times_the_sampled_risk_against_the_student(tmp_path):
    out = tmp_path / "scenarios.json"
    assert cli_main(["bench", "--steps", "50", "--warmup", "1", "--scenarios", "1,4",
                     "--json", str(out)]) == 0
    result = json.loads(out.read_text())["scenarios"]
    base = result["student"]["median_ms"]
    assert result["aggregate"] == "expectation"
    for s in ("1", "4"):
        entry = result["by_samples"][s]
        assert entry["steps"] == 50
        assert entry["ratio_to_student"] == pytest.approx(entry["median_ms"] / base)
    # Four futures per candidate and vehicle are more work than one.
    assert result["by_samples"]["4"]["median_ms"] > result["by_samples"]["1"]["median_ms"]
    with pytest.raises(SystemExit, match="not an integer"):
        cli_main(["bench", "--scenarios", "1,x"])


def test_bench_modes_times_the_two_mode_step_against_the_single_future_steps(tmp_path):
    out = tmp_path / "modes.json"
    assert cli_main(["bench", "--steps", "50", "--warmup", "1", "--modes", "--modes-safety",
                     "chance", "--json", str(out)]) == 0
    result = json.loads(out.read_text())["modes"]
    assert result["safety"] == "chance"
    for name in ("idm_single", "student", "idm_modes"):
        assert result[name]["steps"] == 50
        assert 0.0 < result[name]["median_ms"] <= result[name]["p95_ms"]
    for base in ("idm_single", "student"):
        assert result[f"ratio_to_{base}"] == pytest.approx(
            result["idm_modes"]["median_ms"] / result[base]["median_ms"])


def test_sweep_grids_and_fits():
    from iann_mppi_ros.tools.bench import sweep

    axes = sweep.sweep_points("axes")
    assert len(axes) == 13 and len({tuple(p.values()) for p in axes}) == 13
    assert all(sum(p[a] != sweep.CENTRE[a] for a in "KNH") <= 1 for p in axes)
    assert len(sweep.sweep_points("full")) == 8 * 4 * 3
    merged = sweep._median_tree([{"a": 1.0, "b": {"c": [1, 5]}}, {"a": 3.0, "b": {"c": [2, 7]}},
                                 {"a": 2.0, "b": {"c": [9, 6]}}])
    assert merged == {"a": 2.0, "b": {"c": [2, 6]}}
    assert sweep.fit_exponent([1, 2, 4, 8], [3, 6, 12, 24]) == pytest.approx(1.0)
    assert sweep.fit_exponent([1, 10, 100], [5, 500, 50000]) == pytest.approx(2.0)
    # K = 1000 -> 40 ms, 2000 -> 80 ms, 4000 -> 160 ms: 50 ms is crossed at K = 1250 (log-log)
    rows = [{"K": k, "N": 5, "H": 17, "cv": {"median_ms": 0.04 * k},
             "student": {"median_ms": 1e9}} for k in (1000, 2000, 4000)]
    fits = sweep.fits_in_budget(rows)
    assert fits["cv"]["50ms_N5_H17"] == {"largest_swept_K": 1000, "K_at_budget": 1250}
    assert fits["cv"]["100ms_N5_H17"]["largest_swept_K"] == 2000
    assert fits["student"]["50ms_N5_H17"] == {"largest_swept_K": None, "K_at_budget": None}


def test_sweep_cli_writes_points_stages_exponents_and_plot(tmp_path, monkeypatch):
    from iann_mppi_ros.core.planner import STAGES
    from iann_mppi_ros.tools.bench import sweep

    monkeypatch.setattr(sweep, "K_VALUES", (250, 1500))
    monkeypatch.setattr(sweep, "N_VALUES", (1, 5))
    monkeypatch.setattr(sweep, "H_VALUES", (10, 17))
    out, plot = tmp_path / "sweep.json", tmp_path / "sweep.png"
    assert cli_main(["bench", "--sweep", "--steps", "10", "--warmup", "1", "--threads", "1",
                     "--repeat", "2", "--json", str(out), "--plot", str(plot)]) == 0
    result = json.loads(out.read_text())
    points = {(p["K"], p["N"], p["H"]): p for p in result["points"]}
    assert set(points) == {(250, 5, 17), (1500, 5, 17), (1500, 1, 17), (1500, 5, 10)}
    for p in points.values():
        for name in ("cv", "student"):
            assert p[name]["steps"] == 10 and p[name]["vehicles_considered"] == p["N"]
            assert tuple(p[name]["stage_ms"]) == STAGES
            assert sum(p[name]["stage_share"].values()) == pytest.approx(1.0)
            assert 0.0 < p[name]["cpu_median_ms"]
        # (medians over the 2 passes of each: the ratio of medians is close, not equal)
        assert p["peer_ratio_cv"] == pytest.approx(
            p["pytorch_mppi"]["median_ms"] / p["cv"]["median_ms"], rel=0.5)
        assert p["peer_ratio_cv_cpu"] == pytest.approx(
            p["pytorch_mppi"]["cpu_median_ms"] / p["cv"]["cpu_median_ms"], rel=0.5)
    # the student's prediction stage grows with N; the step grows with K
    assert (points[(1500, 5, 17)]["student"]["stage_ms"]["prediction"]
            > points[(1500, 1, 17)]["student"]["stage_ms"]["prediction"])
    assert result["exponents"]["cv"]["K"] is not None
    assert result["exponents"]["student"]["N"] is not None
    assert result["exponents_cpu_time"]["cv"]["K"] is not None
    for p in points.values():  # the yardstick's own point is the sweep's typical load
        for name in ("cv", "student", "pytorch_mppi"):
            assert p[name]["load_corrected_ms"] == pytest.approx(
                p[name]["median_ms"] * p["yardstick_median_ms"] / p["yardstick_ms"],
                rel=0.5)  # medians over 2 passes of a product: close, not equal
    assert result["passes"] == 2
    assert "load_average" in result["meta"]
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit, match="--plot needs --sweep"):
        cli_main(["bench", "--plot", str(tmp_path / "x.png")])
