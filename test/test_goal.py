"""The run-time goal (core/goal.py): request validation, transitions, the speed limit, the
``goal`` health check, and the lane_keeping term it switches on (zero in a merge)."""

import math
import re

import numpy as np
import pytest
import torch

from iann_mppi_ros.core.cost import COST_TERMS, CostContext, MergeObjective
from iann_mppi_ros.core.goal import GoalRefused, GoalRequest, GoalState
from iann_mppi_ros.core.health import OK, WARN
from iann_mppi_ros.core.observation import RoadGeometry
from iann_mppi_ros.core.planner_config import CostConfig, CostWeights

ROAD = RoadGeometry(lane_centers_y=(0.0, 4.0, 8.0), lane_width=4.0, boundary_low_y=-2.0,
                    boundary_high_y=10.0, source_lane=0, target_lane=1)


def ego(y: float, psi: float = 0.0) -> tuple[float, float, float, float]:
    return (0.0, y, psi, 2.0)


def update(goals: GoalState, road: RoadGeometry, y: float, t: float, psi: float = 0.0):
    return goals.update(road, ego(y, psi), state_time_s=t, time_s=100.0 + t)


def test_a_merge_becomes_keep_lane_by_the_simulators_merge_rule():
    goals = GoalState()
    goal = update(goals, ROAD, 0.1, 0.0)
    assert (goal.kind, goal.lane, goal.source, goal.time_s) == ("merge", 1, "road", 100.0)
    assert not goals.lane_keeping and goals.road_for_planning(ROAD) is ROAD
    assert update(goals, ROAD, 2.5, 0.3).kind == "merge"  # across the line: not merged yet
    # Within 0.5 m and straight, but turning on one step: the hold starts again after it.
    assert update(goals, ROAD, 3.6, 0.6).kind == "merge"
    assert update(goals, ROAD, 3.7, 0.9, psi=0.08).kind == "merge"
    for t in (1.2, 1.5, 1.8, 2.1):
        assert update(goals, ROAD, 3.8, t).kind == "merge"  # held 0.9 s
    goal = update(goals, ROAD, 3.9, 2.4)  # held 1.2 s >= 1 s
    assert (goal.kind, goal.lane, goal.source, goal.time_s) == (
        "keep_lane", 1, "merge completed", 102.4)
    assert goals.lane_keeping
    # Kept when the ego drifts off again: the goal is the lane, not where the ego is.
    assert update(goals, ROAD, 3.0, 2.7).kind == "keep_lane"


def test_a_lane_change_request_sets_the_target_and_completes_into_keep_lane():
    goals = GoalState()
    update(goals, ROAD, 4.0, 0.0)
    goal = goals.request(GoalRequest(False, 2, "test"), ROAD, ego_y=4.0, time_s=5.0)
    assert (goal.kind, goal.lane, goal.source, goal.time_s) == ("merge", 2, "test", 5.0)
    planned = goals.road_for_planning(ROAD)
    assert planned.target_lane == 2 and planned.lane_centers_y == ROAD.lane_centers_y
    assert not goals.lane_keeping
    for t in (1.0, 1.3, 1.6, 1.9):
        assert update(goals, ROAD, 7.8, t).kind == "merge"
    assert update(goals, ROAD, 7.9, 2.2).kind == "keep_lane"
    assert goals.goal.lane == 2 and goals.accepted == 1 and goals.refused == 0


def test_initial_goal_keep_lane_holds_the_source_lane_until_a_request():
    goals = GoalState("keep_lane")
    goal = update(goals, ROAD, 0.1, 0.0)
    assert (goal.kind, goal.lane, goal.source) == ("keep_lane", 0, "road")
    assert goals.lane_keeping and goals.road_for_planning(ROAD).target_lane == 0
    for t in (0.3, 0.6, 0.9, 1.2, 1.5):  # centred for longer than the merge rule's hold
        assert update(goals, ROAD, 0.0, t).lane == 0
    goal = goals.request(GoalRequest(False, 1, "route"), ROAD, ego_y=0.0, time_s=2.0)
    assert (goal.kind, goal.lane) == ("merge", 1) and not goals.lane_keeping
    # A new road starts over with the initial goal.
    moved = RoadGeometry((0.0, 3.5), 3.5, -1.75, 5.25, 0, 1)
    assert (update(goals, moved, 0.0, 2.4).kind, goals.goal.lane) == ("keep_lane", 0)
    with pytest.raises(ValueError, match="neither 'merge' nor 'keep_lane'"):
        GoalState("stop")


def test_keep_lane_request_keeps_the_lane_the_ego_is_in():
    goals = GoalState()
    update(goals, ROAD, 0.3, 0.0)
    goal = goals.request(GoalRequest(True, source="driver"), ROAD, ego_y=0.3, time_s=1.0)
    assert (goal.kind, goal.lane, goal.source) == ("keep_lane", 0, "driver")
    assert goals.road_for_planning(ROAD).target_lane == 0 and goals.lane_keeping
    # A request for the lane the ego is in is keep lane at once.
    goal = goals.request(GoalRequest(False, 0, "x"), ROAD, ego_y=0.3, time_s=2.0)
    assert goal.kind == "keep_lane" and goal.lane == 0


@pytest.mark.parametrize("request_, ego_y, reason", [
    (GoalRequest(False, 3), 0.0, "lane 3 does not exist on this road (lanes 0-2)"),
    (GoalRequest(False, -1), 0.0, "lane -1 does not exist"),
    (GoalRequest(False, 1.0), 0.0, "is not a lane index"),  # type: ignore[arg-type]
    (GoalRequest(False, True), 0.0, "is not a lane index"),
    (GoalRequest(True), math.nan, "no ego state yet"),
    (GoalRequest(True), 30.0, "off the road"),
])
def test_a_refused_request_changes_nothing(request_, ego_y, reason):
    goals = GoalState()
    before = update(goals, ROAD, 0.0, 0.0)
    with pytest.raises(GoalRefused, match=re.escape(reason)):
        goals.request(request_, ROAD, ego_y=ego_y, time_s=1.0)
    assert goals.goal == before and goals.refused == 1 and goals.accepted == 0
    assert reason.split(" (")[0] in goals.last_refusal


def test_no_road_refuses_and_a_new_road_starts_over():
    goals = GoalState()
    with pytest.raises(GoalRefused, match="no road yet"):
        goals.request(GoalRequest(False, 1), None, ego_y=0.0, time_s=0.0)
    goals.request(GoalRequest(False, 2), ROAD, ego_y=0.0, time_s=0.0)
    other = RoadGeometry((0.0, 3.5), 3.5, -1.75, 5.25, source_lane=1, target_lane=0)
    goal = update(goals, other, 3.5, 1.0)
    assert (goal.kind, goal.lane, goal.source) == ("merge", 0, "road")
    goals.request(GoalRequest(False, 1), other, ego_y=3.5, time_s=2.0)
    assert goals.start(other, 3.0).lane == 0  # a new episode: the road's goal again


def test_speed_limit_clamps_v_ref_and_bad_values_are_refused():
    goals = GoalState()
    assert goals.reference_speed(2.5) == 2.5
    goals.set_speed_limit(1.5, False, "sign", 0.0)
    assert goals.reference_speed(2.5) == 1.5 and goals.reference_speed(1.0) == 1.0
    goals.set_speed_limit(50.0, True, "zone", 1.0)
    assert goals.reference_speed(3.0) == pytest.approx(1.5)
    for value, percentage in ((math.nan, False), (-1.0, False), (math.inf, False),
                              (101.0, True), (1e3, False), ("fast", False)):
        with pytest.raises(GoalRefused):
            goals.set_speed_limit(value, percentage, "bad", 2.0)
        assert goals.speed_limit.value == 50.0  # unchanged
    assert goals.refused == 6
    goals.set_speed_limit(0.0, False, "end of zone", 3.0)
    assert goals.speed_limit is None and goals.reference_speed(2.5) == 2.5


def test_goal_check_reports_goal_limit_and_refusals():
    goals = GoalState()
    assert goals.check().message == "no road yet"
    update(goals, ROAD, 0.0, 0.0)
    goals.request(GoalRequest(False, 2, "planner_test"), ROAD, ego_y=0.0, time_s=4.5)
    with pytest.raises(GoalRefused):
        goals.request(GoalRequest(False, 7, "planner_test"), ROAD, ego_y=0.0, time_s=5.0)
    goals.set_speed_limit(1.0, False, "sign", 6.0)
    goals.reference_speed(2.5)
    check = goals.check()
    assert check.name == "goal" and check.level == OK
    assert check.message == "merge into lane 2; speed limit 1 m/s (v_ref 2.50 -> 1.00 m/s)"
    values = dict(check.values)
    assert values["goal"] == "merge" and values["target_lane"] == "2"
    assert values["source"] == "planner_test" and values["since_s"] == "4.500"
    assert values["speed_limit"] == "1 m/s" and values["reference_speed_mps"] == "1.00"
    assert values["requests_refused"] == "1" and "lane 7 does not exist" in values["last_refusal"]
    goals.set_speed_limit(0.0 + 1e-3, True, "stop", 7.0)
    goals.reference_speed(2.5)
    assert goals.check().level == WARN  # a limit that holds the ego still


def _samples(y_end: float, k: int = 3, h: int = 5) -> tuple[np.ndarray, np.ndarray]:
    states = np.zeros((k, h, 4))
    states[..., 0] = np.linspace(0.0, 5.0, h)
    states[..., 1] = np.linspace(0.0, y_end, h)[None] + np.arange(k)[:, None] * 0.5
    states[..., 2] = 0.05  # heading toward the centre line
    states[..., 3] = 2.0
    return states.astype(np.float32), np.zeros((k, h, 2), dtype=np.float32)


def _context(lane_keeping: bool) -> CostContext:
    return CostContext(x_goal=10.0, y_goal=4.0, reference_speed=2.5,
                       lane_centers_y=(0.0, 4.0), boundary_low_y=-2.0, boundary_high_y=6.0,
                       ego_size=(4.5, 2.0), vehicle_size=np.zeros((0, 2), np.float32),
                       lane_keeping=lane_keeping)


@pytest.mark.parametrize("as_tensor", [False, True])
def test_lane_keeping_term_is_zero_in_a_merge_and_the_weighted_offset_when_keeping(as_tensor):
    objective = MergeObjective(CostConfig())
    states, controls = _samples(3.0)
    if as_tensor:
        states, controls = torch.from_numpy(states), torch.from_numpy(controls)
    column = COST_TERMS.index("lane_keeping")
    assert column == len(COST_TERMS) - 1
    merge = np.asarray(objective.score(states, controls, None, _context(False)))
    keep = np.asarray(objective.score(states, controls, None, _context(True)))
    assert (merge[:, column] == 0.0).all()
    # Every other term is the same whichever the goal.
    np.testing.assert_array_equal(merge[:, :column], keep[:, :column])
    raw = np.asarray(states, dtype=np.float64)
    y, psi, v = raw[..., 1], raw[..., 2], raw[..., 3]
    config = CostConfig()
    ahead = y + config.lane_keeping_preview_s * v * np.sin(psi)  # the preview point
    expected = config.weights.lane_keeping * ((ahead - 4.0) ** 2).sum(1)
    np.testing.assert_allclose(keep[:, column], expected, rtol=1e-5)
    assert keep[0, column] > keep[2, column] > 0.0  # nearer the centre costs less
    # Without the preview: the ego's own offset.
    own = MergeObjective(CostConfig(lane_keeping_preview_s=0.0))
    plain = np.asarray(own.score(states, controls, None, _context(True)))[:, column]
    np.testing.assert_allclose(plain, config.weights.lane_keeping * ((y - 4.0) ** 2).sum(1),
                               rtol=1e-5)


def _closed_loop(lane_keeping_weight: float, after_merge_s: float) -> tuple[float, np.ndarray]:
    """The lead-car scene (lane_keeping_scene.py) with the goal state in the loop, as
    planner_node runs it: (the time the merge became keep lane, the ego's states)."""
    import dataclasses

    from lane_keeping_scene import ROAD as SCENE_ROAD
    from lane_keeping_scene import Scene

    from iann_mppi_ros.core.planner import IannMppiPlanner
    from iann_mppi_ros.core.planner_config import PlannerConfig
    from iann_mppi_ros.predictors import make_predictor

    weights = CostWeights(lane_keeping=lane_keeping_weight)
    config = PlannerConfig(device="cpu", cost=CostConfig(weights=weights))
    planner = IannMppiPlanner(config, make_predictor("cv"))
    planner.reset(0)
    goals, scene, kept_since = GoalState(), Scene(config.bicycle), None
    while kept_since is None or scene.time < kept_since + after_merge_s:
        assert scene.step < 200, "no merge"
        obs = scene.observation()
        goal = goals.update(obs.road, obs.ego_state, obs.time, scene.time)
        if goal.kind == "keep_lane" and kept_since is None:
            kept_since = scene.time
        obs = dataclasses.replace(obs, road=goals.road_for_planning(SCENE_ROAD),
                                  lane_keeping=goals.lane_keeping)
        plan = planner.plan(obs)
        scene.advance(plan.steering, plan.acceleration)
    return kept_since, scene.trace()


def test_after_the_merge_lane_keeping_holds_the_centre_behind_a_slower_car():
    """The ego within 0.2 m of the target lane's centre from 5 s after the merge (its time as
    the simulator counts it) on; without the term (weight 0) it drifts off behind the lead
    car once merged."""
    from lane_keeping_scene import merge_index

    kept_since, trace = _closed_loop(CostWeights().lane_keeping, after_merge_s=18.0)
    merged = merge_index(trace, int(round(kept_since / 0.3)), 4.0)
    offset = np.abs(trace[merged + 17:, 1] - 4.0)  # 5.1 s after the merge on
    assert offset.max() < 0.2, f"max offset {offset.max():.3f} m, merged at {merged * 0.3} s"
    assert (trace[:, 3] > 1.0).all()  # it follows the lead car, it does not stop
    _, drifting = _closed_loop(0.0, after_merge_s=18.0)
    assert abs(drifting[-1, 1] - 4.0) > 0.5
