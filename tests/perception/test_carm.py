"""The cone-beam C-arm: projection, rays and magnification against closed forms; DLT and pose fits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonav.errors import CalibrationError, SettingsError
from autonav.perception.carm import CArm, Projection, decompose, fit_dlt, fit_pose

SID, SOD, PIX = 1000.0, 750.0, 0.3
ISO = (10.0, 20.0, 5.0)


@pytest.fixture
def carm() -> CArm:
    return CArm(sid_mm=SID, sod_mm=SOD, isocenter_mm=ISO, detector_pixel_mm=PIX)


def test_the_isocenter_is_the_principal_point_and_magnification_is_sid_over_depth(carm: CArm) -> None:
    P = carm.projection
    assert P.project(np.array(ISO))[0] == pytest.approx([320.0, 240.0])
    assert P.source_mm == pytest.approx(np.array(ISO) + [0, 0, SOD])
    assert P.beam == pytest.approx([0, 0, -1])
    assert P.magnification(np.array(ISO), SID) == pytest.approx([SID / SOD])
    nearer = np.array(ISO) + [0, 0, 100.0]  # 100 mm nearer the source
    assert P.magnification(nearer, SID) == pytest.approx([SID / (SOD - 100.0)])
    # 1 mm along +x at the isocenter: SID / SOD / pixel px to the right; +y goes up the image.
    dx = P.project(np.array(ISO) + [1.0, 0, 0])[0] - [320.0, 240.0]
    dy = P.project(np.array(ISO) + [0, 1.0, 0])[0] - [320.0, 240.0]
    assert dx == pytest.approx([SID / SOD / PIX, 0.0])
    assert dy == pytest.approx([0.0, -SID / SOD / PIX])
    assert P.px_per_mm(np.array(ISO)) == pytest.approx([SID / SOD / PIX])
    assert carm.isocenter_pixel_mm == pytest.approx(PIX * SOD / SID)


def test_a_pixels_ray_passes_through_what_it_shows(carm: CArm) -> None:
    rng = np.random.default_rng(1)
    for c in (carm, CArm(SID, SOD, ISO, lao_deg=35.0, cranial_deg=-20.0, detector_pixel_mm=PIX)):
        P = c.projection
        pts = np.array(ISO) + rng.uniform(-40, 40, (20, 3))
        src, d = P.rays(P.project(pts))
        off = pts - src
        dist = np.linalg.norm(off - (off * d).sum(axis=1, keepdims=True) * d, axis=1)
        assert dist.max() < 1e-9
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0)


def test_the_angles_turn_the_source_about_the_isocenter() -> None:
    lao = CArm(SID, SOD, ISO, lao_deg=90.0).projection
    assert lao.source_mm == pytest.approx(np.array(ISO) + [SOD, 0, 0])  # LAO 90: the source at +x
    assert lao.beam == pytest.approx([-1, 0, 0])
    # Along the beam a point keeps its pixel (the depth a single plane cannot see).
    a, b = lao.project(np.array([[0.0, 20.0, 5.0], [30.0, 20.0, 5.0]]))
    assert a == pytest.approx(b)
    cran = CArm(SID, SOD, ISO, cranial_deg=30.0).projection
    off = cran.source_mm - ISO
    assert off == pytest.approx(SOD * np.array([0, math.sin(math.radians(30)), math.cos(math.radians(30))]))
    R = CArm(SID, SOD, ISO, lao_deg=25.0, cranial_deg=15.0).rotation
    assert R @ R.T == pytest.approx(np.eye(3))
    assert np.linalg.det(R) == pytest.approx(1.0)


def _fiducials(c: CArm, n: int, noise_px: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    mm = np.array(ISO) + rng.uniform([-50, -50, -30], [50, 50, 30], (n, 3))
    return c.projection.project(mm) + rng.normal(0, noise_px, (n, 2)), mm


def test_dlt_recovers_the_projection_from_fiducials_at_different_depths() -> None:
    c = CArm(SID, SOD, ISO, lao_deg=20.0, cranial_deg=10.0, detector_pixel_mm=PIX)
    px, mm = _fiducials(c, 8, 0.0)
    fit = fit_dlt(px, mm)
    assert fit.rms_px < 1e-6
    assert fit.source_mm == pytest.approx(c.source_mm, abs=1e-5)
    K, R, s = decompose(fit)
    assert K[0, 0] == pytest.approx(SID / PIX, rel=1e-6) and K[1, 1] == pytest.approx(SID / PIX, rel=1e-6)
    assert R == pytest.approx(c.rotation, abs=1e-8)
    # With 0.3 px of noise on 12 fiducials the residual is that noise; the source's distance is
    # the least certain part (fiducials 60 mm deep seen from 750 mm), the image of a point is not.
    px, mm = _fiducials(c, 12, 0.3, seed=2)
    fit = fit_dlt(px, mm)
    assert 0.1 < fit.rms_px < 0.4
    assert np.linalg.norm(fit.source_mm - c.source_mm) < 0.06 * SOD
    probe = np.array(ISO) + [5.0, -7.0, 3.0]
    assert np.linalg.norm(fit.project(probe) - c.projection.project(probe)) < 1.0


def test_the_pose_from_four_coplanar_fiducials_with_known_intrinsics() -> None:
    c = CArm(SID, SOD, ISO, lao_deg=-30.0, detector_pixel_mm=PIX)
    mm = np.array(ISO) + np.array([[-40.0, -30, 0], [40, -30, 0], [40, 30, 0], [-40, 30, 0], [0, 0, 0]])
    fit = fit_pose(c.projection.project(mm), mm, CArm(SID, SOD, ISO, detector_pixel_mm=PIX))  # nominal AP start
    assert fit.rms_px < 1e-4
    assert fit.source_mm == pytest.approx(c.source_mm, abs=1e-3)


def test_bad_fiducials_and_settings_are_refused_by_name(carm: CArm) -> None:
    px, mm = _fiducials(carm, 8, 0.0)
    flat = mm.copy()
    flat[:, 2] = 5.0
    with pytest.raises(CalibrationError, match="one plane"):
        fit_dlt(carm.projection.project(flat), flat)
    with pytest.raises(CalibrationError, match="at least 6"):
        fit_dlt(px[:5], mm[:5])
    with pytest.raises(CalibrationError, match="NaN"):
        fit_dlt(np.vstack([px[:7], [[np.nan, 1.0]]]), mm)
    line = np.array(ISO) + np.outer(np.arange(5.0), [1.0, 0, 0])
    with pytest.raises(CalibrationError, match="one line"):
        fit_pose(carm.projection.project(line), line, carm)
    with pytest.raises(CalibrationError, match="behind the X-ray source"):
        carm.projection.project(np.array(ISO) + [0, 0, SOD + 10])
    with pytest.raises(CalibrationError, match="singular"):
        Projection(np.zeros((3, 4)))
    with pytest.raises(SettingsError, match="sod_mm < sid_mm"):
        CArm(sid_mm=500.0, sod_mm=700.0)
    with pytest.raises(SettingsError, match="lao_deg"):
        CArm(lao_deg=200.0)
