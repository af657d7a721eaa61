"""Training episodes driven by the closed-loop planner itself, with exploration.

The scripted data policy (``training_data``) rarely visits the states the planner lives in:
hovering at the lane line, pushes into a driver's zone, the forced zone. Here the planner
(``IannMppiPlanner``, any predictor: ``cv``, ``idm_oracle``, ``idm``, or a neural one from
weights) drives the simulator's ego as in ``iann-mppi eval``, and what it executes is
perturbed so that the data also hold the states next to its own (DAgger-style: a later round
can drive with the student trained on the previous round's data; the rounds are the caller's).

Exploration (:class:`Exploration`), drawn per episode from the episode's own stream
``episode_stream(seed, EXPLORATION_STREAM)``, never from the world's scene or yield streams,
so the traffic of seed ``s`` is the same whatever the exploration:

- command noise: an AR(1) perturbation (time constant ``correlation_s``) added to the
  executed steering and acceleration, std ``steer_std`` / ``accel_std`` scaled per episode by
  a U(0, 1) draw (so the data range from nearly on-policy to strongly perturbed), the sum
  clipped to the planner's bounds;
- goal / timing: the planner's reference speed (the observation's) scaled per episode by
  ``1 + U(-s, s)`` with ``s = reference_speed_scale``: a faster or slower ego meets other gaps
  and attempts at other times.

The planner's own sampling is reseeded from the seed (``planner.reset(seed)``), so an
episode depends only on its seed, its settings and the thread count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.predictor import Predictor
from iann_mppi_ros.predictors.dataset import EpisodeTracks
from iann_mppi_ros.tools.data.training_data import yield_record
from sim_node.config import SimConfig
from sim_node.world import EXPLORATION_STREAM, TrafficWorld, episode_stream

ORACLE = "idm_oracle"  # the IDM predictor given the simulator's zones (as the calibration)


@dataclass(frozen=True)
class Exploration:
    """Perturbations of the planner-driven data (module doc). All zero: the planner as is."""

    steer_std: float = 0.0  # [rad] executed steering perturbation (before the episode scale)
    accel_std: float = 0.0  # [m/s^2]
    correlation_s: float = 1.0  # [s] AR(1) time constant of the perturbation
    reference_speed_scale: float = 0.0  # reference speed x (1 + U(-s, s)), per episode

    def __post_init__(self) -> None:
        for name in ("steer_std", "accel_std", "reference_speed_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"Exploration.{name} must be >= 0, got {value}")
        if not self.reference_speed_scale < 1.0:
            raise ValueError("Exploration.reference_speed_scale must be < 1, got "
                             f"{self.reference_speed_scale}")
        if not (math.isfinite(self.correlation_s) and self.correlation_s > 0.0):
            raise ValueError(f"Exploration.correlation_s must be > 0, got {self.correlation_s}")


class CommandPerturbation:
    """One episode's draws of :class:`Exploration` (its own random stream)."""

    def __init__(self, exploration: Exploration, rng: np.random.Generator, dt: float) -> None:
        self.exploration = exploration
        self.rng = rng
        self.scale = rng.uniform(0.0, 1.0)
        self.speed_factor = 1.0 + rng.uniform(-1.0, 1.0) * exploration.reference_speed_scale
        self.decay = math.exp(-dt / exploration.correlation_s)
        self.state = np.zeros(2)

    def next(self) -> np.ndarray:
        """This step's (steering, acceleration) offset."""
        e = self.exploration
        std = self.scale * np.array([e.steer_std, e.accel_std])
        innovation = self.rng.standard_normal(2) * math.sqrt(1.0 - self.decay ** 2)
        self.state = self.decay * self.state + innovation
        return std * self.state


@dataclass
class PlannerEpisode:
    """A planner-driven episode: its tracks (with the drivers' yield labels,
    ``vehicle_yielding``) and what the exploration did."""

    tracks: EpisodeTracks
    mean_abs_perturbation: tuple[float, float]  # executed - planned (steering, acceleration)
    speed_factor: float


def oracle_predictor(sim: SimConfig, behavior: str) -> Predictor:
    """The IDM predictor given the simulator's zone definition and yield cap of ``behavior``
    (the ``idm_oracle`` of ``scripts/calibrate_sticky_yield.py``)."""
    from iann_mppi_ros.predictors.idm_predictor import IdmPredictor

    config = sim.behaviors.get(behavior)
    return IdmPredictor(zones=config.zone_geometry(sim.zones),
                        yield_decel_limit=config.yield_decel_limit)


def episode_tracks(world: TrafficWorld, behavior: str, seed: int) -> EpisodeTracks:
    """The world's finished episode as tracks, with its yield labels."""
    log = world.log
    return EpisodeTracks(
        dt=log.dt, road=world.road, ego_states=np.stack(log.ego_states),
        ego_size=tuple(log.ego_size), vehicle_states=np.stack(log.vehicle_states),
        vehicle_sizes=np.asarray(log.vehicle_sizes), behavior=behavior, seed=seed,
        termination=world.status.termination_reason, vehicle_yielding=yield_record(log))


def run_planner_episode(world: TrafficWorld, planner: IannMppiPlanner, seed: int,
                        behavior: str, exploration: Exploration | None = None,
                        max_steps: int | None = None) -> PlannerEpisode:
    """One closed-loop episode, the planner's commands perturbed by ``exploration``."""
    exploration = exploration or Exploration()
    obs = world.reset(seed, behavior)
    planner.reset(seed)
    cfg = planner.config
    low = np.array([cfg.steering_min, cfg.accel_min])
    high = np.array([cfg.steering_max, cfg.accel_max])
    perturbation = CommandPerturbation(exploration, episode_stream(seed, EXPLORATION_STREAM),
                                       world.config.episode.dt)
    offsets: list[np.ndarray] = []
    status = world.status
    while not status.done and (max_steps is None or len(offsets) < max_steps):
        seen = obs
        if perturbation.speed_factor != 1.0:
            reference = cfg.reference_speed if obs.reference_speed is None else obs.reference_speed
            seen = replace(obs, reference_speed=reference * perturbation.speed_factor)
        result = planner.plan(seen)
        world.record_planning_cost(result.planning_cost)
        planned = np.array([result.steering, result.acceleration])
        executed = np.clip(planned + perturbation.next(), low, high)
        offsets.append(np.abs(executed - planned))
        obs, status = world.step((float(executed[0]), float(executed[1])))
    mean = np.mean(offsets, axis=0) if offsets else np.zeros(2)
    return PlannerEpisode(episode_tracks(world, behavior, seed), (float(mean[0]), float(mean[1])),
                          perturbation.speed_factor)


def exploration_dict(exploration: Exploration) -> dict[str, Any]:
    return {"steer_std": exploration.steer_std, "accel_std": exploration.accel_std,
            "correlation_s": exploration.correlation_s,
            "reference_speed_scale": exploration.reference_speed_scale}
