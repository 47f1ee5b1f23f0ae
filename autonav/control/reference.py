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


def horizon_reference(
    s: ControlSettings, v_cap: float, route: Route, p0: FloatArray, N: int, plane_normal: FloatArray | None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Reference for an N-step horizon: route points spaced by the planned speed profile.

    Returns arc lengths (N,), points (N, 3), unit tangents (N, 3), corridor half-widths
    (lumen radius - robot radius - margin, N) and planned speeds (N,), mm, mm/s.
    """
    _, s_here, _ = progress(route, p0, plane_normal)
    sk, refs, vref = s_here, [], []
    for _ in range(N):
        v = target_speed(s, route.length_mm - sk, v_cap)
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
