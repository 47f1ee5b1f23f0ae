"""Synthetic fluoroscopy and the classical detector against the frames' truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from autonav.errors import FrameError, SettingsError
from autonav.perception.detect import ClassicalDetector, ClassicalSettings
from autonav.sim.xray import XRayCamera, XRaySettings, world_calibration


def test_calibration_of_the_world_maps_fiducials_into_the_image(worlds):
    w = worlds["maze-v1"]
    cal = world_calibration(w)
    px = cal.twin_to_image(np.array([f.position_mm for f in w.fiducials]))
    W, H = w.imaging.image_size_px
    assert np.all((px >= 0) & (px < [W, H]))
    assert cal.px_per_mm == pytest.approx(1 / w.imaging.pixel_size_mm)


def test_bead_detected_to_subpixel_in_cine_and_ds(worlds):
    w = worlds["maze-v1"]
    det = ClassicalDetector(ClassicalSettings(robot_radius_px=2.5 / w.imaging.pixel_size_mm, background_sigma_px=30.0))
    rng = np.random.default_rng(4)
    for mode in ("cine", "ds"):
        cam = XRayCamera(w, XRaySettings(mode=mode, pps=15.0), seed=1)
        cam.render(0.0, 0, None, np.array([1.0, 0, 0]))  # the DS mask: no robot yet
        errs = []
        for k in range(1, 12):
            p = np.array([rng.uniform(2, 34), rng.uniform(-0.8, 0.8), -1.0])  # along the first corridor
            fr = cam.render(k / 15.0, k, p, np.array([1.0, 0, 0]))
            d = det(fr.image)
            assert d.found
            errs.append(np.linalg.norm(d.center_px - fr.truth_center_px))
        assert np.median(errs) < 0.5, (mode, errs)


def test_no_robot_means_no_detection_and_held_frames(worlds):
    w = worlds["maze-v1"]
    cam = XRayCamera(w, XRaySettings(pps=7.5), seed=2)
    det = ClassicalDetector(ClassicalSettings(robot_radius_px=12.5, background_sigma_px=30.0, threshold=8.0))
    fr = cam.render(0.0, 0, None, np.array([1.0, 0, 0]))
    # Fiducials are opaque too: look away from them, inside the maze only.
    d = det(fr.image, roi=(120, 60, 560, 430))
    assert not d.found
    a = cam.render(0.2, 1, np.array([10.0, 0, -1.0]), np.array([1.0, 0, 0]))
    b = cam.render(0.25, 2, np.array([12.0, 0, -1.0]), np.array([1.0, 0, 0]))  # same pulse at 7.5 pps
    assert a.pulse == b.pulse and np.array_equal(a.image, b.image)


def test_bad_frames_are_refused():
    det = ClassicalDetector()
    with pytest.raises(FrameError, match="empty"):
        det(np.zeros((0, 0), np.uint8))
    with pytest.raises(FrameError, match="uint8"):
        det(np.zeros((10, 10), np.int32))
    with pytest.raises(FrameError, match="NaN"):
        det(np.full((10, 10), np.nan))
    with pytest.raises(FrameError, match="NumPy array"):
        det("frame.png")  # type: ignore[arg-type]


def test_cli_detect_json(tmp_path, worlds):
    import json
    import subprocess
    import sys

    import cv2

    w = worlds["maze-v1"]
    fr = XRayCamera(w, XRaySettings(), seed=3).render(0.0, 0, np.array([20.0, 0.0, -1.0]), np.array([1.0, 0, 0]))
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), fr.image)
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "detect", str(path), "--radius-px", "12.5", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) == {"center_px", "bbox_px", "confidence", "detector", "candidates"}
    assert np.linalg.norm(np.array(out["center_px"]) - fr.truth_center_px) < 0.5
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG broken")
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "detect", str(bad)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and "not a readable image" in r.stderr


def test_camera_reset_repeats_a_fresh_camera(worlds):
    w = worlds["maze-v1"]
    p, h = np.array([10.0, 0.0, -1.0]), np.array([1.0, 0, 0])
    fresh = XRayCamera(w, XRaySettings(mode="ds"), seed=7)
    used = XRayCamera(w, XRaySettings(mode="ds"), seed=7)
    used.render(-1.0, -1, None, h)  # a set-up image: consumes noise, sets the DS mask
    used.reset(seed=7)
    for k in range(3):
        assert np.array_equal(fresh.render(k / 15, k, p, h).image, used.render(k / 15, k, p, h).image)


@pytest.mark.parametrize("surround", ["point", "map"])
@pytest.mark.parametrize(
    ("noise", "radius_px", "hint_px"), [(3.0, 12, 8.0), (8.0, 12, 12.0), (1.0, 12, 8.0), (5.0, 20, 20.0)]
)
def test_a_bright_bead_is_no_robot_without_invert_and_found_with_it(noise, radius_px, hint_px, surround):
    """The blurred background rises around a bright bead, so the ring beside it read as a dark robot."""
    rng = np.random.default_rng(1)
    img = rng.normal(120.0, noise, (480, 640))
    cv2.circle(img, (300, 200), radius_px, 225.0, -1)
    img = np.clip(img, 0, 255).astype(np.uint8)
    s = {"robot_radius_px": hint_px, "background_sigma_px": max(20.0, 3 * hint_px), "surround": surround}
    assert ClassicalDetector(ClassicalSettings(**s))(img).center_px is None
    for det, frame in (
        (ClassicalDetector(ClassicalSettings(**s, invert=True)), img),
        (ClassicalDetector(ClassicalSettings(**s)), 255 - img),
    ):
        d = det(frame)
        assert d.center_px is not None and np.hypot(*(d.center_px - (300.0, 200.0))) < 0.3


def test_an_unknown_surround_check_is_refused_by_name():
    with pytest.raises(SettingsError, match="surround"):
        ClassicalSettings(surround="ring")
