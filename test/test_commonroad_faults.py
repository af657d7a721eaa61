"""Bad CommonRoad files (crafted from the synthetic scenario of ``test_commonroad``): every one
is refused with a one-line reason naming the file and the element, before anything sized by
it is allocated; the 2018b layout and exit ramps import; an empty event set is refused."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from test_commonroad import _lanelet, _state, _vehicle, scenario_xml

from iann_mppi_ros.core import reference_line
from iann_mppi_ros.tools import cli
from iann_mppi_ros.tools.data import cli as data_cli
from iann_mppi_ros.tools.data import commonroad
from iann_mppi_ros.tools.data.commonroad import ScenarioError, import_scenario

END = "</commonRoad>"
ROWS = [(k, 20.0 + k, 5.25, 0.0, 10.0) for k in range(10)]


def with_vehicle(xml: str, vehicle: str) -> str:
    return xml.replace(END, vehicle + END)


def first(xml: str, pattern: str, value: str) -> str:
    """``xml`` with the first match of ``pattern`` (one group: the number) set to ``value``."""
    match = re.search(pattern, xml)
    assert match is not None
    return xml[:match.start(1)] + value + xml[match.end(1):]


ORIENTATION = r"<orientation><exact>([^<]*)</exact>"
VELOCITY = r"<velocity><exact>([^<]*)</exact>"
POINT_X = r"<point><x>([^<]*)</x>"
LENGTH = r"<length>([^<]*)</length>"
WIDTH_TAG = r"<width>([^<]*)</width>"
STEP_SIZE = r'timeStepSize="([^"]*)"'

# name -> (crafted file text, what the refusal must say)
CRAFTED = {
    "step_zero": (first(scenario_xml(), STEP_SIZE, "0"), "timeStepSize '0'"),
    "step_nan": (first(scenario_xml(), STEP_SIZE, "nan"), "timeStepSize 'nan'"),
    "step_tiny": (first(scenario_xml(), STEP_SIZE, "1e-300"), "timeStepSize '1e-300'"),
    "exact_nan": (first(scenario_xml(), ORIENTATION, "nan"),
                  r"vehicle 1 <orientation>: <exact> is not finite"),
    "exact_inf": (first(scenario_xml(), VELOCITY, "inf"),
                  r"vehicle 1 <velocity>: <exact> is not finite"),
    "point_nan": (first(scenario_xml(), POINT_X, "nan"), r"lanelet 10: <x> is not finite"),
    "point_inf": (first(scenario_xml(), POINT_X, "-inf"), r"lanelet 10: <x> is not finite"),
    "length_zero": (first(scenario_xml(), LENGTH, "0"), r"vehicle 1: rectangle length"),
    "width_zero": (first(scenario_xml(), WIDTH_TAG, "0"), r"vehicle 1: rectangle width"),
    "width_negative": (first(scenario_xml(), WIDTH_TAG, "-4.5"), r"vehicle 1: rectangle width"),
    "length_nan": (first(scenario_xml(), LENGTH, "NaN"), r"vehicle 1: <length> is not finite"),
    "length_huge": (first(scenario_xml(), LENGTH, "1e300"), r"vehicle 1: rectangle length"),
    "orientation_huge": (first(scenario_xml(), ORIENTATION, "1e308"),
                         r"vehicle 1: orientation 1e\+308 rad"),
    "speed_huge": (first(scenario_xml(), VELOCITY, "3e8"), r"vehicle 1: velocity 3e\+08"),
    "duplicate_id": (with_vehicle(scenario_xml(), _vehicle(1, ROWS)),
                     r"vehicle 1: duplicate obstacle id"),
    "negative_step": (with_vehicle(scenario_xml(), _vehicle(9, [(-3, *ROWS[0][1:]), *ROWS[1:]])),
                      r"vehicle 9: time step -3 is outside"),
    "huge_step": (with_vehicle(scenario_xml(), _vehicle(9, [*ROWS, (300_000_000, *ROWS[0][1:])])),
                  r"vehicle 9: time step 3e\+08 is outside"),
    "far_point": (first(scenario_xml(), POINT_X, "1e7"), r"the lanelets span 1e\+07 m"),
    "off_road": (with_vehicle(scenario_xml(), _vehicle(9, [(0, 1e6, 0.0, 0.0, 10.0)])),
                 r"vehicle 9: a position lies .* outside the lanelets"),
    "entity": ('<?xml version="1.0"?><!DOCTYPE commonRoad [<!ENTITY a "aaaaaaaa">]>'
               + scenario_xml().split("?>", 1)[1], "document type declaration"),
    "bad_role": (with_vehicle(scenario_xml(), '<obstacle id="9"><role>parked</role></obstacle>'),
                 r"obstacle 9: role 'parked'"),
}


@pytest.mark.parametrize("name", sorted(CRAFTED))
def test_crafted_file_is_refused_naming_the_element(tmp_path: Path, name: str) -> None:
    text, message = CRAFTED[name]
    path = tmp_path / f"{name}.xml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=rf"{name}\.xml: .*{message}"):
        import_scenario(path)


def test_commonroad_command_refuses_every_crafted_file_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    paths = []
    for name, (text, _) in sorted(CRAFTED.items()):
        paths.append(tmp_path / f"{name}.xml")
        paths[-1].write_text(text)
    code = cli.main(["data", "commonroad", *map(str, paths), "-o", str(tmp_path / "e.pt")])
    captured = capsys.readouterr()
    assert code == 1
    lines = captured.err.strip().splitlines()
    assert len(lines) == len(paths) + 1 and lines[-1] == "nothing to write"
    assert all(line.startswith("REFUSED ") for line in lines[:-1])
    assert f"0 of {len(paths)} files imported" in captured.out
    assert not (tmp_path / "e.pt").exists()


def _numbers(xml: str) -> list[tuple[int, int]]:
    """(start, end) of each number the fuzz test replaces: the first and a middle occurrence
    of each kind of field."""
    spans = []
    for pattern in (POINT_X, r"<y>([^<]*)</y>", ORIENTATION, VELOCITY,
                    r"<time><exact>([^<]*)</exact>", LENGTH, WIDTH_TAG, STEP_SIZE):
        matches = list(re.finditer(pattern, xml))
        for m in {0, len(matches) // 2}:
            spans.append(matches[m].span(1))
    return spans


FUZZ_VALUES = ("nan", "inf", "-inf", "0", "-4.5", "1e300", "-1e300", "1e-300", "1e7", "3e8",
               "2.5", "x")


def test_fuzzed_numbers_give_a_refusal_or_finite_episodes(tmp_path: Path) -> None:
    base = scenario_xml()
    outcomes = {"refused": 0, "imported": 0}
    for i, (start, end) in enumerate(_numbers(base)):
        for value in FUZZ_VALUES:
            path = tmp_path / f"fuzz_{i}_{value}.xml"
            path.write_text(base[:start] + value + base[end:])
            try:
                scenario = import_scenario(path)
                episodes = data_cli.scenario_episodes(scenario, "changers")
            except ScenarioError as err:
                assert str(err).startswith(str(path)) and "\n" not in str(err)
                outcomes["refused"] += 1
                continue
            outcomes["imported"] += 1
            assert np.isfinite(scenario.vehicle_sizes).all()
            assert (scenario.vehicle_sizes > 0).all()
            for e in episodes:
                assert np.isfinite(e.ego_states).all()
                finite = np.isfinite(e.vehicle_states).all(-1)
                assert np.isnan(e.vehicle_states[~finite]).all()  # NaN only where unrecorded
    assert outcomes["refused"] > 0 and outcomes["imported"] > 0


def test_file_size_limit_is_checked_before_parsing(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "big.xml"
    path.write_text(scenario_xml())
    monkeypatch.setattr(commonroad, "MAX_FILE_BYTES", path.stat().st_size - 1)
    with pytest.raises(ScenarioError, match=r"big\.xml: \d+ bytes, more than the"):
        import_scenario(path)


def test_grid_and_episode_limits_refuse_before_allocating(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    # 20 vehicles recorded at time step 99 999: 2 million states of the 0.1 s grid.
    vehicles = "".join(_vehicle(100 + i, [(0, 20.0 + i, 5.25, 0.0, 10.0),
                                          (99_999, 30.0 + i, 5.25, 0.0, 10.0)])
                       for i in range(20))
    path = tmp_path / "long.xml"
    path.write_text(with_vehicle(scenario_xml(), vehicles))
    with pytest.raises(ScenarioError, match=r"24 vehicles over 100000 time steps are more than "
                                            r"1000000 vehicle states"):
        import_scenario(path)
    # --ego all copies every vehicle into each episode: bounded per file.
    ok = tmp_path / "ok.xml"
    ok.write_text(scenario_xml())
    monkeypatch.setattr(commonroad, "MAX_EPISODE_CELLS", 100)
    assert cli.main(["data", "commonroad", str(ok), "--ego", "all"]) == 1
    assert "4 episodes would hold 328 vehicle states, more than 100" in capsys.readouterr().err


def test_lanelet_count_limit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "many.xml"
    path.write_text(scenario_xml())
    monkeypatch.setattr(commonroad, "MAX_LANELETS", 6)
    with pytest.raises(ScenarioError, match=r"many\.xml: 7 lanelets, more than 6"):
        import_scenario(path)


def test_bad_dt_is_a_refused_request(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "a.xml"
    path.write_text(scenario_xml())
    for dt in ("nan", "0", "-0.3", "1e300"):
        with pytest.raises(SystemExit) as exit_info:
            cli.main(["data", "commonroad", str(path), "--dt", dt])
        assert exit_info.value.code == 2
        assert f"argument --dt: {dt!r} is not a step in (0, 60] s" in capsys.readouterr().err


def test_projection_in_blocks_equals_the_whole(monkeypatch: pytest.MonkeyPatch) -> None:
    curve = np.stack([np.arange(0.0, 200.0), 0.001 * np.arange(0.0, 200.0) ** 2], 1)
    frame = commonroad.CurvilinearFrame(curve)
    points = np.random.default_rng(0).uniform(-50.0, 250.0, size=(1000, 2))
    whole = frame.project(points)
    monkeypatch.setattr(reference_line, "POLYLINE_BLOCK_CELLS", 3 * len(frame.seg))
    blocks = frame.project(points)
    for a, b in zip(whole, blocks, strict=True):
        np.testing.assert_array_equal(a, b)


# -- other layouts ------------------------------------------------------------------------------
def to_2018b(xml: str) -> str:
    """The synthetic scenario in the CommonRoad 2018b layout: vehicles as <obstacle> with a
    <role>, and a static obstacle that is no vehicle."""
    xml = re.sub(r'<dynamicObstacle id="(\d+)">', r'<obstacle id="\1"><role>dynamic</role>', xml)
    xml = xml.replace("</dynamicObstacle>", "</obstacle>")
    xml = xml.replace('commonRoadVersion="2020a"', 'commonRoadVersion="2018b"')
    static = ('<obstacle id="99"><role>static</role><type>parkedVehicle</type><shape>'
              "<rectangle><length>4.0</length><width>1.8</width></rectangle></shape>"
              f"{_state('initialState', 0, 50.0, -1.0, 0.0, 0.0)}</obstacle>")
    return xml.replace(END, static + END)


def test_2018b_layout_imports_like_2020a(tmp_path: Path) -> None:
    new, old = tmp_path / "USA_US101-SYN_1_T-1.xml", tmp_path / "USA_US101-OLD_1_T-1.xml"
    new.write_text(scenario_xml())
    old.write_text(to_2018b(scenario_xml()))
    a, b = import_scenario(new), import_scenario(old)
    assert b.vehicle_ids == a.vehicle_ids == ["1", "2", "3", "4"]  # the static one left out
    assert b.road == a.road
    np.testing.assert_array_equal(b.vehicle_states, a.vehicle_states)
    np.testing.assert_array_equal(b.vehicle_sizes, a.vehicle_sizes)
    assert [(c.vehicle, c.step) for c in b.lane_changes()] == [
        (c.vehicle, c.step) for c in a.lane_changes()]


def test_exit_ramp_is_left_out_like_the_entry_ramp(tmp_path: Path) -> None:
    plain, ramped = tmp_path / "plain.xml", tmp_path / "exit.xml"
    plain.write_text(scenario_xml())
    # Branches off where lane 0's first lanelet continues into its second, downwards at an
    # angle (6 m over 60 m).
    exit_ramp = _lanelet(31, 100.0, 160.0, 0.0, '<predecessor ref="10"/>', y_right_end=-6.0)
    ramped.write_text(scenario_xml().replace("<dynamicObstacle", exit_ramp + "<dynamicObstacle",
                                             1))
    a, b = import_scenario(plain), import_scenario(ramped)
    assert b.road == a.road
    assert b.max_deviation == pytest.approx(a.max_deviation, abs=1e-9)
    np.testing.assert_allclose(b.vehicle_states, a.vehicle_states, atol=1e-9)


# -- empty event sets ---------------------------------------------------------------------------
def test_benchmark_and_replay_refuse_an_empty_event_set(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "scenarios"
    folder.mkdir()
    (folder / "USA_US101-CURVED_1_T-1.xml").write_text(scenario_xml(curved=True))
    (folder / "USA_US101-NAN_1_T-1.xml").write_text(CRAFTED["exact_nan"][0])
    out = tmp_path / "results"
    out.mkdir()
    (out / "README.md").write_text("an earlier run's results\n")
    for command in ("benchmark", "replay"):
        code = cli.main(["data", command, "--scenarios", str(folder), "--out", str(out),
                         "--predictors", "cv", "--force"])
        err = capsys.readouterr().err
        assert code == 1
        assert err.count("\n") == 1 and "Traceback" not in err
        assert (f"iann-mppi data {command}: error: no " in err
                and "lane-change event in 2 scenario file(s); 2 refused (first: " in err)
        assert (out / "README.md").read_text() == "an earlier run's results\n"


def test_replay_refuses_a_set_with_no_replayable_event(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from iann_mppi_ros.tools.data.log_replay import run_replay

    folder = tmp_path / "scenarios"
    folder.mkdir()
    # Without the changer (vehicle 2) the only event is vehicle 4's ramp merge.
    text = re.sub(r'<dynamicObstacle id="2">.*?</dynamicObstacle>', "", scenario_xml())
    path = folder / "USA_US101-RAMP_1_T-1.xml"
    path.write_text(text)
    out = tmp_path / "replay"
    assert cli.main(["data", "replay", "--scenarios", str(folder), "--out", str(out),
                     "--predictors", "cv"]) == 1
    assert ("no replayable lane-change event in 1 scenario file(s)"
            in capsys.readouterr().err)
    assert not out.exists()
    with pytest.raises(commonroad.NoEventsError, match="1 event\\(s\\), none replayable"):
        run_replay([path], out, ["cv"], "test", figures=False)
    assert not out.exists()


def test_unused_elements_are_dropped_while_parsing(tmp_path: Path) -> None:
    base = tmp_path / "base.xml"
    base.write_text(scenario_xml())
    junk = '<junk a="1"><deeper>text</deeper></junk>'
    padded = (scenario_xml().replace("<leftBound>", f"<leftBound>{junk}")
              .replace("</velocity>", f"</velocity>{junk}")
              .replace("</x>", f"{junk}</x>").replace(END, junk * 1000 + END))
    path = tmp_path / "padded.xml"
    path.write_text(padded)
    kept = [e.tag for e in commonroad._read_root(path).iter()]
    assert kept == [e.tag for e in commonroad._read_root(base).iter()]
    assert not {"junk", "deeper", "laneletType", "acceleration"} & set(kept)
    a, b = import_scenario(base), import_scenario(path)
    np.testing.assert_array_equal(a.vehicle_states, b.vehicle_states)
    assert a.road == b.road
    deep = tmp_path / "deep.xml"
    deep.write_text(scenario_xml().replace(END, "<a>" * 40 + "</a>" * 40 + END))
    with pytest.raises(ScenarioError, match=r"deep\.xml: not valid XML \(elements nested "
                                            r"deeper than 32\)"):
        import_scenario(deep)


def test_data_commands_refuse_bad_requests_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "scenarios"
    folder.mkdir()
    (folder / "USA_US101-SYN_1_T-1.xml").write_text(scenario_xml())
    out = tmp_path / "results"
    for command, name in (("benchmark", "bogus@speed"), ("replay", "student@speed")):
        code = cli.main(["data", command, "--scenarios", str(folder), "--out", str(out),
                         "--predictors", f"cv,{name}"])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1
        assert f"--predictors: unknown predictor '{name}' (available: " in err
        assert not out.exists()
    # An output that cannot be written (its folder is a file): exit 1, one line.
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    code = cli.main(["data", "commonroad", str(folder / "USA_US101-SYN_1_T-1.xml"), "-o",
                     str(blocker / "episodes.pt")])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1
    assert f"iann-mppi data commonroad: error: cannot write '{blocker / 'episodes.pt'}'" in err


def test_a_map_far_from_its_origin_is_refused(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import test_commonroad

    monkeypatch.setattr(test_commonroad, "OFFSET", np.array([3e12, -45.0]))
    path = tmp_path / "far.xml"
    path.write_text(scenario_xml())
    with pytest.raises(ScenarioError, match=r"far\.xml: a lanelet point lies 3e\+12 m from the "
                                            r"origin \(limit 1e\+07 m"):
        import_scenario(path)
