"""Standing attack suite: tampered and unsafe weights (issue 13, items 13 and 14).

A weights file whose sha256 matches its manifest but that holds a pickled object (a file made
to pass the integrity check) is refused by ``weights_only`` with this package's own message,
which names the file and never suggests switching the protection off; the headless demo
reports it in one line on stderr with exit 2 instead of a traceback.
"""

from __future__ import annotations

import fractions
import json
from pathlib import Path

import pytest
import torch

from iann_mppi_ros.predictors import weights
from iann_mppi_ros.tools import cli


@pytest.fixture
def unsafe_weights(tmp_path) -> Path:
    """A weights directory whose student.pt pickles an object; the manifest matches it."""
    directory = tmp_path / "weights"
    directory.mkdir()
    file = directory / "student.pt"
    torch.save({"layer.weight": torch.zeros(2), "payload": fractions.Fraction(1, 3)}, file)
    manifest = {"format": weights.MANIFEST_FORMAT, "models": {"student": {
        "file": file.name, "sha256": weights.sha256_of(file), "config": {}}}}
    (directory / weights.MANIFEST_NAME).write_text(json.dumps(manifest))
    return directory


def test_weights_only_refusal_names_the_file_and_keeps_the_protection(unsafe_weights) -> None:
    with pytest.raises(weights.WeightsError) as err:
        weights.load_student(unsafe_weights)
    text = str(err.value)
    assert str(unsafe_weights / "student.pt") in text and "fractions.Fraction" in text
    assert "weights_only=False" not in text and "add_safe_globals" not in text


def test_headless_demo_refuses_bad_weights_in_one_line(unsafe_weights, tmp_path, capsys,
                                                       monkeypatch) -> None:
    monkeypatch.setattr(weights, "SHIPPED_WEIGHTS", unsafe_weights)
    code = cli.main(["demo", "--headless", "--predictor", "student", "--out",
                     str(tmp_path / "out")])
    out, err = capsys.readouterr()
    assert code == 2
    assert err.startswith("iann-mppi demo: error: refusing ") and len(err.splitlines()) == 1
    assert "Traceback" not in err and not (tmp_path / "out").exists()


def test_headless_demo_refuses_bad_params_in_one_line(tmp_path, capsys) -> None:
    params = tmp_path / "planner.yaml"
    params.write_text("planner_node:\n  ros__parameters:\n    planner:\n      dt: .inf\n")
    code = cli.main(["demo", "--headless", "--predictor", "cv", "--planner-params",
                     str(params), "--out", str(tmp_path / "out")])
    _, err = capsys.readouterr()
    assert code == 2 and "'planner.dt'" in err and len(err.splitlines()) == 1
