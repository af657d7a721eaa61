"""core/health.py: every check at every level from the nodes' counters, the thresholds'
validation, and that the module runs without ROS."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import dataclass, field

import pytest

from iann_mppi_ros.core.config import ConfigError, build_config
from iann_mppi_ros.core.health import (
    ERROR,
    OK,
    WARN,
    EventWindow,
    PlannerHealth,
    PlannerHealthConfig,
    PredictorHealth,
    PredictorHealthConfig,
    PredictorQueue,
    SimHealth,
    SimHealthConfig,
    level_above,
    level_below,
    while_inactive,
)


@dataclass(frozen=True)
class _Wrapper:
    """The thresholds under 'diagnostics', as the nodes' configs hold them."""

    diagnostics: PlannerHealthConfig = field(default_factory=PlannerHealthConfig)


def by_name(checks):
    return {c.name: c for c in checks}


def planner(**config) -> PlannerHealth:
    return PlannerHealth(PlannerHealthConfig(**config), budget_ms=300.0, predictor_name="student")


# -- helpers ---------------------------------------------------------------------------------
def test_levels_and_the_window() -> None:
    assert [level_above(v, 1.0, 2.0) for v in (0.5, 1.0, 1.9, 2.0, math.nan)] == [
        OK, WARN, WARN, ERROR, OK]
    assert [level_below(v, 0.9, 0.5) for v in (1.0, 0.9, 0.89, 0.49)] == [OK, OK, WARN, ERROR]
    window = EventWindow(10.0)
    for t, v in ((0.0, 5.0), (4.0, 1.0), (8.0, 2.0)):
        window.add(t, v)
    assert window.count(8.0) == 3 and window.max(8.0) == 5.0
    assert window.rate(8.0) == pytest.approx(2 / 8.0)
    assert window.count(12.5) == 2 and window.max(12.5) == 2.0  # t = 0 left the window
    assert window.count(30.0) == 0 and math.isnan(window.max(30.0))


# -- planner_node ----------------------------------------------------------------------------
def test_planner_checks_before_any_input_are_ok() -> None:
    checks = by_name(planner().checks(0.0))
    assert list(checks) == ["planning", "fallback", "inputs", "predictor"]
    assert all(c.level == OK for c in checks.values())
    assert "no command yet" in checks["planning"].message


@pytest.mark.parametrize(("solve_ms", "level"), [(100.0, OK), (150.0, WARN), (299.0, WARN),
                                                 (300.0, ERROR), (900.0, ERROR)])
def test_planner_solve_time_against_its_budget(solve_ms, level) -> None:
    health = planner()  # budget 300 ms, warn at 0.5, error at 1.0
    health.solved(1.0, 20.0)
    health.solved(2.0, solve_ms)
    health.command(1, "ok", "")
    check = by_name(health.checks(2.0))["planning"]
    assert check.level == level
    assert check.value("solve_time_ms") == f"{solve_ms:.2f}"
    assert check.value("solve_time_max_ms") == f"{max(20.0, solve_ms):.2f}"
    assert (check.value("solve_warn_ms"), check.value("solve_error_ms")) == ("150.00", "300.00")


def test_planner_braking_fallbacks_warn_then_error_and_recover() -> None:
    health = planner(fallback_error_steps=3)
    health.command(0, "ok", "")
    levels = []
    for step in (1, 2, 3):
        health.command(step, "invalid_input", "rejected input: NaN in vehicle 4")
        levels.append(by_name(health.checks(1.0))["fallback"])
    assert [c.level for c in levels] == [WARN, WARN, ERROR]
    last = levels[-1]
    assert last.value("state") == "invalid_input" and last.value("since_step") == "1"
    assert last.value("consecutive") == "3"
    assert last.value("reason") == "rejected input: NaN in vehicle 4"
    assert last.value("invalid_input_commands") == "3" and last.value("ok_commands") == "1"
    health.command(4, "stale_state", "no traffic_state for 1.2 s")  # another kind: a new run
    assert by_name(health.checks(1.0))["fallback"].level == WARN
    health.command(5, "ok", "")
    fallback = by_name(health.checks(1.0))["fallback"]
    assert fallback.level == OK and fallback.value("consecutive") == "0"
    assert fallback.value("stale_state_commands") == "1"


def test_planner_predictor_fallback_is_a_warning_of_the_fallback_check() -> None:
    health = planner()
    health.command(0, "predictor", "service: did not answer within 100 ms")
    fallback = by_name(health.checks(0.0))["fallback"]
    assert fallback.level == WARN and fallback.value("state") == "predictor"


@pytest.mark.parametrize(("rejects", "level"), [(0, OK), (1, WARN), (9, WARN), (10, ERROR)])
def test_planner_rejected_inputs_within_the_window(rejects, level) -> None:
    health = planner(rejected_warn_count=1, rejected_error_count=10, window_s=10.0)
    for i in range(rejects):
        health.rejected_input(float(i) * 0.1, f"reason {i}")
    check = by_name(health.checks(1.0))["inputs"]
    assert check.level == level
    assert check.value("rejected") == str(rejects)
    assert check.value("last_rejected_reason") == (f"reason {rejects - 1}" if rejects else "")
    # 20 s later they are out of the window: OK again, the total kept
    later = by_name(health.checks(21.0))["inputs"]
    assert later.level == OK and later.value("rejected") == str(rejects)


def test_planner_incompatible_qos_input_is_an_error_naming_the_key() -> None:
    health = planner()
    health.incompatible_qos["traffic_state"] = ("set qos.traffic_state.reliability: best_effort "
                                                "or change the peer")
    check = by_name(health.checks(0.0))["inputs"]
    assert check.level == ERROR
    assert "qos.traffic_state.reliability: best_effort" in check.message
    assert check.value("incompatible_qos") == "traffic_state"


@pytest.mark.parametrize(("answer_ms", "level"), [(10.0, OK), (50.0, WARN), (100.0, ERROR)])
def test_planner_predictor_answer_time(answer_ms, level) -> None:
    health = planner()
    health.predicted(1.0, None, answer_ms)
    check = by_name(health.checks(1.0))["predictor"]
    assert check.level == level and check.value("answer_time_ms") == f"{answer_ms:.2f}"


def test_planner_predictor_failure_is_an_error_then_a_warning_while_recent() -> None:
    health = planner(window_s=10.0)
    health.predicted(1.0, None, 12.0)
    health.predicted(2.0, "service: service 'predict_batch' is not available", math.nan, 1)
    failed = by_name(health.checks(2.0))["predictor"]
    assert failed.level == ERROR and "not available" in failed.message
    assert (failed.value("failures"), failed.value("timeouts")) == ("1", "1")
    health.predicted(3.0, None, 12.0)  # answered again, the failure still in the window
    assert by_name(health.checks(3.0))["predictor"].level == WARN
    recovered = by_name(health.checks(12.5))["predictor"]  # the failure left the window
    assert recovered.level == OK and recovered.value("failures_recent") == "0"
    assert recovered.value("answer_time_max_ms") == "12.00"
    assert by_name(health.checks(14.0))["predictor"].value("answer_time_max_ms") == "nan"


def test_planner_thresholds_are_validated_by_key() -> None:
    with pytest.raises(ConfigError, match="'solve_error_fraction': must be >= "
                                          "solve_warn_fraction"):
        PlannerHealthConfig(solve_warn_fraction=0.9, solve_error_fraction=0.5)
    with pytest.raises(ConfigError, match="'diagnostics.period_s'"):
        build_config(_Wrapper, {"diagnostics": {"period_s": 0}})
    with pytest.raises(ConfigError, match="'rejected_error_count'"):
        PlannerHealthConfig(rejected_warn_count=5, rejected_error_count=2)
    with pytest.raises(ConfigError, match="'fallback_error_steps'"):
        PlannerHealthConfig(fallback_error_steps=0)


# -- predictor_node --------------------------------------------------------------------------
def predictor(**config) -> PredictorHealth:
    return PredictorHealth(PredictorHealthConfig(**config), model="student")


@pytest.mark.parametrize(("answer_ms", "level"), [(5.0, OK), (60.0, WARN), (150.0, ERROR)])
def test_predictor_answer_time(answer_ms, level) -> None:
    health = predictor()
    health.answered(0.5, None, 3.0)
    health.answered(1.0, None, answer_ms)
    service = by_name(health.checks(1.0, PredictorQueue()))["service"]
    assert service.level == level
    assert service.value("answer_time_max_ms") == f"{max(3.0, answer_ms):.2f}"
    assert service.value("answers_per_s") == "2.00"


@pytest.mark.parametrize(("failures", "level"), [(0, OK), (1, WARN), (3, ERROR)])
def test_predictor_failed_requests_within_the_window(failures, level) -> None:
    health = predictor(failed_warn_count=1, failed_error_count=3)
    health.answered(0.0, None, 5.0)
    for i in range(failures):
        health.answered(0.1 * (i + 1), "no observation for step 7", math.nan)
    service = by_name(health.checks(1.0, PredictorQueue()))["service"]
    assert service.level == level
    assert service.value("failed") == str(failures) and service.value("requests") == str(
        failures + 1)
    if failures:
        assert "no observation for step 7" in service.message


@pytest.mark.parametrize(("pending", "level"), [(0, OK), (1, OK), (2, WARN), (8, ERROR)])
def test_predictor_queue(pending, level) -> None:
    queue = PredictorQueue(pending=pending, other_requests=40, held_requests=12,
                           superseded_requests=3, refused_waits=1, timed_out_waits=2)
    check = by_name(predictor().checks(0.0, queue))["queue"]
    assert check.level == level
    assert dict(check.values) == {"pending": str(pending), "other_requests": "40",
                                  "held_requests": "12", "superseded_requests": "3",
                                  "refused_waits": "1", "timed_out_waits": "2"}


@pytest.mark.parametrize(("rejects", "level"), [(0, OK), (1, WARN), (10, ERROR)])
def test_predictor_rejected_inputs(rejects, level) -> None:
    health = predictor()
    for _ in range(rejects):
        health.rejected_input(0.0, "traffic_state: NaN")
    assert by_name(health.checks(0.0, PredictorQueue()))["inputs"].level == level


def test_predictor_thresholds_are_validated_by_key() -> None:
    with pytest.raises(ConfigError, match="'pending_error'"):
        PredictorHealthConfig(pending_warn=4, pending_error=2)
    with pytest.raises(ConfigError, match="'answer_warn_ms'"):
        PredictorHealthConfig(answer_warn_ms=0.0)


# -- sim_node --------------------------------------------------------------------------------
def lockstep_sim(**config) -> SimHealth:
    return SimHealth(SimHealthConfig(**config), mode="lockstep", target_rate_hz=1 / 0.3)


@pytest.mark.parametrize(("waited_s", "level"), [(0.2, OK), (1.0, WARN), (10.0, ERROR)])
def test_sim_lockstep_wait_for_the_command(waited_s, level) -> None:
    health = lockstep_sim()
    health.published(100.0)
    stepping = by_name(health.checks(100.0 + waited_s))["stepping"]
    assert stepping.level == level
    assert stepping.value("command_wait_s") == f"{waited_s:.3f}"
    health.idle()  # after the last episode nothing is waited for
    assert by_name(health.checks(200.0))["stepping"].level == OK


@pytest.mark.parametrize(("fallbacks", "level"), [(0, OK), (1, WARN), (2, WARN), (3, ERROR)])
def test_sim_consecutive_simulator_fallbacks(fallbacks, level) -> None:
    health = lockstep_sim()
    t = 0.0
    for _ in range(4 - fallbacks):
        health.published(t)
        t += 0.01
        health.stepped(t, None)
    for _ in range(fallbacks):
        health.published(t)
        t += 30.0
        health.stepped(t, "no command within 30.0 s")
    health.published(t)
    stepping = by_name(health.checks(t))["stepping"]
    assert stepping.level == level
    assert stepping.value("consecutive_fallbacks") == str(fallbacks)
    assert stepping.value("steps") == "4"
    assert stepping.value("last_command_wait_s") == ("30.000" if fallbacks else "0.010")


@pytest.mark.parametrize(("period_s", "level"), [(0.3, OK), (0.36, WARN), (0.7, ERROR)])
def test_sim_realtime_step_rate(period_s, level) -> None:
    health = SimHealth(SimHealthConfig(), mode="realtime", target_rate_hz=1 / 0.3)
    for i in range(10):
        health.published(i * period_s - 0.2)
        health.stepped(i * period_s, None)
    stepping = by_name(health.checks(9 * period_s))["stepping"]
    assert stepping.level == level
    assert stepping.value("step_rate_hz") == f"{1 / period_s:.2f}"
    assert stepping.value("last_command_wait_s") == "nan"  # realtime waits for nothing


@pytest.mark.parametrize(("rejects", "level"), [(0, OK), (1, WARN), (10, ERROR)])
def test_sim_rejected_commands(rejects, level) -> None:
    health = lockstep_sim()
    for i in range(rejects):
        health.rejected_command(0.0, f"non-finite command for step {i}")
    assert by_name(health.checks(0.0))["inputs"].level == level


def test_sim_thresholds_are_validated_by_key() -> None:
    with pytest.raises(ConfigError, match="'rate_warn_fraction'"):
        SimHealthConfig(rate_warn_fraction=0.4, rate_error_fraction=0.5)
    with pytest.raises(ConfigError, match="'command_wait_error_s'"):
        SimHealthConfig(command_wait_warn_s=5.0, command_wait_error_s=1.0)


def test_the_checks_run_without_ros() -> None:
    code = ("import sys; sys.modules['rclpy'] = None; sys.modules['diagnostic_msgs'] = None\n"
            "from iann_mppi_ros.core.health import PlannerHealth, PlannerHealthConfig\n"
            "h = PlannerHealth(PlannerHealthConfig(), 300.0, 'cv')\n"
            "h.predicted(0.0, 'down', float('nan'))\n"
            "print([c.level for c in h.checks(0.0)])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[0, 0, 0, 2]"


def test_while_inactive_every_check_warns_with_its_last_message_and_the_state() -> None:
    health = planner()
    health.command(4, "invalid_input", "rejected input: nan")
    for step in (5, 6):
        health.command(step, "invalid_input", "rejected input: nan")
    live = by_name(health.checks(10.0))
    assert live["fallback"].level == ERROR
    inactive = by_name(while_inactive(health.checks(10.0)))
    assert set(inactive) == set(live)  # the same check names: a monitor's entries stay
    for name, check in inactive.items():
        assert check.level == WARN
        assert check.message == f"inactive (deactivated); last: {live[name].message}"
        assert check.values[0] == ("lifecycle_state", "inactive")
        assert check.values[1:] == live[name].values
