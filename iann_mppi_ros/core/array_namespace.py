"""Pick numpy or torch for the shared vehicle models.

The simulator steps a handful of vehicles (numpy is fastest there); the planner rolls out K
samples on a device (torch). One implementation of each law serves both, so the IDM drivers,
the IDM predictor and the planner's ego model can never drift apart.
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
