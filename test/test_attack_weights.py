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


# -- every weights failure is one line naming the file (issue 26 item 3) ------------------------
def _damaged(tmp_path: Path, damage: str) -> Path:
    """A copy of the shipped weights whose student is damaged by ``damage``, its manifest's
    sha256 matching the damaged file (so only the loading itself can find the damage)."""
    import shutil

    directory = tmp_path / "weights"
    shutil.copytree(weights.SHIPPED_WEIGHTS, directory)
    file = directory / "student.pt"
    manifest_path = directory / weights.MANIFEST_NAME
    manifest = json.loads(manifest_path.read_text())
    entry = manifest["models"]["student"]
    if damage == "empty":
        file.write_bytes(b"")
    elif damage == "truncated":
        file.write_bytes(file.read_bytes()[:5000])
    elif damage == "unknown_key":
        entry["config"]["hiden"] = 64
    elif damage == "unbuildable":
        entry["config"]["hidden"] = -1
    elif damage == "wrong_shapes":
        entry["config"]["hidden"] = 48
    elif damage == "not_a_state_dict":
        torch.save(torch.zeros(3), file)
    elif damage == "manifest_not_json":
        manifest_path.write_text("{not json")
        return directory
    entry["sha256"] = weights.sha256_of(file)
    manifest_path.write_text(json.dumps(manifest))
    return directory


DAMAGES = {  # damage: what the one line says
    "empty": "the file is empty",
    "truncated": "cannot load",
    "unknown_key": "unknown key 'hiden'",
    "unbuildable": "does not build a StudentNet",
    "wrong_shapes": "does not fit the StudentNet architecture",
    "not_a_state_dict": "not a state dict",
    "manifest_not_json": "not a readable JSON manifest",
}


@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_every_weights_failure_is_one_line_naming_the_file(damage, tmp_path) -> None:
    directory = _damaged(tmp_path, damage)
    with pytest.raises(weights.WeightsError) as err:
        weights.load_student(directory)
    text = str(err.value)
    assert len(text.splitlines()) == 1 and DAMAGES[damage] in text, text
    named = directory / (weights.MANIFEST_NAME if damage == "manifest_not_json" else "student.pt")
    assert str(named) in text


@pytest.mark.parametrize("damage", ["empty", "unknown_key", "wrong_shapes"])
def test_tools_refuse_damaged_weights_in_one_line(damage, tmp_path, capsys,
                                                  monkeypatch) -> None:
    monkeypatch.setattr(weights, "SHIPPED_WEIGHTS", _damaged(tmp_path, damage))
    runs = {
        "demo": ["demo", "--headless", "--predictor", "student", "--out", str(tmp_path / "d")],
        "eval": ["eval", "--predictors", "student", "--runs", "1", "--behaviors",
                 "probabilistic", "--out", str(tmp_path / "e")],
        "bag": ["bag", "replan", str(Path(__file__).parents[1] / "bags" / "sample_merge"),
                "-o", str(tmp_path / "r")],
    }
    for command, argv in runs.items():
        code = cli.main(argv)
        _, err = capsys.readouterr()
        assert code == 2, (command, err)
        prog = "iann-mppi bag replan" if command == "bag" else f"iann-mppi {command}"
        assert err.startswith(f"{prog}: error: ") and len(err.splitlines()) == 1, err
        assert DAMAGES[damage] in err and "Traceback" not in err
    assert not any((tmp_path / name).exists() for name in ("d", "e", "r", "r_logs"))


def test_planner_node_refuses_damaged_weights_in_one_line(tmp_path, capsys, monkeypatch,
                                                          ros_domain) -> None:
    pytest.importorskip("rclpy")
    from iann_mppi_ros.nodes import planner_node

    monkeypatch.setattr(weights, "SHIPPED_WEIGHTS", _damaged(tmp_path, "empty"))
    code = planner_node.main(["--ros-args", "-p", "predictor.model:=student"])
    _, err = capsys.readouterr()
    assert code == 2
    line = next(line for line in err.splitlines() if line.startswith("[planner_node]"))
    assert "parameter 'predictor.model'" in line and "the file is empty" in line
    assert str(tmp_path / "weights" / "student.pt") in line
    assert "list index out of range" not in err and "Traceback" not in err


def test_a_refusal_line_of_an_exception_without_a_message_is_its_type():
    """An empty or blank message has no first line: the refusal names the exception's type."""
    from iann_mppi_ros.core.errors import first_line

    assert first_line(IndexError()) == "IndexError"
    assert first_line(ValueError("\n  \n")) == "ValueError"
    assert first_line(ValueError("\nbad value\nmore")) == "bad value"
    assert first_line(ValueError("x" * 300), 120) == "x" * 120
