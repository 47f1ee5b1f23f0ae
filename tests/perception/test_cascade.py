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
    FEATURES,
    Calibration,
    CascadeDetector,
    CascadeSettings,
    Shape,
    check_frame_shape,
    contrast_candidates,
    fit_radius,
    image_detector,
    measure_cnr,
    shape_evidence,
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
    with pytest.raises(SettingsError, match="proposal_scale"):
        CascadeSettings(proposal_scale=0.0)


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
    assert {"center_px", "radius_px", "score", "presence", "cnr", "accepted"} <= set(out["candidates"][0])
    assert {"roundness", "elongation", "length_px", "extended"} <= set(out["candidates"][0])
    long = tmp_path / "long.png"
    cv2.imwrite(str(long), np.full((2, 5000), 128, np.uint8))
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "detect", str(long)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and "not a fluoroscopy frame" in r.stderr


def test_calibration_is_a_logistic_map_of_the_evidence(tmp_path):
    cal = Calibration((-2.0, 0.5, 1.0, 0.0, -1.0), threshold=0.6)
    # u = logit(0.5) = 0, v = log(cnr), s = 0 at the hinted size: p = sigmoid(-2 + log(cnr)) = cnr / (cnr + e^2).
    for cnr in (1.0, 5.0, 20.0):
        assert cal.probability(0.5, cnr) == pytest.approx(cnr / (cnr + np.e**2), rel=1e-9)
    assert cal.probability(0.99, 9.0) > cal.probability(0.5, 9.0) > cal.probability(0.01, 9.0)
    # Half or twice the hinted size: s = 1, the odds times e^-1.
    odds = 9.0 / np.e**2 * np.e**-1
    assert cal.probability(0.5, 9.0, 0.5) == pytest.approx(odds / (1 + odds), rel=1e-9)
    assert cal.probability(0.5, 9.0, 2.0) == pytest.approx(odds / (1 + odds), rel=1e-9)
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"coef": [-2.0, 0.5, 1.0, 0.0, -1.0], "threshold": 0.6, "source": "test"}))
    assert Calibration.load(path) == Calibration((-2.0, 0.5, 1.0, 0.0, -1.0), 0.6, "test")
    path.write_text(json.dumps({"coef": [1.0, 2.0], "threshold": 0.6}))
    with pytest.raises(SettingsError, match="not a cascade calibration"):
        Calibration.load(path)
    with pytest.raises(SettingsError, match="threshold"):
        Calibration((0.0, 1.0, 1.0, 0.0, 0.0), threshold=1.5)
    with pytest.raises(SettingsError, match="calibration must be"):
        CascadeSettings(calibration="nearby")


def test_calibrated_cascade_scores_and_accepts_by_probability():
    img = frame([(151.0, 97.0, 8.0, 70.0)], seed=8)
    # A calibration that accepts nothing: the bead is a listed candidate, not the answer.
    none = CascadeDetector(CascadeSettings(calibration=Calibration((-30.0, 0.0, 0.0, 0.0, 0.0), 0.5)))
    d = none(img)
    assert not d.found and d.candidates and all(not c.accepted for c in d.candidates)
    # One that trusts contrast alone: p = sigmoid(-3 + 2 log(cnr)), the bead's CNR ~ 11.
    contrast = Calibration((-3.0, 0.0, 2.0, 0.0, 0.0), 0.5)
    d = CascadeDetector(CascadeSettings(calibration=contrast))(img)
    assert d.found and np.linalg.norm(d.center_px - (151.0, 97.0)) < 1.0
    best = d.candidates[0]
    assert best.score == pytest.approx(contrast.probability(best.presence, best.cnr, best.radius_px / 8.0))
    assert d.confidence == pytest.approx(best.score)


def test_cli_detect_refuses_a_model_file_that_is_not_onnx(tmp_path):
    img = tmp_path / "f.png"
    cv2.imwrite(str(img), frame([(151.0, 97.0, 8.0, 70.0)], seed=8))
    bad = tmp_path / "net.onnx"
    bad.write_bytes(b"not a model")
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "detect", str(img), "--model", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "not a loadable ONNX model" in r.stderr and "Traceback" not in r.stderr


def test_packaged_models_resolve_by_name_and_v2_carries_its_calibration():
    from autonav.perception.learned import resolve_model

    v2 = resolve_model("heatmap_v2")
    assert v2.name == "heatmap_v2.onnx" and v2.is_file()
    det = CascadeDetector(CascadeSettings(model_path=v2))
    assert det.calibration is not None and 0.0 < det.calibration.threshold < 1.0
    assert CascadeDetector(CascadeSettings()).calibration is None  # heatmap_v1: the fixed rule
    with pytest.raises(SettingsError, match="neither a model file nor a packaged model"):
        resolve_model("heatmap_v9")
    truth = np.array([151.0, 97.0])
    d = det(frame([(*truth, 8.0, 70.0)], seed=8))
    assert d.found and np.linalg.norm(d.center_px - truth) < 1.0
    best = d.candidates[0]
    shape = Shape(best.roundness, best.elongation, best.length_px, best.extended)
    # The hint was not given as known: no size term.
    assert d.confidence == pytest.approx(
        det.calibration.probability(best.presence, best.cnr, None, shape, best.radius_px)
    )


def rod(img_shape, x, y, angle_rad, half_len, half_w, depth, level=170.0, noise=6.0, seed=0, extra=None):
    """A flat frame with a dark capsule (a rod with round ends) centred at (x, y) px."""
    rng = np.random.default_rng(seed)
    h, w = img_shape
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    t = np.clip((xx - x) * c + (yy - y) * s, -half_len, half_len)
    d = np.hypot(xx - (x + t * c), yy - (y + t * s))
    img = level - depth * np.clip(half_w + 0.5 - d, 0.0, 1.0)
    if extra is not None:
        img = img + extra
    img += rng.normal(0.0, noise, img_shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def test_a_step_edge_is_not_a_candidate_but_a_bead_beside_it_is():
    # A dark half-plane (an occluder's border) beside a bead: the edge is darker than the
    # blurred frame all along it, but not darker than both of its sides in any direction.
    step = np.zeros((240, 320))
    step[:, 200:] = -80.0
    img = frame([(120.0, 120.0, 6.0, 50.0)], seed=21).astype(float) + step
    img = np.clip(img, 0, 255).astype(np.uint8)
    found = contrast_candidates(img, 8.0, (0.5, 0.7, 1.0, 1.4, 2.0), 4)
    assert np.hypot(found[0][0] - 120.0, found[0][1] - 120.0) < 1.5
    assert all(abs(c[0] - 200.0) > 6.0 or c[3] < 0.25 * found[0][3] for c in found[1:])


def test_a_bead_on_a_bright_channel_is_found():
    # Darker than the channel on both sides, not darker than the frame blurred around it.
    yy = np.mgrid[0:240, 0:320][0]
    channel = np.where(np.abs(yy - 120) < 9, 60.0, 0.0)
    img = np.clip(frame([(160.0, 120.0, 4.0, 45.0)], level=120.0, seed=22).astype(float) + channel, 0, 255)
    found = contrast_candidates(img.astype(np.uint8), 8.0, (0.3, 0.5, 0.7, 1.0, 1.4, 2.0), 4)
    assert np.hypot(found[0][0] - 160.0, found[0][1] - 120.0) < 1.5


def test_an_elongated_robot_is_proposed_at_its_middle():
    # A helix seen from the side responds most anywhere along its body; the candidate is the
    # centroid of the response around the peak, so it lands at the middle.
    img = rod((240, 320), 150.3, 110.6, 0.6, 14.0, 3.0, 40.0, seed=23)
    found = contrast_candidates(img, 8.0, (0.3, 0.5, 0.7, 1.0, 1.4, 2.0), 4)
    assert np.hypot(found[0][0] - 150.3, found[0][1] - 110.6) < 1.5


@pytest.mark.parametrize("radius", [3.0, 6.0, 12.0])
def test_fit_radius_measures_a_disc(radius):
    img = frame([(160.4, 120.3, radius, 50.0)], seed=24)
    assert fit_radius(img, 160.4, 120.3, 2.0, 20.0) == pytest.approx(radius, rel=0.15)


def test_shape_evidence_tells_a_disc_a_rod_and_a_line():
    disc = shape_evidence(frame([(160.0, 120.0, 6.0, 50.0)], seed=25), 160.0, 120.0, 6.0)
    assert disc.roundness > 0.6 and disc.elongation < 1.3 and not disc.extended
    r = shape_evidence(rod((240, 320), 160.0, 120.0, 0.3, 15.0, 3.0, 50.0, seed=26), 160.0, 120.0, 3.0)
    assert r.roundness < 0.3 and r.elongation > 2.0 and not r.extended
    assert r.length_px == pytest.approx(30.0 + 6.0, rel=0.35)
    line = shape_evidence(rod((240, 320), 160.0, 120.0, 0.3, 400.0, 2.0, 50.0, seed=27), 160.0, 120.0, 3.0)
    assert line.extended


def test_calibration_weighs_shape(tmp_path):
    names = list(FEATURES)
    coef = [0.0] * len(names)
    coef[names.index("roundness")] = 4.0
    coef[names.index("extended")] = -8.0
    cal = Calibration(tuple(coef), 0.5)
    disc, line = Shape(1.0, 1.0, 12.0, False), Shape(0.0, 20.0, 300.0, True)
    assert cal.probability(0.5, 5.0, None, disc, 6.0) == pytest.approx(1 / (1 + np.exp(-4.0)))
    assert cal.probability(0.5, 5.0, None, line, 6.0) == pytest.approx(1 / (1 + np.exp(8.0)))
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"features": names, "coef": coef, "threshold": 0.5}))
    assert Calibration.load(path).coef == tuple(coef)
    path.write_text(json.dumps({"features": ["bias", "colour"], "coef": [0.0, 1.0], "threshold": 0.5}))
    with pytest.raises(SettingsError, match="not a cascade calibration"):
        Calibration.load(path)


def test_the_whole_frame_pass_is_skipped_only_when_a_contrast_candidate_is_sure():
    """A plain bead: the same answer with and without the early exit, and the net never sees the
    whole frame; a frame with nothing sure (no robot) still gets the whole-frame pass."""
    img = frame([(151.4, 97.7, 8.0, 60.0)], seed=3)
    shapes: list[tuple[int, ...]] = []
    det = CascadeDetector(CascadeSettings(radius_px=8.0))
    logits = det.net.logits
    det.net.logits = lambda a: (shapes.append(a.shape), logits(a))[1]  # type: ignore[method-assign]
    d = det(img)
    always = CascadeDetector(CascadeSettings(radius_px=8.0, early_exit_score=None))(img)
    assert d.found and d.candidates[0].score >= 0.9
    assert np.allclose(d.center_px, always.center_px) and d.confidence == pytest.approx(always.confidence)
    assert shapes and all(s[0] * s[1] < img.size / 4 for s in shapes)  # crops only
    shapes.clear()
    assert not det(frame([], seed=11)).found
    assert any(s[0] * s[1] >= img.size / 4 for s in shapes)
    with pytest.raises(SettingsError, match="early_exit_score"):
        CascadeSettings(early_exit_score=0.0)


def _zoomable(model):
    """The cascade of ``model`` with a map that allows the zoom (heatmap_v2's own was fitted without it)."""
    import dataclasses

    from autonav.perception.cascade import calibration_beside
    from autonav.perception.learned import resolve_model

    path = resolve_model(model)
    cal = calibration_beside(path)
    return {"model_path": path, "calibration": None if cal is None else dataclasses.replace(cal, zoom_to_hint=True)}


@pytest.mark.parametrize("model", ["heatmap_v1", "heatmap_v2"])
def test_a_small_bead_of_the_given_size_is_shown_to_the_net_at_its_training_size(model):
    truth = np.array([150.3, 110.6])
    img = frame([(*truth, 4.5, 60.0)], seed=21)  # CNR 10, plainly visible, fiducial-sized for the net
    at_own_size = CascadeDetector(
        CascadeSettings(radius_px=4.5, radius_known=True, zoom_to_hint=False, **_zoomable(model))
    )(img)
    zoomed = CascadeDetector(CascadeSettings(radius_px=4.5, radius_known=True, **_zoomable(model)))(img)
    assert not at_own_size.found  # what the zoom is for: the net refused it at 4.5 px
    assert zoomed.found and np.linalg.norm(zoomed.center_px - truth) < 0.3
    assert zoomed.candidates[0].presence > 0.9


@pytest.mark.parametrize("model", ["heatmap_v1", "heatmap_v2"])
def test_a_disc_half_the_given_size_is_not_the_robot(model):
    det = CascadeDetector(CascadeSettings(radius_px=12.0, radius_known=True, **_zoomable(model)))
    for seed in range(2):
        fiducial = (100.0, 120.0, 6.0, 70.0)
        assert not det(frame([fiducial], seed=30 + seed)).found
        d = det(frame([fiducial, (220.0, 110.0, 12.0, 50.0)], seed=30 + seed))
        assert d.found and np.linalg.norm(d.center_px - (220.0, 110.0)) < 1.0


def test_the_zoom_follows_the_size_given_and_the_map(tmp_path):
    from autonav.perception.learned import resolve_model

    assert CascadeDetector(CascadeSettings(radius_px=5.0, radius_known=True)).zoom_to_hint  # fixed rule
    assert not CascadeDetector(CascadeSettings(radius_px=5.0)).zoom_to_hint  # a guessed size: never
    v2 = resolve_model("heatmap_v2")
    assert not CascadeDetector(CascadeSettings(radius_px=5.0, radius_known=True, model_path=v2)).zoom_to_hint
    assert CascadeDetector(CascadeSettings(radius_px=5.0, radius_known=True, **_zoomable("heatmap_v2"))).zoom_to_hint
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"coef": [-2.0, 0.5, 1.0, 0.0, -1.0], "threshold": 0.6, "zoom_to_hint": True}))
    assert Calibration.load(path).zoom_to_hint
    path.write_text(json.dumps({"coef": [-2.0, 0.5, 1.0, 0.0, -1.0], "threshold": 0.6, "zoom_to_hint": "yes"}))
    with pytest.raises(SettingsError, match="zoom_to_hint"):
        Calibration.load(path)
