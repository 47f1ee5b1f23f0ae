"""Kalman tracker: accuracy against a known trajectory, misses, gating, held frames, re-acquisition."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.errors import TrackingError
from autonav.perception.track import Tracker, TrackerSettings


def truth(t):
    return np.array([10.0 + 5.0 * t, 2.0 + 0.0 * t])  # 5 mm/s along x


def test_tracks_constant_velocity_better_than_raw_measurements():
    rng = np.random.default_rng(1)
    tr = Tracker(TrackerSettings(measurement_sigma_mm=0.3, accel_sigma_mm_s2=2.0))  # a smooth swimmer
    errs_kf, errs_raw = [], []
    for k in range(150):
        t = k / 15.0
        z = truth(t) + rng.normal(0, 0.3, 2)
        est = tr.update(t, z)
        if k > 30:
            errs_kf.append(np.linalg.norm(est.position_mm[:2] - truth(t)))
            errs_raw.append(np.linalg.norm(z - truth(t)))
    assert np.sqrt(np.mean(np.square(errs_kf))) < 0.6 * np.sqrt(np.mean(np.square(errs_raw)))
    v = tr.velocities()
    assert v["instant_mm_s"] == pytest.approx(5.0, abs=0.5)
    assert v["avg_1s_mm_s"] == pytest.approx(5.0, abs=0.5) and v["avg_10s_mm_s"] == pytest.approx(5.0, abs=0.2)


def test_misses_are_bridged_then_the_track_is_lost():
    tr = Tracker(TrackerSettings(lost_after_s=1.0))
    for k in range(30):
        tr.update(k / 15.0, truth(k / 15.0))
    est = tr.update(30 / 15.0 + 0.5, None)  # half a second without a detection
    assert est.valid
    assert np.linalg.norm(est.position_mm[:2] - truth(2.5)) < 0.3  # predicted along the motion
    est = tr.update(4.0, None)
    assert not est.valid


def test_outlier_is_gated_and_track_reacquires_after_consecutive_misses():
    tr = Tracker(TrackerSettings(reacquire_after=3))
    for k in range(30):
        tr.update(k / 15.0, truth(k / 15.0))
    est = tr.update(2.0, np.array([80.0, 40.0]))  # a clip elsewhere in the image
    assert tr.rejected == 1 and np.linalg.norm(est.position_mm[:2] - truth(2.0)) < 0.5
    for k in range(3):
        est = tr.update(2.0 + (k + 1) / 15.0, np.array([80.0, 40.0]))
    assert np.allclose(est.position_mm[:2], [80.0, 40.0])  # the robot really is there now


def test_held_frames_add_no_evidence():
    a, b = Tracker(), Tracker()
    for k in range(20):
        t = k / 15.0
        a.update(t, truth(t), frame_id=k)
        b.update(t, truth(t), frame_id=k)
    # a sees the same (held) frame three times with a wrong position; b sees misses.
    for j in range(3):
        t = (20 + j) / 15.0
        ea = a.update(t, truth(t) + [3.0, 0.0], frame_id=19)
        eb = b.update(t, None)
    assert np.allclose(ea.position_mm, eb.position_mm)


def test_bad_input_is_refused():
    tr = Tracker()
    tr.update(1.0, np.array([0.0, 0.0]))
    with pytest.raises(TrackingError, match="backwards"):
        tr.update(0.5, np.array([0.0, 0.0]))
    with pytest.raises(TrackingError, match="finite"):
        tr.update(2.0, np.array([np.nan, 0.0]))
