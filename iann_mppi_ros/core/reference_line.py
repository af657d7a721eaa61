"""A road's reference line and the Frenet frame along it, batched over numpy arrays or tensors.

The planner plans on a straight road: lanes are lines of constant ``y`` along ``+x``. On a
curved road it plans in the Frenet frame of a reference line instead, where ``x`` is the arc
length ``s`` along the line and ``y`` the signed lateral offset ``d`` from it (left of the
driving direction is ``+d``, as ``+y`` is left of ``+x``); lanes parallel to the line are then
constant-``d`` lines, the road the planner knows.

The line. From points in the map frame (a ``nav_msgs/Path``'s poses, a Lanelet2 route's centre
lines, a CommonRoad road's fitted cubic), in driving order: the polyline is resampled every
``knot_spacing`` metres of its length and a natural cubic spline ``r(u) = (x(u), y(u))``, ``u``
the knots' chord length, is laid through those knots. The resampling is what smooths: a
polyline's corners (a coarse map, float noise) become bounded curvature, and knots closer than
``knot_spacing`` cannot make it wiggle (not-a-knot ends, so a bend keeps its curvature up to
them). Beyond its ends the line goes on straight along the end tangents (continuous heading,
no curvature), so vehicles a little before or after the mapped road still have coordinates.

Arc length ``s(u)`` is integrated once on a fine grid (Simpson's rule per interval) and read by
linear interpolation both ways, so ``s -> u -> s`` is exact to float rounding. A point's
``(s, d)`` is the foot of the perpendicular onto the spline: the nearest fine-grid sample as the
start, then Newton's method on ``(r(u) - q) . r'(u) = 0``. It is unique within ``1 / |kappa|``
of the line (the centre of curvature); farther on the inside of a bend the map -> Frenet map is
not one-to-one, so offsets are limited to ``max_offset`` (checked by the callers that build a
road on the line: :func:`check_road_fits`).

States ``[..., 4]`` are ``(x, y, psi, v)``: map -> Frenet gives ``(s, d, psi - theta(s), v)``
(the heading relative to the line's tangent ``theta``, wrapped to ``(-pi, pi]``), Frenet -> map
the inverse. The speed is kept as it is: the Frenet frame stretches distances by
``1 / (1 - kappa d)`` at offset ``d``, which this straight-road reading of it leaves out (at
``kappa d = 0.02``, a 200 m radius and a 4 m offset, 2 %). :func:`curvature_steering` adds the
steering a straight-road plan needs on the bend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from iann_mppi_ros.core.array_namespace import namespace
from iann_mppi_ros.core.bicycle_model import BicycleParams

MIN_KNOT_SPACING_M = 0.1
FINE_SAMPLES_PER_KNOT = 8  # arc-length table and projection start points per knot interval
NEWTON_ITERATIONS = 4
PROJECT_BLOCK_CELLS = 4_000_000  # points x table samples per block of the nearest-sample search
POLYLINE_BLOCK_CELLS = 250_000  # (points x segments) per block of CurvilinearFrame.project


class ReferenceLineError(ValueError):
    """The points give no usable reference line (too few, NaN, a knot that turns back)."""


def _wrap(angle: Any) -> Any:
    xp = namespace(angle)
    return xp.arctan2(xp.sin(angle), xp.cos(angle))


def _spline_coefficients(u: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``[K - 1, 4, D]``: per knot interval, the cubic's coefficients in ``t = u - u_i``
    (constant first) of the cubic spline through ``values [K, D]`` at ``u [K]``: not-a-knot
    ends (the first two and the last two intervals one cubic each), which keep a bend's
    curvature up to the ends; with fewer than four knots, natural ends."""
    k = len(u)
    h = np.diff(u)
    system = np.zeros((k, k))
    rhs = np.zeros((k, values.shape[1]))
    if k >= 4:
        system[0, :3] = h[1], -(h[0] + h[1]), h[0]
        system[-1, -3:] = h[-1], -(h[-2] + h[-1]), h[-2]
    else:
        system[0, 0] = system[-1, -1] = 1.0  # no second derivative at the ends
    for i in range(1, k - 1):
        system[i, i - 1], system[i, i], system[i, i + 1] = h[i - 1], 2 * (h[i - 1] + h[i]), h[i]
        rhs[i] = 3 * ((values[i + 1] - values[i]) / h[i] - (values[i] - values[i - 1]) / h[i - 1])
    c = np.linalg.solve(system, rhs)  # half the second derivative at each knot
    hh = h[:, None]
    b = (values[1:] - values[:-1]) / hh - hh * (2 * c[:-1] + c[1:]) / 3
    d = (c[1:] - c[:-1]) / (3 * hh)
    return np.stack([values[:-1], b, c[:-1], d], 1)


def _resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """The polyline's points every ``spacing`` metres of its length, its ends included (the
    last interval evened out with the others)."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    count = max(2, int(math.ceil(arc[-1] / spacing)) + 1)
    where = np.linspace(0.0, arc[-1], count)
    return np.stack([np.interp(where, arc, points[:, 0]), np.interp(where, arc, points[:, 1])], 1)


@dataclass(frozen=True)
class FrenetPoint:
    """Arc length, lateral offset and the line's tangent heading and curvature there."""

    s: Any
    d: Any
    theta: Any
    kappa: Any


class ReferenceLine:
    """A smooth reference line through ``points [P, 2]`` (map frame, driving order); see the
    module doc. ``length`` is the arc length between the first and the last knot."""

    def __init__(self, points: Any, knot_spacing: float = 5.0, frame_id: str = "map") -> None:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ReferenceLineError(f"points must be [P, 2], got shape {list(pts.shape)}")
        if not np.isfinite(pts).all():
            raise ReferenceLineError("points contain NaN or inf")
        if not (math.isfinite(knot_spacing) and knot_spacing >= MIN_KNOT_SPACING_M):
            raise ReferenceLineError(f"knot_spacing must be at least {MIN_KNOT_SPACING_M} m, "
                                     f"got {knot_spacing}")
        keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-9])
        pts = pts[keep]  # repeated points carry no direction
        if len(pts) < 2 or float(np.sum(np.hypot(*np.diff(pts, axis=0).T))) < knot_spacing:
            raise ReferenceLineError(f"the points span less than one knot spacing "
                                     f"({knot_spacing} m): no line")
        self.frame_id = frame_id
        self.knot_spacing = float(knot_spacing)
        knots = _resample(pts, knot_spacing)
        chords = np.hypot(*np.diff(knots, axis=0).T)
        turns = np.abs(_wrap(np.diff(np.arctan2(*np.diff(knots, axis=0).T[::-1]))))
        if turns.size and float(turns.max()) > 0.5 * math.pi:
            raise ReferenceLineError(f"the points turn back by {math.degrees(turns.max()):.0f} "
                                     f"deg within {2 * knot_spacing:g} m: not a road's line")
        self.knots = knots
        self.knot_u = np.concatenate([[0.0], np.cumsum(chords)])
        self.coefficients = _spline_coefficients(self.knot_u, knots)  # [K-1, 4, 2]
        fine_u = np.linspace(0.0, self.knot_u[-1], FINE_SAMPLES_PER_KNOT * (len(knots) - 1) + 1)
        self.fine_u = fine_u
        self.fine_s = self._arc_table(fine_u)
        self.fine_xy = self._evaluate(fine_u, 0)
        self.length = float(self.fine_s[-1])
        ends = np.array([0.0, self.knot_u[-1]])
        end_points, end_tangents = self._derivatives(ends, 2)
        self.start_point, self.start_tangent = end_points[0], end_tangents[0]
        self.end_point, self.end_tangent = end_points[1], end_tangents[1]
        self.start_pose = ("start_point", "start_tangent")  # table names (tensor caching)
        self.end_pose = ("end_point", "end_tangent")
        self._tensors: dict[tuple[torch.dtype, torch.device], dict[str, torch.Tensor]] = {}

    # -- the spline -----------------------------------------------------------------------------
    def _arc_table(self, fine_u: np.ndarray) -> np.ndarray:
        mids = 0.5 * (fine_u[1:] + fine_u[:-1])
        speed = [np.hypot(*self._evaluate(u, 1).T) for u in (fine_u[:-1], mids, fine_u[1:])]
        pieces = np.diff(fine_u) * (speed[0] + 4 * speed[1] + speed[2]) / 6
        return np.concatenate([[0.0], np.cumsum(pieces)])

    def _table(self, like: Any, name: str) -> Any:
        """One of the line's arrays, as a tensor of ``like``'s dtype and device for tensors."""
        array = getattr(self, name)
        if not isinstance(like, torch.Tensor):
            return array
        key = (like.dtype, like.device)
        cache = self._tensors.setdefault(key, {})
        if name not in cache:
            cache[name] = torch.as_tensor(array, dtype=like.dtype, device=like.device)
        return cache[name]

    def _derivatives(self, u: Any, orders: int = 3) -> list[Any]:
        """The spline and its first ``orders - 1`` derivatives at ``u [...]``, each
        ``[..., 2]``; beyond the ends straight along the end tangents."""
        xp = namespace(u)
        knot_u, coef = self._table(u, "knot_u"), self._table(u, "coefficients")
        end = knot_u[-1]
        inside = xp.clip(u, 0.0 * end, end)
        index = xp.clip(xp.searchsorted(knot_u, inside, side="right") - 1, 0, len(self.knots) - 2)
        t = (inside - knot_u[index])[..., None]
        pieces = coef[index]  # [..., 4, 2]
        a, b, c, d = pieces[..., 0, :], pieces[..., 1, :], pieces[..., 2, :], pieces[..., 3, :]
        tangent = b + t * (2 * c + t * 3 * d)
        out = [a + t * (b + t * (c + t * d)) + (u - inside)[..., None] * tangent, tangent]
        if orders > 2:
            out.append((2 * c + 6 * t * d) * (u == inside)[..., None])
        return out[:orders]

    def _evaluate(self, u: Any, order: int) -> Any:
        """The spline's ``order``-th derivative (0, 1, 2) at ``u``."""
        return self._derivatives(u, order + 1)[order]

    def _interp(self, x: Any, xs_name: str, ys_name: str) -> Any:
        """Linear interpolation of a table, extrapolated linearly beyond its ends."""
        xp = namespace(x)
        xs, ys = self._table(x, xs_name), self._table(x, ys_name)
        i = xp.clip(xp.searchsorted(xs, x, side="right") - 1, 0, len(xs) - 2)
        w = (x - xs[i]) / (xs[i + 1] - xs[i])
        return ys[i] + w * (ys[i + 1] - ys[i])

    def u_of_s(self, s: Any) -> Any:
        return self._interp(s, "fine_s", "fine_u")

    def s_of_u(self, u: Any) -> Any:
        return self._interp(u, "fine_u", "fine_s")

    # -- geometry at arc length s ---------------------------------------------------------------
    def point(self, s: Any) -> Any:
        """The line's position at ``s [...]``: ``[..., 2]``."""
        return self._evaluate(self.u_of_s(s), 0)

    def heading(self, s: Any) -> Any:
        """The tangent's heading theta(s) [rad]."""
        xp = namespace(s)
        first = self._evaluate(self.u_of_s(s), 1)
        return xp.arctan2(first[..., 1], first[..., 0])

    def curvature(self, s: Any) -> Any:
        """kappa(s) [1/m], positive where the line turns left."""
        u = self.u_of_s(s)
        return self._curvature_at_u(u)

    def _curvature_at_u(self, u: Any) -> Any:
        xp = namespace(u)
        _, first, second = self._derivatives(u)
        cross = first[..., 0] * second[..., 1] - first[..., 1] * second[..., 0]
        return cross / xp.sqrt((first * first).sum(-1)) ** 3

    # -- map <-> Frenet -------------------------------------------------------------------------
    def _nearest_u(self, xy: Any) -> Any:
        """The knot ``u`` nearest each point of ``xy [N, 2]``, in blocks."""
        xp = namespace(xy)
        knots, knot_u = self._table(xy, "knots"), self._table(xy, "knot_u")
        block = max(1, PROJECT_BLOCK_CELLS // len(self.knot_u))
        parts = []
        for start in range(0, xy.shape[0], block):
            dx = xy[start:start + block, 0, None] - knots[None, :, 0]
            dy = xy[start:start + block, 1, None] - knots[None, :, 1]
            parts.append(knot_u[xp.argmin(dx * dx + dy * dy, -1)])
        if not parts:
            return knot_u[:0]
        return parts[0] if len(parts) == 1 else xp.concatenate(parts)

    def project(self, xy: Any) -> FrenetPoint:
        """``xy [..., 2]`` (map) -> the foot point's ``s``, the offset ``d`` and the line's
        heading and curvature there (each ``[...]``)."""
        xp = namespace(xy)
        shape = xy.shape[:-1]
        q = xy.reshape(-1, 2)
        u = self._nearest_u(q)
        step = self.knot_spacing
        for _ in range(NEWTON_ITERATIONS):
            r, r1, r2 = self._derivatives(u)
            rel = r - q
            speed2 = (r1 * r1).sum(-1)
            slope = speed2 + (rel * r2).sum(-1)
            delta = (rel * r1).sum(-1) / xp.where(slope > 1e-9 * speed2, slope, speed2)
            u = u - xp.clip(delta, -step, step)  # within a knot interval per step
        # Beyond the ends the line is straight: the foot there in closed form (the clipped
        # steps above end near the end knot).
        end = float(self.knot_u[-1])
        for at, point, tangent, sign in ((0.0, *self.start_pose, -1.0),
                                         (end, *self.end_pose, 1.0)):
            point, tangent = self._table(q, point), self._table(q, tangent)
            along = ((q - point) * tangent).sum(-1) / (tangent * tangent).sum(-1)
            near = (u <= 2 * step) if sign < 0 else (u >= end - 2 * step)
            u = xp.where(near & (sign * along > 0.0), at + along, u)
        r, r1, r2 = self._derivatives(u)
        speed2 = (r1 * r1).sum(-1)
        rel = q - r
        d = (r1[..., 0] * rel[..., 1] - r1[..., 1] * rel[..., 0]) / xp.sqrt(speed2)
        theta = xp.arctan2(r1[..., 1], r1[..., 0])
        kappa = (r1[..., 0] * r2[..., 1] - r1[..., 1] * r2[..., 0]) / speed2 ** 1.5
        s = self.s_of_u(u)
        return FrenetPoint(s.reshape(shape), d.reshape(shape), theta.reshape(shape),
                           kappa.reshape(shape))

    def to_map_xy(self, s: Any, d: Any) -> Any:
        """``(s, d) [...]`` -> map ``[..., 2]``."""
        xp = namespace(s, d)
        u = self.u_of_s(s)
        r, r1 = self._derivatives(u, 2)
        normal = xp.stack([-r1[..., 1], r1[..., 0]], -1) / xp.sqrt((r1 * r1).sum(-1))[..., None]
        return r + d[..., None] * normal

    def to_frenet(self, states: Any) -> Any:
        """Map states ``[..., 4]`` ``(x, y, psi, v)`` -> Frenet ``(s, d, psi - theta, v)``."""
        xp = namespace(states)
        foot = self.project(states[..., :2])
        return xp.stack([foot.s, foot.d, _wrap(states[..., 2] - foot.theta), states[..., 3]],
                        -1)

    def to_map(self, states: Any) -> Any:
        """Frenet states ``[..., 4]`` ``(s, d, psi_rel, v)`` -> map ``(x, y, psi, v)``."""
        xp = namespace(states)
        xy = self.to_map_xy(states[..., 0], states[..., 1])
        theta = self.heading(states[..., 0])
        return xp.stack([xy[..., 0], xy[..., 1], _wrap(states[..., 2] + theta), states[..., 3]],
                        -1)

    def max_abs_curvature(self) -> float:
        return float(np.max(np.abs(self._curvature_at_u(self.fine_u))))

    def sampled(self, spacing: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """``(s [M], xy [M, 2])`` every ``spacing`` metres from 0 to ``length``."""
        s = np.linspace(0.0, self.length, max(2, int(math.ceil(self.length / spacing)) + 1))
        return s, self.point(s)


def check_road_fits(line: ReferenceLine, low_d: float, high_d: float) -> None:
    """ReferenceLineError where a road from offset ``low_d`` to ``high_d`` reaches the centre of
    curvature of a bend (map -> Frenet is not one-to-one there; half of it, to keep the frame's
    stretch below a factor of two)."""
    kappa = line.max_abs_curvature()
    reach = max(abs(low_d), abs(high_d))
    if kappa * reach > 0.5:
        raise ReferenceLineError(
            f"the road reaches {reach:.1f} m from its reference line, which bends with radius "
            f"{1 / kappa:.1f} m: offsets must stay within half the radius")


def curvature_steering(planned_steering: Any, frenet_state: Any, kappa: Any,
                       params: BicycleParams) -> Any:
    """The steering that makes the ego turn relative to a line of curvature ``kappa`` as the
    planner's straight-road model turns relative to ``+x`` with ``planned_steering``.

    The planner's bicycle model turns at ``v sin(beta) / l_r``, beta the slip angle of the
    steering. On the bend the Frenet heading ``psi_rel`` changes by that minus the line's own
    turn rate ``kappa ds/dt = kappa v cos(psi_rel + beta) / (1 - kappa d)``, so the slip angle
    must satisfy ``sin(beta) = sin(beta_plan) + l_r kappa cos(psi_rel + beta_plan) /
    (1 - kappa d)``; the steering is then ``atan((l_f + l_r) / l_r tan(beta))``. On the line's
    centre with no planned steering that is ``atan(L kappa)``, ``L = l_f + l_r``, to first
    order; with ``kappa = 0`` the planned steering comes back unchanged.
    """
    xp = namespace(planned_steering, frenet_state, kappa)
    wheelbase = params.l_f + params.l_r
    beta_plan = xp.arctan(params.l_r / wheelbase * xp.tan(planned_steering))
    psi_rel, d = frenet_state[..., 2], frenet_state[..., 1]
    turn = params.l_r * kappa * xp.cos(psi_rel + beta_plan) / (1.0 - kappa * d)
    sin_beta = xp.clip(xp.sin(beta_plan) + turn, -0.99, 0.99)
    beta = xp.arcsin(sin_beta)
    return xp.arctan(wheelbase / params.l_r * xp.tan(beta))


def arc_road_points(straight_before: float, radius: float, arc_length: float,
                    straight_after: float, spacing: float = 1.0) -> np.ndarray:
    """``[P, 2]`` points of a road from the origin along ``+x``: ``straight_before`` metres
    straight, an arc of ``radius`` (positive: turning left, negative: right) over
    ``arc_length`` metres, then ``straight_after`` metres straight on; a point every
    ``spacing`` metres or closer (the simulator's curved road and the Lanelet2 test map)."""
    if not (radius != 0.0 and min(straight_before, arc_length, straight_after) >= 0.0
            and spacing > 0.0):
        raise ReferenceLineError("a road needs a non-zero radius, lengths >= 0, spacing > 0")
    pieces = [np.stack([np.linspace(0.0, straight_before,
                                    max(2, int(math.ceil(straight_before / spacing)) + 1)),
                        np.zeros(max(2, int(math.ceil(straight_before / spacing)) + 1))], 1)]
    arc = np.linspace(0.0, arc_length, max(2, int(math.ceil(arc_length / spacing)) + 1))
    angle = arc / radius
    pieces.append(np.stack([straight_before + radius * np.sin(angle),
                            radius * (1.0 - np.cos(angle))], 1)[1:])
    end, heading = pieces[-1][-1], arc_length / radius
    tail = np.linspace(0.0, straight_after, max(2, int(math.ceil(straight_after / spacing)) + 1))
    pieces.append((end + tail[:, None] * np.array([math.cos(heading), math.sin(heading)]))[1:])
    return np.concatenate(pieces)


# -- the CommonRoad import's road frame ---------------------------------------------------------
class CurvilinearFrame:
    """Arc length ``s`` along a reference curve and signed lateral offset ``d`` (left = +d):
    the reference is a dense polyline in the world frame, its heading constant along each
    segment. The CommonRoad import's frame (its stored real-traffic results were made with
    it); the planner's line is :class:`ReferenceLine`, smooth in heading and curvature."""

    def __init__(self, points: np.ndarray, arc_origin: float = 0.0,
                 lateral_origin: float = 0.0) -> None:
        self.points = points  # [P, 2]
        self.arc_origin = arc_origin  # [m] s of the planner's x = 0
        self.lateral_origin = lateral_origin  # [m] d of the planner's y = 0
        seg = np.diff(points, axis=0)
        self.seg = seg
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.arc = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.seg_heading = np.arctan2(seg[:, 1], seg[:, 0])

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``xy [N, 2]`` -> (s - arc_origin [N], d [N], reference heading at s [N]); points
        beyond the ends are extrapolated along the end segments. Done in blocks of points, so
        the [points x segments] intermediates stay small whatever N is."""
        block = max(1, POLYLINE_BLOCK_CELLS // max(1, len(self.seg)))
        if len(xy) <= block:
            return self._project(xy)
        parts = [self._project(xy[i:i + block]) for i in range(0, len(xy), block)]
        return tuple(np.concatenate([p[j] for p in parts]) for j in range(3))

    def _project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rel = xy[:, None, :] - self.points[None, :-1, :]  # [N, P-1, 2]
        t = (rel * self.seg[None]).sum(-1) / self.seg_len[None] ** 2
        t_clip = np.clip(t, 0.0, 1.0)
        foot = self.points[None, :-1] + t_clip[..., None] * self.seg[None]
        dist = np.hypot(*(xy[:, None, :] - foot).transpose(2, 0, 1))
        k = np.argmin(dist, axis=1)
        rows = np.arange(len(xy))
        tk = t[rows, k]
        # Only the end segments extrapolate; inside, the foot stays on the segment.
        tk = np.where((k == 0) & (tk < 0.0) | (k == len(self.seg) - 1) & (tk > 1.0), tk,
                      np.clip(tk, 0.0, 1.0))
        along = self.arc[k] + tk * self.seg_len[k] - self.arc_origin
        r = rel[rows, k]
        cross = (self.seg[k, 0] * r[:, 1] - self.seg[k, 1] * r[:, 0]) / self.seg_len[k]
        return along, cross, self.seg_heading[k]


def fit_cubic_reference(heading: float,
                        centres: list[np.ndarray]) -> tuple[CurvilinearFrame, float]:
    """A cubic ``v(u)`` in the frame rotated by ``heading``, fitted by least squares through
    the centre lines ``centres [P_i, 2]`` (one lateral offset per line fitted jointly), as a
    polyline frame sampled every metre, and its largest curvature [1/m] (the CommonRoad
    import's road frame)."""
    c, s = math.cos(heading), math.sin(heading)
    ids = range(len(centres))
    u_parts, v_parts, which = [], [], []
    for i in ids:
        p = centres[i]
        u_parts.append(c * p[:, 0] + s * p[:, 1])
        v_parts.append(-s * p[:, 0] + c * p[:, 1])
        which.append(np.full(len(p), i))
    u, v, lanelet = np.concatenate(u_parts), np.concatenate(v_parts), np.concatenate(which)
    u0, scale = float(u.min()), max(float(np.ptp(u)), 1.0)
    un = (u - u0) / scale
    design = np.concatenate([np.stack([un, un ** 2, un ** 3], 1),
                             np.eye(len(ids))[lanelet]], 1)
    coef = np.linalg.lstsq(design, v, rcond=None)[0][:3]
    margin = 50.0  # [m] vehicles can be recorded a little beyond the mapped lanelets
    grid_u = np.arange(u0 - margin, u0 + scale + margin + 1.0, 1.0)
    gn = (grid_u - u0) / scale
    grid_v = coef[0] * gn + coef[1] * gn ** 2 + coef[2] * gn ** 3
    dv = (coef[0] + 2 * coef[1] * gn + 3 * coef[2] * gn ** 2) / scale
    ddv = (2 * coef[1] + 6 * coef[2] * gn) / scale ** 2
    inside = (grid_u >= u0) & (grid_u <= u0 + scale)
    curvature = float(np.max(np.abs(ddv[inside]) / (1.0 + dv[inside] ** 2) ** 1.5))
    world = np.stack([c * grid_u - s * grid_v, s * grid_u + c * grid_v], 1)
    return CurvilinearFrame(world), curvature
