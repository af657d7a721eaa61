"""CommonRoad import, the data commands and the real-traffic benchmark on synthetic scenarios
the tests write themselves (no download).

The synthetic road: three 3.5 m lanes along a direction rotated by ``THETA`` in the world
frame, each lane two lanelets (0-100 m, 100-200 m), plus an entry ramp into the lowest lane.
Vehicles are defined in the road frame (x along, y up from the lowest edge) and written in the
world frame, so the import must give the road-frame values back.
"""

from __future__ import annotations

import csv
import io
import json
import math
import tarfile
from pathlib import Path

import numpy as np
import pytest

from iann_mppi_ros.tools import cli
from iann_mppi_ros.tools.data import cli as data_cli
from iann_mppi_ros.tools.data.commonroad import (
    RAMP,
    ScenarioError,
    detect_lane_changes,
    import_scenario,
)
from iann_mppi_ros.tools.data.episode_file import load_episodes
from iann_mppi_ros.tools.eval.results import bootstrap_mean_interval

THETA = 0.6  # [rad] world-frame driving direction
OFFSET = np.array([120.0, -45.0])  # world position of the road frame's origin
WIDTH = 3.5
SPEED = 10.0


def to_world(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    c, s = math.cos(THETA), math.sin(THETA)
    return np.stack([OFFSET[0] + c * x - s * y, OFFSET[1] + s * x + c * y], -1)


def _points(xy: np.ndarray) -> str:
    return "".join(f"<point><x>{p[0]:.6f}</x><y>{p[1]:.6f}</y></point>" for p in xy)


def _lanelet(lid: int, x0: float, x1: float, y_right: float, extra: str,
             y_right_end: float | None = None) -> str:
    x = np.linspace(x0, x1, 11)
    y_end = y_right if y_right_end is None else y_right_end
    right = np.linspace(y_right, y_end, 11)
    return (f'<lanelet id="{lid}"><leftBound>{_points(to_world(x, right + WIDTH))}</leftBound>'
            f"<rightBound>{_points(to_world(x, right))}</rightBound>{extra}"
            "<laneletType>highway</laneletType></lanelet>")


def _state(tag: str, step: int, x: float, y: float, psi: float, v: float) -> str:
    p = to_world(np.array([x]), np.array([y]))[0]
    return (f"<{tag}><position><point><x>{p[0]:.6f}</x><y>{p[1]:.6f}</y></point></position>"
            f"<orientation><exact>{psi + THETA:.6f}</exact></orientation>"
            f"<time><exact>{step}</exact></time><velocity><exact>{v:.6f}</exact></velocity>"
            f"<acceleration><exact>0</exact></acceleration></{tag}>")


def _vehicle(vid: int, rows: list[tuple[int, float, float, float, float]],
             length: float = 4.8, width: float = 1.9, shape: str | None = None) -> str:
    shape = shape or (f"<rectangle><length>{length}</length><width>{width}</width>"
                      "</rectangle>")
    states = "".join(_state("state", *r) for r in rows[1:])
    return (f'<dynamicObstacle id="{vid}"><type>car</type><shape>{shape}</shape>'
            f"{_state('initialState', *rows[0])}<trajectory>{states}</trajectory>"
            "</dynamicObstacle>")


def changer_y(step: int) -> float:
    """Lane 0 centre to lane 1 centre between steps 21 and 41 (cosine blend)."""
    blend = min(max((step - 21) / 20.0, 0.0), 1.0)
    return 0.5 * WIDTH + WIDTH * 0.5 * (1.0 - math.cos(math.pi * blend))


def changer_psi(step: int) -> float:
    if not 21 < step < 41:
        return 0.0
    slope = WIDTH * 0.5 * math.pi / 20.0 * math.sin(math.pi * (step - 21) / 20.0) / (
        SPEED * 0.1)
    return math.atan(slope)


def scenario_xml(time_step: float = 0.1, curved: bool = False, two_way: bool = False,
                 round_vehicle: bool = False) -> str:
    lanelets = []
    for lane in range(3):
        first, second = 10 + 2 * lane, 11 + 2 * lane
        neighbours = "".join(
            f'<adjacent{side} ref="{ref}" drivingDir="same"/>' for side, ref in
            (("Left", first + 2), ("Right", first - 2)) if 10 <= ref <= 15)
        lanelets.append(_lanelet(first, 0.0, 100.0, lane * WIDTH,
                                 f'<successor ref="{second}"/>{neighbours}'))
        neighbours2 = neighbours.replace(f'"{first + 2}"', f'"{second + 2}"').replace(
            f'"{first - 2}"', f'"{second - 2}"')
        lanelets.append(_lanelet(second, 100.0, 200.0, lane * WIDTH,
                                 f'<predecessor ref="{first}"/>{neighbours2}'))
    # The entry ramp: joins lane 0's second lanelet from below, at an angle.
    lanelets.append(_lanelet(30, 40.0, 100.0, -6.0, '<successor ref="11"/>', y_right_end=0.0))
    if curved:  # a lane bending 6 m sideways over its 100 m
        lanelets[1] = _lanelet(11, 100.0, 200.0, 0.0, '<predecessor ref="10"/>',
                               y_right_end=6.0)
    if two_way:  # a lanelet drawn against the driving direction
        x = np.linspace(0.0, 100.0, 11)
        y = np.full(11, 3 * WIDTH)
        lanelets.append(f'<lanelet id="40"><leftBound>{_points(to_world(x, y))}</leftBound>'
                        f"<rightBound>{_points(to_world(x, y + WIDTH))}</rightBound>"
                        "</lanelet>")
    steps = range(61)
    follower = [(k, 10.0 + SPEED * 0.1 * k, 1.5 * WIDTH, 0.0, SPEED) for k in steps]
    changer = [(k, 30.0 + SPEED * 0.1 * k, changer_y(k), changer_psi(k), SPEED) for k in steps]
    late = [(k, 60.0 + SPEED * 0.1 * k, 0.5 * WIDTH, 0.0, SPEED) for k in range(4, 61)]
    merger = [(k, 45.0 + SPEED * 0.1 * k, -0.3 - 0.07 * max(0, 30 - k) if k < 30
               else 0.5 * WIDTH, 0.0, SPEED) for k in steps]
    circle = "<circle><radius>1.0</radius></circle>" if round_vehicle else None
    vehicles = [_vehicle(1, follower, 4.2, 1.8), _vehicle(2, changer, 5.0, 2.1, circle),
                _vehicle(3, late, 12.0, 2.5), _vehicle(4, merger)]
    return (f'<?xml version="1.0" ?><commonRoad benchmarkID="SYN-1" commonRoadVersion="2020a" '
            f'source="synthetic" timeStepSize="{time_step}">{"".join(lanelets)}'
            f'{"".join(vehicles)}</commonRoad>')


@pytest.fixture
def scenario_file(tmp_path: Path) -> Path:
    path = tmp_path / "USA_US101-SYN_1_T-1.xml"
    path.write_text(scenario_xml())
    return path


def test_import_maps_the_road_and_keeps_sizes(scenario_file: Path) -> None:
    sc = import_scenario(scenario_file)
    assert sc.road.lane_centers_y == pytest.approx((1.75, 5.25, 8.75), abs=1e-6)
    assert sc.road.lane_width == pytest.approx(WIDTH)
    assert (sc.road.boundary_low_y, sc.road.boundary_high_y) == pytest.approx((0.0, 10.5))
    assert sc.vehicle_ids == ["1", "2", "3", "4"]
    assert sc.vehicle_sizes.tolist() == [[4.2, 1.8], [5.0, 2.1], [12.0, 2.5], [4.8, 1.9]]
    assert sc.max_deviation < 1e-6


def test_resampled_states_are_the_recorded_ones_every_third_step(scenario_file: Path) -> None:
    sc = import_scenario(scenario_file)
    assert sc.dt == 0.3 and sc.num_steps == 21  # steps 0, 3, ..., 60
    follower = sc.vehicle_states[:, 0]
    rows = np.arange(21)
    np.testing.assert_allclose(follower[:, 0], 10.0 + SPEED * 0.3 * rows, atol=1e-5)
    np.testing.assert_allclose(follower[:, 1], 1.5 * WIDTH, atol=1e-5)
    np.testing.assert_allclose(follower[:, 2:], [[0.0, SPEED]] * 21, atol=1e-5)
    changer = sc.vehicle_states[:, 1]
    np.testing.assert_allclose(changer[:, 1], [changer_y(3 * r) for r in rows], atol=1e-5)
    np.testing.assert_allclose(changer[:, 2], [changer_psi(3 * r) for r in rows], atol=1e-5)
    # Recorded from step 4: the first grid point is step 6 (row 2); rows 0-1 are unobserved.
    late = sc.vehicle_states[:, 2]
    assert np.isnan(late[:2]).all()
    np.testing.assert_allclose(late[2], [60.0 + SPEED * 0.6, 1.75, 0.0, SPEED], atol=1e-5)


def test_lane_change_ramp_merge_and_cut_in_detected(scenario_file: Path) -> None:
    sc = import_scenario(scenario_file)
    changes = {(sc.vehicle_ids[c.vehicle], c.step, c.from_lane, c.to_lane,
                None if c.cut_in is None else sc.vehicle_ids[c.cut_in])
               for c in detect_lane_changes(sc)}
    # The changer crosses y = 3.5 between steps 30 and 33: first held at grid step 11. Its new
    # follower is vehicle 1, 20 m behind then. The ramp vehicle reaches lane 0 at step 30.
    # The changer (still in lane 0, 15 m behind) is the ramp merger's new follower.
    assert changes == {("2", 11, 0, 1, "1"), ("4", 10, RAMP, 0, "2")}
    episode = sc.episode(1, 0, 1)
    assert episode.ego_size == (5.0, 2.1)
    assert episode.vehicle_states.shape == (21, 3, 4)
    assert (episode.road.source_lane, episode.road.target_lane) == (0, 1)


def test_curved_road_is_refused_naming_the_lanelet(tmp_path: Path) -> None:
    path = tmp_path / "curved.xml"
    path.write_text(scenario_xml(curved=True))
    with pytest.raises(ScenarioError, match=r"curved\.xml: road not straight enough.*lanelet"):
        import_scenario(path)


def test_other_bad_inputs_are_refused_with_the_reason(tmp_path: Path) -> None:
    cases = {"two_way": (dict(two_way=True), "lanelet 40 runs against the driving direction"),
             "step": (dict(time_step=0.04), "not a whole multiple of the scenario's time step"),
             "shape": (dict(round_vehicle=True), "vehicle 2: shape is not a rectangle")}
    for name, (kwargs, message) in cases.items():
        path = tmp_path / f"{name}.xml"
        path.write_text(scenario_xml(**kwargs))
        with pytest.raises(ScenarioError, match=f"{name}.xml: .*{message}"):
            import_scenario(path)
    broken = tmp_path / "broken.xml"
    broken.write_text("<commonRoad><lanelet>")
    with pytest.raises(ScenarioError, match="broken.xml: not valid XML"):
        import_scenario(broken)


def test_commonroad_command_writes_episodes_and_reports_refusals(
        scenario_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    curved = tmp_path / "curved.xml"
    curved.write_text(scenario_xml(curved=True))
    out = tmp_path / "episodes.pt"
    code = cli.main(["data", "commonroad", str(scenario_file), str(curved), "-o", str(out)])
    captured = capsys.readouterr()
    assert code == 1  # one file refused
    assert "REFUSED" in captured.err and "curved.xml" in captured.err
    assert "1 of 2 files imported, 2 episodes" in captured.out
    episodes = load_episodes(out)
    assert [e.ego_size for e in episodes] == [(5.0, 2.1), (4.8, 1.9)]
    assert episodes[0].vehicle_sizes.tolist() == [[4.2, 1.8], [12.0, 2.5], [4.8, 1.9]]
    assert cli.main(["data", "commonroad", str(scenario_file), "-o", str(out)]) == 2  # exists


def test_benchmark_on_a_synthetic_file(scenario_file: Path, tmp_path: Path) -> None:
    from iann_mppi_ros.tools.data.real_traffic import run_benchmark

    summary = run_benchmark([scenario_file], tmp_path / "bench", ["cv", "idm"])
    saved = json.loads((tmp_path / "bench" / "results.json").read_text())
    assert saved["events"] == summary["events"]
    index = [e["vehicle"] for e in summary["events"]].index("2")
    changer = summary["events"][index]
    assert changer["cut_in_vehicle"] == "1" and changer["windows"] == 8
    # Vehicle 1, the changer's cut-in, drives at constant velocity: CV predicts it exactly.
    with (tmp_path / "bench" / "errors.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["predictor"] == "cv"
                and int(r["event"]) == index and r["cut_in"] == "1"]
    assert len(rows) == 8 and max(float(r["ade"]) for r in rows) < 1e-4
    assert summary["results"]["cv"]["cut_in"]["vehicles"] == 16  # both events' cut-ins
    assert "ade_vs_cv" in summary["results"]["idm"]["all"]
    assert "## Cut-in vehicles" in (tmp_path / "bench" / "README.md").read_text()


def test_extract_keeps_only_top_level_ngsim_files(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import hashlib

    monkeypatch.setattr(data_cli, "NGSIM_FILES",
                        {"USA_US101-1_1_T-1.xml": hashlib.sha256(b"abc").hexdigest()})
    archive = tmp_path / "a.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:
        for name in ("pkg/scenarios/USA_US101-1_1_T-1.xml", "pkg/scenarios/runtime/USA_X.xml",
                     "pkg/scenarios/DEU_LocationALower-11_10_T-1.xml", "pkg/README.md"):
            info = tarfile.TarInfo(name)
            info.size = 3
            tar.addfile(info, io.BytesIO(b"abc"))
    written = data_cli.extract_ngsim(archive, tmp_path / "out")
    assert [p.name for p in written] == ["USA_US101-1_1_T-1.xml"]


def test_cluster_bootstrap_resamples_whole_clusters() -> None:
    # 99 equal values in one cluster and 1 other value in another: iid resampling would give
    # a narrow interval near 0.1; resampling the two clusters spans nearly 0 .. 10.
    values = [0.0] * 99 + [10.0]
    clusters = [0] * 99 + [1]
    iid = bootstrap_mean_interval(values)
    low, high = bootstrap_mean_interval(values, clusters=clusters)
    assert iid[1] < 0.5
    # Draws of the two clusters: (0, 0) -> 0, mixed -> 0.1, (1, 1) -> 10 (a quarter of them).
    assert (low, high) == (0.0, pytest.approx(10.0))


def test_speed_scaling_commutes_with_constant_velocity_and_compresses_the_scene(
        scenario_file: Path) -> None:
    import torch

    from iann_mppi_ros.core.predictor import ConstantVelocityPredictor
    from iann_mppi_ros.predictors.dataset import build_windows
    from iann_mppi_ros.predictors.evaluation import window_context
    from iann_mppi_ros.predictors.speed_scaled import SpeedScaledPredictor, scale_states

    sc = import_scenario(scenario_file)
    windows = build_windows([sc.episode(1, 0, 1)])
    context, future = window_context(windows, 12)
    wrapped = SpeedScaledPredictor(ConstantVelocityPredictor())
    assert wrapped.scale_factor(context) == pytest.approx(0.25, rel=1e-4)  # 2.5 / 10 m/s
    torch.testing.assert_close(wrapped.predict(context, future),
                               ConstantVelocityPredictor().predict(context, future),
                               atol=1e-4, rtol=0)
    state = torch.tensor([[8.0, 1.0, 0.3, 10.0]])
    scaled = scale_states(state, 0.25)
    vx, vy = 10.0 * math.cos(0.3) * 0.25, 10.0 * math.sin(0.3)
    torch.testing.assert_close(scaled, torch.tensor([[2.0, 1.0, math.atan2(vy, vx),
                                                      math.hypot(vx, vy)]]))
    torch.testing.assert_close(scale_states(scaled, 4.0), state)


def test_finetuning_fold_lowers_the_truth_loss(scenario_file: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import replace

    from iann_mppi_ros.tools.data import real_traffic

    monkeypatch.setattr(real_traffic, "FINETUNE", replace(
        real_traffic.FINETUNE, iterations=40, eval_every=20, batch_size=32,
        learning_rate=2e-3))
    record: dict = {}
    # A fixed starting point (the plan traces' copy of the earlier weights), so that a
    # retrained shipped student does not move the bar: 40 iterations from these weights take
    # the validation loss on this fixture below 0.8 of its start.
    weights = Path(__file__).parent / "data" / "plan_references" / "weights"
    student = real_traffic.finetuned_student([import_scenario(scenario_file)],
                                             log=lambda _: None, record=record, weights=weights)
    assert student.name == "student"
    assert record["train_windows"] > 0 and record["validation_windows"] > 0
    assert record["validation_best"] < 0.8 * record["validation_before"]


def test_files_sharing_a_vehicle_are_one_fine_tuning_group(scenario_file: Path) -> None:
    import copy

    from iann_mppi_ros.tools.data.real_traffic import file_groups

    sc = import_scenario(scenario_file)
    other = copy.copy(sc)
    other.vehicle_ids = [f"9{v}" for v in sc.vehicle_ids]
    bridge = copy.copy(sc)  # shares vehicle "1" with "a" only when its size matches too
    bridge.vehicle_ids = ["1", "81", "82", "83"]
    bridge.vehicle_sizes = sc.vehicle_sizes.copy()
    assert file_groups({"a": sc, "b": other, "c": bridge}) == [["a", "c"], ["b"]]
    bridge.vehicle_sizes[0, 0] += 1.0
    assert file_groups({"a": sc, "b": other, "c": bridge}) == [["a"], ["b"], ["c"]]
