"""Predictor implementations behind the core's ``Predictor`` interface, by name."""

from __future__ import annotations

from collections.abc import Callable

from iann_mppi_ros.core.predictor import ConstantVelocityPredictor, Predictor

_FACTORIES: dict[str, Callable[[], Predictor]] = {
    "cv": ConstantVelocityPredictor,
}


def available_predictors() -> list[str]:
    """Names accepted by :func:`make_predictor`."""
    return sorted(_FACTORIES)


def make_predictor(name: str) -> Predictor:
    """A predictor by name; a ValueError lists the known names."""
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise ValueError(
            f"unknown predictor '{name}' (available: {', '.join(available_predictors())})"
        ) from None
    return factory()
