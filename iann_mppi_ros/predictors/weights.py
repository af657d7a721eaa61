"""Trained weights: a directory of ``<model>.pt`` state dicts and a ``manifest.json``.

The manifest records, per model, the file, its sha256 and size, the architecture config and how
it was trained. Loading checks the file against the recorded sha256 *before* unpickling
anything, and then loads with ``torch.load(weights_only=True)`` (tensors only, no code), so a
tampered, truncated or swapped file is refused with an error that says which file and what to
do. Every failure, whatever the damage (an empty or truncated file, a manifest that is not
JSON, an unknown architecture key, tensors of the wrong shape), is a :class:`WeightsError` of
one line naming the file and what is wrong. The package ships one such directory
(``predictors/weights/``); ``iann-mppi train`` writes new ones.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pickle
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from iann_mppi_ros.core.errors import joined_lines
from iann_mppi_ros.predictors.features import HISTORY_STEPS, SAMPLE_PERIOD_S
from iann_mppi_ros.predictors.sgan import SganConfig, SganGenerator
from iann_mppi_ros.predictors.student import StudentConfig, StudentNet

SHIPPED_WEIGHTS = Path(__file__).resolve().parent / "weights"
MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = 1


class WeightsError(RuntimeError):
    """Weights missing, tampered with, or not matching the model; a one-line message naming
    the file."""


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def read_manifest(directory: Path) -> dict[str, Any]:
    path = Path(directory) / MANIFEST_NAME
    if not path.exists():
        raise WeightsError(f"no {MANIFEST_NAME} in {directory}: not a weights directory "
                           "(train one with `iann-mppi train`)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise WeightsError(f"{path}: not a readable JSON manifest: {joined_lines(err)}") from None
    if not isinstance(manifest, dict):
        raise WeightsError(f"{path}: the manifest is not a JSON object")
    if manifest.get("format") != MANIFEST_FORMAT:
        raise WeightsError(f"{path}: unsupported manifest format {manifest.get('format')!r}")
    if not isinstance(manifest.get("models", {}), dict):
        raise WeightsError(f"{path}: 'models' is not a JSON object")
    return manifest


def _manifest_entry(directory: Path, name: str) -> dict[str, Any]:
    """Model ``name``'s manifest entry, its ``file``, ``sha256`` and ``config`` checked."""
    manifest = read_manifest(directory)
    path = directory / MANIFEST_NAME
    entry = manifest.get("models", {}).get(name)
    if entry is None:
        raise WeightsError(f"{path} has no '{name}' model "
                           f"(has: {sorted(manifest.get('models', {}))})")
    if not isinstance(entry, dict):
        raise WeightsError(f"{path}: model '{name}' is not a JSON object")
    for key, kind in (("file", str), ("sha256", str), ("config", dict)):
        if not isinstance(entry.get(key), kind):
            raise WeightsError(f"{path}: model '{name}' has no {kind.__name__} '{key}'")
    if Path(entry["file"]).name != entry["file"]:
        raise WeightsError(f"{path}: model '{name}' file {entry['file']!r} is not a file name "
                           "in the weights directory")
    return entry


def write_weights(directory: Path, name: str, module: nn.Module, config: dict[str, Any],
                  info: dict[str, Any] | None = None) -> dict[str, Any]:
    """Save ``module``'s state dict as ``<name>.pt`` and record it in the manifest."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    file = directory / f"{name}.pt"
    state = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    torch.save(state, file)
    manifest_path = directory / MANIFEST_NAME
    manifest = (json.loads(manifest_path.read_text()) if manifest_path.exists()
                else {"format": MANIFEST_FORMAT, "models": {}})
    entry = {"file": file.name, "sha256": sha256_of(file), "bytes": file.stat().st_size,
             "parameters": sum(int(v.numel()) for v in state.values()), "config": config,
             **(info or {})}
    manifest["models"][name] = entry
    manifest_path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return entry


def load_state(directory: Path | str | None, name: str) -> tuple[dict[str, torch.Tensor], dict]:
    """``(state_dict, manifest entry)`` of model ``name``, integrity-checked."""
    directory = Path(directory) if directory is not None else SHIPPED_WEIGHTS
    entry = _manifest_entry(directory, name)
    file = directory / entry["file"]
    if not file.exists():
        raise WeightsError(f"weights file {file} is missing")
    actual = sha256_of(file)
    if actual != entry["sha256"]:
        raise WeightsError(
            f"refusing {file}: its sha256 {actual} does not match {entry['sha256']} recorded "
            f"in {directory / MANIFEST_NAME}. The file was modified or comes from another "
            "training run; restore it, or retrain with `iann-mppi train` and load that output "
            "directory instead.")
    try:
        state = torch.load(file, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        # torch's own text suggests weights_only=False, i.e. running the file's code: never.
        found = re.search(r"GLOBAL (\S+)", str(err))
        detail = f" (it refers to {found.group(1)})" if found else ""
        raise WeightsError(
            f"refusing {file}: it holds more than tensors{detail}, so loading it could run "
            "code. Weights written by `iann-mppi train` hold tensors only; retrain, or "
            "restore the file.") from None
    except Exception as err:  # noqa: BLE001 - torch raises RuntimeError, EOFError, ... on damage
        reason = ("the file is empty" if file.stat().st_size == 0
                  else f"not a complete torch file ({joined_lines(err)})")
        raise WeightsError(f"cannot load {file}: {reason}") from None
    if not (isinstance(state, dict)
            and all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items())):
        raise WeightsError(f"cannot load {file}: it holds a {type(state).__name__}, not a state "
                           "dict of named tensors")
    return state, entry


# Every run before the manifest recorded its ``inputs`` (the shipped weights included) was
# trained on the default windows (model card).
LEGACY_INPUTS = {"history_steps": HISTORY_STEPS, "sample_period_s": SAMPLE_PERIOD_S}


def trained_inputs(directory: Path | str | None, name: str) -> tuple[int, float]:
    """``(history_steps, sample_period_s)`` model ``name`` was trained on."""
    directory = Path(directory) if directory is not None else SHIPPED_WEIGHTS
    entry = read_manifest(directory).get("models", {}).get(name, {})
    recorded = entry.get("inputs", {}) if isinstance(entry, dict) else {}
    try:
        inputs = {**LEGACY_INPUTS, **recorded}
        steps, period = inputs["history_steps"], inputs["sample_period_s"]
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 2:
            raise ValueError(f"history_steps {steps!r} is not an integer >= 2")
        if isinstance(period, bool) or not isinstance(period, int | float) or not period > 0:
            raise ValueError(f"sample_period_s {period!r} is not a number > 0")
    except (TypeError, ValueError) as err:
        raise WeightsError(f"{directory / MANIFEST_NAME}: model '{name}' inputs: "
                           f"{joined_lines(err)}") from None
    return steps, float(period)


def _build(architecture: type[nn.Module], config_type: type, entry: Mapping[str, Any],
           state: dict[str, torch.Tensor], file: Path) -> nn.Module:
    """``architecture(config_type(**entry["config"]))`` holding ``state``: WeightsError for a
    config key the architecture does not know, a config it cannot be built with, or tensors
    that do not fit it."""
    known = [f.name for f in dataclasses.fields(config_type)]
    unknown = sorted(set(entry["config"]) - set(known))
    if unknown:
        raise WeightsError(f"{file}: the manifest's config has unknown key '{unknown[0]}' for "
                           f"{architecture.__name__} (known: {known})")
    try:
        module = architecture(config_type(**entry["config"]))
    except Exception as err:  # noqa: BLE001 - e.g. a negative layer size from torch
        raise WeightsError(f"{file}: the manifest's config {entry['config']} does not build a "
                           f"{architecture.__name__}: {joined_lines(err)}") from None
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as error:
        raise WeightsError(f"{file} does not fit the {architecture.__name__} architecture "
                           f"recorded in the manifest: {joined_lines(error)}") from None
    return module.eval()


def _file_of(directory: Path | str | None, entry: Mapping[str, Any]) -> Path:
    return (Path(directory) if directory is not None else SHIPPED_WEIGHTS) / entry["file"]


def load_teacher(directory: Path | str | None = None) -> SganGenerator:
    state, entry = load_state(directory, "teacher")
    return _build(SganGenerator, SganConfig, entry, state, _file_of(directory, entry))


def load_student(directory: Path | str | None = None, name: str = "student") -> StudentNet:
    """The deterministic student, or with ``name="student_stochastic"`` the stochastic one."""
    state, entry = load_state(directory, name)
    return _build(StudentNet, StudentConfig, entry, state, _file_of(directory, entry))
