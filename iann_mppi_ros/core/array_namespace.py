"""Pick numpy or torch for the shared vehicle models and the cost J.

The simulator steps a handful of vehicles (numpy is fastest there); the planner rolls out and
scores K samples on a device (torch) and scores its one executed plan on the host (numpy). One
implementation of each law serves both, so the IDM drivers, the IDM predictor, the planner's
ego model and J can never drift apart. The two helpers below cover the operations whose numpy
and torch spellings differ.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np
import torch


def namespace(*arrays: Any) -> ModuleType:
    """``torch`` if any argument is a tensor, else ``numpy``."""
    return torch if any(isinstance(a, torch.Tensor) for a in arrays) else np


def multiply_add(a: Any, b: Any, c: Any, scale: float = 1.0) -> Any:
    """``a + scale * b * c``; one pass over the data for tensors (``torch.addcmul``), which
    halves the cost of this pattern on the planner's ``[P, K]`` arrays."""
    if isinstance(a, torch.Tensor):
        return torch.addcmul(a, b, c, value=scale)
    return a + scale * b * c


def clip_(a: Any, low: float | None = None, high: float | None = None) -> Any:
    """Clip ``a`` in place (numpy array or tensor) and return it."""
    if isinstance(a, torch.Tensor):
        return a.clamp_(low, high)
    return np.clip(a, low, high, out=a)


def to_device(values: Any, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Host values (numbers, a numpy array) as a ``dtype`` tensor on ``device``.

    On a CUDA device without waiting: torch's default (blocking) host-to-device copy
    synchronizes the stream, i.e. waits for every kernel queued before it, in the middle of a
    planning step, and the driver may do the same for an asynchronous copy from pageable
    memory. So the values go through pinned memory (torch's caching host allocator, which
    keeps the block until the copy is done) and are copied asynchronously; the source may go
    away at once. On the CPU simply the tensor.
    """
    host = torch.as_tensor(values, dtype=dtype)
    if device.type == "cpu":
        return host
    if device.type == "cuda":
        host = host.pin_memory()
    return host.to(device, non_blocking=True)
