"""Real-data prediction benchmark on the NGSIM US-101 scenarios (``iann-mppi data benchmark``).

Frozen before any result was looked at:

- Events: every lane change and ramp merge that ``commonroad.detect_lane_changes`` finds in the
  imported files. The changing vehicle is the ego, with its recorded future as the one
  candidate the interactive predictors are conditioned on; its road's source / target lanes
  are those of the change.
- Windows: those whose prediction horizon holds the change, i.e. "now" at each of the
  ``HORIZON`` planner steps before the change step (fewer where the recording starts later
  or ends sooner), cut with the training windows' rules (``dataset.build_windows``: the
  planner's vehicle selection, history padded before a vehicle's first record, a vehicle only
  with a complete future).
- Errors: ``evaluation.prediction_errors`` (ADE, FDE over the 2.4 s horizon, z = 0 for the
  neural models); groups: all predicted vehicles, the cut-in vehicles (the changer's new
  follower at the change step, see ``commonroad``), and the project's "interacting" flag.
- Fine-tuning (``student@finetuned``): leave one group of files out. Files that share a
  vehicle (the same obstacle id and size: NGSIM vehicle ids are unique within a recording, so
  those files cut overlapping or adjacent pieces of one recording) form one group
  (:func:`file_groups`). For each group holding events, the shipped student is fine-tuned on
  the windows of the files outside the group, every vehicle in turn the ego (``FINETUNE``:
  truth-only loss on the recorded futures, 20 % of those episodes for model selection), and
  evaluated on the group's event windows.
- Intervals: 95 % percentile bootstrap of the mean with whole events resampled
  (``eval_results.bootstrap_mean_interval(clusters=...)``): windows of one event overlap and
  share vehicles, so vehicles are not independent draws. Differences to CV are paired (the same
  vehicles) and bootstrapped the same way.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from iann_mppi_ros.core.predictor import Predictor
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.predictors.dataset import WindowSet, build_windows
from iann_mppi_ros.predictors.evaluation import prediction_errors
from iann_mppi_ros.predictors.speed_scaled import SpeedScaledPredictor
from iann_mppi_ros.predictors.student import StudentPredictor
from iann_mppi_ros.predictors.training import DistillationSet, TrainSettings, train_student
from iann_mppi_ros.predictors.weights import load_student
from iann_mppi_ros.tools.data.commonroad import (
    RAMP,
    ImportedScenario,
    NoEventsError,
    ScenarioError,
    import_scenario,
    no_events_message,
)
from iann_mppi_ros.tools.data.imported import (
    scenario_episodes_all,
    vehicle_groups,
    vehicle_keys,
    weights_model,
)
from iann_mppi_ros.tools.eval.results import bootstrap_mean_interval
from iann_mppi_ros.tools.provenance import cpu_model, git_revision, utc_now

HISTORY, HORIZON, MAX_VEHICLES, VEHICLE_RANGE = 8, 8, 5, 40.0  # the planner's / predictors'
SPEED_SUFFIX = "@speed"  # e.g. "student@speed": the predictor behind SpeedScaledPredictor
FINETUNED = "student@finetuned"
DEFAULT_PREDICTORS = ("cv", "idm", "teacher", "student", "idm@speed", "teacher@speed",
                      "student@speed", FINETUNED)
# Fine-tuning plan (frozen before any result was looked at): a tenth of the shipped run's
# iterations, a quarter of its learning rate, its batch size.
FINETUNE = TrainSettings(iterations=400, batch_size=128, learning_rate=5e-4, eval_every=50,
                         checkpoint_every=10_000, seed=0, candidates=0,
                         ground_truth_weight=0.0)
FINETUNE_VALIDATION_FRACTION = 0.2


def benchmark_predictor(name: str, weights: Path | None = None) -> Predictor:
    """``make_predictor(name)``, or with the suffix ``@speed`` that one speed-normalized;
    ``weights``: the learned ones' directory (None: the shipped weights)."""
    base = name.removesuffix(SPEED_SUFFIX)
    kwargs = {"weights": weights} if weights is not None and weights_model(base) else {}
    predictor = make_predictor(base, **kwargs)
    return SpeedScaledPredictor(predictor) if name.endswith(SPEED_SUFFIX) else predictor


@dataclass
class EventWindows:
    """The windows of all events; per window its event, per slot whether it is the cut-in;
    the imported scenarios by file name (for the fine-tuning folds)."""

    windows: WindowSet
    events: list[dict]
    refused: dict[str, str]
    cut_in: torch.Tensor  # [W, N] bool
    scenarios: dict[str, ImportedScenario]


def truth_set(windows: WindowSet) -> DistillationSet:
    """Windows as a distillation set whose only candidate is the recorded ego future and whose
    "teacher" is the recorded truth (so the distillation loss is the truth loss)."""
    return DistillationSet(windows, windows["ego_fut"][:, None], windows["veh_fut"][:, None])


def finetuned_student(scenarios: list[ImportedScenario], log=print,
                      record: dict | None = None,
                      weights: Path | None = None) -> StudentPredictor:
    """The student of ``weights`` (None: the shipped one) fine-tuned on ``scenarios`` (every
    vehicle the ego; ``FINETUNE``); ``record`` receives the window counts and validation
    losses."""
    episodes = [e for sc in scenarios for e in scenario_episodes_all(sc, HORIZON)]
    windows = build_windows(episodes, HISTORY, HORIZON, MAX_VEHICLES, VEHICLE_RANGE)
    train, validation = windows.split_by_episode(FINETUNE_VALIDATION_FRACTION, FINETUNE.seed)
    student = load_student(weights)
    torch.manual_seed(FINETUNE.seed)
    result = train_student(student, truth_set(train), truth_set(validation), FINETUNE, log=log)
    student.eval()
    if record is not None:
        record.update(train_windows=len(train), validation_windows=len(validation),
                      validation_before=result.history[0]["validation"],
                      validation_best=result.best_validation,
                      files=[sc.benchmark_id for sc in scenarios])
    log(f"fine-tuned on {len(train)} windows ({len(validation)} for model selection) from "
        + ", ".join(sc.benchmark_id for sc in scenarios))
    return StudentPredictor(student)


def event_windows(files: list[Path], skip: set[str] | frozenset[str] = frozenset(),
                  ) -> EventWindows:
    """The event windows of ``files`` but those named in ``skip`` (benchmark ids), whose
    scenarios are kept for the fine-tuning folds all the same."""
    parts, events, cut_flags = [], [], []
    refused: dict[str, str] = {}
    scenarios: dict[str, ImportedScenario] = {}
    for path in files:
        try:
            scenario = import_scenario(path)
            scenario.check_episode_budget(list(range(len(scenario.vehicle_ids))))
        except ScenarioError as err:
            refused[path.name] = str(err)
            continue
        scenarios[scenario.benchmark_id] = scenario
        if scenario.benchmark_id in skip:
            continue
        for change in scenario.lane_changes():
            source = 0 if change.from_lane == RAMP else change.from_lane
            episode = scenario.episode(change.vehicle, source, change.to_lane)
            first, _ = scenario.recorded_steps(change.vehicle)
            step = change.step - first
            event = {"file": scenario.benchmark_id,
                     "vehicle": scenario.vehicle_ids[change.vehicle],
                     "time_s": round(change.step * scenario.dt, 3),
                     "from_lane": "ramp" if change.from_lane == RAMP else change.from_lane,
                     "to_lane": change.to_lane,
                     "cut_in_vehicle": (None if change.cut_in is None
                                        else scenario.vehicle_ids[change.cut_in]),
                     "ego_speed": float(episode.ego_states[step, 3]), "windows": 0}
            try:
                windows = build_windows([episode], HISTORY, HORIZON, MAX_VEHICLES,
                                        VEHICLE_RANGE)
            except ValueError:
                events.append(event)
                continue
            keep = (windows["step"] >= step - HORIZON) & (windows["step"] < step)
            windows = windows.subset(torch.nonzero(keep).flatten())
            event["windows"] = len(windows)
            events.append(event)
            if not len(windows):
                continue
            # The episode's vehicles are the scenario's without the ego, in order.
            column = None
            if change.cut_in is not None:
                column = change.cut_in - (1 if change.cut_in > change.vehicle else 0)
            flags = windows["vehicle_index"] == (column if column is not None else -2)
            windows.tensors["episode"][:] = len(events) - 1
            parts.append(windows)
            cut_flags.append(flags & windows["mask"])
    if not parts:
        raise NoEventsError(no_events_message(files, refused)
                            + (f"; {len(events)} event(s) without a complete window"
                               if events else ""))
    merged = WindowSet.concatenate(parts)
    # concatenate offsets episodes by part; put the event index back.
    merged.tensors["episode"] = torch.cat([p["episode"] for p in parts])
    return EventWindows(merged, events, refused, torch.cat(cut_flags), scenarios)


def file_groups(scenarios: dict[str, ImportedScenario]) -> list[list[str]]:
    """Scenario names grouped by shared vehicles (same id, length and width), transitively;
    groups and their members sorted."""
    return vehicle_groups({n: vehicle_keys(sc.vehicle_ids, sc.vehicle_sizes)
                           for n, sc in scenarios.items()})


def finetuned_errors(data: EventWindows, folds: list[dict] | None = None,
                     weights: Path | None = None) -> dict[str, np.ndarray]:
    """``prediction_errors`` of the leave-one-group-out fine-tuned students, in the order of
    all event windows (each window predicted by a student that saw none of its file's group)."""
    windows, mask = data.windows, data.windows["mask"]
    event_file = np.asarray([data.events[int(e)]["file"] for e in windows["episode"]])
    flat_file = np.repeat(event_file, mask.sum(1).numpy())
    out: dict[str, np.ndarray] = {}
    for group in file_groups(data.scenarios):
        if not np.isin(event_file, group).any():
            continue
        record: dict = {"held_out": group}
        student = finetuned_student([sc for name, sc in data.scenarios.items()
                                     if name not in group], record=record, weights=weights)
        if folds is not None:
            folds.append(record)
        index = torch.from_numpy(np.flatnonzero(np.isin(event_file, group)))
        errors = prediction_errors(student, windows.subset(index))
        for key, values in errors.items():
            if key not in out:
                out[key] = np.zeros(int(mask.sum()), dtype=values.dtype)
            out[key][np.isin(flat_file, group)] = values
    return out


def _flat(values: torch.Tensor, mask: torch.Tensor) -> np.ndarray:
    """Per-slot ``values [W, N]`` in ``prediction_errors``' order (window, then slot)."""
    return values[mask].numpy()


def summarize(errors: dict[str, np.ndarray], groups: dict[str, np.ndarray], events: np.ndarray,
              baseline: dict[str, np.ndarray] | None) -> dict[str, dict]:
    out = {}
    for name, selected in groups.items():
        if not selected.any():
            continue
        row: dict = {"vehicles": int(selected.sum()), "events": int(len(np.unique(
            events[selected])))}
        for metric in ("ade", "fde"):
            values = errors[metric][selected]
            row[metric] = float(values.mean())
            row[f"{metric}_ci"] = bootstrap_mean_interval(values, clusters=events[selected])
            if baseline is not None:
                diff = values - baseline[metric][selected]
                row[f"{metric}_vs_cv"] = float(diff.mean())
                row[f"{metric}_vs_cv_ci"] = bootstrap_mean_interval(
                    diff, clusters=events[selected])
                row[f"{metric}_vs_cv_pct"] = float(100 * diff.mean()
                                                   / baseline[metric][selected].mean())
        out[name] = row
    return out


def run_benchmark(files: list[Path], out: Path, predictors: list[str],
                  command: str = "iann-mppi data benchmark",
                  revision: str | None = None, weights: Path | None = None,
                  left_out: dict[str, list[str]] | None = None) -> dict:
    """``revision``: the source tree's, taken before the output folder was cleared (default:
    now), as ``log_replay.run_replay`` takes it. ``weights``: the learned predictors'
    directory (None: the shipped weights). ``left_out``: per learned predictor, the files
    whose events are not evaluated because its weights trained on their group (the events of
    all other files are; their scenarios still feed the fine-tuning folds)."""
    revision = revision or git_revision()
    started = time.time()
    data = event_windows(files, {f for names in (left_out or {}).values() for f in names})
    windows, mask = data.windows, data.windows["mask"]
    events = _flat(data.windows["episode"][:, None].expand_as(mask), mask)
    groups = {"all": np.ones(int(mask.sum()), dtype=bool),
              "cut_in": _flat(data.cut_in, mask),
              "interacting": _flat(windows["interacting"], mask)}
    speeds = windows["veh_hist"][..., -1, 3][mask].numpy()
    results: dict[str, dict] = {}
    per_vehicle: dict[str, dict[str, np.ndarray]] = {}
    baseline = None
    folds: list[dict] = []
    for name in (["cv"] + [p for p in predictors if p != "cv"]):
        if name == FINETUNED:
            errors = finetuned_errors(data, folds, weights)
        else:
            errors = prediction_errors(benchmark_predictor(name, weights), windows)
        per_vehicle[name] = errors
        if name == "cv":
            baseline = errors
        results[name] = summarize(errors, groups, events, None if name == "cv" else baseline)
    results = {k: v for k, v in results.items() if k in predictors}
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "command": command,
        "revision": revision, "date": utc_now(), "machine": cpu_model(),
        "wall_s": round(time.time() - started, 1),
        "files": [p.name for p in files], "refused": data.refused, "events": data.events,
        "weights": str(weights) if weights is not None else "shipped",
        "trained_on_left_out": left_out or {},
        "windows": len(windows), "predicted_vehicles": int(mask.sum()),
        "vehicle_speed_m_s": {"p5": float(np.percentile(speeds, 5)),
                              "median": float(np.median(speeds)),
                              "p95": float(np.percentile(speeds, 95))},
        "results": results, "finetune_folds": folds,
        "finetune_settings": {k: getattr(FINETUNE, k) for k in (
            "iterations", "batch_size", "learning_rate", "eval_every", "seed")},
    }
    (out / "results.json").write_text(json.dumps(summary, indent=1) + "\n")
    with (out / "errors.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["predictor", "event", "cut_in", "interacting", "speed", "ade", "fde"])
        for name, errors in per_vehicle.items():
            if name not in predictors:
                continue
            for i in range(len(events)):
                writer.writerow([name, int(events[i]), int(groups["cut_in"][i]),
                                 int(groups["interacting"][i]), f"{speeds[i]:.3f}",
                                 f"{errors['ade'][i]:.4f}", f"{errors['fde'][i]:.4f}"])
    (out / "README.md").write_text(results_markdown(summary))
    print(results_markdown(summary))
    return summary


def _left_out_lines(left_out: dict[str, list[str]]) -> list[str]:
    """The files whose events were not evaluated (their group trained the weights)."""
    if not left_out:
        return []
    files = sorted({f for names in left_out.values() for f in names})
    by = "; ".join(f"{name}: {', '.join(names)}" for name, names in sorted(left_out.items()))
    return [f"Not evaluated (`--held-out-only`): the events of {', '.join(files)}, whose groups "
            f"the weights trained on (manifest `training.imports`; {by}); every row is on the "
            "other files' events.", ""]


def _ci(row: dict, key: str) -> str:
    low, high = row[f"{key}_ci"]
    return f"{row[key]:.2f} [{low:.2f}, {high:.2f}]"


def results_markdown(summary: dict) -> str:
    lines = [
        "# Real-traffic prediction benchmark (NGSIM US-101, CommonRoad)",
        "",
        f"Command: `{summary['command']}` (after `iann-mppi data fetch`), git "
        f"{summary['revision']}, {summary['date']}, {summary['machine']}, "
        f"{summary['wall_s']} s.",
        "",
        f"Weights of the learned predictors: {summary.get('weights', 'shipped')}.",
        "",
        *_left_out_lines(summary.get("trained_on_left_out") or {}),
        "Definitions (events, windows, groups, intervals): "
        "`iann_mppi_ros/tools/data/real_traffic.py` and `iann_mppi_ros/tools/data/commonroad.py`. "
        "ADE / FDE in metres over 2.4 s "
        "(8 steps of 0.3 s), mean over predicted vehicles, [95 % bootstrap interval, events "
        "resampled]; \"vs CV\": paired mean difference to constant velocity on the same "
        "vehicles (negative = better). `NAME@speed`: the predictor on the scene compressed "
        "longitudinally to 2.5 m/s (`predictors/speed_scaled.py`).",
        "",
        f"{summary['windows']} windows, {summary['predicted_vehicles']} predicted vehicles, "
        f"{sum(1 for e in summary['events'] if e['windows'])} events with windows; "
        "predicted vehicles' speeds p5 / median / p95 = "
        f"{summary['vehicle_speed_m_s']['p5']:.1f} / "
        f"{summary['vehicle_speed_m_s']['median']:.1f} / "
        f"{summary['vehicle_speed_m_s']['p95']:.1f} m/s (the predictors were trained on "
        "0.5-4.5 m/s).",
        "",
    ]
    for group, title in (("all", "All predicted vehicles"),
                         ("cut_in", "Cut-in vehicles (the changer's new follower)"),
                         ("interacting", "Interacting vehicles (yield-zone flag)")):
        lines += [f"## {title}", "",
                  "| predictor | n (events) | ADE | FDE | ADE vs CV | FDE vs CV |",
                  "|---|---|---|---|---|---|"]
        for name, rows in summary["results"].items():
            row = rows.get(group)
            if row is None:
                continue
            versus = ["-", "-"]
            if "ade_vs_cv" in row:
                versus = [f"{row[f'{m}_vs_cv']:+.2f} [{row[f'{m}_vs_cv_ci'][0]:+.2f}, "
                          f"{row[f'{m}_vs_cv_ci'][1]:+.2f}] ({row[f'{m}_vs_cv_pct']:+.0f} %)"
                          for m in ("ade", "fde")]
            lines.append(f"| {name} | {row['vehicles']} ({row['events']}) | {_ci(row, 'ade')} | "
                         f"{_ci(row, 'fde')} | {versus[0]} | {versus[1]} |")
        lines.append("")
    if summary.get("finetune_folds"):
        lines += ["## Fine-tuning folds (student@finetuned)", "",
                  f"Settings: {summary['finetune_settings']}, truth-only loss, shipped student "
                  "as the start; held out: the files sharing vehicles with an event's file "
                  "(one recording). Validation loss: the training code's sum of its two "
                  "terms, here both the truth loss.", "",
                  "| held-out files | trained on | training windows | model-selection windows "
                  "| validation loss before / best |", "|---|---|---|---|---|"]
        for fold in summary["finetune_folds"]:
            lines.append(f"| {', '.join(fold['held_out'])} | {', '.join(fold['files'])} | "
                         f"{fold['train_windows']} | "
                         f"{fold['validation_windows']} | {fold['validation_before']:.3f} / "
                         f"{fold['validation_best']:.3f} |")
        lines.append("")
    lines += ["## Events", "", "| file | vehicle | t [s] | lane | cut-in vehicle | speed [m/s] "
              "| windows |", "|---|---|---|---|---|---|---|"]
    for e in summary["events"]:
        lines.append(f"| {e['file']} | {e['vehicle']} | {e['time_s']:.1f} | {e['from_lane']} -> "
                     f"{e['to_lane']} | {e['cut_in_vehicle'] or '-'} | {e['ego_speed']:.1f} | "
                     f"{e['windows']} |")
    lines += ["", "## Files", ""]
    for name in summary["files"]:
        reason = summary["refused"].get(name)
        lines.append(f"- {name}: " + (f"refused: {reason.split(': ', 1)[1]}" if reason
                                      else "imported"))
    lines += ["", *LOG_REPLAY_POINTER]
    return "\n".join(lines) + "\n"


# Log-replay merges live in a folder of their own (this command replaces its whole output
# folder with --force, so a nested one would be deleted or block it).
LOG_REPLAY_POINTER = (
    "## Log-replay merges",
    "",
    "The planner itself in these scenarios (the ego replacing each lane changer, the recorded "
    "traffic non-reactive): `iann-mppi data replay --out results/log_replay` "
    "(`tools/data/log_replay.py`); per-episode table, revision and date in "
    "[../log_replay/README.md](../log_replay/README.md), summary and discussion in "
    "[../README.md](../README.md#log-replay-merges-issue-18-item-3).",
)
