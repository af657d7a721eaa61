"""predictor_node's parameters (``params/predictor.yaml``), ROS-free.

What the predictor shares with the planner it serves (the history it is given, the horizon of
the executed plan's prediction, the frame, the size of the warm-up requests) is stated once
where the stack launches together: with ``planner_params`` set (the launch file does) these
come from planner_node's params file (:data:`FROM_PLANNER`), and setting them here as well is
an error naming the key. Without it (``ros2 run`` on its own, the tests) they are this node's
own parameters, whose defaults are the shipped planner's values.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from iann_mppi_ros.core.config import (
    ConfigError,
    bounded,
    build_config,
    check,
    check_fields,
    load_config,
)
from iann_mppi_ros.core.health import PredictorHealthConfig
from iann_mppi_ros.core.planner_config import MAX_HORIZON, MAX_SAMPLES, MAX_VEHICLES
from iann_mppi_ros.core.qos import PredictorQos
from iann_mppi_ros.node_config.planner_node import PlannerNodeConfig, load_planner_node_config
from iann_mppi_ros.predictors import available_predictors

PREDICTOR_NODE_NAME = "predictor_node"
MAX_HISTORY_WAIT_S = 2.0  # a lockstep wait is per step and once (WAIT_AHEAD_STEPS): bounded
ENCODER_NOTE = " (the neural encoders need one displacement)"


@dataclass(frozen=True)
class PredictorNodeConfig:
    """Parameters of ``predictor_node`` (``params/predictor.yaml``)."""

    # Configure and activate at start-up (ros2 run, the tests); false: start unconfigured and
    # wait for a lifecycle manager's transitions (the launch file and the tools do so)
    autostart: bool = True
    model: str = "student"  # a name from the predictor registry
    device: Literal["auto", "cpu", "cuda"] = "cpu"
    # planner_node's params file: dt, history_steps, prediction_horizon, frame_id and the
    # warm-up's K and N come from it ("" = from this node's own parameters)
    planner_params: str = ""
    dt: float = bounded(0.3, 0, low_open=True)  # [s] the simulator's step, the history spacing
    history_steps: int = bounded(  # T_hist (the simulator's history_steps)
        8, 2, MAX_HORIZON, note=ENCODER_NOTE)
    prediction_horizon: int = bounded(  # H_pred for the executed-plan prediction
        8, 1, MAX_HORIZON)
    ego_length: float = bounded(4.5, 0, low_open=True)  # [m] used only before the first state
    ego_width: float = bounded(2.0, 0, low_open=True)
    service_name: str = "predict_batch"
    # Wait this long for the request's TrafficState (it is on its way: the planner got it). A
    # liveness limit, not a deadline: a lockstep planner waits for this answer.
    # Each wait holds the single-threaded executor: a long one starves the other requests.
    history_wait_s: float = bounded(1.0, 0, MAX_HISTORY_WAIT_S)
    warmup_candidates: int = bounded(  # K of the start-up warm-up requests (the planner's K)
        1500, 1, MAX_SAMPLES)
    warmup_vehicles: int = bounded(  # N of the warm-up requests (the planner's num_vehicles)
        5, 0)
    warmup_requests: int = bounded(  # the first pays the one-time costs, the second shows warm
        2, 0)
    observations_kept: int = bounded(16, 1, MAX_HORIZON)  # recent steps a request may refer to
    max_candidates: int = bounded(4096, 1, MAX_SAMPLES)  # K limit of a request
    max_horizon: int = bounded(64, 1, MAX_HORIZON)  # H_pred limit of a request
    max_vehicles: int = bounded(64, 0, MAX_VEHICLES)
    broadcast_non_interactive: bool = True  # answer [1, N, H, 4] when the model ignores the ego
    publish_plan_predictions: bool = True  # predicted_trajectories + markers for planned_path
    frame_id: str = "map"
    torch_threads: int = bounded(  # 0 = torch's default; see planner_node's node.torch_threads
        1, 0)
    # The configured planner's PredictBatch client (its node name, in this node's namespace):
    # its requests come first (module docstring); "" = every client alike, in order.
    planner_client: str = "planner_node_predict_client"
    # [s] another client's request waits at most this long after a TrafficState for the
    # planner's request for it (the planner's realtime deadline is 0.1 s)
    planner_due_s: float = bounded(0.2, 0, MAX_HISTORY_WAIT_S)
    qos: PredictorQos = field(default_factory=PredictorQos)
    diagnostics: PredictorHealthConfig = field(default_factory=PredictorHealthConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        known = available_predictors()
        check(self.model in known, "model", f"must be one of {known}, got {self.model!r}")
        check(self.warmup_candidates <= self.max_candidates, "warmup_candidates",
              f"must be <= max_candidates ({self.max_candidates}), got {self.warmup_candidates}")
        check(self.warmup_vehicles <= self.max_vehicles, "warmup_vehicles",
              f"must be <= max_vehicles ({self.max_vehicles}), got {self.warmup_vehicles}")
        check(bool(self.service_name), "service_name", "must not be empty")
        check(bool(self.frame_id), "frame_id", "must not be empty")


# This node's parameter -> (planner_node's parameter, its value in a planner_node config).
FROM_PLANNER: dict[str, tuple[str, Callable[[PlannerNodeConfig], Any]]] = {
    "dt": ("planner.dt", lambda c: c.planner.dt),
    "history_steps": ("node.history_steps", lambda c: c.node.history_steps),
    "prediction_horizon": ("planner.prediction_horizon", lambda c: c.planner.prediction_horizon),
    "frame_id": ("node.frame_id", lambda c: c.node.frame_id),
    "warmup_candidates": ("planner.sampling.num_samples",
                          lambda c: c.planner.sampling.num_samples),
    "warmup_vehicles": ("planner.num_vehicles", lambda c: c.planner.num_vehicles),
}


def shared_with_planner(values: Mapping[str, Any]) -> dict[str, Any]:
    """The :data:`FROM_PLANNER` values of ``values["planner_params"]``'s planner ({} without
    one). ConfigError names ``planner_params`` for an unusable file and a key set twice."""
    path = values.get("planner_params") or ""
    if not path:
        return {}
    if not isinstance(path, str):
        raise ConfigError("planner_params", f"must be a string, got {path!r}")
    for key, (planner_key, _) in FROM_PLANNER.items():
        if key in values:
            raise ConfigError(key, f"comes from planner_params ({planner_key} of {path}); set "
                                   "it there, or leave planner_params empty")
    try:
        planner = load_planner_node_config(path)
    except ConfigError as err:
        raise ConfigError("planner_params", str(err)) from None
    return {key: value_of(planner) for key, (_, value_of) in FROM_PLANNER.items()}


def predictor_node_config(values: Mapping[str, Any]) -> PredictorNodeConfig:
    """predictor_node's config from its nested parameters (and its planner's, module doc)."""
    return build_config(PredictorNodeConfig, {**values, **shared_with_planner(values)})


def load_predictor_node_config(path: str | Path | None,
                               overrides: Mapping[str, Any] | None = None
                               ) -> PredictorNodeConfig:
    """predictor_node's config from its params file (None or "": the defaults) and dotted
    overrides."""
    return load_config(predictor_node_config, path, PREDICTOR_NODE_NAME, overrides)
