"""Spline sampling prior (paper, "Integrating Spline Prior for Effective Merging").

For each neighbouring lane that exists, a cubic Hermite spline runs from the ego's current pose
to that lane's centreline; a PID speed controller and a Stanley steering controller
(``delta = psi_e + atan2(k e, k_s + v)``) track it through the bicycle model, which yields the
reference control sequence ``U^spline`` around which M samples are drawn.

The spline is written as ``y(x)``: on a straight road along +x a lane change is a function of
x, which makes the cross-track error and the path heading closed-form. Its length is
``max(min_length_m, v * lane_change_time_s)``: with steering bounded at 0.1 rad and speeds of
2-3 m/s, a full lane change takes about 8 s. Past its end the path follows the lane centreline.

The tracker is a tiny sequential problem (<= 2 lanes x H steps), so it runs in plain Python
on the host; only the resulting ``[L, H, 2]`` controls go to the planner's device. The
bicycle step is inlined there in scalar form; a test checks it against ``bicycle_step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from iann_mppi_ros.core.bicycle_model import PSI, BicycleParams, V, X, Y
from iann_mppi_ros.core.planner_config import PlannerConfig


@dataclass(frozen=True)
class HermiteLaneChange:
    """Cubic Hermite ``y(x)`` from ``(x0, y0)`` with slope ``tan(psi0)`` to ``(x0 + length,
    y1)`` with slope 0; constant ``y1`` beyond. Vectorized over the lane dimension."""

    x0: float
    y0: float
    slope0: float
    y1: np.ndarray  # [L]
    length: float

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y, dy/dx)`` at longitudinal positions ``x`` (broadcast against ``y1``)."""
        s = np.clip((x - self.x0) / self.length, 0.0, 1.0)
        s2, s3 = s * s, s * s * s
        h00 = 2 * s3 - 3 * s2 + 1
        h10 = s3 - 2 * s2 + s
        h01 = -2 * s3 + 3 * s2
        d00 = 6 * s2 - 6 * s
        d10 = 3 * s2 - 4 * s + 1
        d01 = -6 * s2 + 6 * s
        m0 = self.length * self.slope0
        y = h00 * self.y0 + h10 * m0 + h01 * self.y1
        dy = (d00 * self.y0 + d10 * m0 + d01 * self.y1) / self.length
        inside = (x - self.x0) < self.length
        # Before the start (x < x0, possible after a large heading) the tangent line continues.
        before = x < self.x0
        y = np.where(before, self.y0 + self.slope0 * (x - self.x0), y)
        dy = np.where(before, self.slope0, np.where(inside, dy, 0.0))
        return y, dy


class SplinePrior:
    """Reference control sequences towards the neighbouring lanes (left = +y, right = -y)."""

    def __init__(self, config: PlannerConfig) -> None:
        self.config = config
        self.spline = config.spline
        self.bicycle: BicycleParams = config.bicycle

    def path(self, ego_state: np.ndarray, lane_y: np.ndarray) -> HermiteLaneChange:
        v = max(float(ego_state[V]), 0.0)
        length = max(self.spline.min_length_m, v * self.spline.lane_change_time_s)
        psi0 = float(np.clip(ego_state[PSI], -1.0, 1.0))
        return HermiteLaneChange(float(ego_state[X]), float(ego_state[Y]), math.tan(psi0),
                                 np.asarray(lane_y, dtype=np.float64), length)

    def track(
        self, ego_state: np.ndarray, lane_y: np.ndarray, reference_speed: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """PID + Stanley tracking of the spline to each lane in ``lane_y [L]``.

        Returns ``(controls [L, H, 2], states [L, H, 4])``. One or two lanes over H steps is
        scalar work: plain Python floats beat array calls on arrays of length two here.
        """
        cfg = self.config
        lanes = len(lane_y)
        path = self.path(ego_state, lane_y)
        controls = np.zeros((lanes, cfg.horizon, 2))
        states = np.zeros((lanes, cfg.horizon, 4))
        for lane in range(lanes):
            self._track_one(path, lane, [float(v) for v in ego_state], reference_speed,
                            controls[lane], states[lane])
        return controls, states

    def _track_one(
        self, path: HermiteLaneChange, lane: int, state: list[float], reference_speed: float,
        controls: np.ndarray, states: np.ndarray,
    ) -> None:
        cfg, sp, bike = self.config, self.spline, self.bicycle
        x, y, psi, v = state
        y_end = float(path.y1[lane])
        m0 = path.length * path.slope0
        integral = 0.0
        prev_error = reference_speed - v
        slip_ratio = bike.l_r / (bike.l_f + bike.l_r)
        # Locals: this loop is pure Python floats, attribute lookups are a good part of it.
        dt, l_f, l_r, min_speed = cfg.dt, bike.l_f, bike.l_r, bike.min_speed
        steer_lo, steer_hi, accel_lo, accel_hi = (cfg.steering_min, cfg.steering_max,
                                                  cfg.accel_min, cfg.accel_max)
        gain, softening = sp.stanley_gain, sp.stanley_softening
        kp, ki, kd = sp.speed_kp, sp.speed_ki, sp.speed_kd
        x0, y0, length = path.x0, path.y0, path.length
        cos, sin, atan, two_pi = math.cos, math.sin, math.atan, 2.0 * math.pi
        control_rows, state_rows = [], []
        for _ in range(cfg.horizon):
            # Stanley on the front axle: heading error + atan2(k e, k_s + v).
            x_front = x + l_f * cos(psi)
            y_front = y + l_f * sin(psi)
            y_path, slope = _hermite_point(x0, y0, m0, y_end, length, x_front)
            path_heading = atan(slope)
            cross_track = (y_path - y_front) * cos(path_heading)
            heading_error = (path_heading - psi + math.pi) % two_pi - math.pi
            steer = heading_error + math.atan2(gain * cross_track, softening + v)
            steer = min(max(steer, steer_lo), steer_hi)
            # PID on speed towards the reference speed.
            error = reference_speed - v
            integral += error * dt
            derivative = (error - prev_error) / dt
            prev_error = error
            accel = kp * error + ki * integral + kd * derivative
            accel = min(max(accel, accel_lo), accel_hi)
            # The bicycle model step (the same equations as bicycle_model.bicycle_step).
            beta = atan(slip_ratio * math.tan(steer))
            x, y, psi, v = (
                x + v * cos(psi + beta) * dt,
                y + v * sin(psi + beta) * dt,
                psi + v / l_r * sin(beta) * dt,
                max(v + accel * dt, min_speed),
            )
            control_rows.append((steer, accel))
            state_rows.append((x, y, psi, v))
        controls[:] = control_rows
        states[:] = state_rows


def _hermite_point(
    x0: float, y0: float, m0: float, y1: float, length: float, x: float,
) -> tuple[float, float]:
    """Scalar :meth:`HermiteLaneChange.evaluate` (slope 0 at the end)."""
    if x < x0:
        return y0 + m0 / length * (x - x0), m0 / length
    if x - x0 >= length:
        return y1, 0.0
    s = (x - x0) / length
    s2, s3 = s * s, s * s * s
    y = (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * y1
    dy = ((6 * s2 - 6 * s) * y0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * y1) / length
    return y, dy
