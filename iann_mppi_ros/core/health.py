"""Node health as OK / WARN / ERROR checks, from the nodes' own counters (no ROS here).

Each node keeps a tracker (:class:`PlannerHealth`, :class:`PredictorHealth`,
:class:`SimHealth`) that it feeds with what happened (a command sent, a solve time, a rejected
message, an answer) and asks for its checks (:class:`HealthCheck`: name, level, message,
key/values); ``iann_mppi_ros.ros.diagnostics`` publishes them as
``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics``. The thresholds are the nodes'
``diagnostics.*`` parameters (the ``*HealthConfig`` classes, validated like every config).
Counts and maxima are over the last ``window_s`` of the node's steady clock; levels follow
the latest event (the last solve, the last answer) unless a check says otherwise, so one slow
first step does not hold a WARN for a whole window.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from iann_mppi_ros.core.config import bounded, check, check_fields

# diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}
MAX_WINDOW_S = 3600.0


@dataclass(frozen=True)
class HealthCheck:
    """One check's outcome: a ``DiagnosticStatus`` without the ROS types."""

    name: str
    level: int
    message: str
    values: tuple[tuple[str, str], ...] = ()

    def value(self, key: str) -> str:
        return dict(self.values)[key]


def while_inactive(checks: Iterable[HealthCheck]) -> list[HealthCheck]:
    """``checks`` as a deactivated (lifecycle inactive) node reports them: each a WARN saying
    so, with its last message and values. A WARN, not an ERROR: the node is stopped on purpose,
    yet commands nothing; it still publishes, so a monitor tells it from a dead node."""
    return [HealthCheck(c.name, WARN, f"inactive (deactivated); last: {c.message}",
                        (("lifecycle_state", "inactive"), *c.values)) for c in checks]


def level_above(value: float, warn: float, error: float) -> int:
    """ERROR at or above ``error``, WARN at or above ``warn``, else OK (higher is worse; NaN,
    no reading, is OK)."""
    if value >= error:
        return ERROR
    return WARN if value >= warn else OK


def level_below(value: float, warn: float, error: float) -> int:
    """ERROR below ``error``, WARN below ``warn``, else OK (lower is worse, as a rate)."""
    if value < error:
        return ERROR
    return WARN if value < warn else OK


def worst(levels: Iterable[int]) -> int:
    return max(levels, default=OK)


def fmt(value: float, digits: int = 2) -> str:
    """A number for a KeyValue: fixed digits, ``nan`` for no reading."""
    return "nan" if not math.isfinite(value) else f"{value:.{digits}f}"


class EventWindow:
    """Events ``(time, value)`` of the last ``window_s`` seconds."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._events: deque[tuple[float, float]] = deque()

    def add(self, now: float, value: float = 1.0) -> None:
        self._events.append((now, value))
        self._prune(now)

    def _prune(self, now: float) -> None:
        while self._events and self._events[0][0] < now - self.window_s:
            self._events.popleft()

    def count(self, now: float) -> int:
        self._prune(now)
        return len(self._events)

    def max(self, now: float) -> float:
        self._prune(now)
        return max((v for _, v in self._events), default=math.nan)

    def rate(self, now: float) -> float:
        """Events per second over the window's span so far (NaN below two events)."""
        self._prune(now)
        if len(self._events) < 2:
            return math.nan
        span = self._events[-1][0] - self._events[0][0]
        return (len(self._events) - 1) / span if span > 0 else math.nan


def _check_order(config: object, low: str, high: str) -> None:
    """``low`` <= ``high`` (a WARN threshold below its ERROR one; for rates the reverse)."""
    check(getattr(config, low) <= getattr(config, high), high,
          f"must be >= {low} ({getattr(config, low)}), got {getattr(config, high)}")


@dataclass
class _Run:
    """The current stretch of consecutive commands of one kind."""

    kind: str = "ok"
    first_step: int = 0
    count: int = 0
    reason: str = ""


# -- planner_node ---------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannerHealthConfig:
    """``diagnostics.*`` of planner_node: when /diagnostics goes out and its thresholds."""

    period_s: float = bounded(  # [s] /diagnostics period (and at once when a level changes)
        1.0, 0.0, 60.0, low_open=True)
    window_s: float = bounded(  # [s] counts and maxima cover this much of the recent past
        10.0, 0.0, MAX_WINDOW_S, low_open=True)
    solve_budget_ms: float = bounded(  # [ms] a planning step's budget (0: planner.dt)
        0.0, 0.0, 60_000.0)
    solve_warn_fraction: float = bounded(  # last solve time >= this share of the budget: WARN
        0.5, 0.0, 100.0, low_open=True)
    solve_error_fraction: float = bounded(  # >= this share: ERROR (realtime misses its period)
        1.0, 0.0, 100.0, low_open=True)
    # consecutive invalid-input or stale-state fallback commands (braking, not planned): WARN
    # from the first, ERROR from this many
    fallback_error_steps: int = bounded(3, 1, 1_000_000)
    rejected_warn_count: int = bounded(  # rejected input messages within window_s: WARN
        1, 1, 1_000_000)
    rejected_error_count: int = bounded(10, 1, 1_000_000)  # ... ERROR
    predictor_answer_warn_ms: float = bounded(  # [ms] the last prediction's answer time: WARN
        50.0, 0.0, 60_000.0, low_open=True)
    predictor_answer_error_ms: float = bounded(  # [ms] ERROR (the realtime service deadline)
        100.0, 0.0, 60_000.0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)
        _check_order(self, "solve_warn_fraction", "solve_error_fraction")
        _check_order(self, "rejected_warn_count", "rejected_error_count")
        _check_order(self, "predictor_answer_warn_ms", "predictor_answer_error_ms")


# Command kinds (ControlCommand.status by name): the fallbacks that brake instead of planning.
BRAKING_FALLBACKS = ("invalid_input", "stale_state")


@dataclass
class _Prediction:
    calls: int = 0
    failures: int = 0
    last_ok: bool | None = None  # None: no prediction yet
    last_answer_ms: float = math.nan
    last_failure: str = ""
    timeouts: int = 0  # the service's calls that were not answered in time, so far


@dataclass
class PlannerHealth:
    """planner_node's checks: ``planning``, ``fallback``, ``inputs``, ``predictor`` (and
    ``goal``, the node's run-time goal, when ``goal`` gives it)."""

    config: PlannerHealthConfig
    budget_ms: float  # the solve budget as resolved (config or planner.dt)
    predictor_name: str
    commands: int = 0
    last_step: int | None = None
    last_solve_ms: float = math.nan
    rejected: int = 0
    last_rejected: str = ""
    totals: dict[str, int] = field(default_factory=dict)  # commands by kind
    incompatible_qos: dict[str, str] = field(default_factory=dict)  # topic -> what to set
    goal: Callable[[], HealthCheck] | None = None  # the run-time goal's check (core/goal.py)
    _run: _Run = field(default_factory=_Run)
    _prediction: _Prediction = field(default_factory=_Prediction)

    def __post_init__(self) -> None:
        window = self.config.window_s
        self._solves, self._rejects = EventWindow(window), EventWindow(window)
        self._answers, self._failures = EventWindow(window), EventWindow(window)

    def solved(self, now: float, solve_ms: float) -> None:
        self.last_solve_ms = solve_ms
        self._solves.add(now, solve_ms)

    def predicted(self, now: float, failure: str | None, answer_ms: float,
                  timeouts: int = 0) -> None:
        """One planning step's prediction: ``failure`` is why it fell back (None: answered,
        in ``answer_ms``); ``timeouts``: the service's unanswered calls so far."""
        p = self._prediction
        p.calls += 1
        p.timeouts = timeouts
        p.last_ok = failure is None
        if failure is None:
            p.last_answer_ms = answer_ms
            self._answers.add(now, answer_ms)
        else:
            p.failures, p.last_failure = p.failures + 1, failure
            self._failures.add(now)

    def rejected_input(self, now: float, reason: str) -> None:
        self.rejected, self.last_rejected = self.rejected + 1, reason
        self._rejects.add(now)

    def command(self, step: int, kind: str, reason: str) -> None:
        self.commands += 1
        self.last_step = step
        self.totals[kind] = self.totals.get(kind, 0) + 1
        run = self._run
        if kind == run.kind and run.count:
            run.count += 1
        else:
            self._run = _Run(kind, step, 1, reason)

    def checks(self, now: float) -> list[HealthCheck]:
        checks = [self._planning(now), self._fallback(), self._inputs(now), self._predictor(now)]
        return checks if self.goal is None else [*checks, self.goal()]

    def _planning(self, now: float) -> HealthCheck:
        cfg, budget = self.config, self.budget_ms
        level = level_above(self.last_solve_ms, cfg.solve_warn_fraction * budget,
                            cfg.solve_error_fraction * budget)
        if self.commands == 0:
            message = "no command yet (waiting for the first traffic_state)"
        elif math.isnan(self.last_solve_ms):
            message = "no planned step yet (fallback commands only)"
        else:
            message = (f"solve {self.last_solve_ms:.1f} ms of a {budget:.0f} ms budget"
                       + ("" if level == OK else " (over the "
                          f"{'error' if level == ERROR else 'warning'} share)"))
        return HealthCheck("planning", level, message, (
            ("step", str(self.last_step)), ("commands", str(self.commands)),
            ("solve_time_ms", fmt(self.last_solve_ms)),
            ("solve_time_max_ms", fmt(self._solves.max(now))),
            ("solve_budget_ms", fmt(budget)),
            ("solve_warn_ms", fmt(cfg.solve_warn_fraction * budget)),
            ("solve_error_ms", fmt(cfg.solve_error_fraction * budget))))

    def _fallback(self) -> HealthCheck:
        run = self._run
        if run.kind == "ok" or run.count == 0:
            level, message = OK, "planning normally"
        elif run.kind in BRAKING_FALLBACKS:
            level = ERROR if run.count >= self.config.fallback_error_steps else WARN
            message = f"{run.kind} fallback for {run.count} commands: {run.reason}"
        else:  # planned, with the constant-velocity predictor: the predictor check says why
            level, message = WARN, f"{run.kind} fallback for {run.count} commands: {run.reason}"
        totals = tuple((f"{kind}_commands", str(self.totals.get(kind, 0)))
                       for kind in ("ok", "predictor", *BRAKING_FALLBACKS))
        return HealthCheck("fallback", level, message, (
            ("state", run.kind if run.count else "ok"),
            ("since_step", str(run.first_step) if run.count and run.kind != "ok" else ""),
            ("consecutive", str(run.count if run.kind != "ok" else 0)),
            ("reason", run.reason if run.kind != "ok" else ""), *totals))

    def _inputs(self, now: float) -> HealthCheck:
        cfg = self.config
        recent = self._rejects.count(now)
        level = level_above(recent, cfg.rejected_warn_count, cfg.rejected_error_count)
        message = (f"{recent} rejected in the last {cfg.window_s:g} s: {self.last_rejected}"
                   if recent else "inputs accepted")
        if self.incompatible_qos:
            level = ERROR
            message = "incompatible QoS, nothing received from: " + "; ".join(
                f"{topic} ({hint})" for topic, hint in sorted(self.incompatible_qos.items()))
        return HealthCheck("inputs", level, message, (
            ("rejected", str(self.rejected)), ("rejected_recent", str(recent)),
            ("last_rejected_reason", self.last_rejected),
            ("incompatible_qos", ", ".join(sorted(self.incompatible_qos)))))

    def _predictor(self, now: float) -> HealthCheck:
        cfg, p = self.config, self._prediction
        recent_failures = self._failures.count(now)
        if p.last_ok is None:
            level, message = OK, "no prediction yet"
        elif not p.last_ok:
            level = ERROR
            message = f"the last step fell back to constant velocity: {p.last_failure}"
        else:
            level = level_above(p.last_answer_ms, cfg.predictor_answer_warn_ms,
                                cfg.predictor_answer_error_ms)
            if recent_failures:
                level = max(level, WARN)
            message = f"answered in {p.last_answer_ms:.1f} ms" + (
                f"; {recent_failures} failures in the last {cfg.window_s:g} s"
                if recent_failures else "")
        return HealthCheck("predictor", level, message, (
            ("predictor", self.predictor_name), ("predictions", str(p.calls)),
            ("failures", str(p.failures)), ("failures_recent", str(recent_failures)),
            ("timeouts", str(p.timeouts)), ("last_failure", p.last_failure),
            ("answer_time_ms", fmt(p.last_answer_ms)),
            ("answer_time_max_ms", fmt(self._answers.max(now))),
            ("answer_warn_ms", fmt(cfg.predictor_answer_warn_ms)),
            ("answer_error_ms", fmt(cfg.predictor_answer_error_ms))))


# -- predictor_node -------------------------------------------------------------------------
@dataclass(frozen=True)
class PredictorHealthConfig:
    """``diagnostics.*`` of predictor_node."""

    period_s: float = bounded(  # [s] /diagnostics period (and at once when a level changes)
        1.0, 0.0, 60.0, low_open=True)
    window_s: float = bounded(  # [s] counts and maxima cover this much of the recent past
        10.0, 0.0, MAX_WINDOW_S, low_open=True)
    answer_warn_ms: float = bounded(  # [ms] the last PredictBatch answer's time: WARN
        50.0, 0.0, 60_000.0, low_open=True)
    answer_error_ms: float = bounded(  # [ms] ERROR (the planner's realtime deadline)
        100.0, 0.0, 60_000.0, low_open=True)
    failed_warn_count: int = bounded(1, 1, 1_000_000)  # failed requests within window_s: WARN
    failed_error_count: int = bounded(10, 1, 1_000_000)  # ... ERROR
    pending_warn: int = bounded(  # other clients' requests waiting behind the planner's: WARN
        2, 1, 1_000_000)
    pending_error: int = bounded(8, 1, 1_000_000)  # ... ERROR
    rejected_warn_count: int = bounded(  # rejected input messages within window_s: WARN
        1, 1, 1_000_000)
    rejected_error_count: int = bounded(10, 1, 1_000_000)  # ... ERROR

    def __post_init__(self) -> None:
        check_fields(self)
        _check_order(self, "answer_warn_ms", "answer_error_ms")
        _check_order(self, "failed_warn_count", "failed_error_count")
        _check_order(self, "pending_warn", "pending_error")
        _check_order(self, "rejected_warn_count", "rejected_error_count")


@dataclass(frozen=True)
class PredictorQueue:
    """predictor_node's request bookkeeping at the time of the checks (its own counters)."""

    pending: int = 0  # other clients' requests held now
    other_requests: int = 0
    held_requests: int = 0
    superseded_requests: int = 0
    refused_waits: int = 0  # requests for a step that could not be waited for
    timed_out_waits: int = 0  # requests whose state did not come within history_wait_s


@dataclass
class PredictorHealth:
    """predictor_node's checks: ``service``, ``queue``, ``inputs``."""

    config: PredictorHealthConfig
    model: str
    requests: int = 0
    failed: int = 0
    last_failure: str = ""
    last_answer_ms: float = math.nan
    rejected: int = 0
    last_rejected: str = ""

    def __post_init__(self) -> None:
        window = self.config.window_s
        self._answers, self._failures = EventWindow(window), EventWindow(window)
        self._rejects = EventWindow(window)

    def answered(self, now: float, failure: str | None, answer_ms: float) -> None:
        """One request: ``failure`` is the failure response's message (None: answered in
        ``answer_ms``)."""
        self.requests += 1
        if failure is None:
            self.last_answer_ms = answer_ms
            self._answers.add(now, answer_ms)
        else:
            self.failed, self.last_failure = self.failed + 1, failure
            self._failures.add(now)

    def rejected_input(self, now: float, reason: str) -> None:
        self.rejected, self.last_rejected = self.rejected + 1, reason
        self._rejects.add(now)

    def checks(self, now: float, queue: PredictorQueue) -> list[HealthCheck]:
        return [self._service(now), self._queue(queue),
                _rejects_check(self.config, self._rejects.count(now), self.rejected,
                               self.last_rejected)]

    def _service(self, now: float) -> HealthCheck:
        cfg = self.config
        recent = self._failures.count(now)
        level = max(level_above(self.last_answer_ms, cfg.answer_warn_ms, cfg.answer_error_ms),
                    level_above(recent, cfg.failed_warn_count, cfg.failed_error_count))
        if self.requests == 0:
            message = "no request yet"
        else:
            message = (f"last answer {self.last_answer_ms:.1f} ms" if self._answers.count(now)
                       else "no answer in the window")
            if recent:
                message += f"; {recent} failed in the last {cfg.window_s:g} s: {self.last_failure}"
        return HealthCheck("service", level, message, (
            ("model", self.model), ("requests", str(self.requests)),
            ("failed", str(self.failed)), ("failed_recent", str(recent)),
            ("last_failure", self.last_failure), ("answer_time_ms", fmt(self.last_answer_ms)),
            ("answer_time_max_ms", fmt(self._answers.max(now))),
            ("answers_per_s", fmt(self._answers.rate(now))),
            ("answer_warn_ms", fmt(cfg.answer_warn_ms)),
            ("answer_error_ms", fmt(cfg.answer_error_ms))))

    def _queue(self, queue: PredictorQueue) -> HealthCheck:
        cfg = self.config
        level = level_above(queue.pending, cfg.pending_warn, cfg.pending_error)
        message = (f"{queue.pending} requests of other clients waiting behind the planner's"
                   if queue.pending else "no request waiting")
        return HealthCheck("queue", level, message, tuple(
            (name, str(getattr(queue, name))) for name in (
                "pending", "other_requests", "held_requests", "superseded_requests",
                "refused_waits", "timed_out_waits")))


def _rejects_check(config: PredictorHealthConfig | SimHealthConfig, recent: int, total: int,
                   last: str) -> HealthCheck:
    level = level_above(recent, config.rejected_warn_count, config.rejected_error_count)
    message = (f"{recent} rejected in the last {config.window_s:g} s: {last}" if recent
               else "inputs accepted")
    return HealthCheck("inputs", level, message, (
        ("rejected", str(total)), ("rejected_recent", str(recent)),
        ("last_rejected_reason", last)))


# -- sim_node -------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimHealthConfig:
    """``diagnostics.*`` of sim_node."""

    period_s: float = bounded(  # [s] /diagnostics period (and at once when a level changes)
        1.0, 0.0, 60.0, low_open=True)
    window_s: float = bounded(  # [s] counts and rates cover this much of the recent past
        10.0, 0.0, MAX_WINDOW_S, low_open=True)
    # lockstep: how long the current step has waited for its command so far: WARN from this
    command_wait_warn_s: float = bounded(1.0, 0.0, MAX_WINDOW_S, low_open=True)
    command_wait_error_s: float = bounded(  # [s] ... ERROR (lockstep_timeout_s applies the
        10.0, 0.0, MAX_WINDOW_S, low_open=True)  # fallback)
    # consecutive steps the simulator applied its own fallback (no valid command): WARN from
    # this many, ERROR from fallback_error_steps
    fallback_warn_steps: int = bounded(1, 1, 1_000_000)
    fallback_error_steps: int = bounded(3, 1, 1_000_000)
    # realtime: the step rate below this share of the target rate (realtime_factor / dt): WARN
    rate_warn_fraction: float = bounded(0.9, 0.0, 1.0)
    rate_error_fraction: float = bounded(0.5, 0.0, 1.0)  # ... ERROR
    rejected_warn_count: int = bounded(  # rejected (non-finite) commands within window_s: WARN
        1, 1, 1_000_000)
    rejected_error_count: int = bounded(10, 1, 1_000_000)  # ... ERROR

    def __post_init__(self) -> None:
        check_fields(self)
        _check_order(self, "command_wait_warn_s", "command_wait_error_s")
        _check_order(self, "fallback_warn_steps", "fallback_error_steps")
        _check_order(self, "rate_error_fraction", "rate_warn_fraction")
        _check_order(self, "rejected_warn_count", "rejected_error_count")


@dataclass
class SimHealth:
    """sim_node's checks: ``stepping`` and ``inputs`` (the commands it rejected)."""

    config: SimHealthConfig
    mode: str  # lockstep | realtime
    target_rate_hz: float  # realtime: realtime_factor / dt (lockstep: no target)
    steps: int = 0
    fallback_steps: int = 0
    consecutive_fallbacks: int = 0
    last_fallback: str = ""
    rejected: int = 0
    stale: int = 0
    last_rejected: str = ""
    last_wait_s: float = math.nan  # lockstep: the previous step's wait (realtime: none)
    _waiting_since: float | None = None

    def __post_init__(self) -> None:
        window = self.config.window_s
        self._steps, self._waits = EventWindow(window), EventWindow(window)
        self._rejects = EventWindow(window)

    def published(self, now: float) -> None:
        """A step went out; lockstep waits for its command from now."""
        self._waiting_since = now

    def idle(self) -> None:
        """No step is waiting for a command (before the first one, after the last one)."""
        self._waiting_since = None

    def stepped(self, now: float, fallback: str | None) -> None:
        """A command was applied (``fallback``: the simulator's own, with its reason)."""
        self.steps += 1
        self._steps.add(now)
        if self._waiting_since is not None and self.mode == "lockstep":
            self.last_wait_s = now - self._waiting_since
            self._waits.add(now, self.last_wait_s)
        if fallback is None:
            self.consecutive_fallbacks = 0
        else:
            self.fallback_steps += 1
            self.consecutive_fallbacks += 1
            self.last_fallback = fallback

    def rejected_command(self, now: float, reason: str) -> None:
        self.rejected, self.last_rejected = self.rejected + 1, reason
        self._rejects.add(now)

    def checks(self, now: float) -> list[HealthCheck]:
        return [self._stepping(now),
                _rejects_check(self.config, self._rejects.count(now), self.rejected,
                               self.last_rejected)]

    def _stepping(self, now: float) -> HealthCheck:
        cfg = self.config
        rate = self._steps.rate(now)
        waiting = (now - self._waiting_since if self._waiting_since is not None
                   and self.mode == "lockstep" else math.nan)
        levels = {"fallbacks": level_above(self.consecutive_fallbacks, cfg.fallback_warn_steps,
                                           cfg.fallback_error_steps)}
        if self.mode == "lockstep":
            levels["wait"] = level_above(waiting, cfg.command_wait_warn_s,
                                         cfg.command_wait_error_s)
        elif math.isfinite(rate):
            levels["rate"] = level_below(rate / self.target_rate_hz, cfg.rate_warn_fraction,
                                         cfg.rate_error_fraction)
        level = worst(levels.values())
        parts = [f"{self.steps} steps"]
        if levels.get("wait", OK) != OK:
            parts.append(f"waiting {waiting:.1f} s for the command")
        if levels.get("rate", OK) != OK:
            parts.append(f"{rate:.2f} steps/s of a {self.target_rate_hz:.2f} target")
        if self.consecutive_fallbacks:
            parts.append(f"simulator fallback for {self.consecutive_fallbacks} steps: "
                         f"{self.last_fallback}")
        return HealthCheck("stepping", level, "; ".join(parts), (
            ("mode", self.mode), ("steps", str(self.steps)),
            ("step_rate_hz", fmt(rate)), ("target_rate_hz", fmt(self.target_rate_hz)),
            ("command_wait_s", fmt(waiting, 3)), ("last_command_wait_s", fmt(self.last_wait_s, 3)),
            ("command_wait_max_s", fmt(self._waits.max(now), 3)),
            ("fallback_steps", str(self.fallback_steps)),
            ("consecutive_fallbacks", str(self.consecutive_fallbacks)),
            ("last_fallback", self.last_fallback), ("stale_commands", str(self.stale))))
