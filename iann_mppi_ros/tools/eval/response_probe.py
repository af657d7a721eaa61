"""``iann-mppi response-probe``: a predictor's follower response to a push against the simulator's
own, in states the closed-loop planner visits.

Probe states come from closed-loop episodes of a planner (``--planner-predictor``, default
``cv``) in the configured traffic (``params/sim.yaml``): every step where the ego is still in
its source lane (centre within 1 m of it), a target-lane vehicle is its *follower* (the ego's
centre 0-10 m ahead of that vehicle's centre) and the follower is not yielding yet, so whether
it will is open; at most ``--per-episode`` states per episode, ``--spacing`` steps apart. From
each state the ego *pushes* for the horizon (H steps): it steers (at most at its steering limit)
toward the heading that makes ``PUSH_LATERAL_SPEED`` (0.3 m/s, above the sticky yield's 0.2 m/s
threshold) toward the target lane at its speed, and keeps its speed. The simulator's response is
measured by re-simulating that push ``--resims`` times from a copy of the world whose yield
draws come from a fresh stream each time: the follower's mean deceleration over the horizon,
``(v_now - v_H) / (H dt)``, averaged over the re-simulations, and the share of them in which it
yielded. The predictor is given the planner's view of the state (its vehicle selection) and the
executed push as the ego's future: its predicted deceleration of the follower (the single
future: a two-mode predictor's expectation) and, for a two-mode predictor, its yield
probability.

Reported over the probe states: the mean predicted and re-simulated decelerations and their
relative difference, the Pearson correlation of the two across states, and for a two-mode
predictor the Brier score of its probability against the re-simulated yield shares (and that of
the states' mean share, a constant). The targets of the interaction issue: mean within 25 %,
correlation >= 0.8, Brier below the constant's.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from iann_mppi_ros.core.bicycle_model import PSI, V, X, Y
from iann_mppi_ros.core.predictor import Predictor
from sim_node.config import SimConfig
from sim_node.world import TrafficWorld

PUSH_LATERAL_SPEED = 0.3  # [m/s] toward the target lane: above the sticky threshold (0.2)
MAX_PUSH_HEADING = 0.3  # [rad]
HEADING_GAIN = 2.0  # [rad of steering per rad of heading error], clipped to the ego's limit
FOLLOWER_AHEAD_M = (0.0, 10.0)  # ego centre ahead of the follower's centre
SOURCE_LANE_TOLERANCE_M = 1.0
PROBE_STREAM_BASE = 7_000_000  # the re-simulations' yield streams: [seed, base + state, r]
CONSTANT_RESPONSE = 1e-4  # [m/s^2] a spread of the decelerations below this is no variation


@dataclass(frozen=True)
class ProbeState:
    """One probe: the world (a copy), its episode seed and step, the follower's column."""

    world: TrafficWorld
    seed: int
    step: int
    follower: int


@dataclass(frozen=True)
class ProbeRow:
    seed: int
    step: int
    simulated_decel: float  # [m/s^2] mean over the re-simulations
    simulated_yield_share: float
    predicted_decel: float
    predicted_yield_probability: float  # NaN for a one-future predictor


def push_command(state: np.ndarray, toward: float, steer_limit: float) -> tuple[float, float]:
    """Steering toward the heading that makes ``PUSH_LATERAL_SPEED`` toward the target lane
    (``toward`` = +-1) at the ego's speed, no acceleration."""
    speed = max(float(state[V]), 0.5)
    heading = math.asin(min(PUSH_LATERAL_SPEED / speed, math.sin(MAX_PUSH_HEADING)))
    error = toward * heading - float(state[PSI])
    return float(np.clip(HEADING_GAIN * error, -steer_limit, steer_limit)), 0.0


def follower_of(world: TrafficWorld) -> int | None:
    """The target-lane vehicle the ego is 0-10 m ahead of, if the ego is in its source lane
    and that vehicle does not yield yet."""
    road = world.road
    ego = world.log.ego_states[-1]
    source = road.lane_centers_y[road.source_lane]
    if abs(ego[Y] - source) > SOURCE_LANE_TOLERANCE_M:
        return None
    vehicles = world.log.vehicle_states[-1]
    target = road.lane_centers_y[road.target_lane]
    in_target = np.abs(vehicles[:, Y] - target) < 0.5 * road.lane_width
    ahead = ego[X] - vehicles[:, X]
    low, high = FOLLOWER_AHEAD_M
    candidates = np.flatnonzero(in_target & (ahead >= low) & (ahead <= high))
    if len(candidates) == 0:
        return None
    follower = int(candidates[np.argmin(ahead[candidates])])
    yielding = world.log.yielding[-1] if world.log.yielding else None
    if yielding is not None and yielding[follower]:
        return None
    return follower


def probe_states(config: SimConfig, planner: Any, seeds: list[int], behavior: str,
                 per_episode: int, spacing: int) -> list[ProbeState]:
    """Copies of the world at the probe states of closed-loop episodes of ``planner``."""
    world = TrafficWorld(config)
    states: list[ProbeState] = []
    for seed in seeds:
        obs = world.reset(seed, behavior)
        planner.reset(seed)
        taken, last = 0, -spacing
        status = world.status
        while not status.done and taken < per_episode:
            follower = follower_of(world)
            if follower is not None and world.log.times and len(world.log.times) - 1 - last \
                    >= spacing:
                states.append(ProbeState(copy.deepcopy(world), seed, len(world.log.times) - 1,
                                         follower))
                last = len(world.log.times) - 1
                taken += 1
            result = planner.plan(obs)
            obs, status = world.step((result.steering, result.acceleration))
    return states


def resimulate(probe: ProbeState, horizon: int, resims: int, index: int,
               steer_limit: float) -> tuple[float, float, np.ndarray]:
    """(mean follower deceleration, yield share, the ego's pushed future ``[H, 4]``) over
    ``resims`` re-simulations of the push, each with fresh yield draws."""
    road = probe.world.road
    toward = float(np.sign(road.lane_centers_y[road.target_lane]
                           - road.lane_centers_y[road.source_lane]))
    decels, yields = [], []
    ego_future = None
    dt = probe.world.config.episode.dt
    for r in range(resims):
        world = copy.deepcopy(probe.world)
        world._rng = np.random.default_rng([probe.seed, PROBE_STREAM_BASE + index, r])
        v0 = world.log.vehicle_states[-1][probe.follower, V]
        path, yielded, steps = [], False, 0
        for _ in range(horizon):
            if world.status.done:
                break
            world.step(push_command(world.log.ego_states[-1], toward, steer_limit))
            path.append(world.log.ego_states[-1].copy())
            yielded |= bool(world.log.yielding[-1][probe.follower])
            steps += 1
        if steps == 0:
            continue
        v_end = world.log.vehicle_states[-1][probe.follower, V]
        decels.append((v0 - v_end) / (steps * dt))
        yields.append(yielded)
        if ego_future is None and steps == horizon:
            ego_future = np.stack(path)
    if ego_future is None:
        raise ValueError(f"seed {probe.seed} step {probe.step}: no re-simulation ran the whole "
                         "horizon")
    return float(np.mean(decels)), float(np.mean(yields)), ego_future


def predicted_response(predictor: Predictor, planner: Any, probe: ProbeState,
                       ego_future: np.ndarray) -> tuple[float, float]:
    """The predictor's follower deceleration (single future) and, if it has modes, its yield
    probability, in the planner's view of the state."""
    obs = probe.world.observation()
    selected, context, _ = planner.contexts(obs)
    if probe.follower not in selected:
        raise ValueError(f"seed {probe.seed} step {probe.step}: the planner does not select "
                         "the follower")
    row = int(np.flatnonzero(selected == probe.follower)[0])
    future = torch.as_tensor(ego_future, dtype=torch.float32)[None]
    horizon = future.shape[1]
    v0 = float(obs.vehicle_history[probe.follower, -1, V])
    probability = math.nan
    with torch.inference_mode():
        if predictor.capabilities.modes:
            modes = predictor.predict_modes(context, future)  # type: ignore[attr-defined]
            single = modes.expectation()
            probability = float(modes.yield_probability[0, row])
        else:
            single = predictor.predict(context, future)
    v_end = float(single[0, row, -1, V])
    return (v0 - v_end) / (horizon * obs.dt), probability


def summarize(rows: list[ProbeRow]) -> dict[str, Any]:
    sim = np.array([r.simulated_decel for r in rows])
    pred = np.array([r.predicted_decel for r in rows])
    share = np.array([r.simulated_yield_share for r in rows])
    prob = np.array([r.predicted_yield_probability for r in rows])
    out: dict[str, Any] = {
        "states": len(rows), "simulated_mean_decel": float(sim.mean()),
        "predicted_mean_decel": float(pred.mean()),
        "relative_difference": float((pred.mean() - sim.mean()) / sim.mean())
        if sim.mean() != 0 else math.nan,
        # A predictor whose response does not vary (CV: none at all, up to float32 rounding
        # of the speed) has no correlation to report.
        "correlation": float(np.corrcoef(sim, pred)[0, 1])
        if len(rows) > 1 and np.ptp(sim) > CONSTANT_RESPONSE and np.ptp(pred) > CONSTANT_RESPONSE
        else math.nan,
        "simulated_mean_yield_share": float(share.mean()),
    }
    if np.isfinite(prob).all():
        out["brier"] = float(((prob - share) ** 2).mean())
        out["brier_constant"] = float(((share.mean() - share) ** 2).mean())
        out["predicted_mean_yield_probability"] = float(prob.mean())
    return out


def named_predictor(name: str, weights: Path | None) -> Predictor:
    """A predictor by registry name (``iann-mppi eval``'s), the neural ones from ``weights``
    (None: the shipped ones)."""
    from iann_mppi_ros.predictors import WEIGHTED_PREDICTORS, make_predictor

    if name in WEIGHTED_PREDICTORS:
        return make_predictor(name, weights=weights)
    return make_predictor(name)


def probe_planner(predictor: Predictor) -> Any:
    """The planner of ``params/planner.yaml`` (spline prior on) around ``predictor``."""
    from iann_mppi_ros.core.planner_config import load_planner_config
    from iann_mppi_ros.planning import planner_from_config
    from iann_mppi_ros.tools.paths import default_params

    config = load_planner_config(default_params("planner.yaml"),
                                 {"sampling": {"use_spline_prior": True}})
    return planner_from_config(config, predictor)


def _nulls_for_nan(value: Any) -> Any:
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _nulls_for_nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nulls_for_nan(v) for v in value]
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("response-probe", help="a predictor's follower response to a push vs "
                       "the simulator's, in closed-loop states", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--predictors", nargs="+", default=["cv", "student", "student_modes"],
                   help="predictors to probe (iann-mppi eval names)")
    p.add_argument("--planner-predictor", default="cv",
                   help="the predictor of the planner whose episodes give the states")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=5000)
    p.add_argument("--behavior", default="probabilistic")
    p.add_argument("--per-episode", type=int, default=3)
    p.add_argument("--spacing", type=int, default=4, help="steps between an episode's states")
    p.add_argument("--resims", type=int, default=40)
    p.add_argument("--weights", type=Path, default=None, help="a weights directory")
    p.add_argument("--out", type=Path, default=None, help="write the rows and summary (JSON)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    config = SimConfig()
    planner = probe_planner(named_predictor(args.planner_predictor, args.weights))
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    states = probe_states(config, planner, seeds, args.behavior, args.per_episode,
                          args.spacing)
    if not states:
        raise SystemExit("no probe states in these episodes")
    horizon = planner.config.prediction_horizon
    steer_limit = planner.config.steering_max
    simulated = [resimulate(s, horizon, args.resims, i, steer_limit)
                 for i, s in enumerate(states)]
    report: dict[str, Any] = {"states": [{"seed": s.seed, "step": s.step} for s in states],
                              "resims": args.resims, "predictors": {}}
    for name in args.predictors:
        predictor = named_predictor(name, args.weights)
        rows = []
        for state, (decel, share, future) in zip(states, simulated, strict=True):
            p_decel, p_yield = predicted_response(predictor, planner, state, future)
            rows.append(ProbeRow(state.seed, state.step, decel, share, p_decel, p_yield))
        summary = summarize(rows)
        report["predictors"][name] = {"summary": summary, "rows": [asdict(r) for r in rows]}
        brier = (f", Brier {summary['brier']:.4f} (constant {summary['brier_constant']:.4f})"
                 if "brier" in summary else "")
        print(f"{name:>14}: {summary['states']} states, follower decel predicted "
              f"{summary['predicted_mean_decel']:.3f} vs re-simulated "
              f"{summary['simulated_mean_decel']:.3f} m/s^2 ("
              f"{100 * summary['relative_difference']:+.0f} %), correlation "
              f"{summary['correlation']:.3f}; re-simulated yield share "
              f"{summary['simulated_mean_yield_share']:.3f}{brier}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        # Strict JSON: what is not a number (no correlation, no probability) is null.
        args.out.write_text(json.dumps(_nulls_for_nan(report), indent=2, allow_nan=False)
                            + "\n")
    return 0

