"""The objective's lateral pull leads all the way into the target lane (issue 11's stall)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iann_mppi_ros.core.cost import CostContext, MergeObjective
from iann_mppi_ros.core.idm import idm_equilibrium_gap
from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import CostConfig, PlannerConfig
from iann_mppi_ros.predictors import make_predictor
from sim_node.behaviors import DownstreamPace
from sim_node.world import TrafficWorld

SPEED = 2.5
AHEAD = 6.0
REAR = -25.0


def stalled_scene(world: TrafficWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray, DownstreamPace]:
    """The ego 0.42 m short of the lane line (y = 1.58, inside the lateral goal band), just
    behind a target-lane car (its centre AHEAD m behind the car's), with an open gap behind it:
    the next car is 25 m back (and closes up at IDM pace, the gap is open for some seconds)."""
    road = world.road
    y_target = road.lane_centers_y[road.target_lane]
    idm = world.config.behaviors.probabilistic.driver.idm_params(2.0 * SPEED)
    spacing = idm_equilibrium_gap(SPEED, idm) + world.config.traffic.vehicle_length
    xs = np.array([REAR, AHEAD, AHEAD + spacing])
    vehicles = np.stack([xs, np.full(3, y_target), np.zeros(3), np.full(3, SPEED)], -1)
    ego = np.array([0.0, 1.58, 0.0, SPEED])
    pace = DownstreamPace(np.array([road.target_lane]), np.array([xs[-1] + spacing]), SPEED,
                          world.config.traffic.vehicle_length)
    return ego, vehicles, np.full(3, road.target_lane), pace


def run_from_stall(cost: CostConfig, predictor: str) -> tuple[str, float]:
    world = TrafficWorld()
    ego, vehicles, lanes, pace = stalled_scene(world)
    obs = world.start_scene(3, "uncooperative", ego, vehicles, lanes, SPEED, pace)
    planner = IannMppiPlanner(PlannerConfig(device="cpu", cost=cost),
                              predictor=make_predictor(predictor))
    planner.reset(3)
    status = world.status
    while not status.done:
        plan = planner.plan(obs)
        obs, status = world.step((plan.steering, plan.acceleration))
    return status.termination_reason, status.merge_time


@pytest.mark.parametrize("predictor", ["cv", "student"])
def test_ego_in_the_stalled_state_completes_the_merge(predictor: str) -> None:
    reason, merge_time = run_from_stall(CostConfig(), predictor)
    assert reason == "merged", reason
    assert merge_time < 15.0


def lateral_alternatives() -> tuple[torch.Tensor, torch.Tensor]:
    """Three 17-step trajectories from the stalled state y = 1.58 (empty target lane): hover
    there, complete the lane change (smoothly to y = 4 in 10 steps), retreat to the source
    lane centre (smoothly to y = 0)."""
    steps = 17
    xs = torch.arange(1, steps + 1, dtype=torch.float64) * 0.75
    progress = torch.clamp(torch.arange(1, steps + 1, dtype=torch.float64) / 10.0, max=1.0)
    smooth = progress * progress * (3.0 - 2.0 * progress)
    states = torch.zeros(3, steps, 4, dtype=torch.float64)
    states[:, :, 0] = xs
    states[0, :, 1] = 1.58
    states[1, :, 1] = 1.58 + (4.0 - 1.58) * smooth
    states[2, :, 1] = 1.58 * (1.0 - smooth)
    states[:, :, 3] = 2.5
    return states, torch.zeros(3, steps, 2, dtype=torch.float64)


def _context() -> CostContext:
    return CostContext(x_goal=12.75, y_goal=4.0, reference_speed=2.5, lane_centers_y=(0.0, 4.0),
                       boundary_low_y=-2.0, boundary_high_y=6.0, ego_size=(4.5, 2.0),
                       vehicle_size=torch.zeros(0, 2, dtype=torch.float64))


def test_hovering_short_of_the_lane_line_is_no_resting_point() -> None:
    """The stall in J itself. With the paper's centering on the nearest lane, hovering 0.42 m
    short of the line (inside the goal band) is cheaper than retreating to the source lane: when
    the completion is blocked (a car just ahead, or no sample finds a way in), the ego rests
    there. Committed centering makes hovering dearer than both completing and retreating."""
    states, controls = lateral_alternatives()
    hover, complete, retreat = MergeObjective(CostConfig(lane_centering="nearest")).breakdown(
        states, controls, None, _context())[0].tolist()
    assert complete < hover < retreat - 5.0
    hover, complete, retreat = MergeObjective(CostConfig()).breakdown(
        states, controls, None, _context())[0].tolist()
    assert complete < retreat < hover
