"""Depth from magnification: the shadow's size, the self-calibrating cue and its fusion with a prior."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from autonav.errors import SettingsError
from autonav.perception.carm import CArm, world_carm
from autonav.perception.magnification import (
    FusedDepth,
    MagnificationCue,
    MagnificationSettings,
    shadow_size_px,
)
from autonav.perception.track import ConstantDepth
from autonav.sim.xray import XRayCamera, XRaySettings


def test_a_beads_shadow_grows_as_the_magnification(worlds) -> None:
    w = worlds["aorta-v1"]
    bead = dataclasses.replace(w.robot, kind="bead", diameter_mm=5.0, length_mm=5.0, pitch_mm=0.0)
    w = dataclasses.replace(w, robot=bead)
    cam = XRayCamera(w, XRaySettings(dose_photons_per_px=2000.0))
    proj = cam.projection
    assert proj is not None
    p0 = np.asarray(world_carm(w).isocenter_mm) + np.array([5.0, 10.0, 0.0])  # type: ignore[union-attr]
    sizes = []
    for dz in (-12.0, 12.0):
        p = p0 + np.array([0.0, 0.0, dz])
        got = []
        for seed in range(6):
            cam.reset(seed=seed)
            f = cam.render(0.0, 0, p, np.array([0.0, 1.0, 0.0]))
            s = shadow_size_px(f.image, proj.project(p[None])[0], 24)
            assert s is not None
            got.append(s)
        sizes.append(float(np.mean(got)))
        # One frame's size scatters about 0.1 % for a 21 px bead at this dose.
        assert float(np.std(got)) / sizes[-1] < 0.004
    # 24 mm of depth at ~900 mm from the source: (912 / 888) = 1.027 times larger nearer it. The
    # half-shadow contour of an opaque disc lies a fixed fraction of a pixel outside its rim
    # (blur, the display's clipping), so the measured size grows 0.8-1.0 times as fast (0.87
    # here): the depth the cue gives is off by that share of its distance from where it calibrated.
    ratio = float(proj.px_per_mm((p0 + [0, 0, 12.0])[None])[0] / proj.px_per_mm((p0 - [0, 0, 12.0])[None])[0])
    assert 0.8 < (sizes[1] / sizes[0] - 1.0) / (ratio - 1.0) < 1.0
    assert shadow_size_px(f.image, np.array([2.0, 2.0]), 24) is None  # the window leaves the image


def test_the_cue_calibrates_on_sure_frames_and_then_gives_depth_with_its_scatter() -> None:
    carm = CArm(sid_mm=1000.0, sod_mm=900.0, isocenter_mm=(0.0, 0.0, 0.0), detector_pixel_mm=0.222)
    proj = carm.projection
    cue = MagnificationCue(proj, MagnificationSettings(calibrate_sigma_mm=0.3, rate=0.1, min_frames=5))
    rng = np.random.default_rng(0)
    true_k, rel = 4.0, 0.002  # the estimator's own size of the robot, mm, and its relative scatter
    f = float(proj.px_per_mm(np.array([[0.0, 0.0, 0.0]]))[0]) * 900.0
    out = None
    for _ in range(60):  # on the floor at the isocenter's depth, the prior sure of it
        p = np.array([3.0, -2.0, 0.0])
        d = float(proj.depth_mm(p[None])[0])
        size = true_k * f / d * (1 + rel * rng.standard_normal())
        out = cue.observe(size, p, prior_sigma_mm=0.05)
    assert cue.k_mm == pytest.approx(true_k, rel=3 * rel)
    assert out is not None and math.sqrt(cue.rel_var) == pytest.approx(rel, rel=0.5)
    # 20 mm nearer the source, with an unsure prior: the cue's depth, not calibrated on.
    q = np.array([3.0, -2.0, 20.0])
    dq = float(proj.depth_mm(q[None])[0])
    got = cue.observe(true_k * f / dq, q + np.array([0, 0, -7.0]), prior_sigma_mm=5.0)
    assert got is not None
    assert got[0] == pytest.approx(dq, abs=4 * got[1])
    assert got[1] == pytest.approx(dq * rel, rel=0.6)
    assert cue.frames == 60  # the unsure frame did not calibrate
    z, sz = cue.z_on_ray(got[0], got[1], proj.project(q[None])[0])
    assert z == pytest.approx(20.0, abs=4 * sz)
    cue.reset()
    assert cue.k_mm is None and cue.observe(10.0, q, 0.05) is None


def test_fused_depth_weighs_by_variance_and_drops_a_stale_cue() -> None:
    fused = FusedDepth(ConstantDepth(10.0, 3.0), max_age_s=0.5)
    fused.now(1.0)
    assert fused(0.0, 0.0) == (10.0, 3.0)  # no cue yet
    fused.observe(1.0, 16.0, 3.0)  # as sure as the prior: the mean
    z, s = fused(0.0, 0.0)
    assert z == pytest.approx(13.0) and s == pytest.approx(3.0 / math.sqrt(2))
    fused.observe(1.0, 16.0, 30.0)  # ten times less sure: 1 % of the weight
    assert fused(0.0, 0.0)[0] == pytest.approx(10.0 + 6.0 / 101.0)
    fused.now(1.6)
    assert fused(0.0, 0.0) == (10.0, 3.0)
    with pytest.raises(SettingsError):
        FusedDepth(ConstantDepth(0.0, 1.0), max_age_s=0.0)
    with pytest.raises(SettingsError):
        MagnificationSettings(half_window_px=2)
