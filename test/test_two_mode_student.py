"""Two-mode student: the yield / no-yield futures, their probability and their training."""

from __future__ import annotations

import pytest
import torch

from iann_mppi_ros.core.predictor import ModePrediction
from iann_mppi_ros.predictors.dataset import build_windows
from iann_mppi_ros.predictors.sgan import SganGenerator
from iann_mppi_ros.predictors.student import (
    StudentConfig,
    StudentNet,
    two_mode_student,
)
from iann_mppi_ros.predictors.training import (
    TrainSettings,
    build_distillation_set,
    student_candidate_modes,
    train_student,
    two_mode_losses,
)
from iann_mppi_ros.tools.data.training_data import simulate_episodes


@pytest.fixture(scope="module")
def windows():
    return build_windows(simulate_episodes(6, 321), stride=3)


def _scene(k: int, n: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    agents = torch.zeros(1, n + 1, 8, 4)
    t = torch.arange(8, dtype=torch.float32) * 0.3
    for a in range(n + 1):
        agents[0, a, :, 0] = 4.0 * a - 6.0 + 2.5 * t
        agents[0, a, :, 1] = 0.0 if a else 2.2
        agents[0, a, :, 3] = 2.5
    ego_future = agents[0, 0, -1] + torch.zeros(k, 8, 4)
    ego_future[..., 0] += 2.5 * 0.3 * torch.arange(1, 9)
    ego_future[..., 1] -= 0.1 * torch.rand(k, 1, generator=g) * torch.arange(1, 9)
    return agents, ego_future


def test_mode_expectation_mixes_the_two_futures_by_the_yield_probability():
    futures = torch.zeros(2, 4, 8, 4)
    futures[:, :2] = 1.0  # under a yield
    futures[:, 2:] = 3.0  # under no yield
    p = torch.tensor([[0.0, 1.0], [0.25, 0.5]])
    e = ModePrediction(p, futures).expectation()
    assert e.shape == (2, 2, 8, 4)
    torch.testing.assert_close(e[:, :, 0, 0], torch.tensor([[3.0, 1.0], [2.5, 2.0]]))


def test_a_fresh_two_mode_student_is_its_base_and_says_one_half():
    torch.manual_seed(0)
    base = StudentNet().eval()
    net = two_mode_student(base).eval()
    agents, ego_future = _scene(k=40)
    mask = torch.ones(1, agents.shape[1], dtype=torch.bool)
    lane = torch.tensor([0.0]), torch.tensor([4.0])
    with torch.no_grad():
        encoding = base.encode(agents, mask, *lane, 0.3)
        single = base.decode(encoding, agents[:, 0, -1], ego_future)
        p, modes = net.decode_modes(encoding, agents[:, 0, -1], ego_future)
        expectation = net.decode(encoding, agents[:, 0, -1], ego_future)
    n = single.shape[1]
    assert p.shape == (40, n) and modes.shape == (40, 2 * n, 8, 4)
    torch.testing.assert_close(p, torch.full_like(p, 0.5))
    torch.testing.assert_close(modes[:, :n], single, atol=1e-5, rtol=0)
    torch.testing.assert_close(modes[:, n:], single, atol=1e-5, rtol=0)
    torch.testing.assert_close(expectation, single, atol=1e-5, rtol=0)


def test_planning_layout_of_the_modes_equals_the_training_layout():
    """The vehicle-major, chunked path (one shared encoding, no autograd, many rows) and the
    candidate-major one give the same modes and probabilities."""
    torch.manual_seed(1)
    net = StudentNet(StudentConfig(modes=2)).eval()
    with torch.no_grad():
        net.mode_head.weight.normal_(0.0, 0.3)  # distinct modes and probabilities
    agents, ego_future = _scene(k=600)
    mask = torch.ones(1, agents.shape[1], dtype=torch.bool)
    lane = torch.tensor([0.0]), torch.tensor([4.0])
    with torch.no_grad():
        encoding = net.encode(agents, mask, *lane, 0.3)
        p_fast, modes_fast = net.decode_modes(encoding, agents[:, 0, -1], ego_future)
    encoding = net.encode(agents, mask, *lane, 0.3)  # autograd on: candidate-major
    p_slow, modes_slow = net.decode_modes(encoding, agents[:, 0, -1], ego_future)
    torch.testing.assert_close(p_fast, p_slow.detach(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(modes_fast, modes_slow.detach(), atol=1e-4, rtol=1e-5)
    assert (modes_fast[:, :3] - modes_fast[:, 3:]).abs().max() > 1e-3
    assert p_fast.std() > 1e-3


def test_two_mode_configs_are_checked():
    with pytest.raises(ValueError, match="modes must be 1 or 2"):
        StudentConfig(modes=3)
    with pytest.raises(ValueError, match="no noise pathway"):
        StudentConfig(modes=2, noise=8)
    with pytest.raises(ValueError, match="one future"):
        StudentNet().decode_modes(None, None, None)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="base of a two-mode"):
        two_mode_student(StudentNet(StudentConfig(modes=2)))


def test_two_mode_training_learns_the_yield_labels(windows):
    """Fine-tuning lowers the validation loss, and the probability learns the labels: with a
    label the history decides (here: the vehicle is behind the ego), the labelled yields get a
    much higher mean probability than the non-yields; and unknown labels (-1) train no
    probability (the nearer mode's error only)."""
    from iann_mppi_ros.predictors.dataset import WindowSet

    assert (windows["veh_yield"][windows["mask"]] >= 0).all()  # the simulator labels all
    behind = windows["veh_hist"][:, :, -1, 0] < windows["ego_hist"][:, None, -1, 0]
    label = torch.where(windows["mask"], behind.to(torch.int8), torch.tensor(-1, dtype=torch.int8))
    rule = WindowSet({**windows.tensors, "veh_yield": label}, windows.roads, windows.dt)
    torch.manual_seed(0)
    generator = SganGenerator().eval()  # an untrained teacher: the targets only need a shape
    train, _ = rule.split_by_episode(0.34, 0)
    data = build_distillation_set(generator, train, 2, 0, progress=False)
    net = two_mode_student(StudentNet())
    index = torch.arange(len(train))
    with torch.no_grad():
        before = two_mode_losses(net, data, index, 1.0)
    result = train_student(net, data, data, TrainSettings(
        iterations=120, batch_size=32, eval_every=40, checkpoint_every=1000, seed=3,
        learning_rate=3e-3), log=lambda _: None)
    assert result.history[-1]["validation"] < result.history[0]["validation"]
    with torch.no_grad():
        after = two_mode_losses(net, data, index, 1.0)
        p, _, batch = student_candidate_modes(net, data, index)
    assert after[1] < before[1]
    known = batch["vehicle_mask"] & (train["veh_yield"] >= 0)
    y, p0 = train["veh_yield"][known], p[:, 0][known]
    assert p0[y == 1].mean() > p0[y == 0].mean() + 0.3
    # No labels at all: the probability gets no gradient.
    unknown = WindowSet({**train.tensors, "veh_yield": torch.full_like(label[:len(train)], -1)},
                        train.roads, train.dt)
    blind = two_mode_student(StudentNet())
    _, truth = two_mode_losses(blind, build_distillation_set(generator, unknown, 2, 0,
                                                             progress=False), index, 1.0)
    truth.backward()
    logit_row = blind.mode_head.weight.grad[-1]
    assert torch.count_nonzero(logit_row) == 0


def test_the_two_mode_student_predictor_declares_and_serves_its_modes():
    from iann_mppi_ros.core.predictor import PredictionContext
    from iann_mppi_ros.predictors.evaluation import DEFAULT_ROAD
    from iann_mppi_ros.predictors.student import StudentPredictor

    torch.manual_seed(2)
    net = StudentNet(StudentConfig(modes=2)).eval()
    with torch.no_grad():
        net.mode_head.weight.normal_(0.0, 0.3)
    predictor = StudentPredictor(net, name="student_modes")
    assert predictor.capabilities.modes
    assert not StudentPredictor(StudentNet()).capabilities.modes
    agents, ego_future = _scene(k=200)
    context = PredictionContext(ego_history=agents[0, 0], vehicle_history=agents[0, 1:],
                                vehicle_size=torch.tensor([[4.5, 2.0]] * 3), ego_size=(4.5, 2.0),
                                road=DEFAULT_ROAD, dt=0.3)
    modes = predictor.predict_modes(context, ego_future)
    assert modes.yield_probability.shape == (200, 3) and modes.futures.shape == (200, 6, 8, 4)
    assert ((modes.yield_probability > 0) & (modes.yield_probability < 1)).all()
    torch.testing.assert_close(predictor.predict(context, ego_future), modes.expectation())


def test_counterfactual_yield_labels_are_probabilities_of_the_drawn_outcomes(windows):
    """On the recorded future, where the simulator drew the outcome, the counterfactual label
    is a calibrated probability of it (mean within 0.03 of the outcome rate, Brier under a
    third of a constant's, interacting vehicles); padded slots are unknown (-1); a sampled
    candidate that pushes toward the target lane gets labels a lane-keeping one does not."""
    from iann_mppi_ros.predictors.training import counterfactual_yield_labels
    from iann_mppi_ros.tools.data.train import simulator_yield_rules

    data = build_distillation_set(SganGenerator().eval(), windows, 3, 0, progress=False)
    labels = counterfactual_yield_labels(windows, data.candidates, simulator_yield_rules())
    assert labels.shape == (len(windows), 4, windows["mask"].shape[1])
    assert (labels[~windows["mask"][:, None].expand_as(labels)] == -1).all()
    known = (labels[:, 0] >= 0) & windows["interacting"]
    drawn = windows["veh_yield"][known].float()
    label = labels[:, 0][known]
    rate = float(drawn.mean())
    assert 0.02 < rate < 0.98  # the sample has yields and non-yields
    assert abs(float(label.mean()) - rate) < 0.03
    assert float(((label - drawn) ** 2).mean()) < rate * (1 - rate) / 3
    sampled = labels[:, 1:]
    assert ((sampled > 0.05) & (sampled < 0.95)).any()  # pushes of chance, not certainty


def test_counterfactual_labels_train_the_probability_without_recorded_labels(windows):
    """Recorded outcomes unknown (bags) but counterfactual labels attached: the yield logit
    gets a gradient from the sampled candidates (without them it gets none: the test above)."""
    from iann_mppi_ros.predictors.dataset import WindowSet
    from iann_mppi_ros.predictors.training import counterfactual_yield_labels
    from iann_mppi_ros.tools.data.train import simulator_yield_rules

    generator = SganGenerator().eval()
    data = build_distillation_set(generator, windows, 2, 0, progress=False)
    labels = counterfactual_yield_labels(windows, data.candidates, simulator_yield_rules())
    unknown = WindowSet({**windows.tensors,
                         "veh_yield": torch.full_like(windows["veh_yield"], -1)},
                        windows.roads, windows.dt)
    blind = two_mode_student(StudentNet())
    data = type(data)(unknown, data.candidates, data.teacher, labels)
    _, truth = two_mode_losses(blind, data, torch.arange(len(windows)), 1.0)
    truth.backward()
    assert torch.count_nonzero(blind.mode_head.weight.grad[-1]) > 0
