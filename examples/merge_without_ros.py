"""Drive the IANN-MPPI planner from a loop of your own: no ROS, no sim_node.

    .venv/bin/python examples/merge_without_ros.py [--predictor cv] [--params FILE]

The "simulator" here is this file: a two-lane road, a row of cars in the target lane at a
constant speed (they never react), and the ego integrated with a plain kinematic bicycle at
0.1 s. Each 0.3 s control step it builds an ``Observation`` from its own state histories and
applies the planner's command. The last line is the outcome, as ``key=value`` pairs.
Conventions (frames, units, fields): docs/integration.md.
"""

from __future__ import annotations

import argparse
import math
from collections import deque
from pathlib import Path

import numpy as np

from iann_mppi_ros.core.observation import Observation, RoadGeometry, padded_history
from iann_mppi_ros.planning import planner_from_params

ROOT = Path(__file__).resolve().parents[1]
DT = 0.3  # [s] control period = history period (the neural predictors' 0.3 s)
SUBSTEPS = 3  # this simulator integrates at 0.1 s
HISTORY = 8  # rows per history (what the neural predictors were trained on)
EGO_SIZE = (4.5, 2.0)  # (length, width) [m]
CAR_SIZE = (4.5, 2.0)
WHEELBASE = 2.8  # [m]
TRAFFIC_SPEED = 2.0  # [m/s] target-lane cars
REFERENCE_SPEED = 2.5  # [m/s] the ego's
TIME_LIMIT = 40.0  # [s]
# Two lanes along +x, the ego's at y = 0 and the target lane at y = 4 (left of it).
ROAD = RoadGeometry(lane_centers_y=(0.0, 4.0), lane_width=4.0, boundary_low_y=-2.0,
                    boundary_high_y=6.0, source_lane=0, target_lane=1)


def ego_step(state: np.ndarray, steering: float, acceleration: float, dt: float) -> np.ndarray:
    """A kinematic bicycle about the rear axle (not the planner's model: a plant of its own)."""
    x, y, psi, v = state
    for _ in range(SUBSTEPS):
        h = dt / SUBSTEPS
        x += v * math.cos(psi) * h
        y += v * math.sin(psi) * h
        psi += v / WHEELBASE * math.tan(steering) * h
        v = max(0.0, v + acceleration * h)
    return np.array([x, y, psi, v])


def overlaps(a: np.ndarray, b: np.ndarray) -> bool:
    """Bounding boxes along the road (headings stay within a few degrees here)."""
    return (abs(a[0] - b[0]) < 0.5 * (EGO_SIZE[0] + CAR_SIZE[0])
            and abs(a[1] - b[1]) < 0.5 * (EGO_SIZE[1] + CAR_SIZE[1]))


def run(params: Path, predictor: str | None, seed: int) -> dict[str, float | int | bool]:
    overrides = {"planner": {"device": "cpu"}}
    if predictor:
        overrides["predictor"] = {"model": predictor}
    planner = planner_from_params(params, overrides)  # the file's predictor unless overridden
    planner.reset(seed)  # an episode starts: no warm start from anything before

    ego = np.array([0.0, 0.0, 0.0, REFERENCE_SPEED])
    # Target-lane cars, 15 m apart, with one 30 m gap beside the ego.
    car_x = np.array([-45.0, -30.0, -15.0, 15.0, 30.0, 45.0])
    cars = np.stack([car_x, np.full(6, 4.0), np.zeros(6), np.full(6, TRAFFIC_SPEED)], -1)
    ids = np.arange(1, 7)
    ego_rows: deque[np.ndarray] = deque([ego], maxlen=HISTORY)
    car_rows: deque[np.ndarray] = deque([cars], maxlen=HISTORY)

    merge_time = math.nan
    collision = False
    step = 0
    for step in range(int(TIME_LIMIT / DT)):
        obs = Observation(
            time=step * DT, step=step, dt=DT,
            # Before HISTORY rows exist, extrapolate the first one backwards (as the stack does).
            ego_history=padded_history(list(ego_rows), HISTORY, DT),
            vehicle_ids=ids,
            vehicle_history=np.moveaxis(padded_history(list(car_rows), HISTORY, DT), 0, 1),
            vehicle_size=np.tile(CAR_SIZE, (len(ids), 1)),
            road=ROAD, reference_speed=REFERENCE_SPEED, ego_size=EGO_SIZE)
        plan = planner.plan(obs)
        ego = ego_step(ego, plan.steering, plan.acceleration, DT)
        cars = cars + np.stack([cars[:, 3] * DT, np.zeros(6), np.zeros(6), np.zeros(6)], -1)
        ego_rows.append(ego)
        car_rows.append(cars)
        if any(overlaps(ego, car) for car in cars):
            collision = True
            break
        if abs(ego[1] - 4.0) < 0.3 and abs(ego[2]) < 0.05:  # centred in the target lane
            merge_time = (step + 1) * DT
            break
    ahead = cars[cars[:, 0] > ego[0], 0].min() - ego[0]
    behind = ego[0] - cars[cars[:, 0] < ego[0], 0].max()
    return {"merged": not math.isnan(merge_time), "merge_time_s": round(merge_time, 1),
            "collision": collision, "steps": step + 1, "predictor": planner.predictor.name,
            "gap_ahead_m": round(float(ahead), 2), "gap_behind_m": round(float(behind), 2),
            "final_y_m": round(float(ego[1]), 2)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--params", type=Path, default=ROOT / "params" / "planner.yaml")
    parser.add_argument("--predictor", default=None, help="override the file's predictor.model")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    outcome = run(args.params, args.predictor, args.seed)
    print(" ".join(f"{key}={value}" for key, value in outcome.items()))
    return 0 if outcome["merged"] and not outcome["collision"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
