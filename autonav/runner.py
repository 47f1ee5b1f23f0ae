"""Closed-loop runs on the simulator: X-ray frames, navigator, physics, sinks.

``run_episode`` is what ``autonav run`` calls. Each control period the simulated C-arm
renders a frame of the truth (at the world's pulse rate), the navigator turns it into a
command (perception -> tracking -> planning -> control -> supervisor), the command is
validated and sent to the simulated arm, and the physics advances. With
``perception="truth"`` the navigator gets the simulator's true position instead (debugging;
full-state feedback). Display and recording are sinks (:class:`RunSink`) handed in by the
caller; the run itself draws nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from autonav.control.arm import ArmLimits, CallbackSink
from autonav.control.controller import Controller, ControlSettings, MPCSettings, floor_normal, make_controller
from autonav.control.robots import params_from_spec
from autonav.errors import CalibrationError, InfeasibleRouteError, NoRouteError, SettingsError
from autonav.loop import STAGES, Navigator, NavStep, SafetyEvent, Supervisor, SupervisorSettings
from autonav.messages import Estimate, Frame, MagnetCommand, Route
from autonav.perception.calibrate import Calibration, find_fiducials
from autonav.perception.localize import make_localizer
from autonav.planning.centerline import CenterlineGraph, extract_centerline
from autonav.planning.route import plan_route
from autonav.sim.faults import FaultSettings
from autonav.sim.simulator import SimSettings, SimState, Simulator
from autonav.sim.xray import XRayCamera, XRaySettings, world_calibration
from autonav.world import World

FloatArray = NDArray[np.float64]
PERCEPTIONS = ("xray", "truth")


@dataclass(frozen=True)
class RunSettings:
    """Settings of a closed-loop run.

    Attributes
    ----------
    goal : str or None
        Goal name (the world's first goal when None), or several separated by commas, visited in
        turn (``"END,LEFT"``: the seed's left -> right -> left run).
    controller : str
        "mpc", "nmpc" or "pursuit".
    seed : int
    max_time_s : float
    pps : float or None
        Imaging (and control) rate, pulses per second (the world's when None).
    start_jitter_mm, noise_mm_per_sqrt_s : float
        Randomness of the simulated rig.
    perception : {"xray", "truth"}
        Simulated X-ray frames through the detector and tracker, or the true position.
    detector : {"learned", "classical"}
    mode : {"cine", "ds"}
        Display of the simulated C-arm.
    dose_photons_per_px : float
        Dose per pulse.
    lost_timeout_s : float
        The supervisor stops the magnet when the robot is unseen for longer, s.
    auto_calibrate : bool
        Calibrate image <-> twin from the fiducials in the first frame (else: the nominal map).
    faults : FaultSettings
    """

    goal: str | None = None
    controller: str = "mpc"
    seed: int = 0
    max_time_s: float = 120.0
    pps: float | None = None
    start_jitter_mm: float = 0.3
    noise_mm_per_sqrt_s: float = 0.02
    field_model: str = "cylinder"
    perception: str = "xray"
    detector: str = "learned"
    mode: str = "cine"
    dose_photons_per_px: float = 2000.0
    lost_timeout_s: float = 0.5
    auto_calibrate: bool = True
    faults: FaultSettings = field(default_factory=FaultSettings)

    def __post_init__(self) -> None:
        if self.controller not in ("mpc", "nmpc", "pursuit"):
            raise SettingsError(f"unknown controller {self.controller!r} (mpc, nmpc, pursuit)")
        if self.max_time_s <= 0 or (self.pps is not None and not (0.5 <= self.pps <= 120)):
            raise SettingsError("max_time_s must be positive and pps in [0.5, 120]")
        if self.perception not in PERCEPTIONS:
            raise SettingsError(f"unknown perception {self.perception!r} ({', '.join(PERCEPTIONS)})")
        if self.detector not in ("learned", "classical"):
            raise SettingsError(f"unknown detector {self.detector!r} (learned, classical)")
        if self.mode not in ("cine", "ds"):
            raise SettingsError(f"mode must be 'cine' or 'ds', got {self.mode!r}")
        if self.dose_photons_per_px <= 0:
            raise SettingsError("dose_photons_per_px must be positive")
        SupervisorSettings(self.lost_timeout_s)  # validates


@dataclass(frozen=True)
class FrameRecord:
    """One frame of a run, for sinks (display, recording, video).

    Attributes
    ----------
    step : NavStep
        What the navigator did (command, estimate, localization, timings).
    truth : SimState
        The simulator's state the frame showed.
    frame : Frame or None
        The X-ray frame (None when dropped or with truth perception).
    route : Route or None
    velocities_mm_s : dict
        The seed's three speeds: instantaneous, 1 s and 10 s averages, mm/s.
    """

    step: NavStep
    truth: SimState
    frame: Frame | None
    route: Route | None
    velocities_mm_s: dict[str, float]


class RunSink(Protocol):
    """Something that watches a run: the meshcat twin, a video writer, a progress bar."""

    def start(self, world: World, route: Route | None, calibration: Calibration) -> None: ...

    def frame(self, record: FrameRecord) -> None: ...

    def close(self, summary: dict[str, Any]) -> None: ...


_CL_CACHE: dict[int, tuple[World, CenterlineGraph]] = {}


def centerline_for(world: World) -> CenterlineGraph:
    """The world's centerline graph, extracted once per process."""
    hit = _CL_CACHE.get(id(world))
    if hit is not None and hit[0] is world:
        return hit[1]
    cl = extract_centerline(world.lumen)
    _CL_CACHE[id(world)] = (world, cl)
    return cl


def _stats(xs: list[float]) -> dict[str, float]:
    if not xs:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    a = np.asarray(xs)
    return {
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
    }


def lateral_errors(route: Route, p: FloatArray) -> tuple[float, float]:
    """Distance from ``p`` to the route: in the imaging (x-y) plane, and in 3-D, mm.

    The in-plane figure is what the twin shows under single-plane fluoroscopy (depth is not
    observable); the 3-D one includes where the robot rides on the floor of the channel.
    """
    P = route.points_mm
    seg_a, seg_b = P[:-1], P[1:]
    ab = seg_b - seg_a
    t = np.clip(np.einsum("ij,ij->i", p - seg_a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
    q = seg_a + t[:, None] * ab
    d3 = np.linalg.norm(q - p, axis=1)
    k = int(np.argmin(d3))
    d2 = np.linalg.norm((q[:, :2] - p[:2]), axis=1)
    return float(d2.min()), float(d3[k])


@dataclass
class RunLog:
    """Per-frame records of a run (for tests and figures)."""

    t_s: list[float] = field(default_factory=list)
    truth_mm: list[FloatArray] = field(default_factory=list)
    estimate_mm: list[FloatArray] = field(default_factory=list)
    estimate_valid: list[bool] = field(default_factory=list)
    frequency_hz: list[float] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    safety_hold: list[str | None] = field(default_factory=list)
    hidden: list[bool] = field(default_factory=list)
    velocities_mm_s: list[dict[str, float]] = field(default_factory=list)
    total_ms: list[float] = field(default_factory=list)


def _base_summary(world: World, goal: str, rs: RunSettings, ctrl: Controller) -> dict[str, Any]:
    return {
        "world": world.id,
        "goal": goal,
        "controller": ctrl.name if not hasattr(ctrl, "inner") else f"{ctrl.name}+{ctrl.inner.name}",  # type: ignore[attr-defined]
        "perception": rs.perception,
        "seed": rs.seed,
    }


def _no_route_summary(world: World, goal: str, rs: RunSettings, ctrl: Controller, reason: str) -> dict[str, Any]:
    """The summary of a run that cannot start: no feasible route (same keys as a real run)."""
    return {
        **_base_summary(world, goal, rs, ctrl),
        "success": False,
        "reason": f"no feasible route: {reason}",
        "time_to_goal_s": None,
        "path_length_mm": 0.0,
        "route_length_mm": None,
        "lateral_error_rms_mm": None,
        "lateral_error_max_mm": None,
        "lateral_error_3d_rms_mm": None,
        "wall_contact_s": 0.0,
        "wall_penetrations": 0,
        "clipped_commands": 0,
        "moves": None,
        "route_moves": None,
        "solver_failures": 0,
        "latency_ms": {k: _stats([]) for k in STAGES},
        "safety_events": [],
        "frames": 0,
        "twin_error_rms_mm": None,
        "dose": {"pulses": 0, "photons_per_px_per_pulse": rs.dose_photons_per_px, "photons_per_px_total": 0.0},
        "_control_ms": [],
    }


def _penetrates(world: World, p_mm: FloatArray, tol_mm: float = 0.05) -> bool:
    """Whether the robot's body crosses the lumen wall (checked independently of the simulator)."""
    geo = world.geometry
    inside = float(np.asarray(geo.sdf(p_mm[None]))[0]) > 0.0
    clearance = float(geo.wall_distance(p_mm[None])[0])
    return not inside or clearance < world.robot.radius_mm - tol_mm


def _offset_calibration(cal: Calibration, offset_mm: FloatArray) -> Calibration:
    """The calibration with the twin shifted by ``offset_mm`` (a calibration error)."""
    T = cal.T_image_twin @ np.array([[1.0, 0, offset_mm[0]], [0, 1.0, offset_mm[1]], [0, 0, 1.0]])
    return Calibration(T, cal.kind, cal.residual_rms_px, cal.tre_mm)


def run_episode(
    world: World,
    settings: RunSettings | None = None,
    control: ControlSettings | None = None,
    mpc: MPCSettings | None = None,
    perception: str | None = None,
    on_frame: Callable[[dict[str, Any]], None] | None = None,
    sinks: Sequence[RunSink] = (),
) -> tuple[dict[str, Any], RunLog]:
    """Run the robot to the goal on the simulator; returns the summary (``autonav run --json``) and the log.

    ``perception`` overrides ``settings.perception`` ("xray" or "truth"). Ctrl-C (KeyboardInterrupt)
    stops the magnet first, closes the sinks (a recording is saved) and returns the summary with
    reason "interrupted".
    """
    rs = settings or RunSettings()
    if perception is not None and perception != rs.perception:
        rs = RunSettings(**{**rs.__dict__, "perception": perception})
    fs = rs.faults
    goals = [world.goal(n.strip()) for n in rs.goal.split(",")] if rs.goal else [world.goals[0]]
    goal = goals[-1]
    goal_label = ",".join(g.name for g in goals)
    pps = rs.pps or world.imaging.pulse_rate_pps
    period = 1.0 / pps
    cs = control or ControlSettings(period_s=period)
    if abs(cs.period_s - period) > 1e-12:
        cs = ControlSettings(**{**cs.__dict__, "period_s": period})
    robot = params_from_spec(world.robot, world.fluid.viscosity_Pa_s)
    limits = ArmLimits.from_world(world)
    ctrl: Controller = make_controller(rs.controller, robot, limits, world.magnet.moment_A_m2, cs, mpc)
    sim = Simulator(
        world,
        SimSettings(
            step_s=period,
            dt_s=min(1.0 / 60.0, period),
            field_model=rs.field_model,
            start_jitter_mm=rs.start_jitter_mm,
            noise_mm_per_sqrt_s=rs.noise_mm_per_sqrt_s,
            goal_mm=goal.position_mm if len(goals) == 1 else None,  # several goals: the runner checks them
            goal_tolerance_mm=cs.goal_tolerance_mm,
            goal_plane_normal=tuple(float(x) for x in floor_normal(cs.magnet_offset_mm)),  # type: ignore[arg-type]
            max_time_s=rs.max_time_s,
        ),
    )
    cl = centerline_for(world)
    state = sim.reset(seed=rs.seed)
    # Feasibility first: a run that cannot succeed is refused before anything moves.
    try:
        frm = state.robot_position_mm
        for g in goals:
            plan_route(cl, frm, np.asarray(g.position_mm), world.robot)
            frm = np.asarray(g.position_mm)
    except (InfeasibleRouteError, NoRouteError) as exc:
        return _no_route_summary(world, goal_label, rs, ctrl, str(exc)), RunLog()
    frng = np.random.default_rng([rs.seed, 0xFA017])
    cam: XRayCamera | None = None
    cal = world_calibration(world)
    localizer = None
    xray = rs.perception == "xray"
    if xray:
        cam = XRayCamera(
            world, XRaySettings(dose_photons_per_px=rs.dose_photons_per_px, mode=rs.mode, pps=pps), seed=rs.seed
        )
        if rs.auto_calibrate:
            # The seed's workflow: fiducials in the first image, before the robot moves (no robot drawn:
            # the C-arm image of the phantom taken at set-up).
            first = cam.render(-period, -1, None, state.robot_heading)
            mm = np.array([f.position_mm for f in world.fiducials])
            dia = np.array([f.diameter_mm for f in world.fiducials])
            if len(mm) < 2:
                raise CalibrationError(f"world {world.id} has {len(mm)} fiducial(s): automatic calibration needs 2")
            cal, _ = find_fiducials(first.image, mm, dia, prior=world_calibration(world))
            cam.reset(seed=rs.seed)  # the run's clip starts afresh, as if the set-up image had not been taken
        if fs.calib_mm > 0:
            th = frng.uniform(0, 2 * math.pi)
            cal = _offset_calibration(cal, fs.calib_mm * np.array([math.cos(th), math.sin(th)]))
        localizer = make_localizer(world, cal, rs.detector)
    supervisor = Supervisor(limits, SupervisorSettings(rs.lost_timeout_s))
    nav = Navigator(cl, world.robot, ctrl, supervisor, np.asarray(goals[0].position_mm), localizer)
    leg = 0
    legs: list[dict[str, Any]] = []
    normal = floor_normal(cs.magnet_offset_mm)
    timings: dict[str, list[float]] = {k: [] for k in STAGES}
    # The navigator plans on its first frame, from its first estimate (not from the truth).
    for s in sinks:
        s.start(world, nav.route, cal)
    log = RunLog()
    lat2, lat3 = [], []
    twin_err: list[float] = []
    clipped = 0
    penetrations = 0
    wall_contact_s = 0.0
    path_len = 0.0
    success = False
    reason = "time limit"
    prev = state.robot_position_mm
    prev_image: Frame | None = None
    applied = sim.state.arm
    applied_cmd = MagnetCommand(applied.position_mm, applied.axis, 0.0, 0.0)
    pulses = 0
    delivered: list[MagnetCommand] = [applied_cmd]  # what the validating sink handed to the arm
    arm_sink = CallbackSink(limits, lambda c: delivered.__setitem__(0, c))
    k = 0
    try:
        while True:
            t = state.time_s
            hidden = fs.hide_s > 0 and fs.hide_at_s <= t < fs.hide_at_s + fs.hide_s
            frame: Frame | None = None
            truth_est: Estimate | None = None
            if cam is not None:
                clutter = None
                if fs.false_positive and frng.random() < fs.false_positive:
                    lo, hi = world.lumen.mesh.bounds
                    clutter = np.array([[frng.uniform(lo[0], hi[0]), frng.uniform(lo[1], hi[1])]])
                frame = cam.render(
                    t,
                    k,
                    None if hidden else state.robot_position_mm,
                    state.robot_heading,
                    state.arm.position_mm,
                    clutter,
                )
                pulses += 1
                if fs.frozen and prev_image is not None and frng.random() < fs.frozen:
                    frame = Frame(prev_image.image, t, k, prev_image.pulse, prev_image.truth_center_px)
                if fs.drop and frng.random() < fs.drop:
                    frame = None
                if frame is not None:
                    prev_image = frame
            else:
                truth_est = Estimate(t, state.robot_position_mm, np.zeros(3), np.zeros((3, 3)), True, "truth")
            step = nav.step(t, state.arm, frame, truth_est)
            spike = fs.spike_ms > 0 and frng.random() < fs.spike_rate
            for key in STAGES:
                timings[key].append(step.timings_ms[key] + (fs.spike_ms if spike and key == "total" else 0.0))
            arm_sink.send(step.command)  # validated again at the sink
            cmd = delivered[0]
            if spike and step.safety_hold is None:
                # The command arrives late: the arm keeps the previous one for this period
                # (a safety hold is never delayed).
                cmd = applied_cmd
            applied_cmd = cmd
            if step.estimate.valid:  # the estimate against the truth the frame showed
                twin_err.append(float(np.linalg.norm(step.estimate.position_mm[:2] - state.robot_position_mm[:2])))
            r = sim.step(cmd)
            clipped += len(r.clips)
            state = r.state
            penetrations += int(_penetrates(world, state.robot_position_mm))
            wall_contact_s += r.contact_s
            path_len += float(np.linalg.norm(state.robot_position_mm - prev))
            prev = state.robot_position_mm
            if nav.route is not None:
                l2, l3 = lateral_errors(nav.route, state.robot_position_mm)
                lat2.append(l2)
                lat3.append(l3)
            vel = localizer.tracker.velocities() if localizer is not None else {}
            log.t_s.append(state.time_s)
            log.truth_mm.append(state.robot_position_mm)
            log.estimate_mm.append(step.estimate.position_mm)
            log.estimate_valid.append(step.estimate.valid)
            log.frequency_hz.append(cmd.frequency_hz)
            log.status.append(step.status)
            log.safety_hold.append(step.safety_hold)
            log.hidden.append(hidden)
            log.velocities_mm_s.append(vel)
            log.total_ms.append(step.timings_ms["total"])
            rec = FrameRecord(step, state, frame, nav.route, vel)
            for s in sinks:
                s.frame(rec)
            if on_frame is not None:
                on_frame({"t_s": state.time_s, "position_mm": state.robot_position_mm, "max_time_s": rs.max_time_s})
            k += 1
            if len(goals) > 1:
                e = state.robot_position_mm - np.asarray(goals[leg].position_mm)
                e = e - float(e @ normal) * normal
                if float(np.linalg.norm(e)) <= cs.goal_tolerance_mm:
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
                reason = f"goal not reached in {rs.max_time_s:g} s"
                if supervisor.stopped_reason:
                    reason += f" (magnet stopped: {supervisor.stopped_reason})"
                break
    except KeyboardInterrupt:
        # Stop the magnet first: a hold command to the arm, then report.
        hold = supervisor.hold(state.arm, state.time_s)
        arm_sink.send(hold)
        state = sim.step(hold).state
        supervisor.events.append(SafetyEvent(state.time_s, "stop", "interrupted (Ctrl-C)"))
        reason = "interrupted"
    route = nav.route
    moves = nav.moves
    solver_failures = sum(1 for s in log.status if "solver fault" in s or s.startswith("fallback"))
    summary = {
        **_base_summary(world, goal_label, rs, ctrl),
        "success": success,
        "reason": reason,
        "time_to_goal_s": round(state.time_s, 4) if success else None,
        "path_length_mm": round(path_len, 3),
        "route_length_mm": round(route.length_mm, 3) if route is not None else None,
        "lateral_error_rms_mm": round(float(np.sqrt(np.mean(np.square(lat2)))), 4) if lat2 else None,
        "lateral_error_max_mm": round(float(np.max(lat2)), 4) if lat2 else None,
        "lateral_error_3d_rms_mm": round(float(np.sqrt(np.mean(np.square(lat3)))), 4) if lat3 else None,
        "wall_contact_s": round(wall_contact_s, 4),
        "wall_penetrations": penetrations,
        "clipped_commands": clipped,
        "moves": moves + 1 if moves is not None else None,
        "route_moves": route.n_moves if route is not None else None,
        "replans": nav.replans,
        "solver_failures": solver_failures,
        "latency_ms": {k_: _stats(v) for k_, v in timings.items()},
        "safety_events": [str(e) for e in supervisor.events],
        "frames": len(log.t_s),
        "twin_error_rms_mm": round(float(np.sqrt(np.mean(np.square(twin_err)))), 4) if twin_err else None,
        "dose": {
            "pulses": pulses,
            "photons_per_px_per_pulse": rs.dose_photons_per_px,
            "photons_per_px_total": round(pulses * rs.dose_photons_per_px, 1),
        },
        "final_position_mm": [round(float(x), 4) for x in state.robot_position_mm],
        "final_distance_to_goal_mm": round(
            float(np.linalg.norm(state.robot_position_mm - np.asarray(goal.position_mm))), 4
        ),
    }
    if len(goals) > 1:
        summary["legs"] = legs
    if xray:
        summary["detector"] = rs.detector
        summary["mode"] = rs.mode
        summary["calibration"] = {"kind": cal.kind, "tre_mm": round(cal.tre_mm, 4)}
    if fs.any:
        summary["faults"] = fs.to_json()
    # Raw per-frame control times for benchmarks (not part of the JSON contract: underscored).
    summary["_control_ms"] = list(timings["control"])
    summary["_total_ms"] = list(timings["total"])
    for s in sinks:
        s.close(summary)
    return summary, log
