import pytest
import torch

from iann_mppi_ros.core.biased_mppi import BiasedMppi, HostCopy, SamplingMode


def _optimizer(seed=0, lower=-1.0, upper=1.0, temperature=0.05):
    gen = torch.Generator().manual_seed(seed)
    return BiasedMppi(torch.full((2,), lower), torch.full((2,), upper), temperature, gen)


def _update(opt, controls, costs, mode_index, names):
    """The update as a planning step reads it: weighed on the device, one copy to the host."""
    return HostCopy.of(opt.weigh(controls, costs, mode_index, len(names))).update(names)


def test_drives_a_quadratic_cost_to_its_minimum():
    target = torch.tensor([[0.3, -0.2]] * 5)
    opt = _optimizer()
    mean = torch.zeros(5, 2)
    std = torch.tensor([0.2, 0.2])
    for _ in range(60):
        controls, mode = opt.sample([SamplingMode("nominal", mean, std, 400)])
        costs = ((controls - target) ** 2).sum((1, 2))
        mean = _update(opt, controls, costs, mode, ["nominal"]).mean
    assert torch.allclose(mean, target, atol=0.03)


def test_weights_are_normalized_exponentials_of_cost():
    opt = _optimizer(temperature=2.0)
    controls = torch.zeros(3, 1, 2)
    controls[:, 0, 0] = torch.tensor([0.0, 1.0, 2.0])
    costs = torch.tensor([1.0, 3.0, 5.0])
    update = _update(opt, controls, costs, torch.tensor([0, 0, 1]), ["a", "b"])
    expected = torch.exp(-(costs - 1.0) / 2.0)
    expected = expected / expected.sum()
    assert torch.allclose(update.weights, expected)
    assert torch.isclose(update.mean[0, 0], (expected * controls[:, 0, 0]).sum())
    assert update.best_index == 0
    assert abs(update.effective_sample_size - 1.0 / float((expected ** 2).sum())) < 1e-6
    assert abs(update.mode_weight_share["a"] - float(expected[:2].sum())) < 1e-6
    assert abs(sum(update.mode_weight_share.values()) - 1.0) < 1e-6


def test_non_finite_costs_get_zero_weight():
    opt = _optimizer()
    controls = torch.ones(3, 2, 2)
    update = _update(opt, controls, torch.tensor([float("nan"), 1.0, float("inf")]),
                        torch.zeros(3, dtype=torch.long), ["n"])
    assert update.weights.tolist() == [0.0, 1.0, 0.0]


def test_samples_are_clamped_and_include_each_mode_mean():
    opt = _optimizer(lower=-0.1, upper=0.1)
    a = SamplingMode("a", torch.full((4, 2), 0.05), torch.tensor([1.0, 1.0]), 50)
    b = SamplingMode("b", torch.full((4, 2), -0.02), torch.tensor([1.0, 1.0]), 30)
    controls, mode = opt.sample([a, b])
    assert controls.shape == (80, 4, 2)
    assert controls.abs().max() <= 0.1 + 1e-7
    assert torch.equal(controls[0], a.mean) and torch.equal(controls[50], b.mean)
    assert mode.tolist() == [0] * 50 + [1] * 30
    # Noise actually reaches the bounds with std 1.
    assert (controls.abs() == 0.1).float().mean() > 0.5


def test_shift_drops_first_and_repeats_last():
    mean = torch.arange(8.0).reshape(4, 2)
    shifted = BiasedMppi.shift(mean)
    assert shifted.tolist() == [[2, 3], [4, 5], [6, 7], [6, 7]]


def test_all_non_finite_costs_are_refused_on_the_host():
    opt = _optimizer()
    weighed = opt.weigh(torch.ones(2, 2, 2), torch.tensor([float("nan"), float("inf")]),
                        torch.zeros(2, dtype=torch.long), 1)
    copy = HostCopy.of(weighed, extra=[torch.tensor(7.0)])
    assert copy.extra == [7.0] and copy.mean.shape == (2, 2)
    with pytest.raises(FloatingPointError, match="non-finite cost"):
        copy.update(["n"])
