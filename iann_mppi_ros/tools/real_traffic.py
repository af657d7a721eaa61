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
from iann_mppi_ros.tools.commonroad import RAMP, ScenarioError, import_scenario
from iann_mppi_ros.tools.eval_results import bootstrap_mean_interval
from iann_mppi_ros.tools.provenance import cpu_model, git_revision, utc_now

HISTORY, HORIZON, MAX_VEHICLES, VEHICLE_RANGE = 8, 8, 5, 40.0  # the planner's / predictors'
SPEED_SUFFIX = "@speed"  # e.g. "student@speed": the predictor behind SpeedScaledPredictor
DEFAULT_PREDICTORS = ("cv", "idm", "teacher", "student", "idm@speed", "teacher@speed",
                      "student@speed")


def benchmark_predictor(name: str) -> Predictor:
    """``make_predictor(name)``, or with the suffix ``@speed`` that one speed-normalized."""
    if name.endswith(SPEED_SUFFIX):
        return SpeedScaledPredictor(make_predictor(name[: -len(SPEED_SUFFIX)]))
    return make_predictor(name)


@dataclass
class EventWindows:
    """The windows of all events; per window its event, per slot whether it is the cut-in."""

    windows: WindowSet
    events: list[dict]
    refused: dict[str, str]
    cut_in: torch.Tensor  # [W, N] bool


def event_windows(files: list[Path]) -> EventWindows:
    parts, events, cut_flags = [], [], []
    refused: dict[str, str] = {}
    for path in files:
        try:
            scenario = import_scenario(path)
        except ScenarioError as err:
            refused[path.name] = str(err)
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
        raise ValueError("no event windows in " + ", ".join(p.name for p in files))
    merged = WindowSet.concatenate(parts)
    # concatenate offsets episodes by part; put the event index back.
    merged.tensors["episode"] = torch.cat([p["episode"] for p in parts])
    return EventWindows(merged, events, refused, torch.cat(cut_flags))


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
                  command: str = "iann-mppi data benchmark") -> dict:
    started = time.time()
    data = event_windows(files)
    windows, mask = data.windows, data.windows["mask"]
    events = _flat(data.windows["episode"][:, None].expand_as(mask), mask)
    groups = {"all": np.ones(int(mask.sum()), dtype=bool),
              "cut_in": _flat(data.cut_in, mask),
              "interacting": _flat(windows["interacting"], mask)}
    speeds = windows["veh_hist"][..., -1, 3][mask].numpy()
    results: dict[str, dict] = {}
    per_vehicle: dict[str, dict[str, np.ndarray]] = {}
    baseline = None
    for name in (["cv"] + [p for p in predictors if p != "cv"]):
        errors = prediction_errors(benchmark_predictor(name), windows)
        per_vehicle[name] = errors
        if name == "cv":
            baseline = errors
        results[name] = summarize(errors, groups, events, None if name == "cv" else baseline)
    results = {k: v for k, v in results.items() if k in predictors}
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "command": command,
        "revision": git_revision(), "date": utc_now(), "machine": cpu_model(),
        "wall_s": round(time.time() - started, 1),
        "files": [p.name for p in files], "refused": data.refused, "events": data.events,
        "windows": len(windows), "predicted_vehicles": int(mask.sum()),
        "vehicle_speed_m_s": {"p5": float(np.percentile(speeds, 5)),
                              "median": float(np.median(speeds)),
                              "p95": float(np.percentile(speeds, 95))},
        "results": results,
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
        "Definitions (events, windows, groups, intervals): `iann_mppi_ros/tools/real_traffic.py`"
        " and `iann_mppi_ros/tools/commonroad.py`. ADE / FDE in metres over 2.4 s "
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
    return "\n".join(lines) + "\n"
