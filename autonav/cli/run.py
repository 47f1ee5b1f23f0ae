"""``autonav run``: a closed-loop run on the simulator."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from autonav.cli.common import EXIT_GOAL_NOT_REACHED, EXIT_INTERRUPTED, EXIT_OK, SEED, arg_number, check_stop, emit
from autonav.validate import MAX_PULSE_RATE_PPS, MAX_RUN_TIME_S


class Progress:
    """A one-line progress bar on stderr: distance along the route (over the legs), time left.

    The bar fills with the share of the route covered (legs done plus the current leg's share);
    the time left is the remaining distance at the average progress rate so far. Before a route
    exists it shows simulated time against the limit.
    """

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._last = ""

    @staticmethod
    def line(info: dict[str, Any]) -> str:
        t = float(info["t_s"])
        along, length = info.get("along_mm"), info.get("route_length_mm")
        legs = max(1, int(info.get("legs") or 1))
        if along is None or not length:
            frac = min(1.0, t / float(info["max_time_s"]))
            return f"[{'#' * int(25 * frac):<25}] {t:6.1f} s simulated (no route yet)"
        leg = min(int(info.get("leg") or 0), legs - 1)
        frac = min(1.0, (leg + min(1.0, along / length)) / legs)
        left = ""
        if frac > 0.02 and t > 0:
            eta = t * (1.0 - frac) / frac
            left = f", about {eta:.0f} s left"
        where = f"{along:5.1f} / {length:.1f} mm" + (f" (leg {leg + 1} of {legs})" if legs > 1 else "")
        return f"[{'#' * int(25 * frac):<25}] {100 * frac:3.0f} %  {where}  {t:6.1f} s simulated{left}"

    def __call__(self, info: dict[str, Any]) -> None:
        if not self.enabled:
            return
        text = self.line(info)
        if text == self._last:
            return
        self._last = text
        sys.stderr.write(f"\r  {text}\033[K")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled and self._last:
            sys.stderr.write("\n")
            sys.stderr.flush()


def cmd_run(a: argparse.Namespace) -> int:
    made: dict[str, Any] = {"world": None, "twin": None, "looping": False}
    try:
        return _run(a, made)
    except KeyboardInterrupt:  # during set-up, before the loop (which handles its own)
        summary = _setup_interrupted(a, made["world"], made["twin"], made["looping"])
        _report(a, summary, made["twin"])
        return EXIT_INTERRUPTED
    finally:
        if made["twin"] is not None:
            made["twin"].view.close()  # the server never outlives the command


def _run(a: argparse.Namespace, made: dict[str, Any]) -> int:
    from autonav.runner import RunSettings, run_episode
    from autonav.sim.faults import FaultSettings
    from autonav.world import resolve_world

    w = made["world"] = resolve_world(a.world)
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
        depth=a.depth,
        planes=a.planes,
        magnification=a.magnification,
        placement=a.placement,
        flow_mean_mm_s=a.flow,
        flow_pulse_hz=a.flow_pulse_hz,
        flow_pulse_amplitude=a.flow_pulse_amplitude,
    )
    if a.goal:
        for name in a.goal.split(","):
            w.goal(name.strip())  # named error before anything runs
    from autonav.episode.spec import SinksSpec
    from autonav.fileio import check_writable

    sink_spec = SinksSpec(view=a.view, record=a.record, video=a.video, host=a.host, follow=a.follow)
    if a.video and rs.perception != "xray":
        from autonav.errors import SettingsError

        raise SettingsError("--video needs X-ray perception (frames to draw on)")
    if a.record:
        check_writable(a.record, "--record")  # before the run, not after it
    from autonav.viz.sinks import make_sinks

    show_progress = a.progress if a.progress is not None else (sys.stderr.isatty() and not a.json)
    progress = Progress(show_progress)
    try:
        sinks, twin = make_sinks(sink_spec, w)
        made["twin"] = twin
        if twin is not None:
            why = "live twin" if a.view else "for the recording"
            sys.stderr.write(f"autonav run: meshcat server ({why}) listening on {twin.url}\n")
        # A signal in the loop: the loop stops the magnet and returns the summary. One during
        # set-up (here, before the loop) reaches cmd_run.
        summary, _ = run_episode(w, rs, on_frame=_checked(progress, made), sinks=sinks)
    finally:
        progress.done()
    interrupted = summary["reason"] == "interrupted"
    _report(a, summary, twin)
    if a.view and twin is not None and not interrupted:
        _serve_until_interrupted(twin)
    if interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if summary["success"] else EXIT_GOAL_NOT_REACHED


def _checked(progress: Progress, made: dict[str, Any]) -> Any:
    """The per-frame callback: the progress bar, then a signal swallowed during set-up is raised again."""

    def on_frame(info: dict[str, Any]) -> None:
        made["looping"] = True
        progress(info)
        check_stop()

    return on_frame


def _setup_interrupted(a: argparse.Namespace, w: Any, twin: Any, looped: bool = False) -> dict[str, Any]:
    """The summary of a run stopped outside the loop (nothing moved), and the recording of the scene so far.

    ``looped``: the loop had run and ended (the magnet was stopped by it); the signal came while
    the outputs were written.
    """
    summary: dict[str, Any] = {
        "world": w.id if w is not None else a.world,
        "goal": a.goal or (w.goals[0].name if w is not None else None),
        "success": False,
        "reason": "interrupted",
        "detail": (
            "interrupted after the loop had stopped the magnet, while writing the outputs"
            if looped
            else "interrupted during set-up, before the magnet turned"
        ),
        "frames": None if looped else 0,  # after the loop the count is in the lost summary
        "safety_events": [],
        "sink_errors": [],
    }
    if twin is not None and a.record:
        try:
            twin.close(summary)
        except Exception as exc:  # noqa: BLE001 - say what could not be written, keep the summary
            summary["sink_errors"].append(f"recording not written: {exc}")
    elif a.record:
        summary["detail"] += "; no recording (the twin's server was not up yet)"
    if not summary["sink_errors"]:
        summary.pop("sink_errors")
    return summary


def _serve_until_interrupted(twin: Any) -> None:
    """Keep the twin up after the run, until Ctrl-C or SIGTERM (the CLI's handler raises)."""
    import threading

    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        return


def _report(a: argparse.Namespace, summary: dict[str, Any], twin: Any) -> None:
    summary.pop("_control_ms", None)
    summary.pop("_total_ms", None)
    if a.record and twin is not None and twin.html_path:
        summary["record"] = str(a.record)
    if a.video and summary.get("frames"):
        summary["video"] = str(a.video)
    summary["files"] = [summary[k] for k in ("record", "video") if k in summary]
    if a.json:
        emit(summary)
    elif "detail" in summary:  # stopped during set-up
        print(f"{summary['world']} -> {summary['goal']}: {summary['detail']}")
        if "record" in summary:
            print(f"  recording of the scene written to {summary['record']}")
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
            f"  final distance to goal {s['final_distance_to_goal_mm']:.2f} mm; dose {s['dose']['pulses']} pulses "
            f"x {s['dose']['photons_per_px_per_pulse']:g} photons/px"
            + (
                f"; calibration {s['calibration']['kind']}, TRE {s['calibration']['tre_mm']:.3f} mm"
                if s.get("calibration")
                else ""
            )
        )
        print(
            f"  contact: floor {s['floor_contact_s']:.1f} s (resting on it), side walls {s['side_wall_contact_s']:.1f} s; "
            f"wall penetrations {s['wall_penetrations']}; clipped commands {s['clipped_commands']}, "
            f"solver failures {s['solver_failures']}"
        )
        lat = s["latency_ms"]
        print(
            f"  frame->command latency p50 {lat['total']['p50']:.2f} ms, p99 {lat['total']['p99']:.2f} ms "
            f"(perception p50 {lat['perception']['p50']:.2f}, control p50 {lat['control']['p50']:.2f} ms)"
        )
        delay = s.get("lost_stop_delay_max_s")
        print(
            f"  commands beyond a limit {s['commands_beyond_limits']}, lost-robot stops {s['lost_stops']}"
            + (f" (longest delay {delay:.3f} s; frame period {s['frame_period_s']:.3f} s)" if delay is not None else "")
            + (f", {s['lost_stops_missed']} MISSED" if s["lost_stops_missed"] else "")
        )
        for e in s["safety_events"][:5]:
            print(f"  safety: {e}")
        for e in s.get("sink_errors") or []:
            print(f"  sink: {e}")
        for f in s["files"]:
            print(f"  wrote {f}")
        if a.view and twin is not None and s["reason"] != "interrupted":
            print(f"  twin still served at {twin.url} (Ctrl-C to quit)")
    sys.stdout.flush()


def register(sub: Any) -> None:
    p = sub.add_parser("run", help="closed-loop navigation run on the simulator; exit 0 success, 4 goal not reached")
    p.add_argument("world")
    p.add_argument("--goal", default=None, help="goal name, or names visited in turn: END,LEFT (default: first goal)")
    p.add_argument("--controller", choices=["mpc", "nmpc", "pursuit"], default="mpc")
    p.add_argument(
        "--perception", choices=["xray", "truth"], default="xray", help="simulated X-ray frames (default) or the truth"
    )
    p.add_argument("--detector", choices=["learned", "classical"], default="learned")
    p.add_argument(
        "--depth",
        choices=["lumen", "centerline", "start"],
        default="lumen",
        help="the X-ray estimate's depth: along the beam in the lumen, on the wall the load presses the robot onto "
        "(lumen); the centerline's under it; the start's",
    )
    p.add_argument(
        "--planes",
        type=int,
        choices=[1, 2],
        default=1,
        help="X-ray planes: 1 (single plane, depth from --depth) or 2 (biplane: a lateral C-arm at 90 degrees "
        "gives the depth, at twice the dose; --depth only where the lateral view has lost the robot)",
    )
    p.add_argument(
        "--placement",
        choices=["auto", "below", "above"],
        default="auto",
        help="where the magnet rides: auto (default): below the robot, which rolls on the floor, unless the "
        "route takes a branch that rises above the other at a joint, then above it and to its side (the robot "
        "rides the ceiling); below; above",
    )
    p.add_argument(
        "--no-magnification",
        dest="magnification",
        action="store_false",
        help="under a world's cone-beam C-arm, do not weigh in the depth from the robot's apparent size",
    )
    p.add_argument("--mode", choices=["cine", "ds"], default="cine", help="C-arm display: cine or digital subtraction")
    p.add_argument(
        "--dose",
        type=arg_number(0, 1e7, lo_open=True, unit="photons/px"),
        default=2000.0,
        help="dose per pulse, photons per pixel",
    )
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument(
        "--flow",
        type=arg_number(0, 100, unit="mm/s"),
        default=0.0,
        metavar="MM_S",
        help="mean background flow down the lumen from the start's end (Poiseuille), mm/s (default 0: still)",
    )
    p.add_argument(
        "--flow-pulse-hz", type=arg_number(0, 10, unit="Hz"), default=0.0, metavar="HZ", help="pulsatile flow's rate"
    )
    p.add_argument(
        "--flow-pulse-amplitude",
        type=arg_number(0, 1),
        default=0.0,
        metavar="A",
        help="pulsatile flow: mean x (1 + A sin(2 pi HZ t))",
    )
    p.add_argument(
        "--pps",
        type=arg_number(0.5, MAX_PULSE_RATE_PPS, unit="pps"),
        default=None,
        help="imaging/control rate (default: the world's)",
    )
    p.add_argument(
        "--max-time",
        type=arg_number(0, MAX_RUN_TIME_S, lo_open=True, unit="s"),
        default=120.0,
        help="simulated seconds before giving up",
    )
    p.add_argument(
        "--lost-timeout",
        type=arg_number(0, 30, lo_open=True, unit="s"),
        default=0.5,
        help="stop the magnet when the robot is unseen this long, s",
    )
    p.add_argument(
        "--faults", default=None, help="e.g. drop=0.3,spike_ms=80,false_positive=0.1,frozen=0.05,calib_mm=0.5,hide_s=2"
    )
    p.add_argument("--view", action="store_true", help="serve the live twin in meshcat (on --host)")
    p.add_argument(
        "--host", default="127.0.0.1", help="address the twin's server binds (default 127.0.0.1, this machine only)"
    )
    p.add_argument(
        "--record",
        default=None,
        help="write a self-contained HTML replay of the run (plays on opening; FILE#t=12.5 opens it at 12.5 s)",
    )
    p.add_argument(
        "--follow",
        action="store_true",
        help="the twin (--view, --record) follows the robot in a close view (for robots too small to see whole)",
    )
    p.add_argument("--video", default=None, help="write the X-ray frames with overlays to this MP4")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None, help="progress bar on stderr")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_run)
