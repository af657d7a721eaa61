"""Trained weights: a directory of ``<model>.pt`` state dicts and a ``manifest.json``.

The manifest records, per model, the file, its sha256 and size, the architecture config and
how it was trained. Loading checks the file against the recorded sha256 *before* unpickling
anything, and then loads with ``torch.load(weights_only=True)`` (tensors only, no code), so a
tampered, truncated or swapped file is refused with an error that says which file and what to
do. The package ships one such directory (``predictors/weights/``); ``iann-mppi train`` writes
new ones.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import re
from pathlib import Path
from typing import Any

import torch
from torch import nn

from iann_mppi_ros.predictors.features import HISTORY_STEPS, SAMPLE_PERIOD_S
from iann_mppi_ros.predictors.sgan import SganConfig, SganGenerator
from iann_mppi_ros.predictors.student import StudentConfig, StudentNet

SHIPPED_WEIGHTS = Path(__file__).resolve().parent / "weights"
MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = 1


class WeightsError(RuntimeError):
    """Weights missing, tampered with, or not matching the model."""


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
    manifest = json.loads(path.read_text())
    if manifest.get("format") != MANIFEST_FORMAT:
        raise WeightsError(f"{path}: unsupported manifest format {manifest.get('format')!r}")
    return manifest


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
    manifest = read_manifest(directory)
    entry = manifest.get("models", {}).get(name)
    if entry is None:
        raise WeightsError(f"{directory / MANIFEST_NAME} has no '{name}' model "
                           f"(has: {sorted(manifest.get('models', {}))})")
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
    except (RuntimeError, EOFError, OSError) as err:
        raise WeightsError(f"cannot load {file}: {str(err).splitlines()[0]}") from None
    return state, entry


# Every run before the manifest recorded its ``inputs`` (the shipped weights included) was
# trained on the default windows (model card).
LEGACY_INPUTS = {"history_steps": HISTORY_STEPS, "sample_period_s": SAMPLE_PERIOD_S}


def trained_inputs(directory: Path | str | None, name: str) -> tuple[int, float]:
    """``(history_steps, sample_period_s)`` model ``name`` was trained on."""
    directory = Path(directory) if directory is not None else SHIPPED_WEIGHTS
    entry = read_manifest(directory).get("models", {}).get(name, {})
    inputs = {**LEGACY_INPUTS, **entry.get("inputs", {})}
    return int(inputs["history_steps"]), float(inputs["sample_period_s"])


def _build(module: nn.Module, state: dict[str, torch.Tensor], file: str) -> nn.Module:
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as error:
        raise WeightsError(f"{file} does not fit the {type(module).__name__} architecture "
                           f"recorded in the manifest: {error}") from None
    return module.eval()


def load_teacher(directory: Path | str | None = None) -> SganGenerator:
    state, entry = load_state(directory, "teacher")
    return _build(SganGenerator(SganConfig(**entry["config"])), state, entry["file"])


def load_student(directory: Path | str | None = None, name: str = "student") -> StudentNet:
    """The deterministic student, or with ``name="student_stochastic"`` the stochastic one."""
    state, entry = load_state(directory, name)
    return _build(StudentNet(StudentConfig(**entry["config"])), state, entry["file"])
