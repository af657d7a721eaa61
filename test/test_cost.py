import math

import pytest
import torch

from iann_mppi_ros.core.cost import COST_TERMS, CostContext, MergeObjective, planning_cost
from iann_mppi_ros.core.planner_config import CostConfig, CostWeights


def _terms(objective: MergeObjective, *args, **kwargs) -> dict:
    """The weighted terms of J by name (``MergeObjective.breakdown``'s second part)."""
    return objective.breakdown(*args, **kwargs)[1]


def _ctx(vehicle_size=None):
    return CostContext(
        x_goal=10.0, y_goal=4.0, reference_speed=2.5,
        lane_centers_y=torch.tensor([0.0, 4.0]), boundary_low_y=-2.0, boundary_high_y=6.0,
        ego_size=(4.5, 2.0),
        vehicle_size=torch.zeros(0, 2) if vehicle_size is None else vehicle_size,
    )


def _unit(name, **extra):
    weights = {n: 0.0 for n in CostWeights.__dataclass_fields__}
    weights[name] = 1.0
    return MergeObjective(CostConfig(weights=CostWeights(**weights), **extra))


def _traj(xs, ys, vs=None):
    h = len(xs)
    vs = vs or [2.5] * h
    return torch.tensor([[[x, y, 0.0, v] for x, y, v in zip(xs, ys, vs, strict=True)]])


def test_every_paper_term_is_present():
    terms = MergeObjective(CostConfig()).breakdown(
        _traj([0, 1, 2], [0, 0, 0]), torch.zeros(1, 3, 2), None, _ctx())[1]
    assert set(terms) == set(COST_TERMS)


def test_goal_indicator_charges_while_not_within_epsilon():
    obj = _unit("goal_y", goal_epsilon_y=1.0)
    # y = 0 (far), 3.5 (within 1 m^2 of 4), 4.0 (at goal), 2.9 (outside: 1.21 >= 1)
    terms = _terms(obj, _traj([0, 1, 2, 3], [0.0, 3.5, 4.0, 2.9]), torch.zeros(1, 4, 2), None,
                      _ctx())
    assert float(terms["goal_y"][0]) == 2.0
    obj_x = _unit("goal_x", goal_epsilon_x=4.0)
    terms = _terms(obj_x, _traj([0.0, 8.5, 10.0, 13.0], [0, 0, 0, 0]), torch.zeros(1, 4, 2), None,
                        _ctx())
    assert float(terms["goal_x"][0]) == 2.0  # x = 0 and x = 13 are >= 2 m from x_goal = 10


def test_lane_centering_uses_the_lane_the_ego_is_in():
    obj = _unit("lane_centering")
    terms = _terms(obj, _traj([0, 1], [0.5, 3.0]), torch.zeros(1, 2, 2), None, _ctx())
    assert float(terms["lane_centering"][0]) == pytest.approx(0.25 + 1.0)


def test_velocity_control_rate_and_jerk_terms():
    controls = torch.tensor([[[0.1, 0.5], [-0.1, 0.0], [0.0, 0.5]]])
    traj = _traj([0, 1, 2], [0, 0, 0], [2.0, 2.5, 3.5])
    assert float(_terms(_unit("velocity"), traj, controls, None, _ctx())["velocity"]) == \
        pytest.approx(0.25 + 0 + 1.0)
    assert float(_terms(_unit("steering"), traj, controls, None, _ctx())["steering"]) == \
        pytest.approx(0.02)
    assert float(_terms(_unit("acceleration"), traj, controls, None, _ctx())["acceleration"]) == \
        pytest.approx(0.5)
    assert float(_terms(_unit("steering_rate"), traj, controls, None, _ctx())["steering_rate"]) == \
        pytest.approx(0.04 + 0.01)
    assert float(_terms(_unit("jerk"), traj, controls, None, _ctx())["jerk"]) == \
        pytest.approx(0.25 + 0.25)


def test_road_boundary_is_the_paper_softplus_and_off_road_penalizes_leaving():
    obj = _unit("road_boundary")
    terms = _terms(obj, _traj([0], [5.0]), torch.zeros(1, 1, 2), None, _ctx())
    expected = math.log(1 + math.exp(-49.0)) + math.log(1 + math.exp(-1.0))
    assert float(terms["road_boundary"][0]) == pytest.approx(expected, rel=1e-5)
    off = _terms(_unit("off_road"), _traj([0, 1], [5.5, 4.0]), torch.zeros(1, 2, 2), None, _ctx())
    assert float(off["off_road"][0]) == pytest.approx(0.25)  # side at 6.5, edge at 6.0


def test_risk_sums_over_vehicles_and_horizon_and_planning_cost_excludes_safety_terms():
    obj = MergeObjective(CostConfig())
    traj = _traj([0, 1, 2, 3], [0, 0, 0, 0])
    futures = torch.tensor([[[[2.0, 0.0, 0.0, 2.5]] * 2, [[0.0, 4.0, 0.0, 2.5]] * 2]])
    sizes = torch.tensor([[4.5, 2.0], [4.5, 2.0]])
    total, terms = obj.breakdown(traj, torch.zeros(1, 4, 2), futures, _ctx(sizes))
    assert float(terms["risk"][0]) > 0.0
    one = obj.breakdown(traj, torch.zeros(1, 4, 2), futures[:, :1], _ctx(sizes[:1]))[1]["risk"]
    assert float(terms["risk"][0]) > float(one[0])
    safety = terms["risk"][0] + terms["collision"][0]
    assert float(planning_cost(terms)[0]) == pytest.approx(float(total[0] - safety), rel=1e-4)


def test_collision_term_is_a_clearance_ramp_on_the_three_circle_footprint():
    obj = _unit("collision", collision_margin_m=0.5)
    sizes = torch.tensor([[4.5, 2.0]])
    reach = 2 * ((4.5 / 6) ** 2 + 1.0) ** 0.5  # 2.5 m between parallel centre lines
    traj = _traj([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    def beside(dy):
        return torch.tensor([[[[0.0, dy, 0.0, 2.5]] * 3]])

    far = _terms(obj, traj, torch.zeros(1, 3, 2), beside(reach + 0.6), _ctx(sizes))["collision"]
    touching = _terms(obj, traj, torch.zeros(1, 3, 2), beside(reach), _ctx(sizes))["collision"]
    overlap = _terms(obj, traj, torch.zeros(1, 3, 2), beside(reach - 0.5), _ctx(sizes))["collision"]
    assert float(far[0]) == 0.0
    assert float(touching[0]) == pytest.approx(3.0, rel=1e-5)  # 1 per step, 3 steps
    assert float(overlap[0]) == pytest.approx(6.0, rel=1e-5)


def test_closed_form_clearance_equals_the_nine_circle_pairs():
    from iann_mppi_ros.core.footprint import circle_centres, circle_radius, three_circle_clearance

    gen = torch.Generator().manual_seed(0)
    ego = torch.randn(400, 4, generator=gen, dtype=torch.float64) * torch.tensor(
        [4.0, 3.0, 1.0, 1.0], dtype=torch.float64)
    other = torch.randn(400, 4, generator=gen, dtype=torch.float64) * torch.tensor(
        [4.0, 3.0, 1.0, 1.0], dtype=torch.float64)
    length = torch.rand(400, generator=gen, dtype=torch.float64) * 3 + 3
    width = torch.rand(400, generator=gen, dtype=torch.float64) + 1.5
    got = three_circle_clearance(ego, (4.5, 2.0), other, length, width)
    ce = circle_centres(ego, torch.full((400,), 4.5, dtype=torch.float64), None)
    co = circle_centres(other, length, None)
    pairs = (ce[:, :, None] - co[:, None]).pow(2).sum(-1).reshape(400, 9).amin(-1).sqrt()
    expected = pairs - (circle_radius(4.5, 2.0) + circle_radius(length, width))
    torch.testing.assert_close(got, expected, atol=1e-9, rtol=0)


def test_screening_far_pairs_does_not_change_the_safety_terms():
    obj = MergeObjective(CostConfig())
    gen = torch.Generator().manual_seed(1)
    k, n, h = 64, 5, 8
    ego = torch.zeros(k, 17, 4)
    ego[..., 0] = torch.linspace(0, 12, 17) + torch.randn(k, 1, generator=gen)
    ego[..., 1] = torch.randn(k, 17, generator=gen).cumsum(-1) * 0.1
    ego[..., 2] = torch.randn(k, 17, generator=gen) * 0.05
    futures = torch.zeros(k, n, h, 4)
    futures[..., 0] = torch.tensor([-30.0, -6.0, 3.0, 9.0, 40.0])[None, :, None] + \
        torch.linspace(0, 6, h)
    futures[..., 1] = torch.tensor([4.0, 4.0, 2.6, 4.0, 0.0])[None, :, None]
    futures = futures + 0.1 * torch.randn(futures.shape, generator=gen)
    ctx = _ctx(torch.tensor([[4.5, 2.0]] * n))
    screened = obj.safety(ego, futures, ctx, screen=True)
    full = obj.safety(ego, futures, ctx, screen=False)
    for a, b in zip(screened, full, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-12)
    assert float(full[1].max()) > 0.0  # the vehicle at y = 2.6 is within the margin


def test_host_numpy_evaluation_equals_the_torch_batch():
    # The planner scores its executed plan with numpy float64 and the samples with torch
    # float32: both must be the same J.
    gen = torch.Generator().manual_seed(4)
    k, h, hp = 16, 17, 8
    controls = torch.stack([torch.rand(k, h, generator=gen) * 0.2 - 0.1,
                            torch.rand(k, h, generator=gen) - 0.5], -1).double()
    from iann_mppi_ros.core.bicycle_model import BicycleParams, bicycle_rollout
    ego = bicycle_rollout(torch.tensor([0.0, 1.0, 0.05, 2.5], dtype=torch.float64), controls, 0.3,
                          BicycleParams())
    now = torch.tensor([[3.0, 4.0, 0.0, 2.0], [-5.0, 3.0, 0.05, 3.0], [1.0, -0.5, 0.0, 2.5]],
                       dtype=torch.float64)
    from iann_mppi_ros.core.predictor import constant_velocity
    futures = constant_velocity(now, hp, 0.3)[None].expand(k, -1, -1, -1)
    sizes = torch.tensor([[4.5, 2.0], [5.0, 2.2], [4.0, 1.8]], dtype=torch.float64)
    obj = MergeObjective(CostConfig())
    total, terms = obj.breakdown(ego, controls, futures, _ctx(sizes))
    assert float(terms["risk"].max()) > 1e-3 and float(terms["collision"].max()) > 0.0
    host_ctx = _ctx(sizes.numpy())
    for i in range(k):
        host_total, host_terms = obj.breakdown(ego[i:i + 1].numpy(), controls[i:i + 1].numpy(),
                                     futures[:1].numpy(), host_ctx)
        assert host_total[0] == pytest.approx(float(total[i]), rel=1e-9)
        for name in COST_TERMS:
            assert host_terms[name][0] == pytest.approx(float(terms[name][i]), rel=1e-9,
                                                         abs=1e-12)


def test_cost_is_independent_of_the_memory_layout_of_its_inputs():
    gen = torch.Generator().manual_seed(5)
    ego = torch.randn(40, 17, 4, generator=gen)
    controls = torch.randn(40, 17, 2, generator=gen) * 0.1
    futures = torch.randn(40, 2, 8, 4, generator=gen)  # interactive: one future per sample
    ctx = _ctx(torch.tensor([[4.5, 2.0], [4.5, 2.0]]))
    obj = MergeObjective(CostConfig())
    standard = obj.breakdown(ego, controls, futures, ctx)[0]
    sample_major = obj.breakdown(ego.permute(2, 1, 0).contiguous().permute(2, 1, 0),
                       controls.permute(2, 1, 0).contiguous().permute(2, 1, 0), futures, ctx)[0]
    torch.testing.assert_close(standard, sample_major)


@pytest.mark.parametrize("offset", [6.0, 8.0, 9.0, 10.0, 11.0, 12.0, 14.0])
def test_screened_pairs_change_the_weighted_risk_by_less_than_the_tolerance(offset):
    from iann_mppi_ros.core.cost import SCREEN_TOLERANCE

    # Vehicles around the screening cutoff, ahead, behind and beside: the skipped pairs are
    # exactly the ones near the boundary, so this is where screening could matter.
    gen = torch.Generator().manual_seed(int(offset))
    k = 200
    ego = torch.zeros(k, 17, 4, dtype=torch.float64)
    ego[..., 0] = torch.linspace(0, 8, 17, dtype=torch.float64) + \
        0.3 * torch.randn(k, 1, generator=gen, dtype=torch.float64)
    ego[..., 1] = 0.2 * torch.randn(k, 17, generator=gen, dtype=torch.float64).cumsum(-1)
    futures = torch.zeros(1, 3, 8, 4, dtype=torch.float64)
    futures[0, :, :, 0] = torch.tensor([offset + 8.0, -offset, 0.0], dtype=torch.float64)[:, None]
    futures[0, :, :, 1] = torch.tensor([0.0, 0.0, offset], dtype=torch.float64)[:, None]
    futures = futures.expand(k, -1, -1, -1)
    ctx = _ctx(torch.tensor([[4.5, 2.0]] * 3, dtype=torch.float64))
    obj = MergeObjective(CostConfig())
    screened = obj.safety(ego, futures, ctx, screen=True)[0]
    full = obj.safety(ego, futures, ctx, screen=False)[0]
    weight = obj.weights.risk
    assert float((weight * (full - screened)).abs().max()) <= SCREEN_TOLERANCE


def test_a_context_for_scenarios_tiles_the_sizes_scenario_major():
    import numpy as np

    sizes = torch.tensor([[4.5, 2.0], [5.0, 2.2]])
    ctx = CostContext(0.0, 0.0, 2.5, (0.0, 4.0), -2.0, 6.0, (4.5, 2.0), sizes,
                      sizes.numpy().copy())
    assert ctx.for_scenarios(1) is ctx
    three = ctx.for_scenarios(3)
    assert torch.equal(three.vehicle_size, torch.cat([sizes] * 3))  # [S * N, 2], scenario-major
    np.testing.assert_array_equal(three.vehicle_size_host, np.tile(sizes.numpy(), (3, 1)))
    assert three.ego_size == ctx.ego_size and three.lane_centers_y == ctx.lane_centers_y
    host = CostContext(0.0, 0.0, 2.5, (0.0, 4.0), -2.0, 6.0, (4.5, 2.0), sizes.double().numpy())
    tiled = host.for_scenarios(2)
    assert tiled.vehicle_size.shape == (4, 2) and tiled.vehicle_size_host is None


def test_each_term_is_declared_once_with_its_weight_and_rows():
    """COST_TERMS, the weight vector and the matrix columns all come from TERM_GROUPS: one
    weight per declared term, each group's rows function giving one row per term it names."""
    from dataclasses import fields

    from iann_mppi_ros.core.cost import SAFETY_TERMS, TERM_GROUPS

    assert COST_TERMS == tuple(n for g in TERM_GROUPS for n in g.names)
    assert len(set(COST_TERMS)) == len(COST_TERMS)
    assert {f.name for f in fields(CostWeights)} == set(COST_TERMS)
    assert SAFETY_TERMS == ("risk", "collision")
    obj = MergeObjective(CostConfig())
    prepared = obj.prepare(_traj([0, 1, 2], [0, 1, 2]), torch.zeros(1, 3, 2), _ctx())
    for group, rows in zip(TERM_GROUPS, prepared.rows, strict=True):
        assert (rows is None) == (group.rows is None)
        assert rows is None or rows.shape == (len(group.names), 1), group.names
    # A weight reaches exactly its own column.
    for name in COST_TERMS:
        matrix = _unit(name).score(_traj([0, 1, 2], [0.5, 1.0, 6.0], [1.0, 2.0, 3.0]),
                                   torch.full((1, 3, 2), 0.1), None, _ctx())
        others = [i for i, n in enumerate(COST_TERMS) if n != name]
        assert torch.all(matrix[0, others] == 0.0), name
