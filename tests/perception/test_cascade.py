"""The cascade detector on frames made here with known truth (beads as dark discs in noise)."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from autonav.errors import FrameError, SettingsError
from autonav.perception.cascade import (
    CascadeDetector,
    CascadeSettings,
    check_frame_shape,
    contrast_candidates,
    image_detector,
    measure_cnr,
)


def frame(beads, shape=(240, 320), level=170.0, noise=6.0, seed=0, bright=False):
    """A flat grey frame with Gaussian noise and anti-aliased discs.

    beads : list of (x px, y px, radius px, depth grey levels); dark unless ``bright``.
    """
    rng = np.random.default_rng(seed)
    h, w = shape
    img = np.full(shape, level, np.float64)
    yy, xx = np.mgrid[0:h, 0:w]
    for x, y, r, depth in beads:
        d = np.hypot(xx - x, yy - y)
        cover = np.clip(r + 0.5 - d, 0.0, 1.0)  # area coverage of the disc edge, 1 px ramp
        img += (depth if bright else -depth) * cover
    img += rng.normal(0.0, noise, shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def cascade():
    return CascadeDetector(CascadeSettings(radius_px=8.0))


def test_settings_are_validated():
    with pytest.raises(SettingsError, match="radius_px"):
        CascadeSettings(radius_px=0.1)
    with pytest.raises(SettingsError, match="presence_floor"):
        CascadeSettings(presence_floor=0.9, presence_threshold=0.8)
    with pytest.raises(SettingsError, match="cnr_min"):
        CascadeSettings(cnr_min=5.0, cnr_accept=4.0)


def test_measured_cnr_matches_the_disc_contrast():
    img = frame([(160.3, 120.6, 8.0, 60.0)], noise=6.0, seed=1)
    cnr = measure_cnr(img, 160.3, 120.6, 8.0)
    assert cnr == pytest.approx(60.0 / 6.0, rel=0.2)
    # A bright disc is not darker than its ring: negative.
    assert measure_cnr(frame([(160.0, 120.0, 8.0, 60.0)], bright=True), 160.0, 120.0, 8.0) < -5


def test_contrast_candidates_find_each_size_at_its_place():
    beads = [(70.0, 60.0, 4.0, 60.0), (230.0, 170.0, 14.0, 60.0)]
    found = contrast_candidates(frame(beads, seed=2), 8.0, (0.5, 0.7, 1.0, 1.4, 2.0), 4)
    for x, y, r, _ in beads:
        near = [c for c in found if np.hypot(c[0] - x, c[1] - y) < 2.0]
        assert near, (x, y, found)
        assert 0.5 * r <= near[0][2] <= 2.0 * r


def test_single_dark_bead_is_found_to_sub_pixel(cascade):
    truth = np.array([151.4, 97.7])
    d = cascade(frame([(*truth, 8.0, 60.0)], seed=3))
    assert d.found and d.detector == "cascade"
    assert np.linalg.norm(d.center_px - truth) < 0.5
    assert d.candidates[0].accepted and d.candidates[0].cnr > 5


def test_dark_bead_wins_over_a_faint_one(cascade):
    dark, faint = (80.0, 120.0), (240.0, 120.0)
    d = cascade(frame([(*dark, 8.0, 70.0), (*faint, 8.0, 18.0)], seed=4))
    assert d.found
    assert np.linalg.norm(d.center_px - dark) < 1.0
    # The faint one is a runner-up, listed with a lower score.
    runner = [c for c in d.candidates[1:] if np.linalg.norm(c.center_px - faint) < 2.0]
    assert runner and runner[0].score < d.candidates[0].score


def test_bright_bead_is_not_the_robot_unless_inverted(cascade):
    img = frame([(160.0, 120.0, 8.0, 60.0)], bright=True, seed=5)
    assert not cascade(img).found
    inv = CascadeDetector(CascadeSettings(radius_px=8.0, invert=True))(img)
    assert inv.found and np.linalg.norm(inv.center_px - (160.0, 120.0)) < 0.7


def test_empty_frame_gives_no_robot(cascade):
    for seed in range(3):
        assert not cascade(frame([], seed=10 + seed)).found


def test_large_bead_beyond_the_nets_training_size_is_found():
    det = CascadeDetector(CascadeSettings(radius_px=16.0))
    truth = np.array([200.2, 130.5])
    d = det(frame([(*truth, 16.0, 60.0)], shape=(300, 400), seed=6))
    assert d.found and np.linalg.norm(d.center_px - truth) < 1.0


def test_roi_offsets_the_answer(cascade):
    truth = np.array([250.0, 180.0])
    d = cascade(frame([(*truth, 8.0, 60.0)], seed=7), roi=(200, 130, 320, 240))
    assert d.found and np.linalg.norm(d.center_px - truth) < 0.7


def test_degenerate_shapes_are_refused():
    with pytest.raises(FrameError, match="2 x 5000|5000 x 2"):
        check_frame_shape(np.zeros((2, 5000), np.uint8))
    with pytest.raises(FrameError, match="not a fluoroscopy frame"):
        image_detector("classical")(np.zeros((20, 900), np.uint8))
    with pytest.raises(SettingsError, match="unknown detector"):
        image_detector("yolo")


def test_cli_detect_lists_candidates(tmp_path):
    truth = np.array([151.0, 97.0])
    path = tmp_path / "two.png"
    cv2.imwrite(str(path), frame([(*truth, 8.0, 70.0), (60.0, 190.0, 8.0, 20.0)], seed=8))
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "detect", str(path), "--radius-px", "8", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert {"center_px", "bbox_px", "confidence", "detector", "candidates"} <= set(out)
    assert out["detector"] == "cascade"
    assert np.linalg.norm(np.array(out["center_px"]) - truth) < 1.0
    assert len(out["candidates"]) >= 2
    assert set(out["candidates"][0]) == {"center_px", "radius_px", "score", "presence", "cnr", "accepted"}
    long = tmp_path / "long.png"
    cv2.imwrite(str(long), np.full((2, 5000), 128, np.uint8))
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "detect", str(long)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and "not a fluoroscopy frame" in r.stderr
