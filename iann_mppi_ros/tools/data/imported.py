"""Imported real traffic as training data, with whole groups of files held out.

Sources (``iann-mppi train --from-import PATH``):

- a folder of CommonRoad files (``SCENARIO_GLOB``, as ``iann-mppi data benchmark
  --scenarios`` reads it; the fetch cache's scenarios folder is one): every file imported,
  every vehicle with a complete recording long enough for a window the ego once (the
  benchmark's fine-tuning episodes, ``scenario_episodes_all``);
- a file written by ``iann-mppi data commonroad -o``: its episodes as they were imported
  (``--ego changers`` or ``all``), with the source file and vehicle ids each carries.

Files that share a vehicle (same obstacle id and size) cut pieces of one recording and form one
group (:func:`vehicle_groups`, which ``real_traffic.file_groups`` uses too); a hold-out takes
whole groups, so no vehicle of a held-out file is ever seen in training. The split goes into
the weights manifest (``training.imports``), and the real-traffic benchmark refuses to evaluate
weights on a group holding a file they trained on (:func:`trained_groups`).
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from iann_mppi_ros.predictors import WEIGHTED_PREDICTORS
from iann_mppi_ros.predictors.dataset import WINDOW_HORIZON, EpisodeTracks
from iann_mppi_ros.predictors.weights import read_manifest, sha256_of
from iann_mppi_ros.tools.data.commonroad import ImportedScenario, ScenarioError, import_scenario
from iann_mppi_ros.tools.data.episode_file import blob_episode, read_episode_blob

SCENARIO_GLOB = "USA_US101-*.xml"  # what the benchmark and the log replay read from a folder
HOLDOUT_EVENTS, HOLDOUT_NONE, FRACTION_PREFIX = "events", "none", "fraction:"

VehicleKey = tuple[str, float, float]  # obstacle id, length, width (rounded to mm)


class ImportSourceError(ValueError):
    """An import source or hold-out choice that cannot be used; the message names it."""


@dataclass
class ImportedFile:
    """The episodes of one recorded file and what grouping needs of it."""

    name: str  # the CommonRoad benchmark id
    source: str  # the path it was read from
    episodes: list[EpisodeTracks] = field(default_factory=list)
    vehicles: set[VehicleKey] = field(default_factory=set)
    lane_changes: int = 0
    sha256: str | None = None  # of the XML file, where it was read directly


def vehicle_keys(ids: list[str], sizes: np.ndarray) -> set[VehicleKey]:
    return {(str(vid), round(float(size[0]), 3), round(float(size[1]), 3))
            for vid, size in zip(ids, sizes, strict=True)}


def vehicle_groups(keys: dict[str, set[VehicleKey]]) -> list[list[str]]:
    """Names grouped by shared vehicle keys, transitively; groups and members sorted."""
    names = sorted(keys)
    parent = {n: n for n in names}

    def root(n: str) -> str:
        while parent[n] != n:
            n = parent[n]
        return n

    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if keys[a] & keys[b]:
                parent[root(b)] = root(a)
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(root(n), []).append(n)
    return sorted(groups.values())


def scenario_file(scenario: ImportedScenario, source: Path,
                  episodes: list[EpisodeTracks]) -> ImportedFile:
    return ImportedFile(scenario.benchmark_id, str(source), episodes,
                        vehicle_keys(scenario.vehicle_ids, scenario.vehicle_sizes),
                        len(scenario.lane_changes()), sha256_of(source))


def episode_source(scenario: ImportedScenario, ego: int) -> dict[str, Any]:
    """What ``data commonroad -o`` stores beside an episode (``ego``: its column) so that a
    training run can group it with the other episodes of its recording."""
    others = [m for m in range(len(scenario.vehicle_ids)) if m != ego]
    return {"file": scenario.benchmark_id, "ego_id": scenario.vehicle_ids[ego],
            "vehicle_ids": [scenario.vehicle_ids[m] for m in others],
            "file_lane_changes": len(scenario.lane_changes())}


def scenario_episodes_all(scenario: ImportedScenario, horizon: int) -> list[EpisodeTracks]:
    """One episode per vehicle of ``scenario`` recorded for more than ``horizon`` steps, as the
    ego (the benchmark's fine-tuning episodes and the training imports); a vehicle with gaps or
    off the road is left out."""
    scenario.check_episode_budget(list(range(len(scenario.vehicle_ids))))
    out = []
    for m in range(len(scenario.vehicle_ids)):
        first, last = scenario.recorded_steps(m)
        if last - first >= horizon + 1:
            try:
                out.append(scenario.episode(m))
            except ScenarioError:
                continue  # a vehicle with gaps or off the road: not a training ego
    return out


def _read_folder(folder: Path, log) -> tuple[list[ImportedFile], dict[str, str]]:
    files = sorted(folder.glob(SCENARIO_GLOB))
    if not files:
        raise ImportSourceError(f"{folder}: no {SCENARIO_GLOB} (run `iann-mppi data fetch`, "
                                "or give the folder the benchmark reads)")
    out, refused = [], {}
    for path in files:
        try:
            scenario = import_scenario(path)
            episodes = scenario_episodes_all(scenario, WINDOW_HORIZON)
        except ScenarioError as err:
            refused[path.name] = str(err)
            log(f"REFUSED {err}")
            continue
        out.append(scenario_file(scenario, path, episodes))
    return out, refused


def _read_episode_file(path: Path) -> list[ImportedFile]:
    try:
        blob = read_episode_blob(path)
    except Exception as err:  # noqa: BLE001 - torch raises many kinds on a foreign file
        raise ImportSourceError(f"--from-import {path}: not an episode file of `iann-mppi data "
                                f"commonroad -o` ({type(err).__name__})") from None
    if not isinstance(blob, list) or not all(isinstance(b, dict) for b in blob):
        raise ImportSourceError(f"--from-import {path}: not a list of episodes")
    by_name: dict[str, ImportedFile] = {}
    for index, entry in enumerate(blob):
        source = entry.get("source")
        if not isinstance(source, dict):
            raise ImportSourceError(f"{path}: episode {index} does not say which file and "
                                    "vehicles it comes from (written by an older `iann-mppi "
                                    "data commonroad -o`); import the files again")
        try:
            episode = blob_episode(entry)
            name = str(source["file"])
            ego = vehicle_keys([str(source["ego_id"])], np.asarray([episode.ego_size]))
            others = vehicle_keys([str(v) for v in source["vehicle_ids"]],
                                  episode.vehicle_sizes)
            lane_changes = int(source["file_lane_changes"])
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise ImportSourceError(f"{path}: episode {index} is incomplete ({err!r})") from None
        item = by_name.setdefault(name, ImportedFile(name, str(path)))
        item.episodes.append(episode)
        item.vehicles |= ego | others
        item.lane_changes = lane_changes
    return list(by_name.values())


def read_imports(paths: list[Path], log=print) -> tuple[dict[str, ImportedFile], dict[str, str]]:
    """The files of every source by name, and the files refused (name -> reason). A file in
    two sources is refused as a whole (its episodes would count twice)."""
    files: dict[str, ImportedFile] = {}
    refused: dict[str, str] = {}
    for path in paths:
        if path.is_dir():
            items, bad = _read_folder(path, log)
            refused.update(bad)
        elif path.is_file():
            items = _read_episode_file(path)
        else:
            raise ImportSourceError(f"--from-import {path}: no such file or folder")
        for item in items:
            if item.name in files:
                raise ImportSourceError(f"file {item.name} is in both "
                                        f"{files[item.name].source} and {item.source}; give "
                                        "each recording once")
            files[item.name] = item
    if not files:
        raise ImportSourceError("--from-import: no file could be imported from "
                           + ", ".join(str(p) for p in paths))
    return files, refused


def choose_holdout(groups: list[list[str]], lane_changes: dict[str, int], spec: str,
                   seed: int) -> list[list[str]]:
    """The held-out groups for ``spec``: ``events`` every group with a lane change or ramp
    merge (the groups the real-traffic benchmark evaluates), ``none``, ``fraction:F`` a share
    F of the groups (at least one for F > 0) drawn with ``seed``, or comma-separated file
    names (each holds out its whole group)."""
    if spec == HOLDOUT_EVENTS:
        return [g for g in groups if any(lane_changes.get(n, 0) for n in g)]
    if spec == HOLDOUT_NONE:
        return []
    if spec.startswith(FRACTION_PREFIX):
        try:
            share = float(spec[len(FRACTION_PREFIX):])
        except ValueError:
            share = float("nan")
        if not 0.0 <= share < 1.0:  # also NaN
            raise ImportSourceError(f"--holdout-groups {spec!r}: the fraction must be in "
                                    "[0, 1)")
        count = max(1, round(share * len(groups))) if share > 0 else 0
        chosen = set(random.Random(seed).sample(range(len(groups)), min(count, len(groups))))
        return [g for i, g in enumerate(groups) if i in chosen]
    names = [n.strip().removesuffix(".xml") for n in spec.split(",") if n.strip()]
    known = {n for g in groups for n in g}
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise ImportSourceError(
            f"--holdout-groups: unknown file '{(unknown or [spec])[0]}' (imported: "
            f"{', '.join(sorted(known))}; or {HOLDOUT_EVENTS}, {HOLDOUT_NONE}, "
            f"{FRACTION_PREFIX}F)")
    return [g for g in groups if set(g) & set(names)]


@dataclass
class ImportSplit:
    """Which imported files train and which are held out (whole groups)."""

    sources: list[str]
    holdout: str
    seed: int
    groups: list[list[str]]
    held_out_groups: list[list[str]]
    refused: dict[str, str]
    files: dict[str, ImportedFile]

    @property
    def held_out_files(self) -> list[str]:
        return sorted(n for g in self.held_out_groups for n in g)

    @property
    def train_files(self) -> list[str]:
        held = set(self.held_out_files)
        return sorted(n for n in self.files if n not in held)

    def train_episodes(self) -> list[EpisodeTracks]:
        return [e for n in self.train_files for e in self.files[n].episodes]

    def manifest(self, windows: dict[str, int] | None = None) -> dict[str, Any]:
        """The manifest's ``training.imports``: files used for training (and model
        selection), files held out, the groups, and how they were chosen."""
        return {"sources": self.sources, "holdout": self.holdout, "holdout_seed": self.seed,
                "groups": self.groups, "held_out_groups": self.held_out_groups,
                "train_files": self.train_files, "held_out_files": self.held_out_files,
                "refused": self.refused,
                "sha256": {n: f.sha256 for n, f in sorted(self.files.items()) if f.sha256},
                "episodes": len(self.train_episodes()), **(windows or {})}


def split_imports(paths: list[Path], holdout: str, seed: int, log=print) -> ImportSplit:
    files, refused = read_imports(paths, log)
    groups = vehicle_groups({n: f.vehicles for n, f in files.items()})
    held = choose_holdout(groups, {n: f.lane_changes for n, f in files.items()}, holdout, seed)
    split = ImportSplit([str(p) for p in paths], holdout, seed, groups, held, refused, files)
    if not split.train_episodes():
        raise ImportSourceError(
            f"--holdout-groups {holdout}: nothing left to train on (held out "
            f"{', '.join(split.held_out_files) or 'nothing'}; training files "
            f"{', '.join(split.train_files) or 'none'} hold no episode). An episode file of "
            "`data commonroad --ego changers` holds only lane-change files: use --ego all or "
            "the scenarios folder")
    return split


# -- the benchmark's side ----------------------------------------------------------------------
def weights_model(predictor: str) -> str | None:
    """The weights model behind a benchmark predictor name (``NAME@speed``, the fine-tuned
    student's base), None for the non-learned ones."""
    base = predictor.split("@", 1)[0]
    return base if base in WEIGHTED_PREDICTORS else None


def imported_training_files(weights: Path | None, model: str) -> set[str]:
    """The imported files model ``model`` of ``weights`` (None: the shipped ones) trained on,
    from its manifest's ``training.imports``: ``train_files`` and the files the weights it
    started from trained on (``inherited_train_files``); none recorded: none."""
    from iann_mppi_ros.predictors.weights import SHIPPED_WEIGHTS, WeightsError

    directory = Path(weights) if weights is not None else SHIPPED_WEIGHTS
    entry = read_manifest(directory).get("models", {}).get(model)
    if not isinstance(entry, dict):
        return set()
    imports = (entry.get("training") or {}).get("imports")
    if imports is None:
        return set()
    if not isinstance(imports, dict):
        raise WeightsError(f"{directory}: model '{model}' training.imports is not an object")
    out: set[str] = set()
    for key in ("train_files", "inherited_train_files"):
        files = imports.get(key, [])
        if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
            raise WeightsError(f"{directory}: model '{model}' training.imports.{key} is not a "
                               "list of file names")
        out |= set(files)
    return out


def trained_groups(groups: list[list[str]], predictors: list[str],
                   weights: Path | None) -> dict[str, list[list[str]]]:
    """Per learned predictor, the groups (of the benchmark's files) holding a file its weights
    trained on: evaluating it there would score it on its training data."""
    out: dict[str, list[list[str]]] = {}
    for name in predictors:
        model = weights_model(name)
        if model is None:
            continue
        trained = imported_training_files(weights, model)
        hit = [g for g in groups if trained & set(g)]
        if hit:
            out[name] = hit
    return out
