"""The planner a params file describes, predictor included: the library's constructors.

    from iann_mppi_ros.planning import planner_from_params
    planner = planner_from_params("params/planner.yaml")            # planner.* + predictor.model
    planner = planner_from_params("params/planner.yaml", {"predictor": {"model": "cv"}})
    planner = planner_from_config(PlannerSetup(PlannerConfig(), PredictorSettings("idm")))

One path for every user of a planner params file: the headless tools, ``planner_node`` (which
builds its predictor with :func:`make_configured_predictor` and wraps it in its fallback) and
a stack of your own. The file's ``predictor`` section is validated whole (the same typed
:class:`PredictorSettings` the node reads); ``node.*`` configures ``planner_node`` only and is
not read here. Conventions of the inputs: ``docs/integration.md``.

This module sits above the core and the predictor implementations (the core's planner does not
know the registry of predictors by name); it imports no ROS.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from iann_mppi_ros.core.config import bounded, check, check_fields, load_config
from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import PLANNER_NODE_NAME, PlannerConfig
from iann_mppi_ros.core.predictor import Predictor
from iann_mppi_ros.predictors import available_predictors, make_predictor


@dataclass(frozen=True)
class PredictorSettings:
    """``predictor.*`` of a planner params file: where the interactive predictions come from.

    ``inprocess`` runs ``model`` from the predictor registry; ``service`` (``planner_node``
    only) asks ``predictor_node`` over PredictBatch with the timeouts below (the node's module
    docstring explains them).
    """

    model: str = "student"  # inprocess: a name from the predictor registry
    mode: Literal["inprocess", "service"] = "inprocess"
    service_name: str = "predict_batch"
    service_timeout_s: float = bounded(  # realtime: a later answer is a failure (fallback: cv)
        0.1, 0, low_open=True)
    retry_period_s: float = bounded(1.0, 0)  # realtime: after a timeout, no call for this long
    lockstep_timeout_s: float = bounded(  # lockstep: liveness limit; longer = the predictor is dead
        10.0, 0, low_open=True)
    lockstep_retry_steps: int = bounded(  # lockstep: after that, this many steps without a call
        10, 0)

    def __post_init__(self) -> None:
        check_fields(self)
        known = available_predictors()
        check(self.model in known, "model", f"must be one of {known}, got {self.model!r}")
        check(bool(self.service_name), "service_name", "must not be empty")


@dataclass(frozen=True)
class PlannerSetup:
    """What a planner params file says about the planner: its configuration and predictor."""

    planner: PlannerConfig = field(default_factory=PlannerConfig)
    predictor: PredictorSettings = field(default_factory=PredictorSettings)


def load_planner_setup(path: str | Path,
                       overrides: Mapping[str, Any] | None = None) -> PlannerSetup:
    """``planner.*`` and ``predictor.*`` of the ``planner_node`` section of ``path``, with
    ``overrides`` (dotted keys, e.g. ``{"predictor.model": "cv"}``) over them.
    ConfigError names a bad key; ParamsFileError an unusable file."""
    return load_config(PlannerSetup, path, PLANNER_NODE_NAME, overrides,
                       only=("planner", "predictor"))


def make_configured_predictor(settings: PredictorSettings, **kwargs: Any) -> Predictor:
    """The in-process predictor ``settings`` name (``kwargs`` go to its factory, e.g.
    ``weights=``). A ``service`` setting needs the ROS node: ValueError."""
    if settings.mode != "inprocess":
        raise ValueError(
            f"predictor.mode '{settings.mode}' asks predictor_node over ROS: only planner_node "
            "does that; in a library, set predictor.mode: inprocess or pass the predictor")
    return make_predictor(settings.model, **kwargs)


def planner_from_config(setup: PlannerSetup | PlannerConfig,
                        predictor: Predictor | None = None) -> IannMppiPlanner:
    """The planner ``setup`` describes, its predictor built from ``setup.predictor`` unless
    ``predictor`` is given. A bare PlannerConfig means the default predictor settings
    (``student``, like ``params/planner.yaml``)."""
    if isinstance(setup, PlannerConfig):
        setup = PlannerSetup(planner=setup)
    if predictor is None:
        predictor = make_configured_predictor(setup.predictor)
    return IannMppiPlanner(setup.planner, predictor)


def planner_from_params(path: str | Path, overrides: Mapping[str, Any] | None = None,
                        predictor: Predictor | None = None) -> IannMppiPlanner:
    """The planner params file ``path`` describes, predictor included (see
    :func:`load_planner_setup` for ``overrides``, :func:`planner_from_config` for
    ``predictor``)."""
    return planner_from_config(load_planner_setup(path, overrides), predictor)
