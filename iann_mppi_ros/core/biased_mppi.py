"""Biased-MPPI (paper eq. biased-mppi-weight, Algorithm 1 steps 1, 2 and 4).

Samples come from a mixture of Gaussians ("modes": the spline priors and the shifted previous
solution), so the standard MPPI importance weights no longer apply. Biased-MPPI weights each
sample by its cost alone:

    w(U) = 1/eta exp(-C(U) / lambda)

We subtract ``C_min`` before exponentiating (the same weights after normalization, without
underflow) and normalize, so ``eta`` cancels. The new mean is the weighted average of the
samples; the planner applies its first control and starts the next step from the time-shifted
mean. Samples are clamped to the control bounds before they are scored, so the mean of feasible
samples is feasible too.

This optimizer knows nothing about driving: it takes modes and costs, which is what makes it
testable on a plain quadratic.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class SamplingMode:
    """``count`` samples around ``mean [H, D]`` with per-dimension standard deviation ``std``."""

    name: str
    mean: torch.Tensor
    std: torch.Tensor  # [D]
    count: int


@dataclass(frozen=True)
class MppiUpdate:
    """Result of one weight-and-average step."""

    mean: torch.Tensor  # [H, D] new (unshifted) mean
    weights: torch.Tensor  # [K], sums to 1
    best_index: int
    effective_sample_size: float
    mode_weight_share: dict[str, float]


class BiasedMppi:
    """Sampling and the Biased-MPPI update, batched over K samples."""

    def __init__(
        self, lower: torch.Tensor, upper: torch.Tensor, temperature: float,
        generator: torch.Generator,
    ) -> None:
        if not temperature > 0.0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.lower = lower
        self.upper = upper
        self.temperature = temperature
        self.generator = generator

    def sample(self, modes: list[SamplingMode]) -> tuple[torch.Tensor, torch.Tensor]:
        """Draw every mode's samples: ``controls [K, H, D]`` clamped to bounds, ``mode [K]``.

        The first sample of each mode is its mean itself (noise-free), so the previous solution
        and each spline reference are always among the candidates.
        """
        means = torch.cat([m.mean.expand(m.count, -1, -1) for m in modes])
        stds = torch.cat([m.std.expand(m.count, -1) for m in modes])  # [K, D]
        noise = torch.randn(means.shape, generator=self.generator, device=means.device,
                            dtype=means.dtype)
        offsets = torch.tensor([0] + [m.count for m in modes], device=means.device).cumsum(0)
        noise[offsets[:-1]] = 0.0
        controls = means + noise * stds[:, None, :]
        controls = torch.maximum(torch.minimum(controls, self.upper), self.lower)
        mode_index = torch.repeat_interleave(
            torch.arange(len(modes), device=means.device),
            torch.tensor([m.count for m in modes], device=means.device))
        return controls, mode_index

    def update(
        self, controls: torch.Tensor, costs: torch.Tensor, mode_index: torch.Tensor,
        mode_names: list[str],
    ) -> MppiUpdate:
        """Weights ``exp(-(C - C_min)/lambda)`` normalized; weighted mean; diagnostics."""
        costs = torch.nan_to_num(costs, nan=float("inf"), posinf=float("inf"))
        finite = torch.isfinite(costs)
        if not bool(finite.any()):
            raise FloatingPointError("every MPPI sample has a non-finite cost")
        c_min = costs[finite].min()
        weights = torch.exp(-(costs - c_min) / self.temperature)
        weights = weights / weights.sum()
        mean = torch.einsum("k,khd->hd", weights, controls)
        share = torch.zeros(len(mode_names), dtype=weights.dtype, device=weights.device)
        share.index_add_(0, mode_index, weights)
        ess = 1.0 / float((weights * weights).sum())
        return MppiUpdate(
            mean=mean, weights=weights, best_index=int(torch.argmin(costs)),
            effective_sample_size=ess,
            mode_weight_share=dict(zip(mode_names, share.tolist(), strict=True)),
        )

    @staticmethod
    def shift(mean: torch.Tensor) -> torch.Tensor:
        """Time-shift for warm-starting: drop the applied control, repeat the last one."""
        return torch.cat([mean[1:], mean[-1:]], 0)
