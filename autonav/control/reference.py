"""Route geometry the policies share: progress along the route, speed profile, horizon reference.

Distances can ignore the offset along a wall's normal: a robot resting on the floor of a wide
channel is several mm below the centerline, which must not make the route's first (higher)
points look nearer than the ones beside it. ``plane_normal=None`` (no contact) measures in 3-D.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from autonav.control.settings import ControlSettings
from autonav.messages import Estimate, Route

FloatArray = NDArray[np.float64]


def unit(v: FloatArray) -> FloatArray:
    """``v / |v|``, or ``v`` itself when it is (almost) zero."""
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


def progress(route: Route, p: FloatArray, plane_normal: FloatArray | None = None) -> tuple[int, float, float]:
    """Nearest route index, its arc length and the distance to the route, mm (see the module docstring)."""
    if plane_normal is None:
        i, d = route.closest(p)
        return i, float(route.arc_length_mm[i]), d
    diff = route.points_mm - p
    diff = diff - np.outer(diff @ plane_normal, plane_normal)
    d2 = np.einsum("ij,ij->i", diff, diff)
    i = int(np.argmin(d2))
    return i, float(route.arc_length_mm[i]), float(math.sqrt(d2[i]))


def plane_distance(e: FloatArray, plane_normal: FloatArray | None) -> float:
    """|e| without its component along the unit ``plane_normal`` (3-D |e| without one), mm."""
    if plane_normal is None:
        return float(np.linalg.norm(e))
    return float(np.linalg.norm(e - float(e @ plane_normal) * plane_normal))


def goal_distance(route: Route, p: FloatArray, plane_normal: FloatArray | None) -> float:
    """Distance to the route's end, ignoring the offset along the wall normal, mm."""
    return plane_distance(route.points_mm[-1] - p, plane_normal)


def target_speed(s: ControlSettings, remaining_mm: float, v_cap: float) -> float:
    """Cruise speed, capped, slowing down before the goal at ``accel_mm_s2``, mm/s."""
    return max(0.0, min(s.speed_mm_s, v_cap, math.sqrt(2 * s.accel_mm_s2 * max(remaining_mm, 0.0))))


def turn_speed_mm_s(
    route: Route,
    turn_rate_rad_s: float,
    accel_mm_s2: float,
    window_mm: float,
    plane_normal: FloatArray | None = None,
) -> FloatArray:
    """The speed at each route point at which the robot's heading can follow the route's turns, mm/s.

    The robot moves along its field's rotation axis (a helix) or across it (a rolling bead), and
    the arm turns that axis at most at ``turn_rate_rad_s``: a stretch of route whose tangent
    turns by ``dtheta`` over ``ds`` can be followed at ``turn_rate * ds / dtheta`` at most. The
    turn is measured between the tangents ``window_mm`` behind and ahead (a point's own
    curvature is noisy on a voxel centerline, and infinite at a polyline's corner). On a wall
    (``plane_normal``, unit) only the turn in the wall's plane counts: the robot's offset along
    the normal is the wall's, not the heading's. The profile then brakes ahead of each turn at
    ``accel_mm_s2``, so the robot arrives slow instead of overshooting the corner while the
    axis turns.

    Returns
    -------
    (n,) float, mm/s (inf where the route is straight).
    """
    arc = route.arc_length_mm
    n = len(arc)
    if n < 3 or turn_rate_rad_s <= 0:
        return np.full(n, np.inf)
    T = route.tangent
    if plane_normal is not None:
        T = T - np.outer(T @ plane_normal, plane_normal)
    lo = np.clip(arc - window_mm, 0.0, arc[-1])
    hi = np.clip(arc + window_mm, 0.0, arc[-1])
    Tb = np.column_stack([np.interp(lo, arc, T[:, k]) for k in range(3)])
    Ta = np.column_stack([np.interp(hi, arc, T[:, k]) for k in range(3)])
    nb, na = np.linalg.norm(Tb, axis=1), np.linalg.norm(Ta, axis=1)
    cos = np.einsum("ij,ij->i", Tb, Ta) / np.maximum(nb * na, 1e-12)
    # A tangent (almost) along the normal has no direction in the plane: no turn to follow there.
    dtheta = np.where((nb > 0.3) & (na > 0.3), np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)
    v = np.where(dtheta > 1e-3, turn_rate_rad_s * (hi - lo) / np.maximum(dtheta, 1e-3), np.inf)
    # Braking ahead of each turn: v_i^2 = min over j >= i of v_j^2 + 2 a (s_j - s_i).
    key = np.minimum.accumulate((v**2 + 2.0 * accel_mm_s2 * arc)[::-1])[::-1]
    return np.sqrt(np.maximum(key - 2.0 * accel_mm_s2 * arc, 0.0))


def horizon_reference(
    s: ControlSettings,
    v_cap: float,
    route: Route,
    p0: FloatArray,
    N: int,
    plane_normal: FloatArray | None,
    turn_speed: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Reference for an N-step horizon: route points spaced by the planned speed profile.

    ``turn_speed`` : (n,) float, mm/s, optional
        The speed each route point's turn allows (:func:`turn_speed_mm_s`).

    Returns arc lengths (N,), points (N, 3), unit tangents (N, 3), corridor half-widths
    (lumen radius - robot radius - margin, N) and planned speeds (N,), mm, mm/s.
    """
    _, s_here, _ = progress(route, p0, plane_normal)
    sk, refs, vref = s_here, [], []
    for _ in range(N):
        v = target_speed(s, route.length_mm - sk, v_cap)
        if turn_speed is not None:
            v = min(v, float(np.interp(sk, route.arc_length_mm, turn_speed)))
        sk = min(route.length_mm, sk + s.period_s * v)
        refs.append(sk)
        vref.append(v)
    ra = np.array(refs)
    R = np.column_stack([np.interp(ra, route.arc_length_mm, route.points_mm[:, k]) for k in range(3)])
    T = np.column_stack([np.interp(ra, route.arc_length_mm, route.tangent[:, k]) for k in range(3)])
    T /= np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-12)
    W = np.maximum(np.interp(ra, route.arc_length_mm, route.radius_mm) - route.robot_radius_mm - route.margin_mm, 0.05)
    return ra, R, T, W, np.array(vref)


def stop_reason(est: Estimate, route: Route, s: ControlSettings, plane_normal: FloatArray | None) -> str | None:
    """Why a policy must hold instead of driving: robot lost, or already at the goal."""
    if not est.valid:
        return "robot lost"
    if goal_distance(route, est.position_mm, plane_normal) <= s.goal_tolerance_mm:
        return "at goal"
    return None
