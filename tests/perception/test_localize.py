"""The localizer (search strategy + tracker) and automatic fiducial calibration."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.errors import CalibrationError
from autonav.perception.calibrate import find_fiducials
from autonav.perception.localize import make_localizer
from autonav.sim.xray import XRayCamera, XRaySettings, world_calibration


def test_acquire_then_track_in_a_window_with_held_frames(worlds):
    w = worlds["maze-v1"]
    cal = world_calibration(w)
    loc = make_localizer(w, cal, "learned")
    cam = XRayCamera(w, XRaySettings(pps=7.5), seed=5)
    modes, errs = [], []
    for k in range(30):  # camera at 15 fps, X-ray pulses at 7.5 pps: every other frame is held
        t = k / 15.0
        p = np.array([4.0 + 5.0 * t, 0.0, -1.0])  # 5 mm/s along the first corridor
        out = loc.step(cam.render(t, k, p, np.array([1.0, 0, 0])))
        modes.append(out.mode)
        if k > 4:
            errs.append(float(np.linalg.norm(out.estimate.position_mm[:2] - p[:2])))
    assert modes[0] == "acquire"
    assert modes[1] == "held" and modes[2] == "window"
    assert modes.count("held") == 15
    assert np.sqrt(np.mean(np.square(errs))) < 0.35  # mm, including the prediction over held frames


@pytest.mark.parametrize("world_id", ["maze-v1", "branch-v1", "straight-v1"])
def test_fiducials_found_in_the_first_frame(worlds, world_id):
    w = worlds[world_id]
    truth = world_calibration(w)
    cam = XRayCamera(w, XRaySettings(dose_photons_per_px=500.0), seed=2)
    img = cam.render(0.0, 0, np.array(w.start.position_mm), np.array([1.0, 0, 0])).image
    mm = np.array([f.position_mm for f in w.fiducials])
    dia = np.array([f.diameter_mm for f in w.fiducials])
    prior = truth if len(mm) == 2 else None  # two fiducials fit exactly both ways: the set-up decides
    cal, px = find_fiducials(img, mm, dia, prior=prior)
    assert np.max(np.linalg.norm(px - truth.twin_to_image(mm), axis=1)) < 0.3
    probe = np.array([[30.0, 5.0]])
    assert np.linalg.norm(cal.twin_to_image(probe) - truth.twin_to_image(probe)) < 0.5


def test_fiducial_search_refuses_what_it_cannot_match(worlds):
    w = worlds["maze-v1"]
    mm = np.array([f.position_mm for f in w.fiducials])
    dia = np.array([f.diameter_mm for f in w.fiducials])
    flat = np.full((480, 640), 200, np.uint8)
    with pytest.raises(CalibrationError, match="fiducial-like blobs|no set of blobs"):
        find_fiducials(flat, mm, dia)
    with pytest.raises(CalibrationError, match="at least 2 fiducials"):
        find_fiducials(flat, mm[:1], dia[:1])
