"""Episodes on disk: the files ``iann-mppi data commonroad -o`` and ``data generate`` write
(torch-saved lists of plain dicts, loaded with ``weights_only``), with their yield labels and,
for imported episodes, their sources."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from iann_mppi_ros.predictors.dataset import EpisodeTracks, _road_from_dict, _road_to_dict


def episodes_to_blob(episodes: list[EpisodeTracks],
                     sources: list[dict] | None = None) -> list[dict]:
    """``sources``: per episode, its file and vehicle ids (``imported.episode_source``), so that
    ``iann-mppi train --from-import`` can group files sharing vehicles."""
    blob = [{"dt": e.dt, "road": _road_to_dict(e.road),
             "ego_states": torch.from_numpy(e.ego_states), "ego_size": list(e.ego_size),
             "vehicle_states": torch.from_numpy(e.vehicle_states),
             "vehicle_sizes": torch.from_numpy(e.vehicle_sizes), "behavior": e.behavior,
             "seed": e.seed, "termination": e.termination,
             **({} if e.vehicle_yielding is None else
                {"vehicle_yielding": torch.from_numpy(e.vehicle_yielding.astype(np.int8))})}
            for e in episodes]
    for entry, source in zip(blob, sources or [], strict=False):
        entry["source"] = source
    return blob


def read_episode_blob(path: str | Path) -> list[dict]:
    return torch.load(path, weights_only=True)


def blob_episode(b: dict) -> EpisodeTracks:
    return EpisodeTracks(dt=b["dt"], road=_road_from_dict(b["road"]),
                         ego_states=b["ego_states"].numpy(),
                         ego_size=(float(b["ego_size"][0]), float(b["ego_size"][1])),
                         vehicle_states=b["vehicle_states"].numpy(),
                         vehicle_sizes=b["vehicle_sizes"].numpy(), behavior=b["behavior"],
                         seed=b["seed"], termination=b["termination"],
                         vehicle_yielding=(b["vehicle_yielding"].numpy()
                                           if "vehicle_yielding" in b else None))


def load_episodes(path: str | Path) -> list[EpisodeTracks]:
    """Episodes written by ``iann-mppi data commonroad -o`` or ``data generate`` (with their
    yield labels where the file has them)."""
    return [blob_episode(b) for b in read_episode_blob(path)]
