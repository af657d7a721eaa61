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

For the no-spline ablation, ``importance_weight_offset`` gives plain MPPI's importance weight
(paper eq. importance-weight) for samples of one Gaussian ``N(mu, Sigma)``:

    w(U) = 1/eta exp(-C(U)/lambda + 1/2 sum_k mu_k' Sigma^-1 mu_k - sum_k mu_k' Sigma^-1 u_k)

i.e. the likelihood ratio of the zero-mean base distribution to the sampling one; the offset
(everything but ``-C/lambda``) is added to ``C/lambda`` before the same normalization.

This optimizer knows nothing about driving: it takes modes and costs, which is what makes it
testable on a plain quadratic.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from iann_mppi_ros.core.array_namespace import to_device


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


@dataclass(frozen=True)
class WeightedMean:
    """:meth:`BiasedMppi.weigh`'s result, every field a tensor on the samples' device."""

    mean: torch.Tensor  # [H, D]
    weights: torch.Tensor  # [K]
    best_index: torch.Tensor  # 0-dim int64
    best_cost: torch.Tensor  # 0-dim, the smallest cost (inf when none is finite)
    weight_square_sum: torch.Tensor  # 0-dim, sum w^2 = 1 / effective sample size
    mode_weight_share: torch.Tensor  # [modes]



@dataclass(frozen=True)
class HostCopy:
    """A :class:`WeightedMean`'s plan and diagnostics on the host, read in one device-to-host
    copy (the one a planning step makes: everything after it is host work). ``extra``: further
    0-dim tensors packed along, as floats (the planner's: the best sample's cost as J gave it).
    """

    weighed: WeightedMean
    mean: np.ndarray  # [H, D] float64
    best_cost: float  # the update's smallest cost (NaN cleaned: not finite when none is)
    best_index: int
    weight_square_sum: float
    mode_weight_share: list[float]
    extra: list[float]

    @classmethod
    def of(cls, weighed: WeightedMean, extra: Sequence[torch.Tensor] = (),
           copy: Callable[[torch.Tensor], np.ndarray] | None = None) -> HostCopy:
        """``copy`` (default: ``.cpu().numpy()``) makes the one copy of the packed values."""
        mean = weighed.mean
        packed = torch.cat([
            mean.reshape(-1), weighed.best_cost.reshape(1),
            weighed.best_index.to(mean.dtype).reshape(1), weighed.weight_square_sum.reshape(1),
            weighed.mode_weight_share, *(value.reshape(1) for value in extra)])
        host = packed.cpu().numpy() if copy is None else copy(packed)
        size, modes = mean.numel(), weighed.mode_weight_share.numel()
        tail = host[size:]
        return cls(weighed, host[:size].reshape(mean.shape).astype(np.float64),
                   float(tail[0]), int(tail[1]), float(tail[2]), tail[3:3 + modes].tolist(),
                   tail[3 + modes:].tolist())

    def update(self, mode_names: list[str]) -> MppiUpdate:
        """The update with its diagnostics as Python numbers; raises FloatingPointError when
        no sample has a finite cost (nothing to take a mean of)."""
        if not math.isfinite(self.best_cost):
            raise FloatingPointError("every MPPI sample has a non-finite cost")
        return MppiUpdate(
            mean=self.weighed.mean, weights=self.weighed.weights, best_index=self.best_index,
            effective_sample_size=1.0 / self.weight_square_sum,
            mode_weight_share=dict(zip(mode_names, self.mode_weight_share, strict=True)))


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
        self._mode_index_cache: tuple = (None, None)

    def sample(self, modes: list[SamplingMode]) -> tuple[torch.Tensor, torch.Tensor]:
        """Draw every mode's samples: ``controls [K, H, D]`` clamped to bounds, ``mode [K]``.

        The first sample of each mode is its mean itself (noise-free), so the previous solution
        and each spline reference are always among the candidates. ``controls`` is a view of
        ``[D, H, K]`` memory (sample axis innermost), the layout the rollout and J sweep fastest.
        """
        horizon, dims = modes[0].mean.shape
        counts = tuple(m.count for m in modes)
        ref = modes[0].mean
        noise = torch.randn((dims, horizon, sum(counts)), generator=self.generator,
                            device=ref.device, dtype=ref.dtype)
        start = 0
        for mode in modes:
            block = noise[:, :, start:start + mode.count]  # [D, H, count]
            mean = mode.mean.T[:, :, None]  # [D, H, 1]
            torch.addcmul(mean, block, mode.std[:, None, None], out=block)  # mean + std noise
            block[:, :, :1] = mean
            start += mode.count
        torch.clamp(noise, self.lower[:, None, None], self.upper[:, None, None], out=noise)
        return noise.permute(2, 1, 0), self._mode_index(counts, ref.device)

    def _mode_index(self, counts: tuple[int, ...], device: torch.device) -> torch.Tensor:
        """``[K]`` mode of each sample (cached: the counts change only with the lanes)."""
        key = (counts, device)
        if self._mode_index_cache[0] != key:
            index = torch.repeat_interleave(torch.arange(len(counts), device=device),
                                            to_device(counts, torch.int64, device))
            self._mode_index_cache = (key, index)
        return self._mode_index_cache[1]

    @staticmethod
    def importance_weight_offset(
        controls: torch.Tensor, mean: torch.Tensor, variance: torch.Tensor,
        on_device: bool = False,
    ) -> torch.Tensor:
        """``sum_k mu_k' Sigma^-1 u_k - 1/2 sum_k mu_k' Sigma^-1 mu_k`` per sample ``[K]``
        (diagonal ``Sigma``, ``variance [D] > 0``); subtracted in the exponent of eq.
        importance-weight. ``on_device``: computed without reading anything on the host, the
        variance check left to the caller."""
        if not on_device and not bool((variance > 0.0).all()):
            raise ValueError("the importance weight needs every sampling variance > 0")
        scaled = mean / variance  # [H, D]: Sigma^-1 mu_k
        linear = (controls * scaled).sum((1, 2))  # [K]
        constant = (scaled * mean).sum()
        # on_device: no host round trip (the caller has checked the variances on the host).
        return linear - 0.5 * (constant if on_device else float(constant))

    def weigh(
        self, controls: torch.Tensor, costs: torch.Tensor, mode_index: torch.Tensor,
        mode_count: int, weight_offset: torch.Tensor | None = None,
    ) -> WeightedMean:
        """The update as tensors on the samples' device, no host round trip: weights
        ``exp(-(C - C_min)/lambda)`` normalized (with ``weight_offset [K]`` added to
        ``C / lambda``: plain MPPI's importance weight), the weighted mean, its diagnostics.
        Non-finite costs are not refused here (:meth:`HostCopy.update` does it)."""
        costs = torch.nan_to_num(costs, nan=float("inf"), posinf=float("inf"))
        best = torch.argmin(costs)
        exponent = costs * (-1.0 / self.temperature)
        if weight_offset is not None:
            exponent = exponent - weight_offset
        # softmax(-C / lambda) is exp(-(C - C_min) / lambda) normalized, computed stably.
        weights = torch.softmax(exponent, 0)
        # [D, H, K] @ [K] -> [D, H]: one matrix-vector product over the sample axis.
        mean = (controls.permute(2, 1, 0) @ weights).T
        share = torch.zeros(mode_count, dtype=weights.dtype, device=weights.device)
        share.index_add_(0, mode_index, weights)
        # (index_select: indexing with a 0-dim device tensor may read it on the host)
        return WeightedMean(mean=mean, weights=weights, best_index=best,
                            best_cost=costs.index_select(0, best.reshape(1))[0],
                            weight_square_sum=weights @ weights, mode_weight_share=share)

    @staticmethod
    def shift(mean: torch.Tensor) -> torch.Tensor:
        """Time-shift for warm-starting: drop the applied control, repeat the last one."""
        return torch.cat([mean[1:], mean[-1:]], 0)
