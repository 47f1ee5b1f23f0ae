"""Closed-loop runs on the simulator: plan, control, actuate, measure.

``run_episode`` is what ``autonav run`` calls. With ``perception="truth"`` the controller sees
the simulator's true robot position (full-state feedback, for debugging and for the MPC
issue); the X-ray loop plugs a detector and tracker in the same place.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autonav.control.arm import ArmLimits
from autonav.control.controller import Controller, ControlSettings, MPCSettings, floor_normal, make_controller
from autonav.control.robots import params_from_spec
from autonav.errors import CommandLimitError, InfeasibleRouteError, NoRouteError, SettingsError
from autonav.messages import Estimate, MagnetCommand, Route
from autonav.planning.centerline import CenterlineGraph, extract_centerline
from autonav.planning.route import plan_route
from autonav.sim.simulator import SimSettings, Simulator
from autonav.world import World

FloatArray = NDArray[np.float64]
STAGES = ("perception", "estimation", "planning", "control", "total")


@dataclass(frozen=True)
class RunSettings:
    """Settings of a closed-loop run.

    Attributes
    ----------
    goal : str or None
        Goal name (the world's first goal when None).
    controller : str
        "mpc", "nmpc" or "pursuit".
    seed : int
    max_time_s : float
    pps : float or None
        Control/imaging rate, pulses per second (the world's when None).
    start_jitter_mm, noise_mm_per_sqrt_s : float
        Randomness of the simulated rig.
    """

    goal: str | None = None
    controller: str = "mpc"
    seed: int = 0
    max_time_s: float = 120.0
    pps: float | None = None
    start_jitter_mm: float = 0.3
    noise_mm_per_sqrt_s: float = 0.02
    field_model: str = "cylinder"

    def __post_init__(self) -> None:
        if self.controller not in ("mpc", "nmpc", "pursuit"):
            raise SettingsError(f"unknown controller {self.controller!r} (mpc, nmpc, pursuit)")
        if self.max_time_s <= 0 or (self.pps is not None and not (0.5 <= self.pps <= 120)):
            raise SettingsError("max_time_s must be positive and pps in [0.5, 120]")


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
    frequency_hz: list[float] = field(default_factory=list)
    status: list[str] = field(default_factory=list)


def _no_route_summary(
    world: World, goal: str, rs: RunSettings, ctrl: Controller, perception: str, reason: str
) -> dict[str, Any]:
    """The summary of a run that cannot start: no feasible route (same keys as a real run)."""
    return {
        "world": world.id,
        "goal": goal,
        "controller": ctrl.name,
        "perception": perception,
        "seed": rs.seed,
        "success": False,
        "reason": f"no feasible route: {reason}",
        "time_to_goal_s": None,
        "path_length_mm": 0.0,
        "route_length_mm": None,
        "lateral_error_rms_mm": None,
        "lateral_error_max_mm": None,
        "lateral_error_3d_rms_mm": None,
        "wall_contact_s": 0.0,
        "clipped_commands": 0,
        "moves": None,
        "route_moves": None,
        "solver_failures": 0,
        "latency_ms": {k: _stats([]) for k in STAGES},
        "safety_events": [],
        "frames": 0,
        "_control_ms": [],
    }


def run_episode(
    world: World,
    settings: RunSettings | None = None,
    control: ControlSettings | None = None,
    mpc: MPCSettings | None = None,
    perception: str = "truth",
    on_frame: Callable[[dict[str, Any]], None] | None = None,
) -> tuple[dict[str, Any], RunLog]:
    """Run the robot to the goal on the simulator; returns the summary (``autonav run --json``) and the log."""
    rs = settings or RunSettings()
    if perception != "truth":
        raise SettingsError(f"perception {perception!r} is not available in this run (truth only)")
    goal = world.goal(rs.goal) if rs.goal else world.goals[0]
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
            goal_mm=goal.position_mm,
            goal_tolerance_mm=cs.goal_tolerance_mm,
            goal_plane_normal=tuple(float(x) for x in floor_normal(cs.magnet_offset_mm)),  # type: ignore[arg-type]
            max_time_s=rs.max_time_s,
        ),
    )
    timings: dict[str, list[float]] = {k: [] for k in STAGES}
    t0 = time.perf_counter()
    cl = centerline_for(world)
    state = sim.reset(seed=rs.seed)
    try:
        route = plan_route(cl, state.robot_position_mm, np.asarray(goal.position_mm), world.robot)
    except (InfeasibleRouteError, NoRouteError) as exc:
        return _no_route_summary(world, goal.name, rs, ctrl, perception, str(exc)), RunLog()
    timings["planning"].append(1e3 * (time.perf_counter() - t0))
    ctrl.reset()
    log = RunLog()
    lat2, lat3 = [], []
    clipped = 0
    solver_failures = 0
    safety: list[str] = []
    wall_contact_s = 0.0
    path_len = 0.0
    success = False
    reason = "time limit"
    prev = state.robot_position_mm
    while True:
        tf = time.perf_counter()
        # Perception: the truth (full-state feedback).
        tp = time.perf_counter()
        est = Estimate(state.time_s, state.robot_position_mm, np.zeros(3), np.zeros((3, 3)), True, "truth")
        timings["perception"].append(1e3 * (time.perf_counter() - tp))
        timings["estimation"].append(0.0)
        tc = time.perf_counter()
        out = ctrl(est, route, state.arm, state.time_s)
        timings["control"].append(1e3 * (time.perf_counter() - tc))
        if out.status.startswith("fallback"):
            solver_failures += 1
            safety.append(f"{state.time_s:.2f} s: {out.status}")
        bad = limits.violations(out.command)
        if bad:  # never reaches the arm: hold instead
            safety.append(f"{state.time_s:.2f} s: command refused ({'; '.join(bad)}), magnet held")
            cmd = MagnetCommand(state.arm.position_mm, state.arm.axis, 0.0, state.time_s)
            if limits.violations(cmd):
                raise CommandLimitError("the arm's own pose is outside the limits")
        else:
            cmd = out.command
        timings["total"].append(1e3 * (time.perf_counter() - tf))
        r = sim.step(cmd)
        clipped += len(r.clips)
        state = r.state
        wall_contact_s += r.contact_s
        path_len += float(np.linalg.norm(state.robot_position_mm - prev))
        prev = state.robot_position_mm
        l2, l3 = lateral_errors(route, state.robot_position_mm)
        lat2.append(l2)
        lat3.append(l3)
        log.t_s.append(state.time_s)
        log.truth_mm.append(state.robot_position_mm)
        log.estimate_mm.append(est.position_mm)
        log.frequency_hz.append(cmd.frequency_hz)
        log.status.append(out.status)
        if on_frame is not None:
            on_frame({"t_s": state.time_s, "position_mm": state.robot_position_mm})
        if r.terminated:
            success, reason = True, "goal reached"
            break
        if r.truncated:
            reason = f"goal not reached in {rs.max_time_s:g} s"
            break
    moves = getattr(ctrl, "move", None)
    summary = {
        "world": world.id,
        "goal": goal.name,
        "controller": ctrl.name if not hasattr(ctrl, "inner") else f"{ctrl.name}+{ctrl.inner.name}",  # type: ignore[attr-defined]
        "perception": perception,
        "seed": rs.seed,
        "success": success,
        "reason": reason,
        "time_to_goal_s": round(state.time_s, 4) if success else None,
        "path_length_mm": round(path_len, 3),
        "route_length_mm": round(route.length_mm, 3),
        "lateral_error_rms_mm": round(float(np.sqrt(np.mean(np.square(lat2)))), 4),
        "lateral_error_max_mm": round(float(np.max(lat2)), 4),
        "lateral_error_3d_rms_mm": round(float(np.sqrt(np.mean(np.square(lat3)))), 4),
        "wall_contact_s": round(wall_contact_s, 4),
        "clipped_commands": clipped,
        "moves": (moves + 1 if moves is not None else None),
        "route_moves": route.n_moves,
        "solver_failures": solver_failures,
        "latency_ms": {k: _stats(v) for k, v in timings.items()},
        "safety_events": safety,
        "frames": len(log.t_s),
        "final_position_mm": [round(float(x), 4) for x in state.robot_position_mm],
        "final_distance_to_goal_mm": round(
            float(np.linalg.norm(state.robot_position_mm - np.asarray(goal.position_mm))), 4
        ),
    }
    # Raw per-frame control times for benchmarks (not part of the JSON contract: underscored).
    summary["_control_ms"] = list(timings["control"])
    return summary, log
