"""When planner_node plans and what it commands otherwise: its input gating as a state machine.

No ROS here (importable without rclpy): the node feeds events in (a TrafficState arrived, was
accepted, an odometry was accepted or rejected, the road came, a watchdog or realtime tick, the
node stops) with the monotonic time ``now``, and carries out the actions that come back, in
order: :class:`Plan` a step, answer one with a :class:`Fallback`, :class:`DropOdometry`, or
:class:`Release` a held state to be processed again. Messages and stamps are opaque here; only
``stamp_s`` (seconds) is compared.

Modes (planner_node's ``node.mode``):

- ``lockstep``: each accepted state is planned at once, or held until the road comes (only
  ``input_timeout_s`` ends the wait, with the invalid-input fallback). With odometry input a
  state also waits for an odometry at least as new as its stamp, for as long; one superseded by
  the next state before that, or whose odometry was rejected, is answered by the fallback.
- ``realtime``: an accepted state is planned on the next tick; a tick with no state for
  ``state_timeout_s`` answers the latest step with the stale-state fallback. With odometry
  input the latest odometry is used as it is: none held, or one older than
  ``odometry_max_age_s``, gives the stale-state fallback.

Either mode: an odometry more than ``odometry_max_future_s`` ahead of its state is rejected
(counted) and dropped. :meth:`InputGate.stop` answers every held state and ends commanding with
one braking fallback.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

FallbackKind = Literal["stale", "invalid"]


@dataclass(frozen=True)
class Plan:
    """Plan step ``step`` (its state's header stamp ``stamp``) and publish the command."""

    step: int
    stamp: Any


@dataclass(frozen=True)
class Fallback:
    """Answer ``step`` with the braking fallback; ``rejected``: an input was refused (counted)."""

    step: int
    kind: FallbackKind
    text: str
    rejected: bool = False


@dataclass(frozen=True)
class DropOdometry:
    """Forget the latest odometry (refused when matched to a state)."""


@dataclass(frozen=True)
class Release:
    """A state that waited for its odometry can go on: process it again as if it arrived now."""

    state: Any


Action = Plan | Fallback | DropOdometry | Release


@dataclass(frozen=True)
class GateSettings:
    mode: Literal["lockstep", "realtime"]
    odometry_input: bool
    input_timeout_s: float  # lockstep: the wait for the road or the odometry
    state_timeout_s: float  # realtime: a state older than this is stale
    odometry_max_age_s: float
    odometry_max_future_s: float


@dataclass
class _Held:
    step: int
    stamp: Any
    stamp_s: float
    since: float  # monotonic time it started waiting
    state: Any = None


class InputGate:
    """See the module docstring. ``last_step`` is the latest accepted step (0 before any)."""

    def __init__(self, settings: GateSettings, has_road: bool = False) -> None:
        self.settings = settings
        self.has_road = has_road
        self.last_step = 0
        self.last_state_time: float | None = None  # when the latest state arrived
        self.fresh: tuple[int, Any] | None = None  # realtime: accepted, not yet planned
        self.road_wait: _Held | None = None  # lockstep: an accepted state waiting for the road
        self.odometry_wait: _Held | None = None  # lockstep: a state waiting for its odometry
        self.odometry_refused: tuple[float, str] | None = None  # latest rejected (stamp, why)

    @property
    def lockstep(self) -> bool:
        return self.settings.mode == "lockstep"

    # -- a state ---------------------------------------------------------------------------------
    def arrived(self, state: Any, step: int, stamp_s: float, odometry_stamp_s: float | None,
                now: float) -> tuple[bool, list[Action]]:
        """A TrafficState came. Returns whether to go on with it (with odometry input: with the
        latest odometry as its ego) and what to do now."""
        self.last_state_time = now
        if not self.settings.odometry_input:
            return True, []
        s = self.settings
        if self.lockstep and (odometry_stamp_s is None or odometry_stamp_s < stamp_s):
            refused = self._refused(step, stamp_s)
            if refused is not None:
                return False, [refused]
            actions: list[Action] = []
            held = self.odometry_wait
            if held is not None:  # superseded before its odometry came
                actions.append(Fallback(held.step, "invalid", "no ego_odom for this state's stamp"))
            self.odometry_wait = _Held(step, None, stamp_s, now, state)
            return False, actions
        if odometry_stamp_s is None:
            return False, [Fallback(step, "stale", "no valid ego_odom held")]
        ahead = odometry_stamp_s - stamp_s
        if ahead > s.odometry_max_future_s:
            return False, [DropOdometry(), Fallback(
                step, "invalid", f"the latest ego_odom (stamp {odometry_stamp_s:.3f} s) is "
                f"{ahead:.3f} s ahead of the traffic_state (odometry_max_future_s "
                f"{s.odometry_max_future_s}); dropped", rejected=True)]
        if -ahead > s.odometry_max_age_s:
            return False, [Fallback(step, "stale", f"the latest ego_odom is {-ahead:.3f} s older "
                                    f"than the traffic_state (odometry_max_age_s "
                                    f"{s.odometry_max_age_s})")]
        return True, []

    def accepted(self, step: int, stamp: Any, now: float) -> list[Action]:
        """The state of ``step`` passed validation and is in the history."""
        self.last_step = step
        if not self.lockstep:
            self.fresh = (step, stamp)
            return []
        if not self.has_road:
            self.road_wait = _Held(step, stamp, 0.0, now)
            return []
        return [Plan(step, stamp)]

    # -- the road and the odometry ---------------------------------------------------------------
    def road_arrived(self) -> list[Action]:
        self.has_road = True
        held, self.road_wait = self.road_wait, None
        return [] if held is None else [Plan(held.step, held.stamp)]

    def odometry_accepted(self, stamp_s: float) -> list[Action]:
        self.odometry_refused = None
        held = self.odometry_wait
        if held is None or stamp_s < held.stamp_s:
            return []
        self.odometry_wait = None
        return [Release(held.state)]

    def odometry_rejected(self, stamp_s: float, reason: str) -> list[Action]:
        """An odometry with a readable stamp was refused: the state waiting for it (one stamped
        at or before it) is answered now, with the reason."""
        self.odometry_refused = (stamp_s, reason)
        held = self.odometry_wait
        if held is None:
            return []
        refused = self._refused(held.step, held.stamp_s)
        if refused is None:
            return []
        self.odometry_wait = None
        return [refused]

    def _refused(self, step: int, stamp_s: float) -> Fallback | None:
        refused = self.odometry_refused
        if refused is None or refused[0] < stamp_s:
            return None
        return Fallback(step, "invalid", f"rejected ego_odom for this state's stamp: {refused[1]}")

    # -- time ------------------------------------------------------------------------------------
    def watchdog(self, now: float) -> list[Action]:
        """Lockstep: the liveness limit of a state held for its odometry or the road."""
        limit = self.settings.input_timeout_s
        actions: list[Action] = []
        held = self.odometry_wait
        if held is not None and now - held.since > limit:
            self.odometry_wait = None
            actions.append(Fallback(held.step, "invalid",
                                    f"no ego_odom for this state's stamp within {limit} s"))
        held = self.road_wait
        if held is not None and now - held.since > limit:
            self.road_wait = None
            actions.append(Fallback(held.step, "invalid", "no road_geometry received"))
        return actions

    def tick(self, now: float) -> list[Action]:
        """Realtime: the planning timer fired (lockstep plans on arrival and has none)."""
        if self.lockstep or self.last_state_time is None:
            return []  # nothing to command yet
        age = now - self.last_state_time
        if age > self.settings.state_timeout_s:
            self.fresh = None
            return [Fallback(self.last_step, "stale", f"no traffic_state for {age:.2f} s")]
        if self.fresh is None:
            return []
        (step, stamp), self.fresh = self.fresh, None
        if not self.has_road:
            return [Fallback(step, "invalid", "no road_geometry received")]
        return [Plan(step, stamp)]

    # -- stopping --------------------------------------------------------------------------------
    def stop(self, reason: str) -> list[Action]:
        """The node stops commanding: every held state is answered by the fallback and, when no
        state was held but one had come, the latest step gets one last braking command. After
        this nothing is held and a tick commands nothing until a new state arrives."""
        held = [h for h in (self.odometry_wait, self.road_wait) if h is not None]
        actions: list[Action] = [Fallback(h.step, "stale", reason)
                                 for h in sorted(held, key=lambda h: h.step)]
        if not held and self.last_state_time is not None:
            actions.append(Fallback(self.last_step, "stale", reason))
        self.odometry_wait = self.road_wait = self.fresh = None
        self.last_state_time = None
        return actions
