"""Training data for the predictors: scripted simulator episodes and recorded bags.

Simulator episodes. The surrounding drivers are the simulator's own (all three behavior
models, cycled); the ego is driven by :class:`ScriptedMergePolicy`, a data-collection policy
that mixes lane keeping, merge attempts of varied timing and aggressiveness, and aborts, so
that the data hold both outcomes of an interaction: target-lane vehicles that yield and ones
that do not. Per episode it draws (from the episode's seed):

- a speed offset to ``v_ref`` (PID on speed), re-drawn when a merge starts, so the ego meets
  different gaps;
- whether it merges at all (``lane_keep_probability`` of episodes only keep the lane), and
  when the first attempt starts;
- per attempt: the lane-change length (aggressiveness: 3.5 to 9 s worth of road at the
  current speed) and the Stanley gain; the steering follows a cubic Hermite path to the
  target lane (``core.spline_prior.HermiteLaneChange``) with the Stanley law, clamped to the
  planner's steering and acceleration bounds;
- whether an attempt steers for the middle of the nearest target-lane gap (speed nudged
  toward it) or ignores the gaps;
- random aborts (back to the source lane on a new Hermite path) a few seconds into an attempt,
  and, for a "cautious" episode, an abort whenever a target-lane vehicle is longitudinally
  close while the ego crosses toward the lane line (a scripted policy without this collides
  in most attempts, and a collision ends the episode); aborted episodes may retry later;
- with ``PolicyMix.push_abort_share`` > 0, that share of the attempts are "push, then abort
  if no yield" (:class:`PushAbortAttempt`): a push toward the lane above the sticky yield's
  lateral-speed threshold, a drawn watch of the follower, a commit if it yields, else a
  turn back (the pushes that get no yield, which the other attempts rarely make).

Bags. ``TrafficState`` messages (``iann_mppi_msgs``) are read with ``rosbags``' AnyReader,
the custom types registered from ``msg_defs/msg/*.msg``; a new episode starts where the step
counter goes back. The road comes from the ``RoadGeometry`` topic when recorded, else the
simulator's default road.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y
from iann_mppi_ros.core.observation import Observation, RoadGeometry
from iann_mppi_ros.core.spline_prior import HermiteLaneChange
from iann_mppi_ros.predictors.dataset import EpisodeTracks
from sim_node.config import BEHAVIORS, SimConfig
from sim_node.world import DATA_POLICY_STREAM, TrafficWorld, episode_stream, road_geometry

STEER_LIMIT = 0.1  # [rad] the planner's bounds, so the data look like planned driving
ACCEL_LIMIT = 0.5  # [m/s^2]
L_F = 1.4  # [m] front axle (Stanley on the front axle, as the spline prior)


@dataclass(frozen=True)
class PushAbortSettings:
    """The "push, then abort if no yield" attempt (:class:`PushAbortAttempt`); ranges are
    ``(low, high)`` of uniform draws, one per attempt."""

    lateral_speed: tuple[float, float] = (0.25, 0.45)  # [m/s] the push (sticky T: 0.2)
    # How long the ego waits for a yield, counted from when its lateral speed has reached
    # 80 % of the push's (the heading takes about a second to build up).
    watch_s: tuple[float, float] = (1.0, 3.0)
    dwell_s: tuple[float, float] = (0.0, 2.0)  # at the staging offset before the push
    commit_lateral_speed: tuple[float, float] = (0.3, 0.6)  # [m/s] into the gap after a yield
    # The push ends this far short of the lane line (centre): closer, the ego's footprint
    # could touch a target-lane driver beside it before the driver has decided anything.
    line_clearance: float = 0.8  # [m] (the turn back overshoots it by about 0.1 m)
    approach_lateral_speed: float = 0.12  # [m/s] to the staging offset: below any push
    yield_deceleration: float = 0.3  # [m/s^2] the follower's seen braking that reads as a yield
    yield_gap_growth: float = 0.5  # [m] or its gap to its own leader grown by this much

    def __post_init__(self) -> None:
        for name in ("lateral_speed", "watch_s", "dwell_s", "commit_lateral_speed"):
            low, high = getattr(self, name)
            if not 0.0 <= low <= high:
                raise ValueError(f"PushAbortSettings.{name}: need 0 <= low <= high, "
                                 f"got {(low, high)}")


def turn_back_overshoot(state: np.ndarray) -> float:
    """How far [m] the ego still drifts sideways when it steers back at the steering bound
    now: its heading unwinds at about ``v tan(bound) / (l_f + l_r)``, so the drift is about
    ``sin(psi) psi (l_f + l_r) / (2 tan(bound))``, whatever the speed."""
    psi = abs(float(state[PSI]))
    return math.sin(psi) * psi * 2.0 * L_F / (2.0 * math.tan(STEER_LIMIT))


class PushAbortAttempt:
    """One merge attempt that pushes and waits for the follower's answer.

    Phases: ``approach`` (to a staging offset in the source lane, laterally slower than any
    push), ``dwell`` (hold there a drawn time), ``push`` (lateral speed toward the target lane
    above the sticky yield's threshold, for the drawn watch time, ending ``line_clearance``
    short of the line), then ``commit`` (into the target lane) if the follower was seen to
    yield, else ``abort`` (back to the source lane centre). The follower is the nearest
    target-lane vehicle behind the ego's centre; a yield is what the ego can observe of it:
    two consecutive steps of braking at ``yield_deceleration`` or more, or its gap to its own
    leader grown by ``yield_gap_growth`` since the push began. ``outcome`` is set once the
    attempt is over: ``committed`` (in the target lane), ``aborted`` (no yield seen) or
    ``gave_up`` (a yield seen, but the vehicle ahead in the target lane still within 1 m of
    the ego's front where the ego would reach the contact band at the line). The push ends
    early where turning back (:func:`turn_back_overshoot`) would carry the ego past the limit.
    """

    def __init__(self, rng: np.random.Generator, road: RoadGeometry, settings: PushAbortSettings,
                 dt: float) -> None:
        self.road = road
        self.settings = settings
        self.dt = dt
        self.source_y = road.lane_centers_y[road.source_lane]
        self.target_y = road.lane_centers_y[road.target_lane]
        self.direction = 1.0 if self.target_y > self.source_y else -1.0
        line = 0.5 * (self.source_y + self.target_y)
        self.limit_y = line - self.direction * settings.line_clearance
        room = abs(self.limit_y - self.source_y)
        watch_s = rng.uniform(*settings.watch_s)
        # Slow enough that the watch (plus about a second of build-up) fits before the limit,
        # but never below the drawn range's low end (then the limit ends the watch early).
        self.push_speed = max(min(rng.uniform(*settings.lateral_speed), room / (watch_s + 1.0)),
                              settings.lateral_speed[0])
        self.watch_steps = max(1, round(watch_s / dt))
        self.dwell_steps = round(rng.uniform(*settings.dwell_s) / dt)
        self.commit_speed = rng.uniform(*settings.commit_lateral_speed)
        # Staged so that the push lasts the watch time before it reaches the limit; never
        # behind the source-lane centre.
        offset = max(0.0, room - self.push_speed * (watch_s + 1.0))
        self.stage_y = self.source_y + self.direction * offset
        self.phase = "approach"
        self.phase_steps = 0
        self.watched_steps = 0  # push steps at (nearly) the push's lateral speed
        self.brake = False  # commit: hold back, the leader-to-be is close
        self.gave_up = False  # a yield was seen, but the leader-to-be was too close
        self.outcome = ""
        self.follower: int | None = None
        self.follower_gap0 = math.nan
        self.braking_steps = 0

    def _set(self, phase: str) -> None:
        self.phase, self.phase_steps = phase, 0

    def lateral_speed(self, obs: Observation) -> float:
        """The lateral speed [m/s] (+ toward larger y) the ego should drive this step."""
        y = float(obs.ego_state[Y])
        d = self.direction
        self.phase_steps += 1
        if self.phase == "approach":
            if abs(y - self.stage_y) < 0.1:
                self._set("dwell")
            return float(np.clip(0.5 * (self.stage_y - y), -self.settings.approach_lateral_speed,
                                 self.settings.approach_lateral_speed))
        if self.phase == "dwell":
            if self.phase_steps > self.dwell_steps:
                self._set("push")
            return 0.5 * (self.stage_y - y)
        if self.phase == "push":
            speed = float(obs.ego_state[V] * math.sin(obs.ego_state[PSI]))
            if self.watched_steps or d * speed >= 0.8 * self.push_speed:
                self.watched_steps += 1
            if self._yield_seen(obs):
                self._set("commit")
            elif (self.watched_steps > self.watch_steps
                  or d * (y - self.limit_y) + turn_back_overshoot(obs.ego_state) >= 0.0):
                self._set("abort")
            else:
                return d * self.push_speed
        if self.phase == "commit":
            # The yield opens the gap behind the ego: it brakes while its leader-to-be is
            # close, and gives up where it would reach the contact band (its centre within
            # 0.5 m of the line: footprints of the two lanes can touch) still that close.
            clearance = self._leader_clearance(obs)
            self.brake = clearance < 1.5
            contact_y = 0.5 * (self.source_y + self.target_y) - 0.5 * d
            # The front footprint circle sits L/3 ahead of the centre, along the heading.
            ego_length = (obs.ego_size or (4.5, 2.0))[0]
            front = d * ego_length / 3.0 * math.sin(float(obs.ego_state[PSI]))
            reach = d * (y - contact_y) + max(front, 0.0) + turn_back_overshoot(obs.ego_state)
            if clearance < 1.0 and reach >= 0.0 and d * (y - contact_y) < 0.0:
                self.brake = False
                self.gave_up = True
                self._set("abort")
                return self.lateral_speed(obs)
            if abs(y - self.target_y) < 0.15:
                self.outcome = "committed"
            return float(np.clip(0.8 * (self.target_y - y), -self.commit_speed,
                                 self.commit_speed))
        if abs(y - self.source_y) < 0.15:
            self.outcome = "gave_up" if self.gave_up else "aborted"
        return float(np.clip(0.6 * (self.source_y - y), -0.4, 0.4))

    def _leader_clearance(self, obs: Observation) -> float:
        """Bumper gap [m] from the ego to the nearest target-lane vehicle ahead of it."""
        ego = obs.ego_state
        now = obs.vehicle_history[:, -1]
        ahead = (np.abs(now[:, Y] - self.target_y) < 0.5 * self.road.lane_width) & (
            now[:, X] > ego[X])
        if not ahead.any():
            return math.inf
        index = np.flatnonzero(ahead)
        half = 0.5 * (obs.vehicle_size[index, 0] + (obs.ego_size or (4.5, 2.0))[0])
        return float(np.min(now[index, X] - ego[X] - half))

    def _yield_seen(self, obs: Observation) -> bool:
        ego = obs.ego_state
        history = obs.vehicle_history  # [N, T, 4]
        now = history[:, -1]
        in_target = np.abs(now[:, Y] - self.target_y) < 0.5 * self.road.lane_width
        behind = in_target & (now[:, X] <= ego[X])
        if not behind.any():
            return False
        index = int(np.flatnonzero(behind)[np.argmax(now[behind, X])])
        ahead = in_target & (now[:, X] > now[index, X])
        gap = (float(np.min(now[ahead, X]) - now[index, X]) if ahead.any() else math.nan)
        follower = int(obs.vehicle_ids[index])
        if follower != self.follower:  # a new follower (the ego drifted along the platoon)
            self.follower, self.follower_gap0, self.braking_steps = follower, gap, 0
        accel = (history[index, -1, 3] - history[index, -2, 3]) / self.dt
        self.braking_steps = self.braking_steps + 1 if (
            accel <= -self.settings.yield_deceleration) else 0
        grown = gap - self.follower_gap0 >= self.settings.yield_gap_growth
        return bool(self.braking_steps >= 2 or grown)


@dataclass(frozen=True)
class PolicyMix:
    """How often each kind of ego behavior appears in the data. ``push_abort_share``: the
    share of attempts that are :class:`PushAbortAttempt` (0 keeps the policy's draws, and so
    every stored data set, as they were)."""

    lane_keep_probability: float = 0.15
    first_attempt_max_s: float = 20.0
    abort_probability: float = 0.3
    cautious_probability: float = 0.75
    retry_probability: float = 0.6
    speed_offset: float = 0.8  # [m/s] U(-o, o)
    push_abort_share: float = 0.0
    push: PushAbortSettings = PushAbortSettings()

    def __post_init__(self) -> None:
        if not 0.0 <= self.push_abort_share <= 1.0:
            raise ValueError(f"PolicyMix.push_abort_share must be in [0, 1], got "
                             f"{self.push_abort_share}")


class ScriptedMergePolicy:
    """Lane keeping, merge attempts and aborts for data collection (see the module doc)."""

    def __init__(self, rng: np.random.Generator, road: RoadGeometry, v_ref: float, dt: float,
                 mix: PolicyMix | None = None) -> None:
        self.rng = rng
        self.road = road
        self.v_ref = v_ref
        self.dt = dt
        self.mix = mix or PolicyMix()
        self.source_y = road.lane_centers_y[road.source_lane]
        self.target_y = road.lane_centers_y[road.target_lane]
        self.speed_target = v_ref + rng.uniform(-1.0, 1.0) * self.mix.speed_offset
        self.cautious = rng.random() < self.mix.cautious_probability
        self.next_attempt_step: int | None = None
        if rng.random() >= self.mix.lane_keep_probability:
            self.next_attempt_step = int(rng.uniform(0.0, self.mix.first_attempt_max_s) / dt)
        self.path: HermiteLaneChange | None = None
        self.goal_y = self.source_y
        self.abort_step: int | None = None
        self.stanley_gain = 0.5
        self.align_gain = 0.0
        self.integral = 0.0
        self.push: PushAbortAttempt | None = None
        self.push_outcomes: list[str] = []  # one per finished push attempt

    def _new_path(self, state: np.ndarray, goal_y: float, seconds: float) -> None:
        length = max(8.0, max(state[V], 1.0) * seconds)
        self.path = HermiteLaneChange(float(state[X]), float(state[Y]),
                                      math.tan(float(np.clip(state[PSI], -1.0, 1.0))),
                                      np.asarray([goal_y]), length)
        self.goal_y = goal_y

    def _start_attempt(self, step: int, state: np.ndarray) -> None:
        rng = self.rng
        self.next_attempt_step = None
        self.abort_step = None
        # Drawn only when push attempts are in the mix: the other mixes keep their draws.
        if self.mix.push_abort_share > 0.0 and rng.random() < self.mix.push_abort_share:
            self.push = PushAbortAttempt(rng, self.road, self.mix.push, self.dt)
            self.path = None
            self.align_gain = rng.uniform(0.1, 0.4)
            self.speed_target = self.v_ref + rng.uniform(-1.0, 1.0) * self.mix.speed_offset
            return
        self._new_path(state, self.target_y, rng.uniform(3.5, 9.0))
        self.stanley_gain = rng.uniform(0.3, 1.5)
        # Some attempts steer for the middle of the nearest gap, others ignore the gaps.
        self.align_gain = rng.choice([0.0, rng.uniform(0.1, 0.4)], p=[0.35, 0.65])
        self.speed_target = self.v_ref + rng.uniform(-1.0, 1.0) * self.mix.speed_offset
        if rng.random() < self.mix.abort_probability:
            self.abort_step = step + int(rng.uniform(1.0, 5.0) / self.dt)

    def _abort(self, step: int, state: np.ndarray) -> None:
        self._new_path(state, self.source_y, self.rng.uniform(3.0, 6.0))
        self.abort_step = None
        if self.rng.random() < self.mix.retry_probability:
            self.next_attempt_step = step + int(self.rng.uniform(2.0, 8.0) / self.dt)

    def _blocked(self, obs: Observation) -> bool:
        """While crossing toward the lane line, a target-lane vehicle is longitudinally so
        close that the footprints would touch before the ego is in the lane (one ahead does
        not yield to an ego behind it; one just behind has no room to brake)."""
        ego = obs.ego_state
        progress = (ego[Y] - self.source_y) / (self.target_y - self.source_y)
        if not 0.2 <= progress <= 0.6:
            return False
        others = obs.vehicle_states
        in_target = np.abs(others[:, Y] - self.target_y) < 0.5 * self.road.lane_width
        ahead = others[:, X] - ego[X]
        return bool(np.any(in_target & (ahead > -3.0) & (ahead < obs.ego_size[0] + 1.0)))

    def _gap_offset(self, obs: Observation) -> float:
        """Signed distance [m] from the ego to the middle of the nearest target-lane gap."""
        ego = obs.ego_state
        others = obs.vehicle_states
        in_target = np.abs(others[:, Y] - self.target_y) < 0.5 * self.road.lane_width
        ahead = np.sort(others[in_target, X] - ego[X])
        if len(ahead) < 2:
            return 0.0
        middles = 0.5 * (ahead[1:] + ahead[:-1])
        return float(np.clip(middles[np.argmin(np.abs(middles))], -3.0, 3.0))

    def _push_steering(self, step: int, obs: Observation) -> float:
        """Steering of a push attempt: heading control toward its lateral speed; once the
        attempt is over the ego keeps the lane it ended in (and may retry after an abort)."""
        assert self.push is not None
        state = obs.ego_state
        lateral = self.push.lateral_speed(obs)
        if self.push.outcome:
            self.push_outcomes.append(self.push.outcome)
            committed = self.push.outcome == "committed"
            self.goal_y = self.target_y if committed else self.source_y
            self.push = None
            if not committed and self.rng.random() < self.mix.retry_probability:
                self.next_attempt_step = step + int(self.rng.uniform(2.0, 8.0) / self.dt)
        # The heading capped at 0.2 rad: a slow ego pushes more slowly, rather than at a
        # heading it could not turn back from before the line.
        heading = math.asin(float(np.clip(lateral / max(float(state[V]), 0.5), -0.2, 0.2)))
        return 2.0 * (heading - float(state[PSI]))

    def command(self, step: int, obs: Observation) -> tuple[float, float]:
        state = obs.ego_state
        if self.next_attempt_step is not None and step >= self.next_attempt_step:
            self._start_attempt(step, state)
        if self.push is not None:
            pushing = self.push.phase in ("push", "commit")
            steer = self._push_steering(step, obs)
            accel = self._acceleration(obs, pushing)
            if self.push is not None and self.push.brake:
                accel = -ACCEL_LIMIT
            return float(np.clip(steer, -STEER_LIMIT, STEER_LIMIT)), accel
        merging = self.goal_y == self.target_y
        if merging and (self.abort_step is not None and step >= self.abort_step
                        or self.cautious and self._blocked(obs)):
            self._abort(step, state)
        # Stanley on the front axle toward the current path (or the lane centre).
        x_front = state[X] + L_F * math.cos(state[PSI])
        y_front = state[Y] + L_F * math.sin(state[PSI])
        if self.path is None:
            y_path, slope = self.goal_y, 0.0
        else:
            y_arr, slope_arr = self.path.evaluate(np.asarray([x_front]))
            y_path, slope = float(y_arr[0]), float(slope_arr[0])
        heading = math.atan(slope)
        cross = (y_path - y_front) * math.cos(heading)
        steer = (heading - state[PSI]) + math.atan2(self.stanley_gain * cross, 1.0 + state[V])
        return (float(np.clip(steer, -STEER_LIMIT, STEER_LIMIT)),
                self._acceleration(obs, merging))

    def _acceleration(self, obs: Observation, align: bool) -> float:
        """PI on the target speed, plus (``align``) the pull toward the nearest gap."""
        state = obs.ego_state
        error = self.speed_target - state[V]
        self.integral = float(np.clip(self.integral + error * self.dt, -2.0, 2.0))
        accel = 0.6 * error + 0.05 * self.integral
        if align and self.align_gain > 0.0:
            accel += self.align_gain * self._gap_offset(obs)
        return float(np.clip(accel, -ACCEL_LIMIT, ACCEL_LIMIT))


def simulate_episode(world: TrafficWorld, seed: int, behavior: str,
                     mix: PolicyMix | None = None) -> EpisodeTracks:
    """One scripted episode, run to its end (merge, collision or time limit)."""
    return run_scripted_episode(world, seed, behavior, mix)[0]


def run_scripted_episode(world: TrafficWorld, seed: int, behavior: str,
                         mix: PolicyMix | None = None,
                         ) -> tuple[EpisodeTracks, ScriptedMergePolicy]:
    """:func:`simulate_episode` and the policy that drove it (its push outcomes)."""
    obs = world.reset(seed, behavior)
    # The policy's draws come from their own stream, independent of the world's scene and
    # yield streams, so the world's draws are the simulator's and the ego's are not theirs.
    policy = ScriptedMergePolicy(episode_stream(seed, DATA_POLICY_STREAM), world.road,
                                 obs.reference_speed, world.config.episode.dt, mix)
    status = world.status
    step = 0
    while not status.done:
        obs, status = world.step(policy.command(step, obs))
        step += 1
    log = world.log
    return EpisodeTracks(
        dt=log.dt, road=world.road, ego_states=np.stack(log.ego_states),
        ego_size=tuple(log.ego_size), vehicle_states=np.stack(log.vehicle_states),
        vehicle_sizes=np.asarray(log.vehicle_sizes), behavior=behavior, seed=seed,
        termination=status.termination_reason, vehicle_yielding=yield_record(log)), policy


def yield_record(log) -> np.ndarray:
    """``[S, M]`` int8 of a world's log: who yielded during each control step (the last
    state, after which no step was taken, is -1: unknown)."""
    states = len(log.ego_states)
    record = np.full((states, len(log.vehicle_sizes)), -1, dtype=np.int8)
    if log.yielding:
        record[:len(log.yielding)] = np.stack(log.yielding).astype(np.int8)
    return record


def simulate_episodes(count: int, seed: int, config: SimConfig | None = None,
                      mix: PolicyMix | None = None,
                      progress: Iterable[int] | None = None) -> list[EpisodeTracks]:
    """``count`` episodes with seeds ``seed, seed + 1, ...``, behaviors cycled."""
    world = TrafficWorld(config or SimConfig())
    indices = progress if progress is not None else range(count)
    return [simulate_episode(world, seed + i, BEHAVIORS[i % len(BEHAVIORS)], mix)
            for i in indices]


# -- bags --------------------------------------------------------------------------------------
TRAFFIC_STATE_TYPE = "iann_mppi_msgs/msg/TrafficState"
ROAD_GEOMETRY_TYPE = "iann_mppi_msgs/msg/RoadGeometry"


def msg_defs_dir() -> Path:
    return Path(__file__).resolve().parents[3] / "msg_defs" / "msg"


def project_typestore(msg_dir: Path | None = None):
    """A rosbags typestore (Jazzy) with the project's messages registered from their text."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for path in sorted((msg_dir or msg_defs_dir()).glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"iann_mppi_msgs/msg/{path.stem}"))
    store.register(types)
    return store


def read_bag_episodes(path: str | Path, dt: float | None = None,
                      default_road: RoadGeometry | None = None) -> list[EpisodeTracks]:
    """Episodes from the ``TrafficState`` messages of a rosbag2 bag (any topic name)."""
    from rosbags.highlevel import AnyReader

    store = project_typestore()
    frames: list[tuple[float, int, object]] = []
    road = default_road
    with AnyReader([Path(path)], default_typestore=store) as reader:
        wanted = [c for c in reader.connections
                  if c.msgtype in (TRAFFIC_STATE_TYPE, ROAD_GEOMETRY_TYPE)]
        if not any(c.msgtype == TRAFFIC_STATE_TYPE for c in wanted):
            raise ValueError(f"{path}: no {TRAFFIC_STATE_TYPE} topic in the bag")
        for connection, _, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.msgtype == ROAD_GEOMETRY_TYPE:
                road = RoadGeometry(tuple(float(y) for y in msg.lane_centers_y),
                                    float(msg.lane_width), float(msg.boundary_low_y),
                                    float(msg.boundary_high_y), int(msg.source_lane),
                                    int(msg.target_lane))
                continue
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            frames.append((stamp, int(msg.step), msg))
    road = road or road_geometry(SimConfig())
    episodes: list[list[tuple[float, int, object]]] = []
    for frame in frames:
        if not episodes or frame[1] <= episodes[-1][-1][1]:
            episodes.append([])
        episodes[-1].append(frame)
    out = []
    for e, frames_e in enumerate(episodes):
        if len(frames_e) < 2:
            continue
        step_dt = dt or _median_step(frames_e)
        out.append(_bag_episode(frames_e, step_dt, road, e))
    return out


def _median_step(frames: list[tuple[float, int, object]]) -> float:
    stamps = np.array([f[0] for f in frames])
    steps = np.array([f[1] for f in frames])
    rates = np.diff(stamps) / np.maximum(np.diff(steps), 1)
    return float(np.round(np.median(rates), 6))


def _bag_episode(frames: list[tuple[float, int, object]], dt: float, road: RoadGeometry,
                 index: int) -> EpisodeTracks:
    """States on a regular step grid (missing steps of a recording stay NaN)."""
    first_step = frames[0][1]
    num_steps = frames[-1][1] - first_step + 1
    ids = sorted({v.id for _, _, m in frames for v in m.vehicles})
    column = {vid: i for i, vid in enumerate(ids)}
    ego = np.full((num_steps, 4), np.nan)
    vehicles = np.full((num_steps, len(ids), 4), np.nan)
    sizes = np.tile([4.5, 2.0], (len(ids), 1)).astype(float)
    ego_size = (4.5, 2.0)
    for _, step, msg in frames:
        row = step - first_step
        e = msg.ego
        ego[row] = (e.x, e.y, e.yaw, e.speed)
        ego_size = (float(e.length), float(e.width))
        for v in msg.vehicles:
            vehicles[row, column[v.id]] = (v.x, v.y, v.yaw, v.speed)
            sizes[column[v.id]] = (v.length, v.width)
    # The ego drives the windows: fill its rare gaps linearly so no window is lost to them.
    missing = ~np.isfinite(ego).all(-1)
    if missing.any():
        rows = np.arange(num_steps)
        for d in range(4):
            ego[missing, d] = np.interp(rows[missing], rows[~missing], ego[~missing, d])
    return EpisodeTracks(dt=dt, road=road, ego_states=ego, ego_size=ego_size,
                         vehicle_states=vehicles, vehicle_sizes=sizes, behavior="unknown",
                         seed=index, termination="bag")
