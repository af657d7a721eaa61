"""Predictor implementations behind the core's ``Predictor`` interface, by name.

    make_predictor("student")                     # shipped weights, CPU until first use
    make_predictor("teacher", weights="runs/x")   # a directory written by `iann-mppi train`
    make_predictor("idm", desired_speed=2.5)      # keyword arguments go to the constructor
    make_predictor("idm_modes")                   # IDM's yield / no-yield modes (predict_modes)

Predictors follow the device of the ego futures they are given (the planner's device), so a
node can hold one and call it from any planner configuration.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

from iann_mppi_ros.core.predictor import ConstantVelocityPredictor, Predictor
from iann_mppi_ros.core.yield_zones import YieldZoneGeometry
from iann_mppi_ros.predictors.idm_predictor import IdmPredictor


def _teacher(weights: str | Path | None = None) -> Predictor:
    from iann_mppi_ros.predictors.sgan import TeacherPredictor
    from iann_mppi_ros.predictors.weights import load_teacher, trained_inputs

    return TeacherPredictor(load_teacher(weights), *trained_inputs(weights, "teacher"))


def _student(weights: str | Path | None = None, *, name: str = "student") -> Predictor:
    """The student whose weights are model ``name`` of the directory (the stochastic one is
    ``student_stochastic``, the two-mode one ``student_modes``)."""
    from iann_mppi_ros.predictors.student import StudentPredictor
    from iann_mppi_ros.predictors.weights import load_student, trained_inputs

    return StudentPredictor(load_student(weights, name), *trained_inputs(weights, name),
                            name=name)


# The sticky yield's zones of params/sim.yaml (the probabilistic zone entered by a push at
# more than 0.2 m/s toward the lane, no boundary margin): where its drivers may start a yield.
STICKY_PUSH_SPEED = 0.2  # [m/s]
# The two-mode IDM's P(yield) under a push: a sticky driver (p_yield 0.3 per 0.3 s step) has
# started yielding within two steps of a push with 1 - 0.7^2 = 0.51. A choice, not a fit.
IDM_MODES_YIELD_PROBABILITY = 0.5


def _idm_oracle(push_threshold: float = STICKY_PUSH_SPEED,
                yield_decel_limit: float = 1.5) -> Predictor:
    """The IDM predictor given the simulated traffic's own zones and yield cap: it predicts a
    yield wherever a sticky driver may start one (the probabilistic zone entered by a push
    faster than ``push_threshold``) and in the forced zone. The calibration's non-learned
    oracle (results/calibration)."""
    return IdmPredictor(zones=YieldZoneGeometry().active_push(push_threshold),
                        yield_decel_limit=yield_decel_limit)


def _idm_modes(**kwargs: Any) -> Predictor:
    """The non-learned two-mode baseline: the IDM predictor in the sticky yield's zones, with
    ``predict_modes`` (``yield_probability`` 0.5 where the candidate pushes)."""
    values: dict[str, Any] = {"zones": YieldZoneGeometry().active_push(STICKY_PUSH_SPEED),
                              "yield_probability": IDM_MODES_YIELD_PROBABILITY,
                              "name": "idm_modes"}
    values.update(kwargs)
    return IdmPredictor(**values)


_FACTORIES: dict[str, Callable[..., Predictor]] = {
    "cv": ConstantVelocityPredictor,
    "idm": IdmPredictor,
    "idm_oracle": _idm_oracle,
    "idm_modes": _idm_modes,
    "teacher": _teacher,
    "student": _student,
    "student_stochastic": functools.partial(_student, name="student_stochastic"),
    "student_modes": functools.partial(_student, name="student_modes"),
}


# The registry names whose factory takes ``weights=`` (a directory of ``iann-mppi train``).
WEIGHTED_PREDICTORS = ("teacher", "student", "student_stochastic", "student_modes")


def available_predictors() -> list[str]:
    """Names accepted by :func:`make_predictor`."""
    return sorted(_FACTORIES)


def make_predictor(name: str, **kwargs: Any) -> Predictor:
    """A predictor by name; a ValueError lists the known names. ``kwargs`` go to its factory
    (``weights=`` for the neural ones, IDM parameters for ``idm``)."""
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise ValueError(
            f"unknown predictor '{name}' (available: {', '.join(available_predictors())})"
        ) from None
    return factory(**kwargs)
