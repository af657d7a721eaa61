"""scripts/calibrate_sticky_yield.py: the declared loss, the summary and refused options."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "calibrate_sticky_yield.py"
spec = importlib.util.spec_from_file_location("calibrate_sticky_yield", SCRIPT)
calibration = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = calibration  # dataclasses look their module up there
spec.loader.exec_module(calibration)


def test_loss_is_the_declared_sum_with_collisions_weighted_twice() -> None:
    # The confirmation's numbers: CV 67 / 0, IDM oracle 94 / 3 against 45 / 0 and 87.5 / 0.
    rates = {"cv": (67.0, 0.0), "idm_oracle": (94.0, 3.0)}
    assert calibration.loss(rates, "probabilistic") == pytest.approx(22.0 + 6.5 + 6.0)
    assert calibration.loss({"cv": (10.0, 0.0)}, "uncooperative") == 0.0


def test_summary_rates_per_point_and_incomplete_points_left_out() -> None:
    rows = [{"p": "0.3", "t": "0.2", "predictor": name, "seed": str(seed),
             "success": str(int(seed < 3)), "collision": str(int(name == "idm_oracle"
                                                                  and seed == 3))}
            for name in ("cv", "idm_oracle") for seed in range(4)]
    rows.append({"p": "0.5", "t": "0.2", "predictor": "cv", "seed": "0", "success": "1",
                 "collision": "0"})  # no IDM oracle rows: incomplete
    (point,) = calibration.summarize(rows, "probabilistic")
    assert (point["p"], point["t"]) == (0.3, 0.2)
    assert point["cv_success"] == 75.0 and point["idm_oracle_collision"] == 25.0
    assert point["loss"] == pytest.approx(30.0 + 12.5 + 2 * 25.0)


@pytest.mark.parametrize(("argv", "message"), [
    (["--p", "1.5", "--t", "0.2"], "scenario.behaviors.probabilistic.sticky.p_yield"),
    (["--p", "0.3", "--t", "0.2", "--sim-set", "nokey"], "expected KEY=VALUE"),
    (["--p", "0.3", "--t", "0.2", "--sim-set",
      "scenario.behaviors.uncooperative.gap_draw_max=7"], "gap_draw_max"),
    (["--p", "0.3", "--t", "0.2", "--predictors", "student"], "--predictors"),
])
def test_bad_options_exit_2_naming_them_before_any_episode(tmp_path, capsys, argv,
                                                           message) -> None:
    out = tmp_path / "grid"
    assert calibration.main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
