"""TrafficState messages in, the core :class:`~iann_mppi_ros.core.observation.Observation` out:
per-vehicle histories on the predictor's period, built from the messages' stamps (padded
exactly like the simulator's own observation)."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from iann_mppi_msgs.msg import TrafficState

from iann_mppi_ros.core.observation import Observation, RoadGeometry, padded_history
from iann_mppi_ros.ros.inputs import (
    RESTART_AFTER_DISORDERED,
    MessageRejected,
    is_valid_stamp,
    stamp_to_seconds,
    validate_traffic_state,
)

# A stamp within this of a history row's time is that row's sample, taken as is: stamps are
# whole nanoseconds, and the simulator's k * dt carries a nanosecond of rounding.
STAMP_MATCH_S = 1e-6
# States may come up to this fraction of dt later than the history period: publishers' timers
# and transports jitter by a few milliseconds (3 % of 0.3 s at 10 ms), a dropped message
# doubles the gap. Interpolating across a gap of 1.1 dt misses at most a g^2 / 8 = 7 mm of
# curvature at 0.5 m/s^2; a longer gap would give the predictor motion it was never shown.
MAX_GAP_FRACTION = 0.1


def _wrapped(angle: float) -> float:
    """``angle`` [rad] wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def interpolated_row(a: np.ndarray, b: np.ndarray, w: float) -> np.ndarray:
    """The state ``[x, y, yaw, v]`` a fraction ``w`` of the way from ``a`` to ``b``: linear in
    x, y and v, along the shorter turn in yaw."""
    out = a + w * (b - a)
    out[2] = a[2] + w * _wrapped(b[2] - a[2])
    return out


class TrafficHistory:
    """Per-vehicle histories (keyed by id) from consecutive TrafficState messages, at the
    predictor's period ``dt`` by their header stamps.

    ``observation()`` gives each vehicle ``history_steps`` rows at the times ``t - i dt`` (t: the
    latest stamp): a state whose stamp is one of those times (within ``STAMP_MATCH_S``) is that
    row as it is, any other row is interpolated linearly between the two states around it
    (yaw along the shorter turn). So a stream at the period (the simulator's: one state per
    dt) gives exactly its states, and a faster one (10 Hz perception for a 0.3 s planner) is
    resampled to the period; rows older than a vehicle's first state are padded like the
    simulator does (its oldest row extrapolated backwards at its own speed and heading), so
    the planner and the predictors see the same input as in the headless loop. A state more
    than ``(1 + MAX_GAP_FRACTION) dt`` after the previous one that arrived (a slower stream, a
    dropped message) is rejected, since rows in the gap would be made up, and the history
    restarts from it (it is kept, unplanned, as the first state of the new stretch; ``gaps``
    counts them). States that arrived in time but could not be used (rejected for their
    content here, or passed to :meth:`arrived` by a node that could not use them) leave a hole
    instead: the next usable state restarts the history and is accepted (``restarts`` counts
    them, ``restarted`` says so for the latest). A later step with the stamp of the latest
    state replaces it (the same instant).

    Step 0 after a later step starts a new episode (everything is forgotten; the simulator
    numbers every episode from 0); any other step that goes back is rejected, as is a later
    step with an older stamp, until ``RESTART_AFTER_DISORDERED`` such messages in a row start a
    new episode. The same step again replaces the latest entry (a re-sent message); a jump
    forward in steps is accepted when the stamps are in time. With ``frame_id`` set, a message
    in another frame is rejected. Vehicles missing from the latest message leave the
    observation and lose their history.
    """

    def __init__(self, history_steps: int = 8, dt: float = 0.3, max_vehicles: int = 64,
                 frame_id: str | None = None) -> None:
        if history_steps < 1 or dt <= 0.0 or max_vehicles < 0:
            raise ValueError("history_steps >= 1, dt > 0 and max_vehicles >= 0 are required")
        self.history_steps = history_steps
        self.dt = dt
        self.max_gap_s = (1.0 + MAX_GAP_FRACTION) * dt
        self.max_vehicles = max_vehicles
        self.frame_id = frame_id
        self.episodes = 0  # resets seen (new episodes after the first)
        self.gaps = 0  # states rejected for coming too late after the previous one
        self.restarts = 0  # histories restarted after a hole of unusable states
        self.restarted = False  # the latest accepted state restarted the history
        self._disorder = 0  # out-of-order messages in a row
        self.reset()

    def reset(self) -> None:
        self.last_step: int | None = None
        self.stamp_s = math.nan
        self._arrived_s = -math.inf  # stamp of the latest state that arrived, used or not
        # The states kept, oldest first: their stamps, the ego's rows and each vehicle's rows
        # (a vehicle's are those of the latest len(rows) stamps: it is in every message since
        # it appeared).
        self._stamps: deque[float] = deque()
        self._ego: deque[np.ndarray] = deque()
        self._ego_size = (0.0, 0.0)
        self._vehicles: dict[int, deque[np.ndarray]] = {}
        self._order: list[int] = []
        self._sizes = np.zeros((0, 2))

    def __len__(self) -> int:
        """The states kept (those the history rows are taken from)."""
        return len(self._ego)

    @property
    def ego_speed(self) -> float | None:
        """The ego's speed in the latest accepted state (None before the first)."""
        return float(self._ego[-1][3]) if self._ego else None

    @property
    def ego_lateral_position(self) -> float | None:
        """The ego's y (road frame) in the latest accepted state (None before the first)."""
        return float(self._ego[-1][1]) if self._ego else None

    def add(self, msg: TrafficState, road: RoadGeometry | None = None) -> bool:
        """Validate and append ``msg``; True when it started a new episode.

        Raises MessageRejected (history unchanged) for NaN/inf, absurd values, non-positive
        sizes, duplicate ids, lane indices outside ``road``, more than ``max_vehicles``, or
        disordered steps and stamps; and, with the history restarted from ``msg``, for a state
        that comes more than ``max_gap_s`` after the previous one (see the class doc).
        """
        try:
            rows = validate_traffic_state(
                msg, self.max_vehicles, None if road is None else len(road.lane_centers_y))
        except MessageRejected:
            self.arrived(msg)  # its slot is a hole in the history, not a slower stream
            raise
        step, stamp = int(msg.step), msg.header.stamp
        if self.frame_id is not None and msg.header.frame_id != self.frame_id:
            raise MessageRejected(f"TrafficState frame_id '{msg.header.frame_id[:64]}' is not "
                                  f"'{self.frame_id}'")
        if not is_valid_stamp(stamp):
            raise MessageRejected(f"TrafficState stamp {stamp.sec}.{stamp.nanosec} is invalid")
        stamp_s = stamp_to_seconds(stamp)
        disorder = ""
        if self.last_step is not None and step < self.last_step and step != 0:
            disorder = (f"TrafficState step {step} after step {self.last_step}: steps only go "
                        "back to 0, at a new episode")
        elif self.last_step is not None and step > self.last_step and stamp_s < self.stamp_s:
            disorder = (f"TrafficState stamp {stamp_s:.9f} s of step {step} is older than the "
                        f"last one ({self.stamp_s:.9f} s)")
        if disorder:
            # One stray message is refused; a stream that keeps disagreeing with the history
            # (a restarted publisher, or a stray message that was accepted) is a new episode,
            # so nothing can lock the node out for the rest of an episode.
            self._disorder += 1
            if self._disorder < RESTART_AFTER_DISORDERED:
                raise MessageRejected(f"{disorder} ({self._disorder} in a row; "
                                      f"{RESTART_AFTER_DISORDERED} start a new episode)")
        self._disorder = 0
        new_episode = self.last_step is not None and (bool(disorder) or step < self.last_step)
        if new_episode:
            self.reset()
            self.episodes += 1
        # The state this one follows: the latest, or the one before a state it replaces (the
        # same step re-sent, or a state of the same instant).
        replaces = bool(self._stamps) and (step == self.last_step
                                           or stamp_s == self._stamps[-1])
        previous = self._stamps[-2 if replaces else -1] if len(self._stamps) > replaces else None
        if previous is not None and stamp_s <= previous:  # only a replacing state can be
            raise MessageRejected(f"TrafficState stamp {stamp_s:.9f} s of step {step} is not "
                                  f"newer than the state before it ({previous:.9f} s)")
        arrived = max(self._arrived_s, -math.inf if previous is None else previous)
        self._arrived_s = max(self._arrived_s, stamp_s)
        gap = stamp_s - arrived
        if previous is not None and gap > self.max_gap_s:
            self.reset()
            self.gaps += 1
            self.restarted = True
            self._append(step, stamp_s, rows, msg)
            raise MessageRejected(
                f"TrafficState step {step} comes {gap:.3f} s after the previous state, more "
                f"than the {self.dt} s history period allows ({self.max_gap_s:.3f} s): a "
                "slower or interrupted stream; its history restarts from this state")
        self.restarted = previous is not None and stamp_s - previous > self.max_gap_s
        if self.restarted:  # states in between arrived but were unusable: a hole
            self.reset()
            self.restarts += 1
        elif replaces:
            self._drop_latest()
        self._append(step, stamp_s, rows, msg)
        return new_episode

    def arrived(self, msg: TrafficState) -> None:
        """Note a state that came but is not added (rejected for its content, or a node could
        not use it, e.g. no odometry for it): the stream was on time, so the next usable
        state restarts the history rather than being refused as a slower stream. Only a
        state in this frame, with a valid stamp not older than the latest, counts."""
        stamp = msg.header.stamp
        if (self.frame_id is not None and msg.header.frame_id != self.frame_id
                or not is_valid_stamp(stamp)):
            return
        stamp_s = stamp_to_seconds(stamp)
        if not self._stamps or stamp_s >= self._stamps[-1]:
            self._arrived_s = max(self._arrived_s, stamp_s)

    def _append(self, step: int, stamp_s: float, rows: np.ndarray, msg: TrafficState) -> None:
        self.last_step = step
        self.stamp_s = stamp_s
        self._stamps.append(stamp_s)
        self._ego.append(rows[0, :4].copy())
        self._ego_size = (float(rows[0, 4]), float(rows[0, 5]))
        order = [int(v.id) for v in msg.vehicles]
        for vid, row in zip(order, rows[1:], strict=True):
            if vid not in self._vehicles:
                self._vehicles[vid] = deque()
            self._vehicles[vid].append(row[:4].copy())
        for vid in set(self._vehicles) - set(order):
            del self._vehicles[vid]
        self._order = order
        self._sizes = rows[1:, 4:].copy()
        # Forget the states no row needs: all before the last one at or before the oldest
        # row's time (the earlier end of its interpolation).
        oldest = stamp_s - (self.history_steps - 1) * self.dt + STAMP_MATCH_S
        stamps = self._stamps
        while len(stamps) >= 2 and stamps[1] <= oldest:
            stamps.popleft()
            self._ego.popleft()
        for history in self._vehicles.values():
            while len(history) > len(stamps):
                history.popleft()

    def _drop_latest(self) -> None:
        self._stamps.pop()
        self._ego.pop()
        for history in self._vehicles.values():
            history.pop()
        for vid in [vid for vid, history in self._vehicles.items() if not history]:
            del self._vehicles[vid]

    def _row_sources(self) -> list[tuple[int, int, float]]:
        """For each history row that lies within the states kept, newest first: ``(i, j, w)``,
        the row is state i (``w`` 0, ``j`` = i) or a fraction ``w`` of the way from state i
        to state j = i + 1 (indices into the kept states, oldest first)."""
        stamps = self._stamps
        latest = len(stamps) - 1
        sources = []
        i = latest
        for k in range(self.history_steps):
            t = stamps[latest] - k * self.dt
            while i > 0 and stamps[i] > t + STAMP_MATCH_S:
                i -= 1
            if abs(stamps[i] - t) <= STAMP_MATCH_S:
                sources.append((i, i, 0.0))
            elif stamps[i] < t:
                sources.append((i, i + 1, (t - stamps[i]) / (stamps[i + 1] - stamps[i])))
            else:
                break  # older than the first state kept: padded
        return sources

    def _rows(self, states: deque[np.ndarray], sources: list[tuple[int, int, float]] | None
              ) -> np.ndarray:
        """``history_steps`` rows of one vehicle's ``states`` (the latest len(states) kept);
        ``sources`` None: every state kept is a row (a stream at the period)."""
        if sources is None:
            return padded_history(list(states), self.history_steps, self.dt)
        offset = len(self._stamps) - len(states)
        rows = []
        for i, j, w in sources:
            if i < offset:
                break  # before this vehicle appeared: padded
            rows.append(states[i - offset] if i == j else
                        interpolated_row(states[i - offset], states[j - offset], w))
        return padded_history(rows[::-1], self.history_steps, self.dt)

    def observation(self, road: RoadGeometry, reference_speed: float | None) -> Observation:
        """The observation at the latest step (ValueError before the first message);
        ``reference_speed`` None: not known (the planner's configured one applies)."""
        if self.last_step is None:
            raise ValueError("no TrafficState received yet")
        length = self.history_steps
        n = len(self._order)
        sources: list[tuple[int, int, float]] | None = self._row_sources()
        if len(sources) == len(self._stamps) and all(w == 0.0 for _, _, w in sources):
            sources = None  # each state kept is its row, as they come: no lookup per row
        vehicle_history = (
            np.stack([self._rows(self._vehicles[vid], sources) for vid in self._order])
            if n else np.zeros((0, length, 4)))
        return Observation(
            time=self.stamp_s,
            step=self.last_step,
            dt=self.dt,
            ego_history=self._rows(self._ego, sources),
            vehicle_ids=np.asarray(self._order, dtype=np.int64),
            vehicle_history=vehicle_history,
            vehicle_size=self._sizes.copy(),
            road=road,
            reference_speed=reference_speed,
            ego_size=self._ego_size,
        )
