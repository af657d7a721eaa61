"""Training windows for the predictors, cut from recorded episodes (simulator or bag).

An :class:`EpisodeTracks` is one episode's states at the planner's rate. A window at step ``t``
holds what the planner would see then (the last ``history`` states of the ego and of the
vehicles it selects, oldest first) and what happened next (the following ``horizon`` states),
so training, evaluation and planning use the same inputs. Vehicle selection is the planner's
rule (``IannMppiPlanner.select_vehicles``: the ``max_vehicles`` nearest vehicles in the ego's
or an adjacent lane within ``vehicle_range`` m), padded to ``max_vehicles`` with a mask.
Before an agent's first observation its history is extrapolated backwards at its first speed
and heading, as the simulator pads the planner's histories at an episode start.

``veh_yield`` is the simulator's own label of the outcome a two-mode predictor learns: 1 where
the slot's vehicle treats the ego as a leader (yields, ``sim_node.behaviors``) during at least one
of the window's ``horizon`` future steps, 0 where it yields during none, -1 where it is not
known (bags and real traffic record no yields) or the slot is padded. ``veh_yield_now`` is the
same for the step that ended at the window's present (what the history can show).

``interacting`` marks the vehicles the quality bars are measured on: at some step of the
window (now or in the future) the ego is inside or next to the vehicle's yield zones, i.e. in
its lane corridor up to ``forced_range`` ahead, or in an adjacent corridor between half a
vehicle length behind and ``probabilistic_ahead`` ahead (the probabilistic zone without its
"moving toward the lane" condition). The geometry is the simulator's (see
``sim_node.behaviors``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y
from iann_mppi_ros.core.observation import RoadGeometry, padded_history
from iann_mppi_ros.core.yield_zones import YieldZoneGeometry
from iann_mppi_ros.predictors.features import HISTORY_STEPS

BEHAVIOR_IDS = {"probabilistic": 0, "uncooperative": 1, "cooperative": 2, "unknown": 3}


@dataclass
class EpisodeTracks:
    """One episode at the planner's rate ``dt``. ``vehicle_states [S, M, 4]`` is NaN where a
    vehicle was not observed (bags); the simulator observes all M at every step."""

    dt: float
    road: RoadGeometry
    ego_states: np.ndarray  # [S, 4]
    ego_size: tuple[float, float]
    vehicle_states: np.ndarray  # [S, M, 4]
    vehicle_sizes: np.ndarray  # [M, 2]
    behavior: str = "unknown"
    seed: int = -1
    termination: str = ""
    # [S, M] int8: 1 where vehicle m yielded to the ego during the control step from state s
    # to s + 1, 0 where it did not, -1 unknown (the last state; bags). None: no labels at all.
    vehicle_yielding: np.ndarray | None = None

    @property
    def num_steps(self) -> int:
        return int(self.ego_states.shape[0])


@dataclass
class WindowSet:
    """Windows as tensors (float32 states): ``ego_hist [W, T, 4]``, ``ego_fut [W, H, 4]``,
    ``veh_hist [W, N, T, 4]``, ``veh_fut [W, N, H, 4]``, ``mask [W, N]``, ``veh_size [W, N, 2]``,
    ``interacting [W, N]``, ``veh_yield [W, N]`` and ``veh_yield_now [W, N]`` (int8, 1 / 0 /
    -1 unknown: see the module docstring), ``vehicle_index [W, N]`` (column of each slot's
    vehicle in its episode's ``vehicle_states``, -1 where padded), ``lane_y [W]`` (target-lane
    centre), ``lane_width [W]``, ``behavior [W]``, ``episode [W]``, ``step [W]``, and the roads by
    ``road_index [W]``."""

    tensors: dict[str, torch.Tensor]
    roads: list[RoadGeometry] = field(default_factory=list)
    dt: float = 0.3

    def __len__(self) -> int:
        return int(self.tensors["ego_hist"].shape[0])

    def __getitem__(self, name: str) -> torch.Tensor:
        return self.tensors[name]

    def subset(self, index: torch.Tensor) -> WindowSet:
        return WindowSet({k: v[index] for k, v in self.tensors.items()}, self.roads, self.dt)

    def split_by_episode(self, fraction: float, seed: int) -> tuple[WindowSet, WindowSet]:
        """(train, validation) with whole episodes on either side (no leakage of overlapping
        windows); ``fraction`` of the episodes go to validation."""
        episodes = torch.unique(self["episode"])
        generator = torch.Generator().manual_seed(seed)
        order = episodes[torch.randperm(len(episodes), generator=generator)]
        count = max(1, round(fraction * len(episodes))) if len(episodes) > 1 else 0
        held = torch.isin(self["episode"], order[:count])
        return self.subset(~held), self.subset(held)

    def save(self, path) -> None:
        torch.save({"tensors": self.tensors, "dt": self.dt,
                    "roads": [_road_to_dict(r) for r in self.roads]}, path)

    @classmethod
    def load(cls, path) -> WindowSet:
        blob = torch.load(path, weights_only=True)
        return cls(blob["tensors"], [_road_from_dict(r) for r in blob["roads"]], blob["dt"])

    @classmethod
    def concatenate(cls, parts: list[WindowSet]) -> WindowSet:
        parts = [p for p in parts if len(p)]
        if not parts:
            raise ValueError("no windows to concatenate")
        parts = [_with_yield_labels(p) for p in parts]
        roads: list[RoadGeometry] = []
        tensors: dict[str, list[torch.Tensor]] = {k: [] for k in parts[0].tensors}
        episode_offset = 0
        for part in parts:
            for k, v in part.tensors.items():
                if k == "road_index":
                    v = v + len(roads)
                elif k == "episode":
                    v = v + episode_offset
                tensors[k].append(v)
            roads.extend(part.roads)
            episode_offset += int(part["episode"].max()) + 1
        return cls({k: torch.cat(v) for k, v in tensors.items()}, roads, parts[0].dt)


def _with_yield_labels(windows: WindowSet) -> WindowSet:
    """``windows`` with unknown (-1) yield labels where it has none (sets saved before the
    labels existed), so sets with and without them concatenate."""
    if all(key in windows.tensors for key in YIELD_LABELS):
        return windows
    unknown = torch.full(windows["mask"].shape, -1, dtype=torch.int8)
    return WindowSet({**{key: unknown.clone() for key in YIELD_LABELS}, **windows.tensors},
                     windows.roads, windows.dt)


YIELD_LABELS = ("veh_yield", "veh_yield_now")


def yield_labels(yielding: np.ndarray | None, t: int, horizon: int,
                 columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(veh_yield, veh_yield_now)`` int8 ``[N]`` of the window at step ``t`` for the slots'
    episode columns (``-1`` padded) from ``vehicle_yielding [S, M]`` (None: all unknown).
    A future with a known yield is 1 even where another of its steps is unknown."""
    future = np.full(len(columns), -1, dtype=np.int8)
    now = np.full(len(columns), -1, dtype=np.int8)
    if yielding is None:
        return future, now
    real = columns >= 0
    steps = yielding[t:t + horizon, columns[real]]  # [H, n]
    known = (steps >= 0).all(0)
    future[real] = np.where((steps == 1).any(0), 1, np.where(known, 0, -1))
    if t > 0:
        now[real] = yielding[t - 1, columns[real]]
    return future, now


def _road_to_dict(road: RoadGeometry) -> dict:
    return {"lane_centers_y": list(road.lane_centers_y), "lane_width": road.lane_width,
            "boundary_low_y": road.boundary_low_y, "boundary_high_y": road.boundary_high_y,
            "source_lane": road.source_lane, "target_lane": road.target_lane}


def _road_from_dict(values: dict) -> RoadGeometry:
    return RoadGeometry(lane_centers_y=tuple(values["lane_centers_y"]),
                        lane_width=values["lane_width"], boundary_low_y=values["boundary_low_y"],
                        boundary_high_y=values["boundary_high_y"],
                        source_lane=values["source_lane"], target_lane=values["target_lane"])


def select_vehicles(ego: np.ndarray, vehicles: np.ndarray, lane_width: float, count: int,
                    vehicle_range: float) -> np.ndarray:
    """The planner's selection (sorted indices into ``vehicles [M, 4]``; NaN rows skipped)."""
    observed = np.isfinite(vehicles).all(-1)
    lateral = np.abs(vehicles[:, Y] - ego[Y])
    longitudinal = np.abs(vehicles[:, X] - ego[X])
    with np.errstate(invalid="ignore"):
        near = observed & (lateral < 1.5 * lane_width) & (longitudinal < vehicle_range)
    candidates = np.flatnonzero(near)
    distance = np.hypot(vehicles[candidates, X] - ego[X], vehicles[candidates, Y] - ego[Y])
    order = np.argsort(distance, kind="stable")[:count]
    return np.sort(candidates[order])


def _padded_track(states: np.ndarray, dt: float) -> tuple[np.ndarray, int]:
    """``states [S, 4]`` with the rows before the first observation extrapolated backwards
    (NaN elsewhere kept); returns the track and the first observed step (S if never)."""
    observed = np.flatnonzero(np.isfinite(states).all(-1))
    if len(observed) == 0:
        return states, len(states)
    first = int(observed[0])
    out = states.copy()
    lags = dt * np.arange(first, 0, -1)
    s0 = states[first]
    out[:first, X] = s0[X] - lags * s0[V] * np.cos(s0[PSI])
    out[:first, Y] = s0[Y] - lags * s0[V] * np.sin(s0[PSI])
    out[:first, PSI] = s0[PSI]
    out[:first, V] = s0[V]
    return out, first


def interaction_flags(ego: np.ndarray, vehicles: np.ndarray, lengths: np.ndarray,
                      lane_width: float, zones: YieldZoneGeometry) -> np.ndarray:
    """``[N]``: at some row of ``ego [S, 4]`` / ``vehicles [N, S, 4]`` the ego is in or next
    to the vehicle's yield zones (see the module docstring)."""
    ahead = ego[None, :, X] - vehicles[..., X]
    lateral = np.abs(ego[None, :, Y] - vehicles[..., Y])
    half = 0.5 * lane_width
    forced = (lateral < half) & (ahead > 0.0) & (ahead <= zones.forced_range)
    beside = (lateral >= half) & (lateral < 3.0 * half) & (
        ahead >= -zones.probabilistic_behind_fraction * lengths[:, None]) & (
        ahead <= zones.probabilistic_ahead)
    return (forced | beside).any(-1)


WINDOW_HORIZON = 8  # future steps of a window: the planner's prediction horizon (2.4 s)


def build_windows(
    episodes: list[EpisodeTracks], history: int = HISTORY_STEPS, horizon: int = WINDOW_HORIZON,
    max_vehicles: int = 5, vehicle_range: float = 40.0, stride: int = 1,
    zones: YieldZoneGeometry | None = None,
) -> WindowSet:
    """Every ``stride``-th step with ``horizon`` future steps and at least one vehicle."""
    zones = zones or YieldZoneGeometry()
    rows: dict[str, list] = {k: [] for k in (
        "ego_hist", "ego_fut", "veh_hist", "veh_fut", "mask", "veh_size", "ego_size",
        "interacting", "veh_yield", "veh_yield_now", "vehicle_index", "lane_y", "lane_width",
        "behavior", "episode", "step", "road_index")}
    roads: list[RoadGeometry] = []
    dt = episodes[0].dt if episodes else 0.3
    for e, episode in enumerate(episodes):
        if abs(episode.dt - dt) > 1e-6:
            raise ValueError(f"episode {e} has dt={episode.dt}, the others {dt}")
        roads.append(episode.road)
        tracks = [_padded_track(episode.vehicle_states[:, m], dt)
                  for m in range(episode.vehicle_states.shape[1])]
        padded = np.stack([t for t, _ in tracks], 1) if tracks else np.zeros(
            (episode.num_steps, 0, 4))
        first_seen = np.array([f for _, f in tracks], dtype=int)
        lane_width = episode.road.lane_width
        lane_y = episode.road.lane_centers_y[episode.road.target_lane]
        for t in range(0, episode.num_steps - horizon, stride):
            ego_now = episode.ego_states[t]
            now = padded[t]
            future = padded[t + 1:t + horizon + 1]  # [H, M, 4]
            # Only vehicles seen now, through the whole future, and over the history since
            # their first observation (gaps in a recording disqualify a vehicle).
            start = max(t - history + 1, 0)
            complete = np.isfinite(future).all((0, 2)) & np.isfinite(
                padded[start:t + 1]).all((0, 2)) & (first_seen <= t)
            candidates = np.where(complete[:, None], now, np.nan)
            chosen = select_vehicles(ego_now, candidates, lane_width, max_vehicles,
                                     vehicle_range)
            if len(chosen) == 0:
                continue
            n = len(chosen)
            veh_hist = np.zeros((max_vehicles, history, 4))
            veh_fut = np.zeros((max_vehicles, horizon, 4))
            mask = np.zeros(max_vehicles, dtype=bool)
            sizes = np.zeros((max_vehicles, 2))
            flags = np.zeros(max_vehicles, dtype=bool)
            columns = np.full(max_vehicles, -1)
            columns[:n] = chosen
            for slot, m in enumerate(chosen):
                veh_hist[slot] = padded_history(padded[: t + 1, m], history, dt)
                veh_fut[slot] = future[:, m]
            mask[:n] = True
            sizes[:n] = episode.vehicle_sizes[chosen]
            ego_hist = padded_history(episode.ego_states[: t + 1], history, dt)
            ego_fut = episode.ego_states[t + 1:t + horizon + 1]
            ego_path = np.concatenate([ego_hist[-1:], ego_fut], 0)
            veh_path = np.concatenate([veh_hist[:n, -1:], veh_fut[:n]], 1)
            flags[:n] = interaction_flags(ego_path, veh_path, sizes[:n, 0], lane_width, zones)
            veh_yield, veh_yield_now = yield_labels(episode.vehicle_yielding, t, horizon,
                                                    columns)
            for key, value in (("ego_hist", ego_hist), ("ego_fut", ego_fut),
                               ("veh_hist", veh_hist), ("veh_fut", veh_fut), ("mask", mask),
                               ("veh_size", sizes), ("ego_size", np.asarray(episode.ego_size)),
                               ("interacting", flags), ("veh_yield", veh_yield),
                               ("veh_yield_now", veh_yield_now), ("vehicle_index", columns),
                               ("lane_y", lane_y),
                               ("lane_width", lane_width),
                               ("behavior", BEHAVIOR_IDS.get(episode.behavior, 3)),
                               ("episode", e), ("step", t), ("road_index", e)):
                rows[key].append(value)
    if not rows["ego_hist"]:
        raise ValueError("no windows: episodes too short or no vehicles near the ego")
    tensors = {}
    for key, values in rows.items():
        array = np.asarray(values) if np.isscalar(values[0]) else np.stack(values)
        if array.dtype == bool or key in YIELD_LABELS:
            tensors[key] = torch.from_numpy(array)
        elif key in ("behavior", "episode", "step", "road_index", "vehicle_index"):
            tensors[key] = torch.from_numpy(array.astype(np.int64))
        else:
            tensors[key] = torch.from_numpy(array.astype(np.float32))
    return WindowSet(tensors, roads, dt)
