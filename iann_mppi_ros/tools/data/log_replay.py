"""Log-replay merges on the NGSIM US-101 scenarios (``iann-mppi data replay``).

The ego replaces a recorded lane-changing vehicle (the "changer" of each event
``commonroad.detect_lane_changes`` finds); every other vehicle follows its recording exactly,
whatever the ego does (non-reactive, as in log-replay benchmarks). Frozen before any episode was
run:

- Start: the changer's recorded state ``START_STEPS`` (8) planner steps (2.4 s, the prediction
  benchmark's horizon) before its recorded change step (the step its new lane is first held),
  or its first recorded step where the recording starts later. The ego's history before the
  start is the changer's recording (padded with ``padded_history`` where shorter than 8 rows).
- Road: the imported road (all lanes, their edges); source lane the change's origin, target
  lane its destination. The planner's road model takes any number of lanes and any source /
  target pair (goal on the target centre, centring on the nearest centre, a spline prior to
  each existing neighbour, both road edges), so no lane is dropped. Ramp merges (an ego that
  starts below the road's lowest edge, on the on-ramp the road frame leaves out) are not
  attempted: the planner's road has no ramp, and its edge term would push the ego back onto
  the road at once. The NGSIM US-101 files' detected events hold no ramp merge.
- Reference speed: the changer's recorded speed at the start step (what the driver was doing;
  no future information).
- Plant: the planner's own kinematic bicycle (``planner.config.bicycle``) with the command held
  over the recording's own steps within each planner step (three 0.1 s substeps for the
  US-101 files, as the simulator); the recorded vehicles are taken at the
  recording's own 0.1 s steps at each substep.
- Planner: ``params/planner.yaml`` (the shipped configuration, CPU), the predictor named; it is
  reset with seed 0 before each episode. It sees, each 0.3 s step, every recorded vehicle that
  is recorded at that step (it selects its nearest five itself), with the recorded 8-row
  histories (padded before a vehicle's first record) and the vehicles' real sizes.
- End: ``merged`` by the simulator's rule (``sim_node.metrics.MergeRule`` with the simulator's
  tolerances: centre within 0.5 m of the target centre, |yaw| < 0.05 rad, held 1 s;
  ``merge_start_time``); ``collision`` at the first substep at which the ego's footprint
  overlaps a recorded vehicle's (``scene_collisions``: three circles over each recorded
  rectangle); ``recording_end`` at the changer's last recorded step.
- Collisions are classified: ``rear`` when the vehicle hit is behind the ego (its centre
  behind the ego's along the road) and within half a lane of the ego laterally: a follower that
  does not react to the ego, the known artefact of non-reactive log replay; ``ego`` otherwise.
- Minimum gap: the smallest three-circle clearance [m] between the ego and any recorded
  vehicle over all substeps (``three_circle_clearance``; negative = overlap). The recorded
  changer's own minimum clearance over the same span is reported beside it
  (``recorded_min_gap``), as a scale: the cover is conservative at the corners, and real
  drivers in congested traffic come close.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y, bicycle_step
from iann_mppi_ros.core.footprint import three_circle_clearance
from iann_mppi_ros.core.observation import Observation, RoadGeometry, padded_history
from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.tools.data.commonroad import (
    RAMP,
    ImportedScenario,
    LaneChange,
    NoEventsError,
    ScenarioError,
    import_scenario,
    no_events_message,
    parse_scenario,
)
from iann_mppi_ros.tools.provenance import cpu_model, git_revision, utc_now
from sim_node.config import EpisodeConfig
from sim_node.metrics import EpisodeLog, MergeRule, merge_start_time, scene_collisions

START_STEPS = 8  # planner steps before the recorded change (the benchmark's horizon)
HISTORY_STEPS = 8  # the planner's / neural predictors' history rows
DEFAULT_REPLAY_PREDICTORS = ("cv", "idm", "student", "teacher")


@dataclass(frozen=True)
class ReplayScene:
    """One scenario at the planner's step (``coarse``) and at its recording's own step
    (``fine``, for the substep collision checks): the same road frame and vehicle order."""

    coarse: ImportedScenario
    fine: ImportedScenario

    @property
    def substeps(self) -> int:
        return round(self.coarse.dt / self.fine.dt)


def load_scene(path: str | Path, dt: float = 0.3) -> ReplayScene:
    coarse = import_scenario(path, dt=dt)
    fine = import_scenario(path, dt=parse_scenario(path).time_step)
    return ReplayScene(coarse, fine)


@dataclass
class ReplayResult:
    file: str
    vehicle: str
    predictor: str
    from_lane: int | str
    to_lane: int
    change_time_s: float  # recorded change step's time in the scenario [s]
    start_time_s: float  # the ego's start in the scenario [s]
    lead_time_s: float  # change - start [s]
    reference_speed: float  # [m/s]
    attempted: bool
    reason: str  # why not attempted ("" when attempted)
    outcome: str  # merged | collision | recording_end | not_attempted
    success: bool = False
    collision: bool = False
    collision_kind: str = ""  # rear | ego | ""
    collision_vehicle: str = ""
    merge_time_s: float = math.nan  # from the start [s]
    recorded_merge_time_s: float = math.nan  # the changer's own, by the same rule [s]
    min_gap_m: float = math.nan
    recorded_min_gap_m: float = math.nan
    final_lane: int = -1  # the ego's lane at the end (nearest centre; -1 off the road)
    max_abs_heading: float = math.nan  # [rad] largest |heading| of the ego
    steps: int = 0
    duration_s: float = 0.0  # simulated time [s]
    plan_ms: float = math.nan  # mean planning time per step
    log: EpisodeLog | None = field(default=None, repr=False)
    recorded_path: np.ndarray | None = field(default=None, repr=False)  # the driver's [S, 4]

    def row(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)
                if f.name not in ("log", "recorded_path")}


def observation_at(scene: ReplayScene, ego_history: np.ndarray, others: np.ndarray,
                   step: int, episode_step: int, road: RoadGeometry, reference_speed: float,
                   ego_size: tuple[float, float]) -> Observation:
    """The planner's input at scenario step ``step``: the ego's history and every vehicle of
    ``others`` (columns) recorded at that step, with its recorded history."""
    sc = scene.coarse
    now = sc.vehicle_states[step]
    present = [m for m in others if np.isfinite(now[m]).all()]
    dt = sc.dt
    histories = np.zeros((len(present), HISTORY_STEPS, 4))
    for i, m in enumerate(present):
        column = sc.vehicle_states[:, m]
        start = step
        while start > 0 and step - start < HISTORY_STEPS - 1 and np.isfinite(
                column[start - 1]).all():
            start -= 1
        histories[i] = padded_history(column[start:step + 1], HISTORY_STEPS, dt)
    return Observation(
        time=round(episode_step * dt, 9), step=episode_step, dt=dt, ego_history=ego_history,
        vehicle_ids=np.asarray(present, dtype=np.int64), vehicle_history=histories,
        vehicle_size=sc.vehicle_sizes[present].reshape(-1, 2), road=road,
        reference_speed=reference_speed, ego_size=ego_size)


def merge_rule(road: RoadGeometry) -> MergeRule:
    """The simulator's merge rule (its default tolerances) on ``road``'s target lane."""
    episode = EpisodeConfig()
    return MergeRule(target_y=road.lane_centers_y[road.target_lane],
                     tolerance_y=episode.merge_tolerance_y,
                     tolerance_yaw=episode.merge_tolerance_yaw, hold_s=episode.merge_hold_s)


def clearance_to(ego: np.ndarray, ego_size: tuple[float, float], vehicles: np.ndarray,
                 sizes: np.ndarray) -> np.ndarray:
    """Three-circle clearance [m] from ``ego [4]`` to each recorded vehicle ``[M, 4]`` (NaN
    rows: not recorded, clearance inf)."""
    seen = np.isfinite(vehicles).all(-1)
    out = np.full(len(vehicles), np.inf)
    if seen.any():
        out[seen] = three_circle_clearance(ego[None], ego_size, vehicles[seen],
                                           sizes[seen, 0], sizes[seen, 1])
    return out


def collides(ego: np.ndarray, ego_size: tuple[float, float], vehicles: np.ndarray,
             sizes: np.ndarray) -> np.ndarray:
    """Per recorded vehicle ``[M]``: does its footprint overlap the ego's
    (``scene_collisions``, pairwise)? Vehicles not recorded (NaN) never do."""
    hit = np.zeros(len(vehicles), dtype=bool)
    for m in np.flatnonzero(np.isfinite(vehicles).all(-1)):
        hit[m] = bool(scene_collisions(ego, ego_size, vehicles[m:m + 1], sizes[m:m + 1]))
    return hit


def event_start(scene: ReplayScene, change: LaneChange) -> int:
    first, _ = scene.coarse.recorded_steps(change.vehicle)
    return max(first, change.step - START_STEPS)


def not_attempted_reason(scene: ReplayScene, change: LaneChange) -> str:
    """Why the event is not replayed ("" when it is): the same for every predictor."""
    first, last = scene.coarse.recorded_steps(change.vehicle)
    if change.from_lane == RAMP:
        return "ramp merge: the ego would start on the on-ramp, off the planner's road"
    if not np.isfinite(scene.coarse.vehicle_states[first:last + 1, change.vehicle]).all():
        return "the changer's recording has gaps"
    if last <= event_start(scene, change):
        return "no recorded step after the start"
    return ""


def replay_event(scene: ReplayScene, change: LaneChange, planner: IannMppiPlanner,
                 predictor: str = "", seed: int = 0,
                 ego_start: np.ndarray | None = None) -> ReplayResult:
    """One log-replay episode (see the module doc). ``ego_start`` replaces the changer's
    recorded start state (tests place the ego into a recorded vehicle with it)."""
    sc = scene.coarse
    changer = change.vehicle
    first, last = sc.recorded_steps(changer)
    start = event_start(scene, change)
    dt = sc.dt
    recorded = sc.vehicle_states[:, changer]
    ego = (recorded[start] if ego_start is None else np.asarray(ego_start, float)).copy()
    result = ReplayResult(
        file=sc.benchmark_id, vehicle=sc.vehicle_ids[changer], predictor=predictor,
        from_lane="ramp" if change.from_lane == RAMP else change.from_lane,
        to_lane=change.to_lane, change_time_s=round(change.step * dt, 3),
        start_time_s=round(start * dt, 3), lead_time_s=round((change.step - start) * dt, 3),
        reference_speed=float(recorded[start, V]), attempted=False, reason="",
        outcome="not_attempted")
    result.reason = not_attempted_reason(scene, change)
    if result.reason:
        return result
    lanes = sc.road
    road = RoadGeometry(lanes.lane_centers_y, lanes.lane_width, lanes.boundary_low_y,
                        lanes.boundary_high_y, change.from_lane, change.to_lane)
    rule = merge_rule(road)
    ego_size = (float(sc.vehicle_sizes[changer, 0]), float(sc.vehicle_sizes[changer, 1]))
    others = np.asarray([m for m in range(sc.vehicle_states.shape[1]) if m != changer])
    sizes = sc.vehicle_sizes[others]
    fine = scene.fine.vehicle_states[:, others]
    n_sub = scene.substeps
    ids = np.asarray([int(v) if v.isdigit() else i for i, v in
                      enumerate(np.asarray(sc.vehicle_ids)[others])])
    log = EpisodeLog(road=road, dt=dt, merge_rule=rule, ego_size=ego_size, vehicle_ids=ids,
                     vehicle_sizes=sizes.copy(), seed=seed, behavior="log_replay",
                     reference_speed=result.reference_speed)
    result.attempted = True
    result.log = log
    result.recorded_path = recorded[start:last + 1].copy()
    # The ego's past: the changer's recording up to the start (then its own states).
    past = [recorded[k] for k in range(max(first, start - HISTORY_STEPS + 1), start)]
    history: list[np.ndarray] = past + [ego]
    log.times.append(0.0)
    log.ego_states.append(ego.copy())
    log.vehicle_states.append(sc.vehicle_states[start, others].copy())
    min_gap = float(np.min(clearance_to(ego, ego_size, sc.vehicle_states[start, others],
                                        sizes)))
    planner.reset(seed)
    params = planner.config.bicycle
    plan_seconds = 0.0
    outcome = "recording_end"
    hit: np.ndarray | None = None
    contact_states = sc.vehicle_states[start, others]
    if collides(ego, ego_size, contact_states, sizes).any():
        outcome, hit = "collision", collides(ego, ego_size, contact_states, sizes)
    k = start
    while outcome == "recording_end" and k < last:
        episode_step = k - start
        obs = observation_at(scene, padded_history(history, HISTORY_STEPS, dt), others, k,
                             episode_step, road, result.reference_speed, ego_size)
        began = time.perf_counter()
        plan = planner.plan(obs)
        plan_seconds += time.perf_counter() - began
        control = np.array([plan.steering, plan.acceleration])
        for j in range(1, n_sub + 1):
            ego = bicycle_step(ego, control, dt / n_sub, params)
            vehicles = fine[k * n_sub + j]
            min_gap = min(min_gap, float(np.min(clearance_to(ego, ego_size, vehicles, sizes))))
            contact = collides(ego, ego_size, vehicles, sizes)
            if contact.any():
                outcome, hit, contact_states = "collision", contact, vehicles
                break
        k += 1
        history.append(ego.copy())
        log.commands.append(control)
        log.fallback.append(False)
        log.times.append(round((k - start) * dt, 9))
        log.ego_states.append(ego.copy())
        # As in the simulator, a collision's last state is the colliding substep's (both).
        log.vehicle_states.append((contact_states if outcome == "collision"
                                   else sc.vehicle_states[k, others]).copy())
        if outcome == "collision":
            break
        merged_at = merge_start_time(np.asarray(log.times), log.ego_array(), rule)
        if not math.isnan(merged_at):
            outcome = "merged"
            result.merge_time_s = merged_at
    log.termination_reason = outcome
    result.outcome = outcome
    result.success = outcome == "merged"
    result.collision = outcome == "collision"
    if hit is not None:
        m = int(np.flatnonzero(hit)[0])
        other = contact_states[m]
        result.collision_vehicle = sc.vehicle_ids[int(others[m])]
        behind = other[X] < ego[X] and abs(other[Y] - ego[Y]) < 0.5 * road.lane_width
        result.collision_kind = "rear" if behind else "ego"
    result.min_gap_m = min_gap
    result.final_lane = road.lane_of(float(ego[Y]))
    result.max_abs_heading = float(np.max(np.abs(log.ego_array()[:, PSI])))
    result.steps = len(log.commands)
    result.duration_s = round(result.steps * dt, 3)
    result.plan_ms = 1000.0 * plan_seconds / result.steps if result.steps else math.nan
    result.recorded_min_gap_m, result.recorded_merge_time_s = recorded_reference(
        scene, change, start, last, rule, others, sizes, ego_size)
    return result


def recorded_reference(scene: ReplayScene, change: LaneChange, start: int, last: int,
                       rule: MergeRule, others: np.ndarray, sizes: np.ndarray,
                       ego_size: tuple[float, float]) -> tuple[float, float]:
    """The recorded changer over the episode's span: its smallest three-circle clearance to the
    others (the recording's 0.1 s steps) and its merge time from the start by the same rule."""
    n_sub = scene.substeps
    fine_changer = scene.fine.vehicle_states[:, change.vehicle]
    fine = scene.fine.vehicle_states[:, others]
    gaps = [float(np.min(clearance_to(fine_changer[s], ego_size, fine[s], sizes)))
            for s in range(start * n_sub, last * n_sub + 1) if np.isfinite(fine_changer[s]).all()]
    coarse = scene.coarse.vehicle_states[start:last + 1, change.vehicle]
    times = np.round(np.arange(len(coarse)) * scene.coarse.dt, 9)
    return (min(gaps) if gaps else math.nan), merge_start_time(times, coarse, rule)


# -- the command --------------------------------------------------------------------------------
def replay_planner(predictor: str) -> IannMppiPlanner:
    from iann_mppi_ros.planning import planner_from_params
    from iann_mppi_ros.tools.paths import default_params

    return planner_from_params(default_params("planner.yaml"),
                               {"planner": {"device": "cpu"}, "predictor": {"model": predictor}})


def run_replay(files: list[Path], out: Path, predictors: list[str], command: str,
               figures: bool = True, log=print, revision: str | None = None
               ) -> list[ReplayResult]:
    """Every event of ``files`` under every predictor: ``episodes.csv``, ``results.json``,
    ``README.md`` (the table) and, with ``figures``, one PNG per event under ``figures/``.
    ``revision``: the source tree's, taken before the output folder was cleared (a tracked
    results folder being replaced is not a change of the code); default: now."""
    revision = revision or git_revision()
    began = time.perf_counter()
    scenes: list[tuple[ReplayScene, LaneChange]] = []
    refused: dict[str, str] = {}
    for path in files:
        try:
            scene = load_scene(path)
        except ScenarioError as err:
            refused[path.name] = str(err)
            continue
        scenes += [(scene, c) for c in scene.coarse.lane_changes()]
    if not any(not not_attempted_reason(scene, c) for scene, c in scenes):
        raise NoEventsError(no_events_message(files, refused, "replayable")
                            + (f"; {len(scenes)} event(s), none replayable" if scenes else ""))
    results: list[ReplayResult] = []
    by_event: dict[tuple[str, str, float], list[ReplayResult]] = {}
    for name in predictors:
        planner = replay_planner(name)
        for scene, change in scenes:
            r = replay_event(scene, change, planner, predictor=name)
            log(f"{name:8s} {r.file} vehicle {r.vehicle}: {r.outcome}"
                + (f" ({r.reason})" if r.reason else f", min gap {r.min_gap_m:.2f} m"))
            results.append(r)
            by_event.setdefault((r.file, r.vehicle, r.change_time_s), []).append(r)
    out.mkdir(parents=True, exist_ok=True)
    rows = [r.row() for r in results]
    with (out / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["file"])
        writer.writeheader()
        writer.writerows(rows)
    summary = summarize(results, predictors)
    meta = {"command": command, "git": revision, "date": utc_now(), "cpu": cpu_model(),
            "seconds": round(time.perf_counter() - began, 1), "refused": refused,
            "start_steps": START_STEPS}
    (out / "results.json").write_text(json.dumps(
        {"meta": meta, "summary": summary, "episodes": rows}, indent=1, default=_json) + "\n")
    if figures:
        from iann_mppi_ros.tools.data.log_replay_plot import render_event

        (out / "figures").mkdir(exist_ok=True)
        for (file, vehicle, t), group in by_event.items():
            if any(r.log is not None for r in group):
                render_event(group, out / "figures" / f"{file}_{vehicle}_{t:.1f}s.png",
                             group[0].recorded_path)
    (out / "README.md").write_text(results_markdown(results, summary, meta))
    return results


def _json(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return str(value)


def summarize(results: list[ReplayResult], predictors: list[str]) -> dict[str, dict]:
    out = {}
    for name in predictors:
        rs = [r for r in results if r.predictor == name and r.attempted]
        merged = [r.merge_time_s for r in rs if r.success]
        gaps = [r.min_gap_m for r in rs]
        out[name] = {
            "attempted": len(rs),
            "not_attempted": sum(1 for r in results if r.predictor == name and not r.attempted),
            "merged": sum(r.success for r in rs),
            "collisions": sum(r.collision for r in rs),
            "collisions_rear": sum(r.collision_kind == "rear" for r in rs),
            "collisions_ego": sum(r.collision_kind == "ego" for r in rs),
            "recording_end": sum(r.outcome == "recording_end" for r in rs),
            "recording_end_in_target_lane": sum(r.outcome == "recording_end"
                                                and r.final_lane == r.to_lane for r in rs),
            "merge_time_mean_s": float(np.mean(merged)) if merged else math.nan,
            "min_gap_min_m": float(np.min(gaps)) if gaps else math.nan,
            "min_gap_median_m": float(np.median(gaps)) if gaps else math.nan,
            "plan_ms_mean": float(np.mean([r.plan_ms for r in rs])) if rs else math.nan,
        }
    return out


def _f(value: float, digits: int = 2) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def results_markdown(results: list[ReplayResult], summary: dict, meta: dict) -> str:
    lines = ["# Log-replay merges (NGSIM US-101)", "",
             f"Command: `{meta['command']}`, git {meta['git']}, {meta['date']}, {meta['cpu']}, "
             f"{meta['seconds']} s. Definitions: `iann_mppi_ros/tools/data/log_replay.py`.", "",
             "| predictor | attempted | merged | collisions (rear / ego) | recording ended "
             "(of them in the target lane) | "
             "mean merge time [s] | min gap: smallest / median [m] | plan [ms] |",
             "|---|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        lines.append(
            f"| {name} | {s['attempted']} | {s['merged']} | {s['collisions']} "
            f"({s['collisions_rear']} / {s['collisions_ego']}) | {s['recording_end']} "
            f"({s['recording_end_in_target_lane']}) | "
            f"{_f(s['merge_time_mean_s'])} | {_f(s['min_gap_min_m'])} / "
            f"{_f(s['min_gap_median_m'])} | {_f(s['plan_ms_mean'], 0)} |")
    lines += ["", "## Episodes", "",
              "| file | vehicle | lanes | lead [s] | v_ref [m/s] | predictor | outcome | "
              "merge time [s] (recorded) | min gap [m] (recorded) | final lane | max abs(yaw) "
              "[rad] | steps |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        outcome = r.outcome + (f" ({r.collision_kind}, vehicle {r.collision_vehicle})"
                               if r.collision else "") + (f": {r.reason}" if r.reason else "")
        lines.append(
            f"| {r.file} | {r.vehicle} | {r.from_lane} -> {r.to_lane} | {r.lead_time_s:.1f} | "
            f"{r.reference_speed:.1f} | {r.predictor} | {outcome} | {_f(r.merge_time_s, 1)} "
            f"({_f(r.recorded_merge_time_s, 1)}) | {_f(r.min_gap_m)} "
            f"({_f(r.recorded_min_gap_m)}) | {r.final_lane if r.attempted else '-'} | "
            f"{_f(r.max_abs_heading)} | {r.steps} |")
    if meta["refused"]:
        lines += ["", "Refused files:", ""] + [f"- {k}: {v}" for k, v in meta["refused"].items()]
    return "\n".join(lines) + "\n"
