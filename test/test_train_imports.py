"""``iann-mppi train --from-import``: imported real traffic in training, whole groups of files
held out, the split in the weights manifest, and the real-traffic benchmark's refusal to score
weights on files they trained on. Synthetic CommonRoad files only (test_commonroad's)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
import torch
from test_commonroad import SPEED, WIDTH, _vehicle, scenario_xml

from iann_mppi_ros.tools import cli
from iann_mppi_ros.tools.cli import build_parser
from iann_mppi_ros.tools.data import train as train_tool
from iann_mppi_ros.tools.data.imported import (
    ImportSourceError,
    choose_holdout,
    split_imports,
)


def _bumped_sizes(xml: str, delta: float) -> str:
    return re.sub(r"<length>([\d.]+)</length>",
                  lambda m: f"<length>{float(m.group(1)) + delta:.2f}</length>", xml)


def recording(benchmark_id: str, id_prefix: str, events: bool = True,
              length_delta: float = 0.0) -> str:
    """test_commonroad's scenario renamed, its obstacle ids prefixed (``id_prefix``: files
    sharing a prefix and sizes share vehicles); without ``events`` the changer and the ramp
    merger are replaced by a vehicle keeping lane 0."""
    xml = scenario_xml().replace('benchmarkID="SYN-1"', f'benchmarkID="{benchmark_id}"')
    if not events:
        xml = re.sub(r'<dynamicObstacle id="[24]">.*?</dynamicObstacle>', "", xml)
        keeper = [(k, 20.0 + SPEED * 0.1 * k, 0.5 * WIDTH, 0.0, SPEED) for k in range(61)]
        xml = xml.replace("</commonRoad>", _vehicle(5, keeper) + "</commonRoad>")
    xml = xml.replace('<dynamicObstacle id="', f'<dynamicObstacle id="{id_prefix}')
    return _bumped_sizes(xml, length_delta) if length_delta else xml


HELD_DELTA = 0.37  # the lengths of the files held out below differ from all others by this


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    """SYN-A (events) and SYN-A2 (no event) share vehicles: one group; SYN-C (no event) and
    SYN-D (events) each a group of their own."""
    root = tmp_path / "scenarios"
    root.mkdir()
    for name, xml in (("A_1", recording("SYN-A", "1", length_delta=HELD_DELTA)),
                      ("A_2", recording("SYN-A2", "1", events=False, length_delta=HELD_DELTA)),
                      ("C_1", recording("SYN-C", "2", events=False)),
                      ("D_1", recording("SYN-D", "3"))):
        (root / f"USA_US101-{name}_T-1.xml").write_text(xml)
    return root


def _lengths(windows) -> set[float]:
    sizes = torch.cat([windows["veh_size"][windows["mask"]][:, 0], windows["ego_size"][:, 0]])
    return {round(float(v), 2) for v in sizes}


def test_files_sharing_vehicles_are_held_out_together(folder: Path) -> None:
    split = split_imports([folder], "events", 0, log=lambda _: None)
    assert split.groups == [["SYN-A", "SYN-A2"], ["SYN-C"], ["SYN-D"]]
    assert split.held_out_files == ["SYN-A", "SYN-A2", "SYN-D"]  # the groups with events
    assert split.train_files == ["SYN-C"]
    named = split_imports([folder], "SYN-A2", 0, log=lambda _: None)
    assert named.held_out_files == ["SYN-A", "SYN-A2"]  # the whole group of the file named
    assert named.train_files == ["SYN-C", "SYN-D"]
    record = named.manifest()
    assert record["held_out_groups"] == [["SYN-A", "SYN-A2"]]
    assert record["train_files"] == ["SYN-C", "SYN-D"] and record["holdout"] == "SYN-A2"
    assert set(record["sha256"]) == {"SYN-A", "SYN-A2", "SYN-C", "SYN-D"}
    assert record["episodes"] == len(named.train_episodes()) > 0
    with pytest.raises(ImportSourceError, match="unknown file 'SYN-X'"):
        split_imports([folder], "SYN-X", 0, log=lambda _: None)


def test_fraction_holdout_draws_whole_groups_with_its_seed() -> None:
    groups = [[f"f{i}", f"g{i}"] for i in range(10)]
    first = choose_holdout(groups, {}, "fraction:0.3", 4)
    assert len(first) == 3 and all(g in groups for g in first)
    assert choose_holdout(groups, {}, "fraction:0.3", 4) == first
    draws = {tuple(map(tuple, choose_holdout(groups, {}, "fraction:0.3", s))) for s in range(6)}
    assert len(draws) > 1  # the seed chooses
    assert choose_holdout(groups, {}, "fraction:0.01", 0) != []  # at least one group
    assert choose_holdout(groups, {}, "none", 0) == []
    for bad in ("fraction:1", "fraction:-0.1", "fraction:x"):
        with pytest.raises(ImportSourceError, match="fraction must be in"):
            choose_holdout(groups, {}, bad, 0)


def test_held_out_files_never_reach_the_training_windows(folder: Path, tmp_path: Path) -> None:
    args = build_parser().parse_args(["train", "--quick", "--out", str(tmp_path / "run"),
                                      "--bag-only", "--from-import", str(folder),
                                      "--holdout-groups", "SYN-A"])
    imports: dict = {}
    train, validation, _ = train_tool.prepare_data(args, train_tool.make_plan(args), imports)
    held = {round(v + HELD_DELTA, 2) for v in (4.2, 5.0, 4.8, 12.0)}
    assert len(train) > 0 and imports["validation_windows"] > 0
    assert imports["train_windows"] == len(train)  # --bag-only: imported windows only
    assert not _lengths(train) & held and not _lengths(validation) & held
    assert {4.2, 12.0, 4.8} <= _lengths(train)  # the training files' vehicles are there
    assert imports["train_files"] == ["SYN-C", "SYN-D"]
    assert imports["held_out_files"] == ["SYN-A", "SYN-A2"]
    # A rerun on other imported data would resume checkpoints trained on this one: refused;
    # on the same data it resumes.
    (tmp_path / "run" / "teacher.ckpt").write_bytes(b"")
    assert len(train_tool.prepare_data(args, train_tool.make_plan(args))[0]) == len(train)
    other = build_parser().parse_args(["train", "--quick", "--out", str(tmp_path / "run"),
                                       "--bag-only", "--from-import", str(folder)])
    with pytest.raises(SystemExit, match="other imported data"):
        train_tool.prepare_data(other, train_tool.make_plan(other))


def test_episode_file_of_the_import_command_is_a_source(folder: Path, tmp_path: Path) -> None:
    files = sorted(str(p) for p in folder.glob("*.xml"))
    out = tmp_path / "changers.pt"
    assert cli.main(["data", "commonroad", *files, "-o", str(out)]) == 0
    split = split_imports([out], "SYN-A", 0, log=lambda _: None)
    # Changer episodes only (no SYN-A2 / SYN-C: no lane change there); the grouping still
    # knows every vehicle of SYN-A and SYN-D, since each episode holds the whole scene.
    assert split.groups == [["SYN-A"], ["SYN-D"]]
    assert split.train_files == ["SYN-D"] and split.held_out_files == ["SYN-A"]
    assert {e.termination.split(":")[1] for e in split.train_episodes()} == {"SYN-D"}
    # Every lane-change file held out: nothing to train on, said so.
    with pytest.raises(ImportSourceError, match="nothing left to train on"):
        split_imports([out], "events", 0, log=lambda _: None)
    blob = torch.load(out, weights_only=True)
    for entry in blob:
        del entry["source"]
    torch.save(blob, tmp_path / "old.pt")
    with pytest.raises(ImportSourceError, match="import the files again"):
        split_imports([tmp_path / "old.pt"], "none", 0, log=lambda _: None)
    with pytest.raises(ImportSourceError, match="in both"):
        split_imports([out, folder], "none", 0, log=lambda _: None)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A --quick run on the simulator plus SYN-C and SYN-D (SYN-A's group held out)."""
    root = tmp_path_factory.mktemp("imports")
    scenarios = folder.__wrapped__(root)
    out = root / "run"
    args = build_parser().parse_args(["train", "--quick", "--out", str(out), "--from-import",
                                      str(scenarios), "--holdout-groups", "SYN-A"])
    assert train_tool.run(args) == 0
    return out, scenarios


def test_quick_training_with_imports_records_the_split(trained: tuple[Path, Path]) -> None:
    out, scenarios = trained
    manifest = json.loads((out / "weights" / "manifest.json").read_text())
    for model in ("teacher", "student", "student_modes", "student_stochastic"):
        training = manifest["models"][model]["training"]
        imports = training["imports"]
        assert imports["train_files"] == ["SYN-C", "SYN-D"], model
        assert imports["held_out_files"] == ["SYN-A", "SYN-A2"]
        assert imports["sources"] == [str(scenarios)]
        assert imports["train_windows"] > 0
        assert f"--from-import {scenarios} --holdout-groups SYN-A" in training["command"]
    student = manifest["models"]["student"]
    summary = json.loads((out / "evaluation.json").read_text())
    simulated = next((out / "data").glob("train-*.pt"))
    sim_windows = len(torch.load(simulated, weights_only=True)["tensors"]["step"])
    assert student["training"]["train_windows"] == sim_windows + \
        student["training"]["imports"]["train_windows"] == summary["windows"]["train"]
    history = summary["student_history"]
    assert all(math.isfinite(h["validation"]) for h in history)


def test_benchmark_refuses_weights_on_their_training_files(trained: tuple[Path, Path],
                                                           tmp_path: Path, capsys) -> None:
    out, scenarios = trained
    base = ["data", "benchmark", "--scenarios", str(scenarios), "--predictors", "cv,student",
            "--weights", str(out / "weights")]
    bench = tmp_path / "bench"
    assert cli.main([*base, "--out", str(bench)]) == 2
    err = capsys.readouterr().err
    assert "student trained on SYN-C, SYN-D" in err and "--held-out-only" in err
    assert not bench.exists()  # refused before anything was written
    # The non-learned predictors alone, and the shipped weights (no imports), are not refused.
    assert cli.main(["data", "benchmark", "--scenarios", str(scenarios), "--predictors", "cv",
                     "--weights", str(out / "weights"), "--out", str(tmp_path / "cv")]) == 0
    assert cli.main([*base, "--held-out-only", "--out", str(bench)]) == 0
    saved = json.loads((bench / "results.json").read_text())
    assert {e["file"] for e in saved["events"]} == {"SYN-A"}
    assert saved["trained_on_left_out"] == {"student": ["SYN-C", "SYN-D"]}
    assert saved["weights"] == str(out / "weights")
    assert saved["command"].endswith("--held-out-only")
    assert "Not evaluated (`--held-out-only`): the events of SYN-C, SYN-D" in \
        (bench / "README.md").read_text()
    everything = json.loads((tmp_path / "cv" / "results.json").read_text())
    assert {e["file"] for e in everything["events"]} == {"SYN-A", "SYN-D"}


def test_replay_refuses_shipped_weights_on_their_training_files(
        trained: tuple[Path, Path], tmp_path: Path, monkeypatch, capsys) -> None:
    from iann_mppi_ros.predictors import weights as weights_module

    out, scenarios = trained
    monkeypatch.setattr(weights_module, "SHIPPED_WEIGHTS", out / "weights")
    replay = tmp_path / "replay"
    assert cli.main(["data", "replay", "--scenarios", str(scenarios), "--out", str(replay),
                     "--predictors", "cv,student", "--no-figures"]) == 2
    assert "student trained on SYN-C, SYN-D" in capsys.readouterr().err
    assert not replay.exists()


def test_weights_started_from_imported_weights_inherit_their_training_files(
        tmp_path: Path, capsys) -> None:
    from iann_mppi_ros.predictors.weights import WeightsError, write_weights
    from iann_mppi_ros.tools.data.imported import imported_training_files, trained_groups

    base = tmp_path / "base"
    for model in ("teacher", "student"):
        write_weights(base, model, torch.nn.Linear(1, 1), {}, {"training": {"imports": {
            "train_files": ["SYN-C"], "held_out_files": ["SYN-A"]}}})
    imports = {"train_files": ["SYN-D"], "held_out_files": ["SYN-C"]}
    train_tool.inherit_imports(imports, base)
    assert imports["inherited_train_files"] == ["SYN-C"]
    assert "trained on SYN-C, held out here" in capsys.readouterr().out
    tuned = tmp_path / "tuned"
    write_weights(tuned, "student", torch.nn.Linear(1, 1), {}, {"training": {"imports": imports}})
    assert imported_training_files(tuned, "student") == {"SYN-C", "SYN-D"}
    groups = [["SYN-A"], ["SYN-C"], ["SYN-D"]]
    assert trained_groups(groups, ["cv", "student@speed"], tuned) == {
        "student@speed": [["SYN-C"], ["SYN-D"]]}
    assert trained_groups(groups, ["teacher"], tuned) == {}  # no teacher there: none recorded
    write_weights(tuned, "teacher", torch.nn.Linear(1, 1), {},
                  {"training": {"imports": {"train_files": "SYN-C"}}})
    with pytest.raises(WeightsError, match="train_files is not a list"):
        imported_training_files(tuned, "teacher")


def test_import_share_repeats_whole_copies_of_the_imported_windows() -> None:
    from iann_mppi_ros.tools.data.train import import_copies

    assert import_copies(0.0, 70_000, 1_000) == 1  # the default: each window once
    assert import_copies(0.25, 72_000, 1_000) == 24  # 24k of 96k windows: a quarter
    assert import_copies(0.25, 0, 1_000) == 1  # --bag-only: nothing to balance against
    assert import_copies(0.01, 72_000, 5_000) == 1  # already above the share: once
    with pytest.raises(SystemExit, match="import-share"):
        import_copies(1.0, 72_000, 1_000)
