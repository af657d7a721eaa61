"""predictor_probe's parameters: the planner whose size it probes at, and for how long."""

from __future__ import annotations

from dataclasses import dataclass

from iann_mppi_ros.core.config import bounded, check, check_fields


@dataclass(frozen=True)
class ProbeConfig:
    planner_params: str = ""  # planner_node params file: the request size and the deadline
    service_name: str = "predict_batch"
    timeout_s: float = bounded(120.0, 0, low_open=True)  # give up after this long

    def __post_init__(self) -> None:
        check_fields(self)
        check(bool(self.service_name), "service_name", "must not be empty")
