"""Perception benchmark: accuracy, dose, false detections, tracking vs pulse rate, latency.

    python experiments/bench_perception.py            # all parts, figures in experiments/out/perception/
    python experiments/bench_perception.py --quick    # fewer frames

Held-out clips are rendered by the simulator's camera (:class:`autonav.sim.xray.XRayCamera`)
from the built-in worlds with seeds from 50000 up; the net was trained only on the crops of
``experiments/detector_data.py`` (seed 1000), a different generator altogether.

1. Centre error (px) of the learned and the classical detector, full-frame search as in
   acquisition (reduced resolution, then a full-resolution window), for the bead (maze-v1)
   and the helices (branch-v1, straight-v1), cine and DS, with the magnet in the beam beside
   the phantom (occluder + brightness-control gain jump) in half of the frames.
2. The same against dose, 30-3000 photons/px.
3. False detections on robot-free frames (cine and DS at normal dose, cine at 100 and DS at
   300 photons/px).
4. Tracking error (mm RMS) at 5 mm/s vs pulse rate 30/15/7.5/3.75 pps, camera at 30 fps:
   Kalman filter vs holding the last detection.
5. Latency per 640x480 frame on one core (detect + calibrate + track), p50/p99, side by side:
   the localizer in tracking (window) mode, the learned net on the full frame, the classical
   detector, and a YOLOv8n-size network (random weights; same layers and size, built here with
   PyTorch and exported to ONNX) when torch is installed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import zlib
from pathlib import Path

import cv2
import numpy as np

from autonav.perception.localize import frame_key, make_detector, make_localizer
from autonav.perception.track import Tracker, TrackerSettings
from autonav.sim.xray import XRayCamera, XRaySettings, world_calibration
from autonav.world import World, resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import line_plot  # noqa: E402

OUT = Path("experiments/out/perception")
HELD_OUT_SEED = 50000


def inside_points(world: World, rng: np.random.Generator, n: int) -> np.ndarray:
    """Random robot centres inside the lumen with clearance for the robot, mm."""
    geo = world.geometry
    idx = np.argwhere(np.asarray(geo.mask))
    sel = idx[rng.choice(len(idx), size=min(len(idx), 40 * n), replace=False)]
    pick = geo.origin_mm + (sel + rng.uniform(0.0, 1.0, sel.shape)) * geo.pitch_mm  # sub-voxel: random sub-pixel phase
    d = geo.wall_distance(pick)
    ok = pick[d > world.robot.radius_mm + 0.3]
    return ok[:n]


def magnet_beside(world: World, robot_mm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A magnet position in the beam beside the phantom, covering an image edge, clear of the robot."""
    cal = world_calibration(world)
    W, H = world.imaging.image_size_px
    r_mm = 0.5 * world.magnet.diameter_mm
    for _ in range(100):
        side = rng.integers(0, 4)
        u = {0: -0.25, 1: 1.25}.get(int(side), rng.uniform(0, 1)) * W if side < 2 else rng.uniform(0, W)
        v = rng.uniform(0, H) if side < 2 else (-0.25 * H if side == 2 else 1.25 * H)
        m = np.append(cal.image_to_twin(np.array([[u, v]]))[0], robot_mm[2])
        if np.linalg.norm(m[:2] - robot_mm[:2]) > r_mm + 8.0:
            return m
    return np.append(cal.image_to_twin(np.array([[-W, -H]]))[0], robot_mm[2])


def render_set(world: World, mode: str, dose: float, seed: int, n: int, present: bool = True, occl_frac: float = 0.5):
    rng = np.random.default_rng(seed)
    cam = XRayCamera(world, XRaySettings(dose_photons_per_px=dose, mode=mode, pps=30.0), seed=seed)
    heading = np.array([1.0, 0.0, 0.0])
    # The DS mask: the first frame, robot elsewhere (a moving robot leaves a ghost in it).
    pts = inside_points(world, rng, n + 1)
    cam.render(0.0, 0, pts[0] if present else None, heading)
    out = []
    for k in range(1, min(n + 1, len(pts))):
        th = rng.uniform(0, 2 * math.pi)
        heading = np.array([math.cos(th), math.sin(th), 0.0])
        magnet = magnet_beside(world, pts[k], rng) if rng.random() < occl_frac else None
        fr = cam.render(k / 30.0, k, pts[k] if present else None, heading, magnet)
        out.append((fr.image, fr.truth_center_px))
    return out


def errors(world: World, frames, kind: str) -> np.ndarray:
    cal = world_calibration(world)
    loc = make_localizer(world, cal, kind)
    errs = []
    for img, truth in frames:
        loc.tracker.reset()  # every frame is an acquisition over the whole frame
        d, _ = loc.detect(img, 0.0)
        errs.append(np.inf if d.center_px is None else float(np.linalg.norm(d.center_px - truth)))
    return np.array(errs)


def summarize(e: np.ndarray) -> dict[str, float]:
    f = e[np.isfinite(e)]
    return {
        "median_px": round(float(np.median(e)), 3) if len(f) else math.inf,
        "p95_px": round(float(np.percentile(e, 95)), 3),
        "found": round(len(f) / len(e), 3),
        "gross_(>3px)": round(float(np.mean(e > 3)), 3),
    }


def part_accuracy(n: int) -> dict:
    res = {}
    for wid in ("maze-v1", "branch-v1", "straight-v1"):
        w = resolve_world(wid)
        for mode in ("cine", "ds"):
            seed = HELD_OUT_SEED + zlib.crc32(f"{wid}/{mode}".encode()) % 1000  # str hash() is salted per process
            fr = render_set(w, mode, 2000.0, seed, n)
            for kind in ("learned", "classical"):
                res[f"{wid}/{w.robot.kind}/{mode}/{kind}"] = summarize(errors(w, fr, kind))
    return res


def part_dose(n: int) -> dict:
    doses = [30, 100, 300, 1000, 3000]
    res: dict[str, list] = {"dose_photons_per_px": doses}
    for wid in ("maze-v1", "branch-v1"):
        w = resolve_world(wid)
        for kind in ("learned", "classical"):
            med, p95 = [], []
            for i, dose in enumerate(doses):
                e = errors(w, render_set(w, "cine", dose, HELD_OUT_SEED + 100 + i, n), kind)
                e = np.minimum(e, 100.0)  # a miss counts as 100 px
                med.append(round(float(np.median(e)), 3))
                p95.append(round(float(np.percentile(e, 95)), 3))
            res[f"{wid}/{kind}/median_px"] = med
            res[f"{wid}/{kind}/p95_px"] = p95
    return res


def part_false(n: int) -> dict:
    res = {}
    for wid in ("maze-v1", "branch-v1", "straight-v1"):
        w = resolve_world(wid)
        cal = world_calibration(w)
        for kind in ("learned", "classical"):
            fp, tot = 0, 0
            loc = make_localizer(w, cal, kind)
            for mode, dose in (("cine", 2000.0), ("ds", 2000.0), ("cine", 100.0), ("ds", 300.0)):
                for img, _ in render_set(w, mode, dose, HELD_OUT_SEED + 250, n, present=False):
                    loc.tracker.reset()
                    d, _ = loc.detect(img, 0.0)
                    fp += int(d.found)
                    tot += 1
            res[f"{wid}/{kind}"] = {"false_detection_rate": round(fp / tot, 4), "frames": tot}
    return res


def part_tracking(seconds: float, seeds: int) -> dict:
    """Straight channel, helix at 5 mm/s, camera at 30 fps, new X-ray pulse at pps."""
    w = resolve_world("straight-v1")
    cal = world_calibration(w)
    speed = 5.0
    res: dict[str, list] = {"pps": [30.0, 15.0, 7.5, 3.75], "kalman_rms_mm": [], "hold_last_rms_mm": []}
    for pps in res["pps"]:
        ek, eh = [], []
        for s in range(seeds):
            cam = XRayCamera(w, XRaySettings(pps=pps, dose_photons_per_px=1000.0), seed=HELD_OUT_SEED + 300 + s)
            loc = make_localizer(w, cal, "learned", tracker=Tracker(TrackerSettings(accel_sigma_mm_s2=10.0)))
            x0 = 40.0 + 20.0 * s
            last = None
            for k in range(int(seconds * 30)):
                t = k / 30.0
                p = np.array([x0 + speed * t, 0.5 * math.sin(0.5 * t), 0.0])
                fr = cam.render(t, k, p, np.array([1.0, 0.0, 0.0]))
                out = loc.step(fr)
                if out.measurement_mm is not None and not out.held:
                    last = out.measurement_mm[:2]
                if t < 1.0 or last is None or not out.estimate.valid:
                    continue
                ek.append(float(np.linalg.norm(out.estimate.position_mm[:2] - p[:2])))
                eh.append(float(np.linalg.norm(last - p[:2])))
        res["kalman_rms_mm"].append(round(float(np.sqrt(np.mean(np.square(ek)))), 4))
        res["hold_last_rms_mm"].append(round(float(np.sqrt(np.mean(np.square(eh)))), 4))
    return res


def _timeit(fn, reps: int) -> dict[str, float]:
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(1e3 * (time.perf_counter() - t0))
    return {"p50_ms": round(float(np.percentile(ts, 50)), 3), "p99_ms": round(float(np.percentile(ts, 99)), 3)}


def yolo_size_session():
    """A YOLOv8n-size ONNX model (random weights), or None without torch."""
    try:
        import torch  # noqa: F401
    except ImportError:
        return None, "torch not installed (pip install -e '.[train]')"
    import onnxruntime as ort
    from yolo_size_net import export_yolov8n_size

    path, n_params = export_yolov8n_size(OUT / "yolov8n_size.onnx")
    o = ort.SessionOptions()
    o.intra_op_num_threads = 1
    o.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), o, providers=["CPUExecutionProvider"]), f"{n_params} params"


def _moving_clip(world: World, reps: int, seed: int) -> list:
    """Frames of the robot moving back and forth along x near the start (0.1 mm per frame)."""
    cam = XRayCamera(world, XRaySettings(pps=30.0), seed=seed)
    start = np.asarray(world.start.position_mm, float) if world.robot.kind == "helix" else np.array([5.0, 0.0, -1.0])
    frames = []
    for k in range(reps + 1):
        x = 0.1 * k if world.robot.kind == "bead" else 15.0 - abs(15.0 - (0.1 * k) % 30.0)
        frames.append(cam.render(k / 30.0, k, start + np.array([x, 0.0, 0.0]), np.array([1.0, 0, 0])))
    return frames


def part_latency(reps: int) -> dict:
    res = {}
    clips = {}
    for wid in ("maze-v1", "branch-v1"):  # the bead (one view) and the helix (four views)
        w = resolve_world(wid)
        cal = world_calibration(w)
        frames = clips[wid] = _moving_clip(w, reps, HELD_OUT_SEED + 400)
        for kind in ("learned", "classical"):
            loc = make_localizer(w, cal, kind)
            loc.step(frames[0])  # acquisition
            it = iter(frames[1:])
            tag = "" if wid == "maze-v1" else f" [{wid} helix]"
            res[f"localizer/{kind}/window (detect+calibrate+track){tag}"] = _timeit(
                lambda loc=loc, it=it: loc.step(next(it)), reps
            )
    w = resolve_world("maze-v1")
    cal = world_calibration(w)
    frames = clips["maze-v1"]
    full = make_detector(w, cal, "learned")
    img = frames[-1].image
    res["learned/full frame 640x480"] = _timeit(lambda: full(img, None, 1.0), max(20, reps // 10))
    res["learned/acquire 320x240 (scale 0.5)"] = _timeit(lambda: full(img, None, 0.5), max(20, reps // 10))
    loc = make_localizer(w, cal, "learned")
    res["frame_key (held-frame check)"] = _timeit(lambda: frame_key(img), reps)
    sess, note = yolo_size_session()
    if sess is not None:
        for hw in ((480, 640), (640, 640)):
            x = np.random.default_rng(0).random((1, 3, *hw), dtype=np.float32)
            name = sess.get_inputs()[0].name
            res[f"yolov8n-size/{hw[1]}x{hw[0]} ({note})"] = _timeit(
                lambda x=x, name=name: sess.run(None, {name: x}), 20
            )
    else:
        res["yolov8n-size"] = note
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--parts", default="accuracy,dose,false,tracking,latency")
    a = ap.parse_args()
    try:  # one core, as the latency figures claim
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        pass
    cv2.setNumThreads(1)
    OUT.mkdir(parents=True, exist_ok=True)
    n = 20 if a.quick else 60
    report: dict = {}
    parts = a.parts.split(",")
    if "accuracy" in parts:
        report["accuracy_normal_dose"] = part_accuracy(n)
        print(json.dumps({"accuracy_normal_dose": report["accuracy_normal_dose"]}, indent=1), flush=True)
    if "dose" in parts:
        report["dose"] = part_dose(max(10, n // 2))
        d = report["dose"]
        line_plot(
            OUT / "error_vs_dose.png",
            [(k, np.log10(d["dose_photons_per_px"]), np.log10(v)) for k, v in d.items() if k.endswith("median_px")],
            "log10 dose, photons/px",
            "log10 median centre error, px (miss = 100 px)",
            "Centre error vs dose",
        )
        print(json.dumps({"dose": d}, indent=1), flush=True)
    if "false" in parts:
        report["false_detections"] = part_false(max(10, n // 2))
        print(json.dumps({"false_detections": report["false_detections"]}, indent=1), flush=True)
    if "tracking" in parts:
        report["tracking"] = part_tracking(6.0 if a.quick else 10.0, 2 if a.quick else 3)
        tr = report["tracking"]
        line_plot(
            OUT / "tracking_vs_pps.png",
            [("Kalman", tr["pps"], tr["kalman_rms_mm"]), ("hold last", tr["pps"], tr["hold_last_rms_mm"])],
            "pulse rate, pps",
            "RMS error, mm",
            "Tracking at 5 mm/s vs pulse rate",
        )
        print(json.dumps({"tracking": tr}, indent=1), flush=True)
    if "latency" in parts:
        report["latency_one_core"] = part_latency(100 if a.quick else 400)
        print(json.dumps({"latency_one_core": report["latency_one_core"]}, indent=1), flush=True)
    path = OUT / "bench_perception.json"
    old = json.loads(path.read_text()) if path.is_file() else {}
    old.update(report)  # parts not run this time keep their last figures
    path.write_text(json.dumps(old, indent=1) + "\n")


if __name__ == "__main__":
    main()
