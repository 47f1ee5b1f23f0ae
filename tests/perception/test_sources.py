"""Frame sources and ``autonav track``: image folders, video, DICOM, bad input."""

from __future__ import annotations

import csv
import subprocess
import sys

import cv2
import numpy as np
import pytest

from autonav.errors import FrameError
from autonav.perception.sources import open_source
from autonav.sim.xray import XRayCamera, XRaySettings


def clip(world, n=30, pps=15.0, seed=5):
    cam = XRayCamera(world, XRaySettings(pps=pps), seed=seed)
    frames, truth = [], []
    for k in range(n):
        t = k / 15.0
        p = np.array([2.0 + 5.0 * t, 0.0, -1.0])  # the bead rolls along the first corridor at 5 mm/s
        frames.append(cam.render(t, k, p, np.array([1.0, 0, 0])))
        truth.append(p)
    return frames, np.array(truth)


def test_track_an_image_folder_against_truth(tmp_path, worlds):
    frames, truth = clip(worlds["maze-v1"])
    d = tmp_path / "frames"
    d.mkdir()
    for f in frames:
        cv2.imwrite(str(d / f"f{f.index:04d}.png"), f.image)
    out = tmp_path / "track.csv"
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "track", str(d), "--world", "maze-v1", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 30
    xy = np.array([[float(r_["x_mm"]), float(r_["y_mm"])] for r_ in rows[5:]])
    err = np.linalg.norm(xy - truth[5:, :2], axis=1)
    assert np.median(err) < 0.2
    assert float(rows[-1]["speed_1s_mm_s"]) == pytest.approx(5.0, abs=1.0)


def test_track_a_cone_beam_clip_in_3d(tmp_path, worlds):
    """aorta-v1's C-arm: the pose from its four fiducials, each detection's ray met with the lumen's floor."""
    from autonav.perception.raydepth import LumenDepth

    w = worlds["aorta-v1"]
    floor = LumenDepth(w.geometry, w.robot.radius_mm, np.asarray(w.start.position_mm, float))
    cam = XRayCamera(w, XRaySettings(pps=15.0), seed=3)
    d = tmp_path / "frames"
    d.mkdir()
    truth = []
    for k in range(20):
        x, y = 221.9, 168.0 - 4.0 * k / 15.0  # down the aorta at 4 mm/s, resting on its floor
        p = np.array([x, y, floor(x, y)[0]])
        truth.append(p)
        cv2.imwrite(str(d / f"f{k:04d}.png"), cam.render(k / 15.0, k, p, np.array([0.0, -1.0, 0.0])).image)
    out = tmp_path / "track.csv"
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "track", str(d), "--world", "aorta-v1", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(out.open()))
    got = np.array([[float(r_["x_mm"]), float(r_["y_mm"]), float(r_["z_mm"])] for r_ in rows[5:]])
    err = np.linalg.norm(got - np.array(truth)[5:], axis=1)
    assert np.median(err) < 0.2  # in 3-D: the depth too, from one plane


def test_video_roundtrip_and_truncated_video(tmp_path, worlds):
    frames, _ = clip(worlds["maze-v1"], n=12)
    path = tmp_path / "clip.avi"
    h, w = frames[0].image.shape
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (w, h), isColor=False)
    for f in frames:
        vw.write(f.image)
    vw.release()
    got = list(open_source(str(path)))
    assert len(got) == 12 and got[1].time_s == pytest.approx(1 / 15.0)
    data = path.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 3])
    with pytest.raises(FrameError, match="truncated|cannot open|no decodable"):
        list(open_source(str(cut)))


def test_dicom_cine_and_corrupt_dicom(tmp_path):
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    frames = np.stack([np.full((32, 48), 10 * k, np.uint8) for k in range(5)])
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.12.1"  # X-Ray Angiographic Image
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = "XA"
    ds.Rows, ds.Columns, ds.NumberOfFrames = 32, 48, 5
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 8, 8, 7, 0
    ds.FrameTime = 66.667
    ds.PixelData = frames.tobytes()
    path = tmp_path / "cine.dcm"
    ds.save_as(path, enforce_file_format=True)
    got = list(open_source(str(path)))
    assert len(got) == 5 and got[2].time_s == pytest.approx(2 * 0.066667, rel=1e-3)
    bad = tmp_path / "bad.dcm"
    bad.write_bytes(b"DICM" + b"\x00" * 50)
    with pytest.raises(FrameError, match="not a readable DICOM"):
        list(open_source(str(bad)))


def test_missing_and_unknown_sources(tmp_path):
    with pytest.raises(FrameError, match="no such file"):
        open_source(str(tmp_path / "nothing.mp4"))
    (tmp_path / "x.xyz").write_text("?")
    with pytest.raises(FrameError, match="unknown source type"):
        open_source(str(tmp_path / "x.xyz"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FrameError, match="no images"):
        list(open_source(str(empty)))
