"""How a planning step is timed: its solve time, its prediction time and, when asked, each
stage's wall time. The strategy is fixed by the planner's device and settings
(:meth:`StepTiming.for_planner`), so the step itself only marks its stages.

- wall clock (the CPU, or a GPU step that is not device-resident): ``time.perf_counter`` around
  the predictor calls, a GPU synchronized before each reading;
- CUDA events (a device-resident GPU step): the prediction timed by two events that are read
  after the step's one copy to the host, so nothing synchronizes inside the step;
- stage timing (benchmarks): a clock reading at each stage boundary, which on a GPU
  synchronizes there.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import torch

# The stages of a planning step, in order, as PlanResult.extras["stage_ms"] names them with stage
# timing on: inputs (vehicle selection, the observation's tensors), prior (spline priors through
# the bicycle model, the sampling modes), sampling (K noisy control sequences), rollout,
# prediction (the predictor call), cost (J), update (weights, the weighted mean, the one copy of
# the command and diagnostics to the host, warm start).
STAGES = ("inputs", "prior", "sampling", "rollout", "prediction", "cost", "update")


@dataclass(frozen=True)
class StepTiming:
    """The timing strategy of a planner (module docstring)."""

    device: torch.device
    stages: bool = False  # each stage's wall time (synchronizes a GPU at every boundary)
    events: bool = False  # the prediction timed by CUDA events

    @classmethod
    def for_planner(cls, device: torch.device, device_resident: bool,
                    stage_timing: bool) -> StepTiming:
        return cls(device, stage_timing,
                   events=device.type == "cuda" and device_resident and not stage_timing)

    def now(self) -> float:
        """Wall time [s], after the device's queued work on a GPU."""
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        return time.perf_counter()

    def start(self) -> StepTimer:
        return StepTimer(self)


class StepTimer:
    """One step's clock: :meth:`lap` at the end of each stage (its time since the previous lap
    is added to that stage: the prediction's answer is waited for after part of the cost),
    :meth:`predicting` around each predictor call."""

    def __init__(self, timing: StepTiming) -> None:
        self.timing = timing
        self.started = self.last = time.perf_counter()
        self.stage_ms: dict[str, float] = {}
        self._prediction_s = 0.0
        self._events: tuple[torch.cuda.Event, torch.cuda.Event] | None = None

    def lap(self, stage: str) -> None:
        if not self.timing.stages:
            return  # no clock read, so no synchronization
        now = self.timing.now()
        self.stage_ms[stage] = self.stage_ms.get(stage, 0.0) + 1e3 * (now - self.last)
        self.last = now

    @contextmanager
    def predicting(self) -> Iterator[None]:
        if self.timing.events:
            begin, end = (torch.cuda.Event(enable_timing=True),
                          torch.cuda.Event(enable_timing=True))
            begin.record()
            yield
            end.record()
            self._events = (begin, end)
            return
        begin_s = self.timing.now()
        yield
        self._prediction_s += self.timing.now() - begin_s

    def prediction_ms(self) -> float:
        """The time spent predicting; with events, read once the step's copy has waited for
        them."""
        if self._events is not None:
            return self._events[0].elapsed_time(self._events[1])
        return 1e3 * self._prediction_s

    def solve_ms(self) -> float:
        """The step so far [ms]."""
        return 1e3 * (self.timing.now() - self.started)
