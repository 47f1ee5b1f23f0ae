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
from plotting import COLORS, figure, log_axes, save, style  # noqa: E402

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
    """Centre error of the frames where the robot was found, and the share found, against the dose.

    A miss is counted in ``found``, never as an error value (a placeholder error would be data).
    """
    doses = [30, 100, 300, 1000, 3000]
    res: dict[str, list] = {"dose_photons_per_px": doses, "frames_per_dose": [n] * len(doses)}
    for wid in ("maze-v1", "branch-v1"):
        w = resolve_world(wid)
        for kind in ("learned", "classical"):
            med, q25, q75, found = [], [], [], []
            for i, dose in enumerate(doses):
                e = errors(w, render_set(w, "cine", dose, HELD_OUT_SEED + 100 + i, n), kind)
                f = e[np.isfinite(e)]
                found.append(round(len(f) / len(e), 3))
                med.append(round(float(np.median(f)), 3) if len(f) else None)
                q25.append(round(float(np.percentile(f, 25)), 3) if len(f) else None)
                q75.append(round(float(np.percentile(f, 75)), 3) if len(f) else None)
            res[f"{wid}/{kind}/median_px"] = med
            res[f"{wid}/{kind}/q25_px"] = q25
            res[f"{wid}/{kind}/q75_px"] = q75
            res[f"{wid}/{kind}/found"] = found
    return res


def plot_dose(d: dict) -> None:
    doses = np.array(d["dose_photons_per_px"], float)
    fig, (ax_e, ax_f) = figure(ncols=2)
    k = 0
    for wid in ("maze-v1", "branch-v1"):
        for kind in ("learned", "classical"):
            pre = f"{wid}/{kind}"
            med = np.array([np.nan if v is None else v for v in d[f"{pre}/median_px"]], float)
            lo = med - np.array([np.nan if v is None else v for v in d[f"{pre}/q25_px"]], float)
            hi = np.array([np.nan if v is None else v for v in d[f"{pre}/q75_px"]], float) - med
            ls = "-" if kind == "learned" else "--"
            ax_e.errorbar(doses, med, yerr=[lo, hi], ls=ls, marker="o", ms=4, capsize=3, color=COLORS[k], label=pre)
            ax_f.plot(doses, np.array(d[f"{pre}/found"]) * 100.0, ls=ls, marker="o", ms=4, color=COLORS[k], label=pre)
            k += 1
    log_axes(ax_e, x=True, y=True)
    log_axes(ax_f, x=True)
    ax_f.set_ylim(-5, 105)
    n = d["frames_per_dose"][0]
    style(
        ax_e, "dose, photons/px per pulse", "centre error of found frames, px", "Median (bars: 25-75 %)", legend=False
    )
    style(ax_f, "dose, photons/px per pulse", "frames with the robot found, %", "Found")
    save(
        fig,
        OUT / "error_vs_dose.png",
        f"Detection against dose ({n} held-out frames per dose, whole-frame acquisition)",
    )


def plot_tracking(tr: dict) -> None:
    fig, ax = figure()
    for i, (key, label) in enumerate(
        (("kalman_rms_mm", "Kalman tracker"), ("hold_last_rms_mm", "hold the last measurement"))
    ):
        m = np.array(tr[key], float)
        sd = np.array(tr.get(key.replace("_rms_mm", "_rms_sd_mm"), [0.0] * len(m)), float)
        ax.errorbar(tr["pps"], m, yerr=sd, marker="o", ms=4, capsize=3, color=COLORS[i], label=label)
    log_axes(ax, x=True)
    ax.set_xticks(tr["pps"], [f"{p:g}" for p in tr["pps"]])
    style(ax, "pulse rate, pulses/s (camera at 30 frames/s)", "in-plane RMS error, mm")
    save(
        fig,
        OUT / "tracking_vs_pps.png",
        f"Tracking a helix at 5 mm/s between pulses (mean +- 1 sd over {tr.get('seeds', '?')} seeds)",
    )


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
    res["kalman_rms_sd_mm"], res["hold_last_rms_sd_mm"] = [], []
    for pps in res["pps"]:
        rk, rh = [], []  # per seed
        for s in range(seeds):
            ek, eh = [], []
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
            rk.append(float(np.sqrt(np.mean(np.square(ek)))))
            rh.append(float(np.sqrt(np.mean(np.square(eh)))))
        res["kalman_rms_mm"].append(round(float(np.mean(rk)), 4))
        res["hold_last_rms_mm"].append(round(float(np.mean(rh)), 4))
        res["kalman_rms_sd_mm"].append(round(float(np.std(rk, ddof=1)), 4) if seeds > 1 else 0.0)
        res["hold_last_rms_sd_mm"].append(round(float(np.std(rh, ddof=1)), 4) if seeds > 1 else 0.0)
    res["seeds"] = seeds  # type: ignore[assignment]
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
    # `autonav detect`'s detectors on the same full frame, radius hint left at 8 px as a user would.
    from autonav.perception.cascade import CascadeDetector, CascadeSettings, image_detector
    from autonav.perception.learned import resolve_model

    k = max(20, reps // 10)
    # The same scene without the robot: nothing is sure there, so the cascade's whole-frame pass runs.
    empty = XRayCamera(w, XRaySettings(pps=30.0), seed=HELD_OUT_SEED + 400).render(0.0, 0, None, np.array([1.0, 0, 0]))
    always, default = CascadeDetector(CascadeSettings(early_exit_score=None)), image_detector("cascade")
    res["detect/cascade (heatmap_v1, whole-frame pass always)/full frame 640x480"] = _timeit(lambda: always(img), k)
    res["detect/cascade (heatmap_v1)/full frame 640x480, no robot"] = _timeit(lambda: default(empty.image), k)
    for label, det in (
        ("cascade (heatmap_v1)", image_detector("cascade")),
        ("cascade (heatmap_v2, calibrated)", image_detector("cascade", model_path=resolve_model("heatmap_v2"))),
        ("cascade (heatmap_v1, proposal_scale 0.5)", CascadeDetector(CascadeSettings(proposal_scale=0.5))),
        ("classical", image_detector("classical")),
    ):
        res[f"detect/{label}/full frame 640x480"] = _timeit(lambda det=det: det(img), k)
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
        plot_dose(d)
        print(json.dumps({"dose": d}, indent=1), flush=True)
    if "false" in parts:
        report["false_detections"] = part_false(max(10, n // 2))
        print(json.dumps({"false_detections": report["false_detections"]}, indent=1), flush=True)
    if "tracking" in parts:
        report["tracking"] = part_tracking(6.0 if a.quick else 10.0, 2 if a.quick else 5)
        tr = report["tracking"]
        plot_tracking(tr)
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
