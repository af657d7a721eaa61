"""A :class:`~iann_mppi_ros.core.planner.PlanResult` as the planner's messages: the
``ControlCommand`` (and its Ackermann form), the ``PlannerDiagnostics`` and a ``nav_msgs/Path``
of the executed plan."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from ackermann_msgs.msg import AckermannDrive, AckermannDriveStamped
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from iann_mppi_msgs.msg import ControlCommand, PlannerDiagnostics
from nav_msgs.msg import Path
from std_msgs.msg import Header

from iann_mppi_ros.ros.inputs import seconds_to_stamp, stamp_to_seconds

if TYPE_CHECKING:  # the planner (and torch) are not needed to convert messages
    from iann_mppi_ros.core.planner import PlanResult

def control_command(
    step: int, steering: float, acceleration: float, status: int = ControlCommand.STATUS_OK,
    text: str = "", stamp: Time | None = None,
) -> ControlCommand:
    return ControlCommand(
        header=Header(stamp=stamp or Time()),
        step=int(step),
        steering_angle=float(steering),
        acceleration=float(acceleration),
        status=int(status),
        status_text=text,
    )


def ackermann_command(command: ControlCommand, ego_speed: float | None, dt: float,
                      frame_id: str) -> AckermannDriveStamped:
    """``command`` as ``ackermann_msgs/AckermannDriveStamped`` (float32 fields): the steering
    angle [rad], the acceleration [m/s^2], and as the speed the one the command reaches after
    one planning period, ``max(0, v + a * dt)`` [m/s] (``ego_speed`` None, no state yet: 0,
    stop). steering_angle_velocity and jerk are 0: "as fast as possible" in AckermannDrive."""
    acceleration = float(command.acceleration)
    speed = 0.0 if ego_speed is None else max(0.0, ego_speed + acceleration * dt)
    return AckermannDriveStamped(
        header=Header(stamp=command.header.stamp, frame_id=frame_id),
        drive=AckermannDrive(steering_angle=float(command.steering_angle), speed=speed,
                             acceleration=acceleration))


def is_finite_command(msg: ControlCommand) -> bool:
    return math.isfinite(msg.steering_angle) and math.isfinite(msg.acceleration)


def planner_diagnostics(
    result: PlanResult | None, step: int, status: int, text: str, rejected: int,
    stamp: Time | None = None, predictor_name: str = "",
) -> PlannerDiagnostics:
    """Diagnostics of one step; without a result (fallback steps) the costs are NaN."""
    msg = PlannerDiagnostics(
        header=Header(stamp=stamp or Time()), step=int(step), status=int(status),
        status_text=text, rejected_messages=int(rejected), predictor_name=predictor_name,
    )
    if result is None:
        msg.best_cost = msg.planning_cost = math.nan
        return msg
    msg.solve_time_ms = float(result.solve_time_ms)
    msg.prediction_time_ms = float(result.prediction_time_ms)
    msg.cost_term_names = list(result.cost_breakdown)
    msg.cost_term_values = [float(v) for v in result.cost_breakdown.values()]
    msg.best_cost = float(result.best_sample_cost)
    msg.planning_cost = float(result.planning_cost)
    msg.effective_sample_size = float(result.effective_sample_size)
    share = result.mode_weight_share
    msg.weight_share_left_spline = float(share.get("left_spline", 0.0))
    msg.weight_share_right_spline = float(share.get("right_spline", 0.0))
    msg.weight_share_nominal = float(share.get("nominal", 0.0))
    msg.predictor_name = predictor_name or result.predictor_name
    return msg


def _yaw_quaternion(yaw: float) -> tuple[float, float]:
    return math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def plan_states(result: PlanResult, ego_state: np.ndarray) -> np.ndarray:
    """``[H + 1, 4]``: the current ego state, then the executed plan's rollout."""
    return np.concatenate([np.asarray(ego_state, dtype=np.float64)[None, :4],
                           np.asarray(result.trajectory, dtype=np.float64)])


def planned_path(
    result: PlanResult, ego_state: np.ndarray, stamp: Time, dt: float, frame_id: str
) -> Path:
    """The executed plan as a Path; pose k is stamped ``stamp + k * dt`` (pose 0 = now)."""
    msg = Path(header=Header(stamp=stamp, frame_id=frame_id))
    t0 = stamp_to_seconds(stamp)
    for k, (x, y, yaw, _) in enumerate(plan_states(result, ego_state)):
        pose = PoseStamped(header=Header(stamp=seconds_to_stamp(t0 + k * dt), frame_id=frame_id))
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        pose.pose.orientation.z, pose.pose.orientation.w = _yaw_quaternion(float(yaw))
        msg.poses.append(pose)
    return msg


def path_to_states(msg: Path, dt: float) -> np.ndarray:
    """``[P, 4]`` x, y, yaw, speed from a planned Path (inverse of :func:`planned_path`).

    A Path carries no speed: it is the distance to the next pose over ``dt`` (exact for the
    forward-Euler bicycle rollout), the last pose repeating the previous speed.
    """
    poses = msg.poses
    out = np.zeros((len(poses), 4))
    for k, pose in enumerate(poses):
        q = pose.pose.orientation
        out[k, 0], out[k, 1] = pose.pose.position.x, pose.pose.position.y
        out[k, 2] = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y**2 + q.z**2))
    if len(poses) > 1:
        step = np.hypot(np.diff(out[:, 0]), np.diff(out[:, 1])) / dt
        out[:-1, 3] = step
        out[-1, 3] = step[-1]
    return out
