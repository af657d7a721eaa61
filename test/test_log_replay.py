"""Log-replay merges (``iann-mppi data replay``) on the synthetic CommonRoad scenario of
``test_commonroad`` (written by the tests: three 3.5 m lanes, all vehicles at 10 m/s).

The changer (vehicle 2) changes from lane 0 to lane 1 at grid step 11 (3.3 s); vehicle 1 drives
in lane 1, 20 m behind it; vehicle 3 (12 m long) in lane 0 from step 4 (0.4 s), 30 m ahead of
it; vehicle 4 merges from the ramp. The replay starts 8 steps before the change, at step 3."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from test_commonroad import SPEED, WIDTH, scenario_xml

from iann_mppi_ros.core.bicycle_model import X, Y
from iann_mppi_ros.tools import cli
from iann_mppi_ros.tools.data.commonroad import RAMP
from iann_mppi_ros.tools.data.log_replay import (
    START_STEPS,
    ReplayScene,
    event_start,
    load_scene,
    replay_event,
    replay_planner,
)
from sim_node.metrics import merge_start_time


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> ReplayScene:
    path = tmp_path_factory.mktemp("replay") / "USA_US101-SYN_1_T-1.xml"
    path.write_text(scenario_xml())
    return load_scene(path)


@pytest.fixture(scope="module")
def planner():
    return replay_planner("cv")


def _change(scene: ReplayScene, vehicle: str):
    column = scene.coarse.vehicle_ids.index(vehicle)
    return next(c for c in scene.coarse.lane_changes() if c.vehicle == column)


def test_replay_starts_from_the_recording_and_merges(scene: ReplayScene, planner) -> None:
    change = _change(scene, "2")
    assert (change.step, change.from_lane, change.to_lane) == (11, 0, 1)
    start = event_start(scene, change)
    assert start == change.step - START_STEPS == 3
    result = replay_event(scene, change, planner, "cv")
    assert result.attempted and result.outcome == "merged" and result.success
    assert not result.collision and result.collision_kind == ""
    assert result.start_time_s == pytest.approx(0.9) and result.lead_time_s == pytest.approx(2.4)
    assert result.reference_speed == pytest.approx(SPEED, abs=1e-5)
    ego = result.log.ego_array()
    np.testing.assert_allclose(ego[0], scene.coarse.vehicle_states[start, change.vehicle])
    # Success is the simulator's rule: within 0.5 m of lane 1's centre, straight, for 1 s.
    times = np.asarray(result.log.times)
    assert merge_start_time(times, ego, result.log.merge_rule) == result.merge_time_s
    held = times >= result.merge_time_s - 1e-9
    assert times[-1] - result.merge_time_s == pytest.approx(1.2)  # first 0.3 s step >= 1 s
    assert np.abs(ego[held, Y] - 1.5 * WIDTH).max() < 0.5
    assert np.abs(ego[~held][-1, Y] - 1.5 * WIDTH) >= 0.5 or abs(ego[~held][-1, 2]) >= 0.05
    assert result.steps == len(times) - 1 and 0.0 < result.merge_time_s < 5.0
    assert result.min_gap_m > 0.0 and math.isfinite(result.recorded_min_gap_m)
    assert result.final_lane == 1


def test_recorded_vehicles_move_exactly_as_recorded(scene: ReplayScene, planner) -> None:
    change = _change(scene, "2")
    start = event_start(scene, change)
    result = replay_event(scene, change, planner, "cv")
    vehicles = result.log.vehicle_array()  # [S + 1, 3, 4]: vehicles 1, 3, 4
    assert result.log.vehicle_ids.tolist() == [1, 3, 4]
    steps = start + np.arange(len(vehicles))
    # Vehicle 1: lane 1 centre, 10 m/s from x = 10 at t = 0; the grid is 0.3 s.
    np.testing.assert_allclose(vehicles[:, 0, X], 10.0 + SPEED * 0.3 * steps, atol=1e-5)
    np.testing.assert_allclose(vehicles[:, 0, Y], 1.5 * WIDTH, atol=1e-5)
    np.testing.assert_allclose(vehicles[:, 1, X], 60.0 + SPEED * 0.3 * steps, atol=1e-5)
    # Whatever the ego does: an ego started 1 m to the side gives the same traffic.
    moved = scene.coarse.vehicle_states[start, change.vehicle] + np.array([0.0, 0.8, 0.0, -2.0])
    other = replay_event(scene, change, planner, "cv", ego_start=moved)
    assert not np.allclose(other.log.ego_array()[1:3], result.log.ego_array()[1:3])
    count = min(len(vehicles), len(other.log.vehicle_states))
    np.testing.assert_array_equal(other.log.vehicle_array()[:count], vehicles[:count])


def test_collision_with_a_recorded_vehicle_is_detected(scene: ReplayScene, planner) -> None:
    change = _change(scene, "2")
    start = event_start(scene, change)
    now = scene.coarse.vehicle_states[start]
    late = scene.coarse.vehicle_ids.index("3")
    # Into vehicle 3 at the start: a collision before any step.
    inside = replay_event(scene, change, planner, "cv", ego_start=now[late])
    assert inside.outcome == "collision" and inside.steps == 0
    assert inside.collision_vehicle == "3" and inside.min_gap_m < 0.0
    # 2 m behind vehicle 3's rear bumper at twice its speed: the planner's -0.5 m/s^2 cannot
    # stop the ego; it runs into the vehicle ahead ("ego").
    behind = now[late] + np.array([-(6.0 + 2.4 + 2.0), 0.0, 0.0, SPEED])
    ahead = replay_event(scene, change, planner, "cv", ego_start=behind)
    assert ahead.outcome == "collision" and ahead.collision_kind == "ego"
    assert ahead.collision_vehicle == "3" and 1 <= ahead.steps <= 3 and ahead.min_gap_m < 0.0
    # Nearly stopped 1 m ahead of vehicle 1 in lane 1: the recorded follower does not react
    # and hits the ego from behind ("rear").
    follower = scene.coarse.vehicle_ids.index("1")
    stopped = now[follower] + np.array([2.1 + 2.5 + 1.0, 0.0, 0.0, -SPEED + 1.0])
    rear = replay_event(scene, change, planner, "cv", ego_start=stopped)
    assert rear.outcome == "collision" and rear.collision_kind == "rear"
    assert rear.collision_vehicle == "1" and rear.steps >= 1


def test_ramp_merge_is_not_attempted_with_the_reason(scene: ReplayScene, planner) -> None:
    change = _change(scene, "4")
    assert change.from_lane == RAMP
    result = replay_event(scene, change, planner, "cv")
    assert not result.attempted and result.outcome == "not_attempted"
    assert "ramp" in result.reason and result.log is None


def test_replay_command_writes_table_and_figures(tmp_path: Path) -> None:
    folder = tmp_path / "scenarios"
    folder.mkdir()
    (folder / "USA_US101-SYN_1_T-1.xml").write_text(scenario_xml())
    out = tmp_path / "replay"
    code = cli.main(["data", "replay", "--scenarios", str(folder), "--out", str(out),
                     "--predictors", "cv"])
    assert code == 0
    with (out / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["vehicle"], r["outcome"]) for r in rows] == [("2", "merged"),
                                                           ("4", "not_attempted")]
    saved = json.loads((out / "results.json").read_text())
    assert saved["summary"]["cv"]["attempted"] == 1 and saved["summary"]["cv"]["merged"] == 1
    assert saved["summary"]["cv"]["collisions"] == 0
    assert saved["meta"]["command"].startswith("iann-mppi data replay --out")
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert figures == ["SYN-1_2_3.3s.png"]
    assert "| cv | 1 | 1 | 0 (0 / 0) | 0 (0) |" in (out / "README.md").read_text()
    # An existing result folder is replaced only with --force.
    assert cli.main(["data", "replay", "--scenarios", str(folder), "--out", str(out),
                     "--predictors", "cv", "--no-figures"]) == 2


def test_collisions_are_checked_at_the_recordings_own_steps(tmp_path: Path, planner) -> None:
    """A block (6 m wide, the import's limit) across the middle of the road recorded only at
    0.1 s steps 31-32, between the planner's 0.3 s grid points 30 and 33: the planner never
    sees it, the substep check hits it."""
    from test_commonroad import _vehicle

    block = _vehicle(9, [(31, 61.0, 5.25, 0.0, 0.0), (32, 61.0, 5.25, 0.0, 0.0)], 8.0, 6.0)
    path = tmp_path / "USA_US101-SYN_1_T-1.xml"
    path.write_text(scenario_xml().replace("</commonRoad>", block + "</commonRoad>"))
    scene = load_scene(path)
    column = scene.coarse.vehicle_ids.index("9")
    assert np.isnan(scene.coarse.vehicle_states[:, column]).all()
    change = _change(scene, "2")
    result = replay_event(scene, change, planner, "cv")
    assert result.outcome == "collision" and result.collision_vehicle == "9"
    # Start at grid step 3 (0.1 s step 9); step 31 is the first substep of planner step 11.
    assert result.steps == 31 // 3 - event_start(scene, change) + 1 == 8
    others = [m for m in range(len(scene.coarse.vehicle_ids)) if m != change.vehicle]
    np.testing.assert_allclose(result.log.vehicle_array()[-1],
                               scene.fine.vehicle_states[31, others])
