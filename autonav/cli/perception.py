"""``autonav detect`` and ``autonav track``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from autonav.cli.common import EXIT_OK, arg_number, check_stop, emit
from autonav.validate import MAX_FPS


def cmd_detect(a: argparse.Namespace) -> int:
    from autonav.perception.cascade import image_detector
    from autonav.perception.learned import resolve_model
    from autonav.perception.sources import _grey, read_image

    p = Path(a.image)
    img = _grey(read_image(p), False, str(p))
    model = None if a.model is None else resolve_model(a.model)
    known = a.radius_px is not None
    d = image_detector(a.detector, a.radius_px if known else 8.0, a.invert, model, radius_known=known)(img)
    if a.json:
        emit(d.to_json())
    else:
        c = d.center_px
        where = f"robot at ({c[0]:.2f}, {c[1]:.2f}) px" if c is not None else "no robot"
        print(f"{p.name}: {where}, confidence {d.confidence:.2f} ({d.detector})")
    return EXIT_OK


def _register_detect(sub: Any) -> None:
    p = sub.add_parser("detect", help="find the robot in one image")
    p.add_argument("image")
    p.add_argument(
        "--detector",
        choices=["cascade", "learned", "classical"],
        default="cascade",
        help="cascade: the learned net and a contrast search in agreement, runners-up listed (default)",
    )
    p.add_argument(
        "--radius-px",
        type=arg_number(0.5, 200, unit="px"),
        default=None,
        help="robot radius in the image, px (default: 8, a guess; given, the cascade shows round candidates to the net "
        "at that size and a calibrated cascade weighs sizes against it)",
    )
    p.add_argument("--invert", action="store_true", help="dense objects are bright (not a C-arm monitor's convention)")
    p.add_argument(
        "--model",
        default=None,
        help="the net for cascade and learned: an ONNX file or a packaged model's name (heatmap_v1, the default; "
        "heatmap_v2, trained on two renderers, with its calibrated cascade)",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_detect)


def cmd_track(a: argparse.Namespace) -> int:

    import numpy as np

    from autonav.errors import CalibrationError, FrameError
    from autonav.fileio import check_writable, commit, temp_beside
    from autonav.perception.calibrate import find_fiducials, load_calibration
    from autonav.perception.carm import calibrate_carm, world_carm
    from autonav.perception.localize import make_localizer
    from autonav.perception.sources import open_source
    from autonav.sim.xray import plane_calibration, world_calibration
    from autonav.world import resolve_world

    w = resolve_world(a.world)
    carm = world_carm(w)
    proj = None
    for path, what in ((a.out, "--out"), (a.video, "--video")):
        if path:
            check_writable(path, what)  # before the frames are processed, not after
    frames = open_source(a.source, fps=a.fps, invert=a.invert)
    first = None
    if a.calib == "auto":
        first = next(iter(frames), None)
        if first is None:
            raise CalibrationError(f"{a.source}: no frame to calibrate from")
        mm = np.array([f.position_mm for f in w.fiducials]).reshape(-1, 3)
        dia = np.array([f.diameter_mm for f in w.fiducials])
        if carm is not None:  # a cone-beam C-arm: its pose from the fiducials (four or more)
            proj, _ = calibrate_carm(first.image, mm, carm)
            cal = plane_calibration(proj, float(carm.isocenter_mm[2]), "pose")
        else:
            cal, _ = find_fiducials(first.image, mm, dia, prior=world_calibration(w))
    elif a.calib:
        cal = load_calibration(a.calib)  # a 2-D map: detections are mapped through it, no rays
    else:
        cal = world_calibration(w)
        proj = None if carm is None else carm.projection
    depth = None
    if proj is not None:
        # Each detection's ray meets the lumen where the robot rests (on the wall the default
        # magnet placement's load presses it onto).
        from autonav.control.settings import ControlSettings
        from autonav.episode.assets import WorldAssets
        from autonav.perception.raydepth import LumenDepth

        load = WorldAssets.of(w).contact_model(ControlSettings().magnet_offset_mm).load_direction
        depth = LumenDepth(w.geometry, w.robot.radius_mm, np.asarray(w.start.position_mm, float), load)
    loc = make_localizer(w, cal, a.detector, depth=depth, projection=proj)
    writer = None
    rows = []

    def all_frames() -> Any:
        if first is not None:
            yield first
        yield from frames

    try:
        for fr in all_frames():
            check_stop()
            t0 = time.perf_counter()
            out = loc.step(fr)
            latency = 1e3 * (time.perf_counter() - t0)
            d, est = out.detection, out.estimate
            v = loc.tracker.velocities()
            rows.append(
                {
                    "time_s": round(fr.time_s, 6),
                    "frame": fr.index,
                    "u_px": None if d.center_px is None else round(float(d.center_px[0]), 3),
                    "v_px": None if d.center_px is None else round(float(d.center_px[1]), 3),
                    "x_mm": round(float(est.position_mm[0]), 4) if est.valid else None,
                    "y_mm": round(float(est.position_mm[1]), 4) if est.valid else None,
                    # Depth: the lumen's along each ray under a cone beam, else the depth prior's.
                    "z_mm": round(float(est.position_mm[2]), 4) if est.valid else None,
                    "speed_mm_s": round(v["instant_mm_s"], 4),
                    "speed_1s_mm_s": round(v["avg_1s_mm_s"], 4),
                    "speed_10s_mm_s": round(v["avg_10s_mm_s"], 4),
                    "confidence": round(d.confidence, 3),
                    "valid": est.valid,
                    "mode": out.mode,
                    "latency_ms": round(latency, 3),
                }
            )
            if a.video:
                import cv2

                img = cv2.cvtColor(np.asarray(fr.image), cv2.COLOR_GRAY2BGR)
                if writer is None:
                    fourcc = cv2.VideoWriter_fourcc(*"mp4v")  # type: ignore[attr-defined]
                    video_tmp = temp_beside(Path(a.video))
                    writer = cv2.VideoWriter(str(video_tmp), fourcc, float(a.fps), (img.shape[1], img.shape[0]))
                    if not writer.isOpened():
                        video_tmp.unlink(missing_ok=True)
                        raise FrameError(f"{a.video}: cannot open the video for writing")
                if d.center_px is not None and d.bbox_px is not None:
                    x0, y0, x1, y1 = (int(round(q)) for q in d.bbox_px)
                    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 165, 255), 1)
                    c = d.center_px
                    cv2.drawMarker(img, (int(round(c[0])), int(round(c[1]))), (0, 165, 255), cv2.MARKER_CROSS, 8, 1)
                writer.write(img)
    finally:
        # The frames so far are kept, also after an interrupt: the video and the table are whole files.
        if writer is not None:
            writer.release()
            commit(video_tmp, Path(a.video))
        if a.out:
            _write_rows(Path(a.out), rows)
    summary = {
        "frames": len(rows),
        "detections": sum(1 for r in rows if r["u_px"] is not None),
        "out": a.out,
        "calibration": {"kind": cal.kind, "tre_mm": round(cal.tre_mm, 4)},
        "latency_ms_p50": float(np.percentile([r["latency_ms"] for r in rows], 50)) if rows else None,
    }
    if a.video:
        summary["video"] = str(a.video)
    if a.json:
        emit(summary if a.out else {**summary, "rows": rows})
    else:
        print(
            f"{summary['frames']} frames, {summary['detections']} detections"
            + (f", written to {a.out}" if a.out else "")
        )
    return EXIT_OK


def _write_rows(out_p: Path, rows: list[dict[str, Any]]) -> None:
    import csv
    import json as _json

    from autonav.fileio import atomic_path

    with atomic_path(out_p, "--out") as tmp:
        if out_p.suffix.lower() == ".json":
            tmp.write_text(_json.dumps(rows), encoding="utf-8")
        else:
            with open(tmp, "w", newline="", encoding="utf-8") as f:
                wr = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["time_s"])
                wr.writeheader()
                wr.writerows(rows)


def _register_track(sub: Any) -> None:
    p = sub.add_parser("track", help="detect and track the robot in a video, image folder, DICOM cine or camera:N")
    p.add_argument("source")
    p.add_argument("--world", required=True, help="world whose robot and imaging set-up to use")
    p.add_argument(
        "--calib", default=None, help="JSON file with T_image_twin (3x3, twin mm -> image px), or 'auto' (fiducials)"
    )
    p.add_argument("--detector", choices=["learned", "classical"], default="learned")
    p.add_argument("--video", default=None, help="MP4 with the bounding box and centre drawn")
    p.add_argument(
        "--fps",
        type=arg_number(0, MAX_FPS, lo_open=True, unit="fps"),
        default=15.0,
        help="frame rate of an image folder",
    )
    p.add_argument("--invert", action="store_true", help="dense objects are bright in this source")
    p.add_argument("--out", default=None, help="per-frame CSV (or .json)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_track)


def register(sub: Any) -> None:
    _register_detect(sub)
    _register_track(sub)
