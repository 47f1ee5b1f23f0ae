"""The ``autonav`` command-line tool.

Every command prints JSON on stdout with ``--json`` where it outputs data, and
exits non-zero with a one-line error on stderr on bad input (exit 2).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from autonav.errors import AutonavError

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_INFEASIBLE = 3
EXIT_GOAL_NOT_REACHED = 4


def _emit(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, indent=None, separators=(",", ":")) + "\n")


def cmd_worlds(a: argparse.Namespace) -> int:
    from autonav.world import list_world_ids, resolve_world

    rows = [resolve_world(i).summary() for i in list_world_ids()]
    if a.json:
        _emit(rows)
    else:
        for r in rows:
            m = r["mesh"]
            print(
                f"{r['id']:<12} {r['robot']['kind']:<5} d={r['robot']['diameter_mm']:g} mm  "
                f"start={r['start']['name']}  goals={','.join(r['goals'])}  "
                f"faces={m['faces']} volume={m['volume_mm3']:.0f} mm^3"
            )
    return EXIT_OK


def cmd_show(a: argparse.Namespace) -> int:
    from autonav.world import resolve_world

    w = resolve_world(a.world)
    s = w.summary()
    if a.view or a.html:
        from autonav.viz.meshcat_twin import TwinView

        view = TwinView(w)
        try:
            if a.html:
                Path(a.html).write_text(view.static_html(), encoding="utf-8")
                s["html"] = str(a.html)
            if a.view:
                s["url"] = view.url
                if not a.json:
                    print(f"meshcat: {view.url}  (Ctrl-C to close)")
                else:
                    _emit(s)
                try:
                    while True:
                        time.sleep(3600)
                except KeyboardInterrupt:
                    return EXIT_OK
        finally:
            view.close()
    if a.json:
        _emit(s)
    else:
        print(f"{w.id}: {w.title}")
        print(f"  {w.description}")
        r = s["robot"]
        print(f"  robot: {r['kind']}, diameter {r['diameter_mm']:g} mm, length {r['length_mm']:g} mm")
        print(f"  start: {w.start.name} {list(w.start.position_mm)} mm")
        for g in w.goals:
            print(f"  goal:  {g.name} {list(g.position_mm)} mm")
        for f in w.fiducials:
            print(f"  fiducial: {f.name} {list(f.position_mm)} mm")
        m = s["mesh"]
        print(
            f"  lumen: {m['faces']} faces, watertight={m['watertight']}, volume {m['volume_mm3']:.1f} mm^3, "
            f"{m['components']} component(s)"
        )
        for rep in m["repairs"]:
            print(f"  repaired: {rep}")
        if a.html:
            print(f"  wrote {a.html}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="autonav", description="Autonomous X-ray-guided magnetic microrobot navigation")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("worlds", help="list the built-in worlds")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_worlds)

    p = sub.add_parser("show", help="summarize a world; --view opens it in meshcat")
    p.add_argument("world", help="world id (maze-v1) or path to a world.toml")
    p.add_argument("--json", action="store_true")
    p.add_argument("--view", action="store_true", help="serve the twin in meshcat on 127.0.0.1")
    p.add_argument("--html", metavar="FILE", help="write meshcat's self-contained static page")
    p.set_defaults(func=cmd_show)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return ap


def _extra_commands() -> list[Callable[[Any], None]]:
    from autonav.planning import cli as planning_cli

    return [planning_cli.register]


_EXTRA_COMMANDS: list[Callable[[Any], None]] = _extra_commands()


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        return int(a.func(a))
    except (AutonavError, ValueError, LookupError, OSError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        sys.stderr.write(f"autonav {a.command}: error: {msg}\n")
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    raise SystemExit(main())


def cmd_sim(a: argparse.Namespace) -> int:
    from autonav.sim.simulator import SimSettings, Simulator
    from autonav.sim.teleop import load_script, replay
    from autonav.world import resolve_world

    w = resolve_world(a.world)
    moves = load_script(a.script)
    sim = Simulator(w, SimSettings(field_model=a.field))
    if a.out == "-":
        summary = replay(sim, moves, sys.stdout, seed=a.seed)
    else:
        with open(a.out, "w", newline="", encoding="utf-8") as f:
            summary = replay(sim, moves, f, seed=a.seed)
    summary["csv"] = a.out
    if a.out != "-":
        if a.json:
            _emit(summary)
        else:
            p = summary["final_position_mm"]
            print(
                f"simulated {summary['time_s']:.2f} s; robot at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) mm; "
                f"{summary['clipped']} clipped command(s); trajectory in {a.out}"
            )
    return EXIT_OK


def _register_sim(sub: Any) -> None:
    p = sub.add_parser("sim", help="replay a script of magnet poses in the simulator, write the trajectory CSV")
    p.add_argument("world")
    p.add_argument("--script", required=True, help="TOML file with [[moves]]")
    p.add_argument("--out", default="trajectory.csv", help="CSV path, or - for stdout")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--field", choices=["cylinder", "dipole"], default="cylinder", help="magnet truth model")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_sim)


_EXTRA_COMMANDS.append(_register_sim)


class _Progress:
    """A one-line progress bar on stderr (simulated time against the limit)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._last = -1

    def __call__(self, info: dict[str, Any]) -> None:
        if not self.enabled:
            return
        frac = min(1.0, float(info["t_s"]) / float(info["max_time_s"]))
        pct = int(100 * frac)
        if pct == self._last:
            return
        self._last = pct
        bar = "#" * (pct // 4)
        sys.stderr.write(f"\r  [{bar:<25}] {info['t_s']:6.1f} s simulated")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled and self._last >= 0:
            sys.stderr.write("\n")
            sys.stderr.flush()


def cmd_run(a: argparse.Namespace) -> int:
    from autonav.runner import RunSettings, run_episode
    from autonav.sim.faults import FaultSettings
    from autonav.world import resolve_world

    w = resolve_world(a.world)
    rs = RunSettings(
        goal=a.goal,
        controller=a.controller,
        seed=a.seed,
        max_time_s=a.max_time,
        pps=a.pps,
        perception=a.perception,
        detector=a.detector,
        mode=a.mode,
        dose_photons_per_px=a.dose,
        lost_timeout_s=a.lost_timeout,
        faults=FaultSettings.parse(a.faults),
    )
    if a.goal:
        for name in a.goal.split(","):
            w.goal(name.strip())  # named error before anything runs
    sinks: list[Any] = []
    twin = None
    if a.view or a.record:
        from autonav.viz.meshcat_twin import TwinSink

        twin = TwinSink(w, record=a.record)
        sinks.append(twin)
        if a.view:
            print(f"twin: {twin.url}", file=sys.stderr)
    if a.video:
        if rs.perception != "xray":
            from autonav.errors import SettingsError

            raise SettingsError("--video needs X-ray perception (frames to draw on)")
        from autonav.viz.video import VideoSink

        sinks.append(VideoSink(a.video))
    show_progress = a.progress if a.progress is not None else (sys.stderr.isatty() and not a.json)
    progress = _Progress(show_progress)
    try:
        summary, _ = run_episode(w, rs, on_frame=progress, sinks=sinks)
    finally:
        progress.done()
        if twin is not None and not a.view:
            twin.view.close()
    summary.pop("_control_ms", None)
    summary.pop("_total_ms", None)
    if a.record:
        summary["record"] = str(a.record)
    if a.video:
        summary["video"] = str(a.video)
    if a.json:
        _emit(summary)
    else:
        s = summary
        print(
            f"{s['world']} -> {s['goal']} ({s['controller']}, perception {s['perception']}, seed {s['seed']}): "
            f"{'SUCCESS' if s['success'] else 'FAILED'} - {s['reason']}"
        )
        if s["success"]:
            print(
                f"  time to goal {s['time_to_goal_s']:.1f} s, path {s['path_length_mm']:.1f} mm (route {s['route_length_mm']:.1f} mm)"
            )
        if s["lateral_error_rms_mm"] is not None:
            print(
                f"  lateral error rms {s['lateral_error_rms_mm']:.3f} mm, max {s['lateral_error_max_mm']:.3f} mm (image plane)"
            )
        if s.get("twin_error_rms_mm") is not None and s["perception"] != "truth":
            print(f"  twin error (estimate vs truth) rms {s['twin_error_rms_mm']:.3f} mm over {s['frames']} frames")
        if s["moves"] is not None:
            print(f"  straight moves: {s['moves']} (route: {s['route_moves']})")
        print(
            f"  clipped commands {s['clipped_commands']}, solver failures {s['solver_failures']}, "
            f"wall contact {s['wall_contact_s']:.1f} s, wall penetrations {s['wall_penetrations']}"
        )
        lat = s["latency_ms"]
        print(
            f"  frame->command latency p50 {lat['total']['p50']:.2f} ms, p99 {lat['total']['p99']:.2f} ms "
            f"(perception p50 {lat['perception']['p50']:.2f}, control p50 {lat['control']['p50']:.2f} ms)"
        )
        for e in s["safety_events"][:5]:
            print(f"  safety: {e}")
        if a.view and twin is not None:
            print(f"  twin still served at {twin.url} (Ctrl-C to quit)")
    if a.view and twin is not None:
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            twin.view.close()
    if summary["reason"] == "interrupted":
        return 130
    return EXIT_OK if summary["success"] else EXIT_GOAL_NOT_REACHED


def _register_run(sub: Any) -> None:
    p = sub.add_parser("run", help="closed-loop navigation run on the simulator; exit 0 success, 4 goal not reached")
    p.add_argument("world")
    p.add_argument("--goal", default=None, help="goal name, or names visited in turn: END,LEFT (default: first goal)")
    p.add_argument("--controller", choices=["mpc", "nmpc", "pursuit"], default="mpc")
    p.add_argument(
        "--perception", choices=["xray", "truth"], default="xray", help="simulated X-ray frames (default) or the truth"
    )
    p.add_argument("--detector", choices=["learned", "classical"], default="learned")
    p.add_argument("--mode", choices=["cine", "ds"], default="cine", help="C-arm display: cine or digital subtraction")
    p.add_argument("--dose", type=float, default=2000.0, help="dose per pulse, photons per pixel")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pps", type=float, default=None, help="imaging/control rate (default: the world's)")
    p.add_argument("--max-time", type=float, default=120.0, help="simulated seconds before giving up")
    p.add_argument(
        "--lost-timeout", type=float, default=0.5, help="stop the magnet when the robot is unseen this long, s"
    )
    p.add_argument(
        "--faults", default=None, help="e.g. drop=0.3,spike_ms=80,false_positive=0.1,frozen=0.05,calib_mm=0.5,hide_s=2"
    )
    p.add_argument("--view", action="store_true", help="serve the live twin in meshcat (127.0.0.1)")
    p.add_argument("--record", default=None, help="write a self-contained HTML replay of the run")
    p.add_argument("--video", default=None, help="write the X-ray frames with overlays to this MP4")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None, help="progress bar on stderr")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_run)


_EXTRA_COMMANDS.append(_register_run)


def cmd_detect(a: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from autonav.errors import FrameError
    from autonav.perception.detect import ClassicalDetector, ClassicalSettings

    p = Path(a.image)
    if not p.is_file():
        raise FrameError(f"{p}: image not found")
    img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FrameError(f"{p}: not a readable image (corrupt or unsupported format)")
    if a.detector == "learned":
        from autonav.perception.learned import LearnedDetector, LearnedSettings
        from autonav.perception.localize import BEAD_PX

        # Show a round robot at the net's training size; never upsample.
        scale = max(0.25, min(1.0, 0.5 * BEAD_PX / a.radius_px))
        d = LearnedDetector(LearnedSettings(invert=a.invert, extent_px=a.radius_px, scale=scale))(
            np.asarray(img, dtype=np.uint8)
        )
    else:
        det = ClassicalDetector(
            ClassicalSettings(
                robot_radius_px=a.radius_px, background_sigma_px=max(3 * a.radius_px, a.radius_px + 1), invert=a.invert
            )
        )
        d = det(np.asarray(img, dtype=np.uint8))
    if a.json:
        _emit(d.to_json())
    else:
        c = d.center_px
        where = f"robot at ({c[0]:.2f}, {c[1]:.2f}) px" if c is not None else "no robot"
        print(f"{p.name}: {where}, confidence {d.confidence:.1f}")
    return EXIT_OK


def _register_detect(sub: Any) -> None:
    p = sub.add_parser("detect", help="find the robot in one image")
    p.add_argument("image")
    p.add_argument("--detector", choices=["learned", "classical"], default="learned")
    p.add_argument("--radius-px", type=float, default=8.0, help="robot radius in the image, px")
    p.add_argument("--invert", action="store_true", help="dense objects are bright (not a C-arm monitor's convention)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_detect)


_EXTRA_COMMANDS.append(_register_detect)


def cmd_track(a: argparse.Namespace) -> int:
    import csv
    import json as _json

    import numpy as np

    from autonav.errors import CalibrationError
    from autonav.perception.calibrate import Calibration, find_fiducials
    from autonav.perception.localize import make_localizer
    from autonav.perception.sources import open_source
    from autonav.sim.xray import world_calibration
    from autonav.world import resolve_world

    w = resolve_world(a.world)
    frames = open_source(a.source, fps=a.fps, invert=a.invert)
    first = None
    if a.calib == "auto":
        first = next(iter(frames), None)
        if first is None:
            raise CalibrationError(f"{a.source}: no frame to calibrate from")
        mm = np.array([f.position_mm for f in w.fiducials]).reshape(-1, 3)
        dia = np.array([f.diameter_mm for f in w.fiducials])
        cal, _ = find_fiducials(first.image, mm, dia, prior=world_calibration(w))
    elif a.calib:
        try:
            data = _json.loads(Path(a.calib).read_text())
            cal = Calibration(
                np.array(data["T_image_twin"], float),
                str(data.get("kind", "file")),
                0.0,
                float(data.get("tre_mm", 0.0)),
            )
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise CalibrationError(f"{a.calib}: unusable calibration file ({type(exc).__name__}: {exc})") from None
    else:
        cal = world_calibration(w)
    loc = make_localizer(w, cal, a.detector)
    writer = None
    rows = []

    def all_frames() -> Any:
        if first is not None:
            yield first
        yield from frames

    try:
        for fr in all_frames():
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
                    writer = cv2.VideoWriter(str(a.video), fourcc, float(a.fps), (img.shape[1], img.shape[0]))
                if d.center_px is not None and d.bbox_px is not None:
                    x0, y0, x1, y1 = (int(round(q)) for q in d.bbox_px)
                    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 165, 255), 1)
                    c = d.center_px
                    cv2.drawMarker(img, (int(round(c[0])), int(round(c[1]))), (0, 165, 255), cv2.MARKER_CROSS, 8, 1)
                writer.write(img)
    finally:
        if writer is not None:
            writer.release()
    if a.out:
        out_p = Path(a.out)
        if out_p.suffix.lower() == ".json":
            out_p.write_text(_json.dumps(rows), encoding="utf-8")
        else:
            with open(out_p, "w", newline="", encoding="utf-8") as f:
                wr = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["time_s"])
                wr.writeheader()
                wr.writerows(rows)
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
        _emit(summary if a.out else {**summary, "rows": rows})
    else:
        print(
            f"{summary['frames']} frames, {summary['detections']} detections"
            + (f", written to {a.out}" if a.out else "")
        )
    return EXIT_OK


def _register_track(sub: Any) -> None:
    p = sub.add_parser("track", help="detect and track the robot in a video, image folder, DICOM cine or camera:N")
    p.add_argument("source")
    p.add_argument("--world", required=True, help="world whose robot and imaging set-up to use")
    p.add_argument(
        "--calib", default=None, help="JSON file with T_image_twin (3x3, twin mm -> image px), or 'auto' (fiducials)"
    )
    p.add_argument("--detector", choices=["learned", "classical"], default="learned")
    p.add_argument("--video", default=None, help="MP4 with the bounding box and centre drawn")
    p.add_argument("--fps", type=float, default=15.0, help="frame rate of an image folder")
    p.add_argument("--invert", action="store_true", help="dense objects are bright in this source")
    p.add_argument("--out", default=None, help="per-frame CSV (or .json)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_track)


_EXTRA_COMMANDS.append(_register_track)
