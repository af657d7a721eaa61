"""Predictors behind the Predictor interface: IDM, SGAN teacher, Student-SGAN, shipped weights."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from iann_mppi_ros.core.bicycle_model import V, X, Y
from iann_mppi_ros.core.idm import IdmParams
from iann_mppi_ros.core.predictor import ConstantVelocityPredictor, PredictionContext
from iann_mppi_ros.predictors import available_predictors, make_predictor
from iann_mppi_ros.predictors.dataset import build_windows, select_vehicles
from iann_mppi_ros.predictors.evaluation import (
    DEFAULT_ROAD,
    interaction_probe,
    prediction_errors,
    probe_scene,
)
from iann_mppi_ros.predictors.idm_predictor import IdmPredictor
from iann_mppi_ros.predictors.sgan import SganGenerator, TeacherPredictor
from iann_mppi_ros.predictors.student import StudentNet, StudentPredictor
from iann_mppi_ros.predictors.weights import (
    SHIPPED_WEIGHTS,
    WeightsError,
    load_student,
    read_manifest,
    sha256_of,
)
from iann_mppi_ros.tools.data.training_data import simulate_episode
from sim_node.config import SimConfig
from sim_node.world import TrafficWorld

H_PRED = 8


def scene(n: int = 5, history: int = 8) -> PredictionContext:
    """The ego in the source lane, ``n`` vehicles of a target-lane platoon around it."""
    t = 0.3 * torch.arange(history, dtype=torch.float32)
    ego = torch.zeros(history, 4)
    ego[:, X] = 2.5 * (t - t[-1])
    ego[:, V] = 2.5
    vehicles = torch.zeros(n, history, 4)
    vehicles[:, :, X] = (9.0 * torch.arange(n) - 18.0)[:, None] + 2.5 * (t - t[-1])
    vehicles[:, :, Y] = 4.0
    vehicles[:, :, V] = 2.5
    return PredictionContext(ego_history=ego, vehicle_history=vehicles,
                             vehicle_size=torch.tensor([[4.5, 2.0]] * n), ego_size=(4.5, 2.0),
                             road=DEFAULT_ROAD, dt=0.3)


def candidates(k: int, seed: int = 0) -> torch.Tensor:
    """``[K, H_pred, 4]`` ego futures: straight at 2.5 m/s drifting toward the target lane at
    K different lateral rates (0 = keep the lane)."""
    steps = torch.arange(1, H_PRED + 1, dtype=torch.float32)
    rates = torch.linspace(0.0, 0.8, k) if k > 1 else torch.zeros(1)
    futures = torch.zeros(k, H_PRED, 4)
    futures[..., X] = 0.75 * steps
    futures[..., Y] = rates[:, None] * 0.3 * steps
    futures[..., V] = 2.5
    return futures


@pytest.fixture(scope="module")
def untrained() -> dict[str, object]:
    torch.manual_seed(0)
    return {"teacher": TeacherPredictor(SganGenerator()), "student": StudentPredictor(StudentNet())}


@pytest.fixture(scope="module")
def shipped() -> dict[str, object]:
    return {"teacher": make_predictor("teacher"), "student": make_predictor("student")}


def all_predictors(untrained, shipped):
    return [ConstantVelocityPredictor(), IdmPredictor(), *untrained.values(), *shipped.values()]


def test_registry_names():
    assert {"cv", "idm", "teacher", "student", "student_stochastic"} <= set(
        available_predictors())
    with pytest.raises(ValueError, match="available"):
        make_predictor("sgan_typo")


@pytest.mark.parametrize("k", [1, 1500])
def test_shapes_dtype_and_finiteness(k, untrained, shipped):
    context = scene()
    futures = candidates(k)
    for predictor in all_predictors(untrained, shipped):
        out = predictor.predict(context, futures)
        assert out.shape == (k, 5, H_PRED, 4), predictor.name
        assert out.dtype == torch.float32 and out.device == futures.device
        assert torch.isfinite(out).all(), predictor.name


@pytest.mark.parametrize("n", [1, 3])
def test_any_number_of_vehicles(n, shipped):
    for predictor in [IdmPredictor(), *shipped.values()]:
        assert predictor.predict(scene(n), candidates(7)).shape == (7, n, H_PRED, 4)


def test_batched_equals_one_candidate_at_a_time(untrained, shipped):
    context, futures = scene(), candidates(6)
    for predictor in [IdmPredictor(), *untrained.values(), *shipped.values()]:
        batched = predictor.predict(context, futures)
        for k in range(futures.shape[0]):
            single = predictor.predict(context, futures[k:k + 1])[0]
            torch.testing.assert_close(batched[k], single, atol=1e-4, rtol=1e-4,
                                       msg=predictor.name)


def test_conditioning_on_the_ego_future(untrained, shipped):
    """Different candidates -> different predictions (interactive models); CV ignores them."""
    context, futures = scene(), candidates(2)
    futures[1, :, Y] = torch.linspace(0.4, 2.6, H_PRED)  # cuts into the target lane
    cv = ConstantVelocityPredictor().predict(context, futures)
    assert torch.equal(cv[0], cv[1])
    for predictor in untrained.values():  # wired to the ego input even before training
        out = predictor.predict(context, futures)
        assert (out[0] - out[1]).abs().max() > 1e-6, predictor.name
    for predictor in [IdmPredictor(), shipped["teacher"]]:  # and a clear response when trained
        out = predictor.predict(context, futures)
        assert (out[0] - out[1]).abs().max() > 0.05, predictor.name


@pytest.mark.xfail(strict=True, reason=(
    "known regression of the student retrained on the dense traffic: it barely conditions on "
    "the ego here (docs/model_card.md, interaction-awareness probes); strict, so a fix shows"))
def test_shipped_student_responds_clearly_to_a_cut_in(shipped):
    context, futures = scene(), candidates(2)
    futures[1, :, Y] = torch.linspace(0.4, 2.6, H_PRED)
    out = shipped["student"].predict(context, futures)
    assert (out[0] - out[1]).abs().max() > 0.05


def test_student_decodes_the_whole_future_at_once_teacher_rolls_out(shipped):
    """A change of only the ego's *last* future state moves the student's first predicted step
    (one-shot, non-causal decoding of the whole candidate) but never the teacher's, whose
    step t only sees the candidate up to t (the paper's rollout)."""
    context, futures = scene(), candidates(1).repeat(2, 1, 1)
    futures[1, -1, Y] += 1.5
    student = shipped["student"].predict(context, futures)
    teacher = shipped["teacher"].predict(context, futures)
    assert (student[0, :, 0] - student[1, :, 0]).abs().max() > 1e-5
    torch.testing.assert_close(teacher[0, :, :-1], teacher[1, :, :-1])
    assert isinstance(shipped["student"].net, StudentNet)
    assert not any(isinstance(m, SganGenerator) for m in shipped["student"].net.modules())


def test_student_encoding_is_computed_once_per_context(shipped):
    student = shipped["student"]
    context = scene()
    student.predict(context, candidates(3))
    encoding = student._cached[2]
    student.predict(context, candidates(1))
    assert student._cached[2] is encoding  # reused for the same planning step
    same_values = scene()
    out_a = student.predict(same_values, candidates(4))
    assert student._cached[2] is not encoding
    torch.testing.assert_close(out_a, student.predict(context, candidates(4)))


def test_translation_invariance_along_the_road(shipped):
    context, futures = scene(), candidates(3)
    shift = torch.tensor([1000.0, 0.0, 0.0, 0.0])
    moved = PredictionContext(context.ego_history + shift, context.vehicle_history + shift,
                              context.vehicle_size, context.ego_size, context.road, context.dt)
    for predictor in [IdmPredictor(), *shipped.values()]:
        base = predictor.predict(context, futures)
        torch.testing.assert_close(predictor.predict(moved, futures + shift) - shift, base,
                                   atol=2e-3, rtol=0, msg=predictor.name)


def test_idm_reproduces_the_simulator_when_its_assumptions_hold():
    """Cooperative drivers always yield in both zones: with their IDM parameters and every
    vehicle visible, the IDM predictor is the simulator's traffic model (v0 inverted from the
    observed motion: 2x the platoon speed behind a leader, the pace's speed at the front)."""
    world = TrafficWorld(SimConfig())
    episode = simulate_episode(world, 11, "cooperative")
    windows = build_windows([episode], max_vehicles=24, vehicle_range=500.0, stride=4)
    idm = world.behavior.driver.idm_params(1.0)
    exact = IdmPredictor(idm=idm)
    errors = prediction_errors(exact, windows)
    # Exact wherever the inversion recovers v0; it cannot in a vehicle's braking transient
    # (its v0 then reads low). How many pairs are in one depends on how often the scripted
    # ego makes drivers yield in this episode: about a third of the (window, vehicle) pairs
    # since the data policy draws from its own stream.
    assert np.median(errors["ade"]) < 1e-4 and np.mean(errors["ade"] < 1e-3) > 0.6
    assert prediction_errors(ConstantVelocityPredictor(), windows)["ade"].mean() > 0.02


def test_idm_always_yields_to_a_cut_in():
    context, futures = probe_scene(ego_ahead=5.0)
    out = IdmPredictor(IdmParams()).predict(context, futures)
    keep, cut = out[0, 0, -1, V], out[1, 0, -1, V]
    assert cut < keep - 0.5


def test_dataset_selection_is_the_planners():
    from iann_mppi_ros.core.planner import IannMppiPlanner
    from iann_mppi_ros.core.planner_config import PlannerConfig

    world = TrafficWorld(SimConfig())
    obs = world.reset(3, "probabilistic")
    planner = IannMppiPlanner(PlannerConfig(device="cpu"))
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs.ego_history[-1, X] = rng.uniform(-40, 40)
        obs.ego_history[-1, Y] = rng.uniform(-1, 5)
        ours = select_vehicles(obs.ego_state, obs.vehicle_states, obs.road.lane_width, 5, 40.0)
        np.testing.assert_array_equal(ours, planner.select_vehicles(obs))


# -- shipped weights ---------------------------------------------------------------------------
def test_shipped_manifest_matches_files():
    manifest = read_manifest(SHIPPED_WEIGHTS)
    for name in ("teacher", "student", "student_stochastic"):
        entry = manifest["models"][name]
        path = SHIPPED_WEIGHTS / entry["file"]
        assert sha256_of(path) == entry["sha256"]
        assert path.stat().st_size < 1_000_000  # small files in the package


def test_tampered_weights_are_refused(tmp_path):
    copy = tmp_path / "weights"
    shutil.copytree(SHIPPED_WEIGHTS, copy)
    load_student(copy)  # intact copy loads
    data = bytearray((copy / "student.pt").read_bytes())
    data[len(data) // 2] ^= 0x01
    (copy / "student.pt").write_bytes(bytes(data))
    with pytest.raises(WeightsError, match="sha256"):
        load_student(copy)
    with pytest.raises(WeightsError, match="sha256"):
        make_predictor("student", weights=copy)


def test_swapped_weights_are_refused(tmp_path):
    """A file that matches its hash but not the recorded architecture is refused too."""
    copy = tmp_path / "weights"
    shutil.copytree(SHIPPED_WEIGHTS, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["models"]["student"]["file"] = manifest["models"]["teacher"]["file"]
    manifest["models"]["student"]["sha256"] = manifest["models"]["teacher"]["sha256"]
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(WeightsError, match="does not fit"):
        load_student(copy)
    with pytest.raises(WeightsError, match="no manifest.json"):
        load_student(tmp_path)


def test_shipped_models_beat_constant_velocity_on_fresh_episodes(shipped):
    """Episodes with seeds no training run uses; a regression guard, measured in the card."""
    world = TrafficWorld(SimConfig())
    episodes = [simulate_episode(world, 7_000_000 + i, b)
                for i, b in enumerate(["probabilistic", "cooperative", "uncooperative"] * 2)]
    windows = build_windows(episodes, stride=3)
    cv = prediction_errors(ConstantVelocityPredictor(), windows)
    flags = cv["interacting"]
    ade = {}
    for name in ("teacher", "student"):
        ade[name] = prediction_errors(shipped[name], windows)["ade"][flags].mean()
        assert ade[name] < 0.8 * cv["ade"][flags].mean(), name  # the 20 % bar
    assert ade["student"] < 1.15 * ade["teacher"]


@pytest.mark.parametrize("name", [
    "teacher",
    pytest.param("student", marks=pytest.mark.xfail(strict=True, reason=(
        "known regression of the student retrained on the dense traffic: margin 0.03 m/s^2 "
        "(docs/model_card.md, interaction-awareness probes); strict, so a fix shows up"))),
])
def test_shipped_model_reacts_to_a_cut_in_only_when_it_matters(shipped, name):
    probe = interaction_probe(shipped[name])
    assert probe.margin > 0.5  # m/s^2 more deceleration for the cut-in
    assert abs(probe.far_margin) < 0.25 * probe.margin


def test_ego_speed_probe_separates_an_accelerating_from_a_braking_cut_in():
    from iann_mppi_ros.predictors.evaluation import ego_speed_probe

    accelerating, braking = ego_speed_probe(IdmPredictor(IdmParams()))
    assert accelerating > braking + 0.5  # IDM follows the ego as its leader: 0.97 m/s apart
    same = ego_speed_probe(ConstantVelocityPredictor())
    assert same[0] == pytest.approx(same[1])  # no interaction, no reaction


@pytest.mark.parametrize("batch,n", [(1, 5), (1, 1), (1, 8), (7, 4)])
def test_pair_interaction_equals_rectify_mask_and_max_exactly(batch, n):
    """The student's vehicle-to-vehicle max (issue 16's faster forms) against its definition:
    every pair rectified, the invalid ones set to 0, the max over j; bit for bit, with and
    without autograd."""
    from iann_mppi_ros.predictors.student import StudentEncoding, pair_interaction

    g = torch.Generator().manual_seed(n)
    k, width = 7 if batch == 7 else 300, 32
    pair = torch.randn(batch, n, n, width, generator=g)
    valid = torch.rand(batch, n, n, generator=g) > 0.3
    valid &= ~torch.eye(n, dtype=torch.bool)
    from_vehicle = torch.randn(k, n, width, generator=g)
    encoding = StudentEncoding(torch.zeros(batch, n, 64), torch.zeros(batch, n, 4), pair, valid,
                               0.3)
    definition = torch.relu(pair + from_vehicle[:, None]).masked_fill(~valid[..., None], 0.0)
    definition = definition.amax(2)
    with torch.no_grad():
        assert torch.equal(pair_interaction(encoding, from_vehicle), definition)
    assert torch.equal(pair_interaction(encoding, from_vehicle), definition)  # autograd form


@pytest.mark.parametrize("batch", [1, 6])
def test_integrate_sequence_time_major_equals_the_candidate_major_form(batch):
    """Issue 16 computes the student's integration on [H, N, K] views and returns a view of
    [4, H, N, K] memory (the cost's layout); every number must stay what the [K, N, H] form
    gives."""
    from iann_mppi_ros.predictors.sgan import ACCEL_SCALE, LATERAL_SCALE, YAW_RATE_SCALE
    from iann_mppi_ros.predictors.student import integrate_sequence

    g = torch.Generator().manual_seed(batch)
    k, n, h, dt = 6, 3, 8, 0.3
    now = torch.rand(batch, n, 4, generator=g) * 5.0
    outputs = torch.randn(k, n, h, 3, generator=g) * 3.0  # large enough to hit the floor
    v0 = now[..., V, None]
    v = (v0 + torch.cumsum(ACCEL_SCALE * outputs[..., 0] * dt, -1)).clamp(min=0.0)
    psi = now[..., 2, None] + torch.cumsum(YAW_RATE_SCALE * outputs[..., 1] * dt, -1)
    v_before = torch.cat([v0.expand(k, -1, 1), v[..., :-1]], -1)
    distance = 0.5 * (v_before + v) * dt
    x = now[..., X, None] + torch.cumsum(distance * torch.cos(psi), -1)
    y = now[..., Y, None] + torch.cumsum(distance * torch.sin(psi)
                                         + LATERAL_SCALE * outputs[..., 2], -1)
    expected = torch.stack([x, y, psi, v], -1)
    got = integrate_sequence(now, outputs, dt)
    assert (v == 0.0).any()
    assert got.shape == (k, n, h, 4) and torch.equal(got, expected)
    assert got.permute(3, 2, 1, 0).is_contiguous()


@pytest.mark.parametrize("k,n", [(13, 5), (64, 1), (300, 3), (1500, 5), (2000, 8)])
def test_student_vehicle_major_decode_equals_the_candidate_major_form(shipped, k, n):
    """Planning's student decode (one encoding for all K: vehicle-major, the first layer's
    operand read transposed, the last layer's outputs time-major) against the candidate-major
    form training uses, on the shipped weights and a real scene: every number the same. Below
    VEHICLE_MAJOR_MIN_ROWS rows (the executed plan alone) the planner keeps the candidate-major
    form, since the BLAS rounds small transposed products differently."""
    from iann_mppi_ros.core.planner import IannMppiPlanner
    from iann_mppi_ros.core.planner_config import PlannerConfig
    from iann_mppi_ros.predictors.student import VEHICLE_MAJOR_MIN_ROWS

    world = TrafficWorld(SimConfig())
    obs = world.reset(3, "probabilistic")
    for _ in range(8):
        obs, _ = world.step((0.02, 0.1))
    rows = IannMppiPlanner(PlannerConfig(device="cpu", num_vehicles=n)).select_vehicles(obs)
    assert len(rows) == n

    def tensor(a):
        return torch.as_tensor(a, dtype=torch.float32)

    ctx = PredictionContext(tensor(obs.ego_history), tensor(obs.vehicle_history[rows]),
                            tensor(obs.vehicle_size[rows]), obs.ego_size, obs.road, 0.3)
    student = shipped["student"]
    g = torch.Generator().manual_seed(k)
    ego = ctx.ego_history[-1] + torch.cumsum(0.3 * torch.rand(k, 8, 4, generator=g), 1)
    encoding, ego_now = student.encode(ctx, torch.device("cpu"))
    assert k * n >= VEHICLE_MAJOR_MIN_ROWS or k == 13
    with torch.no_grad():
        fast = student.net.decode(encoding, ego_now, ego)
    with torch.enable_grad():  # autograd: the candidate-major form, as in training
        reference = student.net.decode(encoding, ego_now, ego).detach()
    assert torch.equal(fast, reference)
    assert fast.permute(3, 2, 1, 0).is_contiguous()  # the cost's layout, no copy
