"""planner_node's input gating (ros/input_gate.py) without ROS: every transition, on values.

Time is the ``now`` argument, so no test sleeps or depends on how fast it runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from iann_mppi_ros.ros.input_gate import (
    DropOdometry,
    Fallback,
    GateSettings,
    InputGate,
    Plan,
    Release,
)

ROOT = Path(__file__).resolve().parents[1]


def settings(mode: str = "lockstep", odometry: bool = False, **limits: float) -> GateSettings:
    values = {"input_timeout_s": 10.0, "state_timeout_s": 1.0, "odometry_max_age_s": 0.5,
              "odometry_max_future_s": 1.0, **limits}
    return GateSettings(mode, odometry, **values)  # type: ignore[arg-type]


def test_imports_without_rclpy() -> None:
    code = ("import sys, iann_mppi_ros.ros.input_gate\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'iann_mppi_msgs', 'builtin_interfaces')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


# -- lockstep, road from the topic ---------------------------------------------------------------
def test_lockstep_with_the_road_plans_each_accepted_state_at_once() -> None:
    gate = InputGate(settings(), has_road=True)
    assert gate.arrived("s0", 0, 0.0, None, now=1.0) == (True, [])
    assert gate.accepted(0, "t0", now=1.0) == [Plan(0, "t0")]
    assert gate.accepted(1, "t1", now=1.3) == [Plan(1, "t1")]
    assert gate.last_step == 1
    assert gate.watchdog(now=100.0) == [] and gate.tick(now=100.0) == []


def test_lockstep_state_before_the_road_waits_for_it_however_long_below_the_limit() -> None:
    gate = InputGate(settings(input_timeout_s=10.0))
    gate.arrived("s0", 0, 0.0, None, now=0.0)
    assert gate.accepted(0, "t0", now=0.0) == []
    assert gate.watchdog(now=9.9) == []  # a liveness limit only: no fallback before it
    assert gate.road_arrived() == [Plan(0, "t0")]
    assert gate.road_arrived() == []  # answered once
    assert gate.accepted(1, "t1", now=10.0) == [Plan(1, "t1")]


def test_lockstep_road_wait_ends_with_the_invalid_input_fallback_after_the_limit() -> None:
    gate = InputGate(settings(input_timeout_s=0.2))
    gate.accepted(3, "t3", now=5.0)
    assert gate.watchdog(now=5.19) == []
    assert gate.watchdog(now=5.25) == [Fallback(3, "invalid", "no road_geometry received")]
    assert gate.watchdog(now=50.0) == [] and gate.road_arrived() == []


# -- realtime ------------------------------------------------------------------------------------
def test_realtime_plans_the_latest_accepted_state_once_per_tick() -> None:
    gate = InputGate(settings("realtime"), has_road=True)
    assert gate.tick(now=0.0) == []  # nothing came yet: nothing to command
    gate.arrived("s0", 0, 0.0, None, now=1.0)
    assert gate.accepted(0, "t0", now=1.0) == []
    gate.arrived("s1", 1, 0.3, None, now=1.1)
    gate.accepted(1, "t1", now=1.1)
    assert gate.tick(now=1.2) == [Plan(1, "t1")]  # the latest one only
    assert gate.tick(now=1.3) == []  # no new state since the last plan


def test_realtime_without_a_state_for_the_timeout_gives_the_stale_fallback_each_tick() -> None:
    gate = InputGate(settings("realtime", state_timeout_s=1.0), has_road=True)
    gate.arrived("s4", 4, 1.2, None, now=10.0)
    gate.accepted(4, "t4", now=10.0)
    assert gate.tick(now=11.5) == [Fallback(4, "stale", "no traffic_state for 1.50 s")]
    assert gate.tick(now=12.0) == [Fallback(4, "stale", "no traffic_state for 2.00 s")]
    gate.arrived("s5", 5, 1.5, None, now=12.1)  # it recovers with the next state
    gate.accepted(5, "t5", now=12.1)
    assert gate.tick(now=12.2) == [Plan(5, "t5")]


def test_realtime_state_without_a_road_gets_the_invalid_input_fallback() -> None:
    gate = InputGate(settings("realtime"))
    gate.arrived("s0", 0, 0.0, None, now=0.0)
    gate.accepted(0, "t0", now=0.0)
    assert gate.tick(now=0.1) == [Fallback(0, "invalid", "no road_geometry received")]
    gate.road_arrived()
    gate.accepted(1, "t1", now=0.2)
    assert gate.tick(now=0.3) == [Plan(1, "t1")]


# -- odometry input --------------------------------------------------------------------------------
def test_lockstep_odometry_state_waits_for_its_odometry_then_is_released() -> None:
    gate = InputGate(settings(odometry=True), has_road=True)
    assert gate.arrived("s0", 0, 2.0, 1.7, now=0.0) == (False, [])  # odometry older: wait
    assert gate.odometry_accepted(1.9) == []  # still older than the state
    assert gate.odometry_accepted(2.0) == [Release("s0")]
    assert gate.odometry_accepted(2.3) == []  # released once
    assert gate.arrived("s0", 0, 2.0, 2.0, now=0.1) == (True, [])  # processed again: goes on


def test_lockstep_odometry_wait_superseded_by_the_next_state_is_answered() -> None:
    gate = InputGate(settings(odometry=True), has_road=True)
    gate.arrived("s0", 0, 2.0, None, now=0.0)
    use, actions = gate.arrived("s1", 1, 2.3, None, now=0.3)
    assert not use
    assert actions == [Fallback(0, "invalid", "no ego_odom for this state's stamp")]
    assert gate.odometry_accepted(2.3) == [Release("s1")]


def test_lockstep_odometry_wait_ends_after_the_limit() -> None:
    gate = InputGate(settings(odometry=True, input_timeout_s=0.5), has_road=True)
    gate.arrived("s7", 7, 2.1, None, now=3.0)
    assert gate.watchdog(now=3.5) == []
    assert gate.watchdog(now=3.6) == [
        Fallback(7, "invalid", "no ego_odom for this state's stamp within 0.5 s")]
    assert gate.odometry_accepted(2.1) == []


def test_lockstep_rejected_odometry_answers_its_waiting_state_and_a_later_one_at_once() -> None:
    gate = InputGate(settings(odometry=True), has_road=True)
    gate.arrived("s0", 0, 2.0, 1.7, now=0.0)
    assert gate.odometry_rejected(1.9, "too early") == []  # not this state's odometry
    assert gate.odometry_rejected(2.0, "NaN pose") == [
        Fallback(0, "invalid", "rejected ego_odom for this state's stamp: NaN pose")]
    # A state arriving after its odometry was rejected: answered at once, not held.
    gate.odometry_rejected(2.6, "NaN twist")
    assert gate.arrived("s2", 2, 2.6, 1.7, now=0.6) == (False, [
        Fallback(2, "invalid", "rejected ego_odom for this state's stamp: NaN twist")])
    # An accepted odometry clears the refusal: the next state waits again.
    assert gate.odometry_accepted(2.7) == []
    assert gate.arrived("s3", 3, 2.9, 2.7, now=0.9) == (False, [])


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_odometry_too_far_ahead_is_rejected_and_dropped(mode: str) -> None:
    gate = InputGate(settings(mode, odometry=True, odometry_max_future_s=1.0), has_road=True)
    use, actions = gate.arrived("s0", 0, 2.0, 3.5, now=0.0)
    assert not use
    assert actions[0] == DropOdometry()
    fallback = actions[1]
    assert isinstance(fallback, Fallback) and fallback.rejected and fallback.kind == "invalid"
    assert "1.500 s ahead" in fallback.text and "dropped" in fallback.text
    assert gate.arrived("s0", 0, 2.0, 3.0, now=0.0) == (True, [])  # 1.0 ahead: allowed


def test_realtime_odometry_none_or_too_old_gives_the_stale_fallback() -> None:
    gate = InputGate(settings("realtime", odometry=True, odometry_max_age_s=0.5), has_road=True)
    assert gate.arrived("s0", 0, 2.0, None, now=0.0) == (False, [
        Fallback(0, "stale", "no valid ego_odom held")])
    use, actions = gate.arrived("s1", 1, 2.3, 1.7, now=0.3)
    assert not use and len(actions) == 1 and actions[0].kind == "stale"
    assert "0.600 s older" in actions[0].text
    assert gate.arrived("s2", 2, 2.6, 2.1, now=0.6) == (True, [])  # 0.5 s old: used
    assert gate.last_state_time == 0.6  # every arrival counts as a state for the timeout


# -- stopping --------------------------------------------------------------------------------------
def test_stop_ends_commanding_with_one_braking_fallback_for_the_latest_step() -> None:
    gate = InputGate(settings("realtime"), has_road=True)
    assert gate.stop("deactivated") == []  # nothing came: nothing to stop
    gate.arrived("s4", 4, 1.2, None, now=1.0)
    gate.accepted(4, "t4", now=1.0)
    assert gate.stop("deactivated") == [Fallback(4, "stale", "deactivated")]
    assert gate.tick(now=100.0) == []  # not even the stale fallback: the node stopped
    gate.arrived("s5", 5, 1.5, None, now=101.0)  # active again: it plans again
    gate.accepted(5, "t5", now=101.0)
    assert gate.tick(now=101.1) == [Plan(5, "t5")]


def test_stop_answers_every_held_state_instead() -> None:
    gate = InputGate(settings(), has_road=False)
    gate.arrived("s2", 2, 0.6, None, now=0.0)
    gate.accepted(2, "t2", now=0.0)
    assert gate.stop("deactivated") == [Fallback(2, "stale", "deactivated")]
    assert gate.watchdog(now=100.0) == [] and gate.road_arrived() == []

    odometry = InputGate(settings(odometry=True), has_road=True)
    odometry.arrived("s6", 6, 1.8, None, now=0.0)
    assert odometry.stop("deactivated") == [Fallback(6, "stale", "deactivated")]
    assert odometry.odometry_accepted(1.8) == []
