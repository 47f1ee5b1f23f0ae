"""Calibration fits against known transforms, and refusal of degenerate input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonav.errors import CalibrationError
from autonav.perception.calibrate import fit_affine, fit_homography, fit_similarity, two_point


def truth_map(mm, scale=4.0, ang_deg=12.0, off=(320.0, 240.0)):
    """Twin (y up) -> image (y down): rotate, scale, flip y, translate."""
    a = math.radians(ang_deg)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    p = (np.asarray(mm, float)[:, :2] @ R.T) * scale
    return np.column_stack([p[:, 0] + off[0], -p[:, 1] + off[1]])


FID = np.array([[-4.0, 0.0], [190.0, 0.0], [95.0, 40.0], [10.0, -30.0]])


def test_two_point_recovers_scale_rotation_offset():
    px = truth_map(FID)
    cal = two_point(px[0], px[1], FID[0], FID[1])
    assert cal.px_per_mm == pytest.approx(4.0, rel=1e-9)
    test = np.array([[50.0, 5.0], [150.0, -3.0]])
    assert np.allclose(cal.twin_to_image(test), truth_map(test), atol=1e-9)
    assert np.allclose(cal.image_to_twin(truth_map(test)), test, atol=1e-9)
    assert cal.tre_mm == pytest.approx(0.5 / 4.0 / math.sqrt(2), rel=1e-9)  # 0.5 px FLE, 2 points, at the centroid


def test_similarity_least_squares_with_noise():
    rng = np.random.default_rng(0)
    mm = np.column_stack([rng.uniform(-50, 150, 12), rng.uniform(-40, 40, 12)])
    px = truth_map(mm) + rng.normal(0, 0.3, (12, 2))
    cal = fit_similarity(px, mm)
    assert cal.px_per_mm == pytest.approx(4.0, rel=2e-3)
    assert 0.15 < cal.residual_rms_px < 0.5
    grid = np.array([[0.0, 0.0], [100.0, 20.0]])
    assert np.abs(cal.image_to_twin(truth_map(grid)) - grid).max() < 0.1


def test_affine_and_homography():
    mm = FID
    px = truth_map(mm)
    assert np.allclose(fit_affine(px, mm).twin_to_image(mm), px, atol=1e-6)
    # A camera at the monitor: a true perspective map.
    H = np.array([[3.9, 0.4, 300.0], [-0.2, -4.1, 250.0], [1e-4, 2e-4, 1.0]])
    h = np.column_stack([mm, np.ones(len(mm))]) @ H.T
    px_h = h[:, :2] / h[:, 2:3]
    cal = fit_homography(px_h, mm)
    assert cal.residual_rms_px < 1e-6
    q = np.array([[30.0, 10.0]])
    hq = np.array([[30.0, 10.0, 1.0]]) @ H.T
    assert np.allclose(cal.twin_to_image(q), hq[:, :2] / hq[:, 2:3], atol=1e-6)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: two_point([10, 10], [10, 10], [0, 0], [5, 0]), "coincide"),
        (lambda: fit_similarity(np.array([[10.0, 10.0]]), np.array([[0.0, 0.0]])), "at least 2"),
        (lambda: two_point([0, 0], [1, 0], [0, 0], [1000, 0]), "implausible scale"),
        (
            lambda: fit_affine(
                truth_map(np.array([[0.0, 0], [10, 0], [20, 0]])), np.array([[0.0, 0], [10, 0], [20, 0]])
            ),
            "collinear",
        ),
        (
            lambda: fit_homography(
                truth_map(np.array([[0.0, 0], [10, 0], [20, 0], [30, 0]])),
                np.array([[0.0, 0], [10, 0], [20, 0], [30, 0]]),
            ),
            "degenerate",
        ),
        (lambda: two_point([np.nan, 0], [1, 0], [0, 0], [1, 0]), "finite"),
    ],
)
def test_degenerate_input_is_refused(make, match):
    with pytest.raises(CalibrationError, match=match):
        make()


def test_mirrored_points_are_refused():
    px = truth_map(FID)
    mirrored = FID * [1.0, -1.0]  # the twin flipped about its x axis
    with pytest.raises(CalibrationError, match="mirrored"):
        fit_similarity(px, mirrored)
