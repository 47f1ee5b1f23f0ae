"""Route geometry the policies share: the speed profile that lets the heading follow the route's turns."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonav.control.reference import turn_speed_mm_s
from autonav.messages import Route


def _route(points: np.ndarray) -> Route:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    tan = np.gradient(points, arc, axis=0)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    n = len(points)
    return Route(points, np.full(n, 3.0), arc, tan, np.zeros(n), points[[0, -1]], 1.0, 0.2)


def _l_bend(radius_mm: float, straight_mm: float = 30.0, spacing_mm: float = 0.05) -> Route:
    """Along +x, a quarter circle of ``radius_mm`` to +y, then along +y (mm)."""
    a = np.column_stack([np.arange(0.0, straight_mm, spacing_mm), np.zeros(int(round(straight_mm / spacing_mm)))])
    th = np.arange(0.0, math.pi / 2, spacing_mm / radius_mm)
    b = np.column_stack([straight_mm + radius_mm * np.sin(th), radius_mm * (1 - np.cos(th))])
    c = np.column_stack(
        [np.full(int(round(straight_mm / spacing_mm)), straight_mm + radius_mm), radius_mm + np.arange(0.0, straight_mm, spacing_mm)]
    )
    p = np.vstack([a, b, c])
    return _route(np.column_stack([p, np.zeros(len(p))]))


def test_on_an_arc_the_speed_is_the_turn_rate_times_the_radius():
    r = _l_bend(radius_mm=5.0)
    w, a = 2.0, 20.0
    v = turn_speed_mm_s(r, 1.5, a, w, np.array([0.0, 0.0, 1.0]))
    s_arc = 30.0 + 5.0 * math.pi / 4  # the middle of the quarter circle
    i = int(np.searchsorted(r.arc_length_mm, s_arc))
    assert v[i] == pytest.approx(1.5 * 5.0, rel=0.02)  # tangent turns 2w / R over 2w: v = omega R
    # Braking ahead at a: v^2 = v_turn^2 + 2 a d, d before the first point whose whole window
    # lies on the arc (s = 30 + w).
    j = int(np.searchsorted(r.arc_length_mm, 30.0 + w - 4.0))
    assert v[j] == pytest.approx(math.sqrt(v[i] ** 2 + 2 * a * 4.0), rel=0.05)
    # Past the bend the route is straight: no limit from turning (before it, only the braking).
    assert np.isinf(v[-10:]).all() and v[0] == pytest.approx(math.sqrt(v[i] ** 2 + 2 * a * 32.0), rel=0.05)


def test_a_sharp_corner_is_slower_than_a_round_one_and_the_rate_scales_it():
    sharp = turn_speed_mm_s(_l_bend(0.5), 1.5, 20.0, 2.0)
    round_ = turn_speed_mm_s(_l_bend(4.0), 1.5, 20.0, 2.0)
    assert sharp.min() < round_.min()
    # A polyline corner: 90 degrees within the window of 2 x 2 mm, so omega x 4 mm / (pi / 2).
    assert sharp.min() == pytest.approx(1.5 * 4.0 / (math.pi / 2), rel=0.15)
    assert turn_speed_mm_s(_l_bend(0.5), 3.0, 20.0, 2.0).min() == pytest.approx(2 * sharp.min(), rel=1e-9)


def test_on_a_wall_only_the_turn_in_its_plane_counts():
    # A climb out of the floor's plane (a ramp along x) is no turn for a robot on that floor.
    s = np.arange(0.0, 40.0, 0.1)
    p = np.column_stack([s, np.zeros_like(s), np.where(s > 20, 0.5 * (s - 20), 0.0)])
    r = _route(p)
    assert np.isinf(turn_speed_mm_s(r, 1.5, 20.0, 2.0, np.array([0.0, 0.0, 1.0]))).all()
    assert np.isfinite(turn_speed_mm_s(r, 1.5, 20.0, 2.0)).any()  # in 3-D the climb is a turn
