"""``iann-mppi bench``: what it writes, and the interleaving that keeps its ratios fair."""

import json

import pytest

from iann_mppi_ros.tools.bench import interleaved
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
    for name in ("cv", "pytorch_mppi", "ours_same_work_as_peer"):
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
    assert result["meta"]["K"] == 1500 and result["meta"]["H"] == 17
    assert result["meta"]["N"] == 5 and result["meta"]["H_pred"] == 8
    with pytest.raises(SystemExit, match="--steps must be >= 50"):
        cli_main(["bench", "--steps", "10"])
