"""Run a built episode: frames -> navigator -> validated command -> simulator, with sinks, a clock and an operator.

Each control period the simulated C-arm renders a frame of the truth (at the world's pulse
rate), faults are applied, the navigator turns it (and the operator's latest input, when
there is an operator) into a command, the command is validated again at the arm's sink and
the physics advances. The clock paces the loop: :class:`SimulatedClock` runs as fast as the
machine can, :class:`RealTimeClock` keeps simulated time with the wall clock (a person at
the controls). Ctrl-C stops the magnet first, closes the sinks and returns the result with
reason "interrupted".
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from autonav import __version__
from autonav.control.arm import CallbackSink
from autonav.control.reference import plane_distance
from autonav.episode import metrics as mt
from autonav.episode.builder import Episode
from autonav.episode.result import EpisodeResult
from autonav.loop import NavStep, SafetyEvent
from autonav.messages import Estimate, Frame, MagnetCommand, OperatorInput, Route
from autonav.perception.calibrate import Calibration
from autonav.sim.simulator import SimState
from autonav.world import World


@dataclass(frozen=True)
class FrameRecord:
    """One frame of a run, for sinks (display, recording, video).

    Attributes
    ----------
    step : NavStep
        What the navigator did (command, estimate, localization, timings).
    truth : SimState
        The simulator's state after the step.
    frame : Frame or None
        The X-ray frame (None when dropped or with truth perception).
    route : Route or None
    velocities_mm_s : dict
        The seed's three speeds: instantaneous, 1 s and 10 s averages, mm/s.
    frame_truth : SimState or None
        The state the frame showed (at ``step.time_s``): what overlays and the twin's truth
        marker draw, so they agree with the image and the estimate of that frame.
    """

    step: NavStep
    truth: SimState
    frame: Frame | None
    route: Route | None
    velocities_mm_s: dict[str, float]
    frame_truth: SimState | None = None


class RunSink(Protocol):
    """Something that watches a run: the meshcat twin, a video writer, a progress bar."""

    def start(self, world: World, route: Route | None, calibration: Calibration) -> None: ...

    def frame(self, record: FrameRecord) -> None: ...

    def close(self, summary: dict[str, Any]) -> None: ...


class Clock(Protocol):
    """Paces the loop: returns once the wall clock may show simulated time ``t_s``."""

    def wait_until(self, t_s: float) -> None: ...


class SimulatedClock:
    """No pacing: simulated time runs as fast as the machine computes it."""

    def wait_until(self, t_s: float) -> None:
        return None


class RealTimeClock:
    """Simulated time kept with the wall clock from the first call (for a person at the controls).

    :meth:`stop` ends any wait at once (the pacing wait is the clock's purpose; it blocks on
    an event, so another thread can cut it short).
    """

    def __init__(self, speed: float = 1.0) -> None:
        self.speed = float(speed)
        self._t0: float | None = None
        self._stop = threading.Event()

    def wait_until(self, t_s: float) -> None:
        now = time.monotonic()
        if self._t0 is None:
            self._t0 = now - t_s / self.speed
        delay = self._t0 + t_s / self.speed - now
        if delay > 0:
            self._stop.wait(delay)

    def stop(self) -> None:
        self._stop.set()


class OperatorSource(Protocol):
    """A person's latest command, polled once per frame (None: no input)."""

    def poll(self, t_s: float) -> OperatorInput | None: ...


def run_loop(
    ep: Episode,
    *,
    clock: Clock | None = None,
    operator: OperatorSource | None = None,
    sinks: Sequence[RunSink] = (),
    on_frame: Callable[[dict[str, Any]], None] | None = None,
) -> tuple[EpisodeResult, mt.RunLog]:
    """Run ``ep`` until the goal, the time limit or Ctrl-C; returns the result and the per-frame log."""
    clk = clock or SimulatedClock()
    spec, w, sim, nav, supervisor = ep.spec, ep.world, ep.sim, ep.navigator, ep.supervisor
    state = ep.state
    log = mt.RunLog()
    if ep.infeasible is not None:
        return summarize(ep, log, state, False, f"no feasible route: {ep.infeasible}", 0, []), log
    goals, goal = ep.goals, ep.goals[-1]
    cam, faults = ep.camera, ep.faults
    contact = ep.assets.contact_model(ep.control_settings.magnet_offset_mm)
    leg_normals = [contact.at(np.asarray(g.position_mm, float)).support_normal for g in goals]
    tol = ep.control_settings.goal_tolerance_mm
    for s in sinks:
        s.start(w, nav.route, ep.calibration)
    # A sink that fails (a display server gone, a full disk) is dropped and named in the result;
    # it never stops the loop, so the magnet stays under control.
    active = list(sinks)
    sink_errors: list[str] = []
    success, reason = False, "time limit"
    applied = state.arm
    applied_cmd = MagnetCommand(applied.position_mm, applied.axis, 0.0, 0.0)
    delivered: list[MagnetCommand] = [applied_cmd]  # what the validating sink handed to the arm
    arm_sink = CallbackSink(ep.limits, lambda c: delivered.__setitem__(0, c))
    legs: list[dict[str, Any]] = []
    pulses, leg, k = 0, 0, 0
    bounds = w.lumen.mesh.bounds
    up = -np.asarray(sim.settings.gravity, float)
    branches = ep.assets.branch_index
    geo, radius = w.geometry, w.robot.radius_mm
    try:
        while True:
            t = state.time_s
            clk.wait_until(t)
            hidden = faults.hidden(t)
            frame: Frame | None = None
            truth_est: Estimate | None = None
            if cam is not None:
                clutter = faults.clutter_mm(bounds)
                img = cam.render(
                    t,
                    k,
                    None if hidden else state.robot_position_mm,
                    state.robot_heading,
                    state.arm.position_mm,
                    clutter,
                )
                pulses += 1
                frame = faults.deliver(img, t, k)
                if frame is not None and ep.lateral_camera is not None and ep.lateral is not None:
                    # Biplane: the lateral C-arm's pulse of the same moment, in its turned world.
                    turn = ep.lateral.to_lateral
                    lat = ep.lateral_camera.render(
                        t,
                        k,
                        None if hidden else turn(state.robot_position_mm),
                        turn(state.robot_heading),
                        turn(state.arm.position_mm),
                    )
                    pulses += 1
                    frame = dataclasses.replace(frame, lateral=lat)
            else:
                truth_est = Estimate(t, state.robot_position_mm, np.zeros(3), np.zeros((3, 3)), True, "truth")
            op = operator.poll(t) if operator is not None else None
            step = nav.step(t, state.arm, frame, truth_est, operator=op)
            spike = faults.spike()
            for key in mt.STAGES:
                log.timings_ms[key].append(
                    step.timings_ms[key] + (faults.s.spike_ms if spike and key == "total" else 0.0)
                )
            arm_sink.send(step.command)  # validated again at the sink
            cmd = delivered[0]
            log.beyond_limits.append(len(ep.limits.violations(cmd)))  # independent of the sinks' own checks
            if spike and step.safety_hold is None:
                # The command arrives late: the arm keeps the previous one for this period
                # (a safety hold is never delayed).
                cmd = applied_cmd
            applied_cmd = cmd
            if step.estimate.valid:  # the estimate against the truth the frame showed
                e_mm = step.estimate.position_mm - state.robot_position_mm
                log.twin_error_mm.append(float(np.linalg.norm(e_mm[:2])))
                log.twin_depth_error_mm.append(abs(float(e_mm[2])))
                b_true = branches.branch_of(state.robot_position_mm)
                if b_true is not None:  # inside a junction's sphere either branch is right
                    log.branch_match.append(branches.agrees(step.estimate.position_mm, b_true))
            shown = state  # what the frame showed, before the physics advances
            r = sim.step(cmd)
            state = r.state
            log.clips.append(len(r.clips))
            log.penetrated.append(mt.penetrates(geo, radius, state.robot_position_mm))
            log.contact_s.append(r.contact_s)
            log.floor_contact.append(mt.is_floor(state.wall_normal, up))
            if nav.route is not None:
                log.lateral_mm.append(mt.lateral_errors(nav.route, state.robot_position_mm))
            vel = nav.estimator.velocities() if nav.estimator is not None else {}
            log.t_s.append(state.time_s)
            log.truth_mm.append(state.robot_position_mm)
            log.estimate_mm.append(step.estimate.position_mm)
            log.estimate_valid.append(step.estimate.valid)
            log.frequency_hz.append(cmd.frequency_hz)
            log.status.append(step.status)
            log.control_status.append(step.control_status)
            log.safety_hold.append(step.safety_hold)
            log.last_seen_s.append(step.last_seen_s)
            log.frame_t_s.append(t)
            log.hidden.append(hidden)
            log.velocities_mm_s.append(vel)
            log.total_ms.append(step.timings_ms["total"])
            rec = FrameRecord(step, state, frame, nav.route, vel, shown)
            for s in list(active):
                try:
                    s.frame(rec)
                except Exception as exc:  # noqa: BLE001 - any sink failure: drop the sink, keep control
                    active.remove(s)
                    sink_errors.append(_sink_error(s, state.time_s, exc))
            if on_frame is not None:
                on_frame(
                    {
                        "t_s": state.time_s,
                        "position_mm": state.robot_position_mm,
                        "max_time_s": spec.max_time_s,
                        **_progress(nav.route, state.robot_position_mm, leg, len(goals)),
                    }
                )
            k += 1
            if len(goals) > 1:
                e = state.robot_position_mm - np.asarray(goals[leg].position_mm)
                if plane_distance(e, leg_normals[leg]) <= tol:
                    legs.append({"goal": goals[leg].name, "time_s": round(state.time_s, 4)})
                    leg += 1
                    if leg == len(goals):
                        success, reason = True, "goal reached"
                        break
                    nav.set_goal(np.asarray(goals[leg].position_mm))
            if r.terminated:
                legs.append({"goal": goal.name, "time_s": round(state.time_s, 4)})
                success, reason = True, "goal reached"
                break
            if r.truncated:
                reason = f"goal not reached in {spec.max_time_s:g} s"
                if supervisor.stopped_reason:
                    reason += f" (magnet stopped: {supervisor.stopped_reason})"
                break
    except KeyboardInterrupt as exc:
        # Stop the magnet first: a hold command to the arm, then report.
        hold = supervisor.hold(state.arm, state.time_s)
        arm_sink.send(hold)
        state = sim.step(hold).state
        by = getattr(exc, "signal_name", "SIGINT")
        supervisor.events.append(
            SafetyEvent(state.time_s, "stop", f"interrupted ({'Ctrl-C' if by == 'SIGINT' else by})")
        )
        reason = "interrupted"
    result = summarize(ep, log, state, success, reason, pulses, legs)
    summary = result.to_json()
    for s in sinks:
        try:
            s.close(summary)
        except Exception as exc:  # noqa: BLE001 - the others still write their files
            sink_errors.append(_sink_error(s, state.time_s, exc))
    if sink_errors:
        result = dataclasses.replace(result, sink_errors=sink_errors)
    return result, log


def _progress(route: Route | None, p_mm: Any, leg: int, legs: int) -> dict[str, Any]:
    """How far along the route the robot is (for a progress display): mm along, route length, leg."""
    if route is None or route.length_mm <= 0:
        return {"leg": leg, "legs": legs, "along_mm": None, "route_length_mm": None}
    k, _ = route.closest(np.asarray(p_mm, float))
    return {
        "leg": leg,
        "legs": legs,
        "along_mm": float(route.arc_length_mm[k]),
        "route_length_mm": float(route.length_mm),
    }


def _sink_error(sink: object, t_s: float, exc: BaseException) -> str:
    why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return f"{t_s:.2f} s: {type(sink).__name__} stopped: {why}"


def summarize(
    ep: Episode, log: mt.RunLog, state: SimState, success: bool, reason: str, pulses: int, legs: list[dict[str, Any]]
) -> EpisodeResult:
    """The episode's result from what the loop recorded (every figure a pure function of the log)."""
    spec, nav = ep.spec, ep.navigator
    route = nav.route
    moves = nav.moves
    goal = ep.goals[-1]
    lat2 = [a for a, _ in log.lateral_mm]
    lat3 = [b for _, b in log.lateral_mm]
    xray = spec.perception.kind == "xray"
    floor_s, side_s = mt.contact_split_s(log.contact_s, log.floor_contact)
    n = min(len(log.frame_t_s), len(log.last_seen_s), len(log.frequency_hz))  # an interrupt may cut a frame short
    n_lost, n_missed, lost_delay = mt.lost_stops(
        log.frame_t_s[:n], log.last_seen_s[:n], log.frequency_hz[:n], spec.safety.lost_timeout_s
    )
    return EpisodeResult(
        world=ep.world.id,
        goal=ep.goal_label,
        controller=nav.control.name,
        perception=spec.perception.kind,
        seed=spec.seed,
        success=success,
        reason=reason,
        time_to_goal_s=round(state.time_s, 4) if success else None,
        path_length_mm=round(mt.path_length_mm(ep.state.robot_position_mm, log.truth_mm), 3),
        route_length_mm=round(route.length_mm, 3) if route is not None else None,
        lateral_error_rms_mm=mt.rms(lat2),
        lateral_error_max_mm=round(float(np.max(lat2)), 4) if lat2 else None,
        lateral_error_3d_rms_mm=mt.rms(lat3),
        wall_contact_s=round(float(sum(log.contact_s)), 4),
        floor_contact_s=floor_s,
        side_wall_contact_s=side_s,
        wall_penetrations=int(sum(log.penetrated)),
        clipped_commands=int(sum(log.clips)),
        commands_beyond_limits=int(sum(1 for b in log.beyond_limits if b)),
        lost_stops=n_lost,
        lost_stops_missed=n_missed,
        lost_stop_delay_max_s=None if lost_delay is None else round(lost_delay, 4),
        frame_period_s=round(ep.period_s, 6),
        moves=moves + 1 if moves is not None else None,
        route_moves=route.n_moves if route is not None else None,
        replans=nav.replans,
        solver_failures=mt.solver_failures(log.control_status),
        latency_ms={k: mt.stats(v) for k, v in log.timings_ms.items()},
        safety_events=[str(e) for e in nav.supervisor.events],
        frames=len(log.t_s),
        twin_error_rms_mm=mt.rms(log.twin_error_mm),
        twin_error_inplane_rms_mm=mt.rms(log.twin_error_mm),
        twin_error_depth_rms_mm=mt.rms(log.twin_depth_error_mm),
        branch_assignment_accuracy=(round(float(np.mean(log.branch_match)), 4) if log.branch_match else None),
        dose=mt.dose(pulses, spec.perception.dose_photons_per_px),
        final_position_mm=[round(float(x), 4) for x in state.robot_position_mm],
        final_distance_to_goal_mm=round(
            float(np.linalg.norm(state.robot_position_mm - np.asarray(goal.position_mm))), 4
        ),
        episode_id=spec.id,
        legs=legs if len(ep.goals) > 1 else None,
        detector=spec.perception.detector if xray else None,
        mode=spec.perception.mode if xray else None,
        calibration={"kind": ep.calibration.kind, "tre_mm": round(ep.calibration.tre_mm, 4)} if xray else None,
        faults=spec.faults.to_json() if spec.faults.any else None,
        settings={
            "pps": round(1.0 / ep.period_s, 6),
            "max_time_s": spec.max_time_s,
            "dose_photons_per_px": spec.perception.dose_photons_per_px if xray else None,
            "lost_timeout_s": spec.safety.lost_timeout_s,
            "faults": spec.faults.to_json(),
            "controller": nav.control.name,
            "perception": spec.perception.kind,
            "detector": spec.perception.detector if xray else None,
            "mode": spec.perception.mode if xray else None,
            "planes": spec.perception.planes if xray else None,
            "magnet_offset_mm": [round(float(v), 3) for v in ep.control_settings.magnet_offset_mm],
            "magnet_placement": "above" if float(ep.control_settings.magnet_offset_mm[2]) > 0 else "below",
            "depth": spec.estimator.depth if xray else None,
            "seed": spec.seed,
        },
        version=__version__,
        control_ms=list(log.timings_ms["control"]),
        total_ms=list(log.timings_ms["total"]),
    )
