"""The learned detector: the shipped ONNX model, decoding, accuracy against rendered truth."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from autonav.errors import FrameError, SettingsError
from autonav.perception.learned import LearnedDetector, LearnedSettings, decode, default_model_path
from autonav.perception.localize import detector_scale, make_detector
from autonav.sim.xray import XRayCamera, XRaySettings, world_calibration


def test_models_are_shipped_small_and_documented():
    paths = {default_model_path(), default_model_path("bead"), default_model_path("helix")}
    assert len(paths) == 2 and default_model_path("bead") == default_model_path()
    assert sum(p.stat().st_size for p in paths) <= 1_000_000
    for p in paths:
        meta = json.loads(p.with_suffix(".json").read_text())
        assert 10_000 < meta["params"] < 250_000 and meta["stride"] == 2
    assert "heatmap_stage3" in json.loads(default_model_path("helix").with_suffix(".json").read_text())["init"]


def test_decode_finds_a_subpixel_peak():
    # Location logits: a Gaussian at (x, y) = (21.3, 14.8) px on a stride-2 grid; presence peak there.
    h, w = 20, 30
    ys = np.arange(h)[:, None] * 2 + 0.5
    xs = np.arange(w)[None, :] * 2 + 0.5
    d2 = (xs - 21.3) ** 2 + (ys - 14.8) ** 2
    loc = -d2 / (2 * 2.0**2)
    pres = 6.0 - 0.5 * d2
    c, p = decode(np.stack([loc, pres]).astype(np.float32), 3)
    assert c == pytest.approx([21.3, 14.8], abs=0.02)
    assert p == pytest.approx(1 / (1 + math.exp(-pres.max())), rel=1e-6)


def _frames(world, n, seed, present=True, mode="cine", dose=2000.0):
    rng = np.random.default_rng(seed)
    cam = XRayCamera(world, XRaySettings(mode=mode, pps=30.0, dose_photons_per_px=dose), seed=seed)
    geo = world.geometry
    idx = np.argwhere(np.asarray(geo.mask))
    out = []
    cam.render(0.0, 0, None, np.array([1.0, 0, 0]))
    k = 1
    while len(out) < n:
        p = geo.origin_mm + (idx[rng.integers(len(idx))] + rng.uniform(0, 1, 3)) * geo.pitch_mm
        if geo.wall_distance(p[None])[0] < world.robot.radius_mm + 0.3:
            continue
        th = rng.uniform(0, 2 * math.pi)
        fr = cam.render(k / 30.0, k, p if present else None, np.array([math.cos(th), math.sin(th), 0.0]))
        out.append(fr)
        k += 1
    return out


@pytest.mark.parametrize("world_id", ["maze-v1", "branch-v1"])
def test_learned_detector_is_subpixel_on_held_out_frames(worlds, world_id):
    w = worlds[world_id]
    cal = world_calibration(w)
    det = make_detector(w, cal, "learned")
    s = detector_scale(w, cal)
    errs = []
    for fr in _frames(w, 12, seed=90_000):
        c = fr.truth_center_px.astype(int)
        d = det(fr.image, (c[0] - 48, c[1] - 48, c[0] + 48, c[1] + 48), s)
        assert d.found, world_id
        errs.append(float(np.linalg.norm(d.center_px - fr.truth_center_px)))
    # The benchmark's figures are tighter (experiments/bench_perception.py); this guards regressions.
    assert np.median(errs) < 0.6 and max(errs) < 2.5, errs


def test_empty_frames_say_none(worlds):
    w = worlds["branch-v1"]
    cal = world_calibration(w)
    det = make_detector(w, cal, "learned")
    found = [det(fr.image, None, detector_scale(w, cal)).found for fr in _frames(w, 4, seed=91_000, present=False)]
    assert not any(found)


def test_bad_input_and_bad_model(tmp_path):
    det = LearnedDetector()
    with pytest.raises(FrameError, match="NaN"):
        det(np.full((32, 32), np.nan))
    with pytest.raises(FrameError, match="uint8"):
        det(np.zeros((32, 32), np.int16))
    bad = tmp_path / "broken.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(SettingsError, match="not a loadable ONNX model"):
        LearnedDetector(LearnedSettings(model_path=bad))
    with pytest.raises(SettingsError, match="not found"):
        LearnedSettings(model_path=tmp_path / "missing.onnx")
    assert not det(np.full((4, 4), 128, np.uint8)).found  # too small to hold a robot


def test_webcam_at_the_monitor_still_detected(worlds):
    """A camera filming the monitor: perspective, blur, JPEG; truth follows the homography."""
    from autonav.sim.xray import WebcamSettings

    w = worlds["maze-v1"]
    cal = world_calibration(w)
    det = make_detector(w, cal, "learned")
    cam = XRayCamera(w, XRaySettings(webcam=WebcamSettings(tilt_deg=8.0, jpeg_quality=70)), seed=3)
    errs = []
    for k, x in enumerate((5.0, 15.0, 25.0)):
        fr = cam.render(k / 15.0, k, np.array([x, 0.3, -1.0]), np.array([1.0, 0, 0]))
        c = fr.truth_center_px.astype(int)
        d = det(fr.image, (c[0] - 48, c[1] - 48, c[0] + 48, c[1] + 48), detector_scale(w, cal))
        errs.append(float(np.linalg.norm(d.center_px - fr.truth_center_px)))
    assert max(errs) < 1.0, errs


def test_four_views_make_the_detector_mirror_equivariant(worlds):
    """Averaging over (as is, turned, two mirrors) is a group average: mirroring the image
    mirrors the answer exactly (a 96 px crop, a multiple of 4, so padding is symmetric)."""
    w = worlds["branch-v1"]
    fr = _frames(w, 1, seed=92_000)[0]
    c = fr.truth_center_px.astype(int)
    crop = np.ascontiguousarray(fr.image[c[1] - 48 : c[1] + 48, c[0] - 48 : c[0] + 48])
    four = LearnedDetector(LearnedSettings(views=4))
    one = LearnedDetector(LearnedSettings(views=1))
    a, m = four(crop), four(np.ascontiguousarray(crop[:, ::-1]))
    assert a.found and m.found
    assert m.center_px == pytest.approx([95 - a.center_px[0], a.center_px[1]], abs=1e-4)
    # One view is not equivariant: its own answers to the two images disagree.
    b, n = one(crop), one(np.ascontiguousarray(crop[:, ::-1]))
    assert abs(n.center_px[0] - (95 - b.center_px[0])) > 1e-3
    truth = fr.truth_center_px - (c - 48)
    assert float(np.linalg.norm(a.center_px - truth)) < 1.0


def test_views_settings_are_validated():
    with pytest.raises(SettingsError, match="views"):
        LearnedSettings(views=3)
    with pytest.raises(SettingsError, match="view_px"):
        LearnedSettings(view_px=50)


def test_a_detection_the_turned_view_does_not_confirm_is_refused(monkeypatch):
    """With two views, the robot must be found in both (noise seldom is)."""
    h, w = 48, 48
    ys = np.arange(h // 2)[:, None] * 2 + 0.5
    xs = np.arange(w // 2)[None, :] * 2 + 0.5
    d2 = (xs - 20.0) ** 2 + (ys - 26.0) ** 2
    peak = np.stack([-d2 / 8.0, 6.0 - 0.5 * d2]).astype(np.float32)
    flat = np.stack([np.zeros_like(d2), np.full_like(d2, -6.0)]).astype(np.float32)
    img = np.full((h, w), 128, np.uint8)
    for agree, expect in ((True, False), (False, True)):
        det = LearnedDetector(LearnedSettings(views=2, require_agreement=agree))
        calls = iter([peak, flat])
        monkeypatch.setattr(det, "logits", lambda image, calls=calls: next(calls))
        d = det(img)
        assert d.found is expect
        if expect:
            assert d.center_px == pytest.approx([20.0, 26.0], abs=0.05)
        else:
            assert d.confidence < 0.8


@pytest.fixture(scope="module")
def faint_tree(tmp_path_factory):
    """A 3-D Murray tree (depth 3, 1 mm helix at 0.27 mm per pixel: 3.7 px across) in a block
    132 mm deep: the helix is faint beside the fiducials and the block's edges."""
    from autonav.world import load_world
    from autonav.worldgen.tree import MurrayParams, generate_murray

    folder = tmp_path_factory.mktemp("tree") / "murray-3d"
    m = MurrayParams(depth=3, root_diameter_mm=6.5227, asymmetry=0.8221, split_deg=69.363, three_d=True)
    generate_murray(m, 9001).write(folder)
    return load_world(folder / "world.toml")


def test_a_faint_small_helix_is_enlarged_and_found_by_tiles_where_the_whole_frame_misses_it(faint_tree):
    from autonav.perception.localize import make_localizer

    w = faint_tree
    cal = world_calibration(w)
    d_px = w.robot.diameter_mm * cal.px_per_mm
    assert d_px < 5.0 and detector_scale(w, cal) == pytest.approx(7.0 / d_px)  # enlarged to 7 px
    loc = make_localizer(w, cal)
    det = loc.detector
    untiled = LearnedDetector(replace(det.s, tile_px=0))
    untiled.allowed = det.allowed
    p = np.array(w.start.position_mm, float)
    found = missed_untiled = 0
    for seed in range(3):
        f = XRayCamera(w, seed=seed).render(0.0, 0, p, np.array([1.0, 0.0, 0.0]))
        d = det(f.image, None, loc.s.acquire_scale)
        if d.found and np.linalg.norm(d.center_px - f.truth_center_px) < 2.0:
            found += 1
        missed_untiled += not untiled(f.image, None, loc.s.acquire_scale).found
        empty = XRayCamera(w, seed=seed).render(0.0, 0, None, np.array([1.0, 0.0, 0.0]))
        assert not det(empty.image, None, loc.s.acquire_scale).found  # tiles do not see a robot that is not there
    assert found == 3 and missed_untiled == 3
    with pytest.raises(SettingsError, match="tile_px"):
        LearnedSettings(tile_px=30)
