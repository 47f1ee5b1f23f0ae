"""One benchmark problem run: a world and a task -> a record of metrics scored against the truth.

A *unit* is what an executor runs at once: the centerline and plan problems of one world
(they share the world's centerline), or one closed-loop problem. :func:`run_unit` never
raises for a problem: a refusal by autonav (a named :class:`~autonav.errors.AutonavError`)
is a result and is scored (a valid mesh refused is wrong; an infeasible goal refused is
right); any other exception is recorded with status ``"error"``, a run past its wall-clock
limit with ``"timeout"``. Units: mm, s; ``*_rel`` figures are in local lumen radii.
"""

from __future__ import annotations

import ctypes
import math
import os
import socket
import threading
import time
import traceback
from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from autonav.bench.families import ensure_world, read_truth
from autonav.control.actuation import ActuationMap
from autonav.control.arm import ArmLimits
from autonav.control.robots import params_from_spec
from autonav.control.settings import ControlSettings
from autonav.episode.assets import WorldAssets
from autonav.errors import AutonavError, InfeasibleRouteError, RunTimeout
from autonav.planning.compare import score_against_pieces
from autonav.planning.route import RouteSettings, plan_route
from autonav.runner import RunSettings, run_episode
from autonav.sim.faults import FaultSettings
from autonav.world import World, load_world

# The fixed columns of a record (``runs`` table and ``runs.csv``); metrics go in their own columns too.
RECORD_KEYS = (
    "problem_id",
    "world_key",
    "world_id",
    "family",
    "stratum",
    "task",
    "goal",
    "controller",
    "perception",
    "faults",
    "seed",
    "status",
    "ok",
    "outcome",
    "seconds",
    "peak_mem_mb",
    "error",
    "worker",
)
METRICS = {
    "centerline": (
        "topology_right",
        "ends_found",
        "ends_true",
        "junctions_found",
        "junctions_true",
        "loops_found",
        "loops_true",
        "mean_dev_rel",
        "max_dev_rel",
        "mean_dev_mm",
        "max_dev_mm",
        "radius_err_rel",
        "coverage",
        "load_s",
        "centerline_s",
    ),
    "plan": (
        "expected",
        "found",
        "length_mm",
        "true_length_mm",
        "length_ratio",
        "min_clearance_mm",
        "min_wall_clearance_mm",
        "moves",
        "true_moves",
        "robot_diameter_mm",
        "max_robot_diameter_mm",
    ),
    "loop": (
        "success",
        "reason",
        "time_to_goal_s",
        "t_opt_s",
        "barn_score",
        "spl",
        "path_ratio",
        "route_length_mm",
        "lateral_error_rms_mm",
        "lateral_error_max_mm",
        "twin_error_rms_mm",
        "wall_contact_s",
        "wall_penetrations",
        "clipped_commands",
        "solver_failures",
        "safety_stops",
        "commands_beyond_limits",
        "lost_stops",
        "lost_stops_missed",
        "lost_stop_delay_max_s",
        "frame_period_s",
        "replans",
        "control_p50_ms",
        "control_p99_ms",
        "step_p50_ms",
        "step_p99_ms",
        "frames",
        "sim_time_s",
        "final_distance_mm",
    ),
}
METRIC_KEYS = tuple(dict.fromkeys(k for ks in METRICS.values() for k in ks))
PROGRESS_KEYS = ("t_s", "x_mm", "y_mm", "z_mm", "frequency_hz", "step_ms")
PROGRESS_PERIOD_S = 0.5  # time series sample period kept per loop run

_WORLD_CACHE: OrderedDict[str, World] = OrderedDict()
_CACHE_SIZE = 4  # worlds kept per worker (their assets: centerline, SDF)


# ----------------------------------------------------------------------------- limits and memory


class Deadline:
    """A wall-clock limit that code can check at safe points (``check()`` raises once it has passed)."""

    def __init__(self, seconds: float | None) -> None:
        self.seconds = seconds
        self.at = time.monotonic() + seconds if seconds else math.inf

    def check(self, *_: object) -> None:
        if time.monotonic() > self.at:
            raise RunTimeout(f"past the {self.seconds:g} s limit")


@contextmanager
def deadline(seconds: float | None, grace_s: float = 0.0) -> Iterator[Deadline]:
    """A :class:`Deadline` for the block; and a backstop that raises :class:`~autonav.errors.RunTimeout`
    in this thread ``grace_s`` after it, for code that never checks.

    The backstop works in any thread (executors run problems in worker threads, where signals
    cannot reach): the exception is set asynchronously and raised at the next Python bytecode.
    Code with a natural safe point (the closed loop's frames) checks the deadline there and is
    given a grace, so the asynchronous exception is the exception, not the rule.
    """
    dl = Deadline(seconds)
    if not seconds or not math.isfinite(seconds):
        yield dl
        return
    tid = threading.get_ident()
    lock = threading.Lock()
    state = {"done": False, "fired": False}

    def fire() -> None:
        with lock:
            if not state["done"]:
                state["fired"] = True
                ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(tid), ctypes.py_object(RunTimeout))

    timer = threading.Timer(seconds + grace_s, fire)
    timer.daemon = True
    timer.start()
    try:
        yield dl
    finally:
        with lock:
            state["done"] = True
            timer.cancel()
            if state["fired"]:  # fired but maybe not raised yet: clear it so it cannot escape later
                ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(tid), None)


def _reset_peak() -> float:
    """Reset the process's peak resident memory (Linux) and return the current RSS, MB."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass
    return _status_mb("VmRSS")


def _status_mb(key: str) -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


# ----------------------------------------------------------------------------- worlds


def _load(folder: Path, fresh: bool) -> World:
    key = str(folder)
    if not fresh and key in _WORLD_CACHE:
        _WORLD_CACHE.move_to_end(key)
        return _WORLD_CACHE[key]
    w = load_world(folder / "world.toml")
    _WORLD_CACHE[key] = w
    while len(_WORLD_CACHE) > _CACHE_SIZE:
        _WORLD_CACHE.popitem(last=False)
    return w


def _goal_truth(truth: Mapping[str, Any], goal: str) -> Mapping[str, Any]:
    return truth["goals"].get(goal, {})  # type: ignore[no-any-return]


def _expected(robot_d: float, margin: float, d_max: float, pitch: float) -> str:
    """feasible / infeasible from the truth, or borderline when within the voxel pitch of the limit."""
    need = robot_d + 2 * margin
    if abs(need - d_max) <= pitch:
        return "borderline"
    return "feasible" if need < d_max else "infeasible"


# ----------------------------------------------------------------------------- tasks


def _centerline(world: World, truth: Mapping[str, Any], load_s: float) -> tuple[bool, str, dict[str, Any]]:
    t0 = time.perf_counter()
    # The world was loaded afresh for this problem, so this builds the geometry (voxels, SDF) and the
    # centerline from the mesh, and keeps them on the world for the plan problems that follow.
    assets = WorldAssets.of(world)
    cl_s = time.perf_counter() - t0
    cl = assets.centerline
    sc = score_against_pieces(cl, world.truth_centerline, junction_zone="overlap")
    g = nx.Graph(cl.graph)
    loops = cl.graph.number_of_edges() - g.number_of_nodes() + nx.number_connected_components(g)
    m = {
        "ends_found": len(cl.endpoints),
        "ends_true": truth["ends"],
        "junctions_found": len(cl.junctions),
        "junctions_true": truth["junctions"],
        "loops_found": int(loops),
        "loops_true": truth["loops"],
        "mean_dev_rel": sc.mean_dev_rel,
        "max_dev_rel": sc.max_dev_rel,
        "mean_dev_mm": sc.mean_dev_mm,
        "max_dev_mm": sc.max_dev_mm,
        "radius_err_rel": sc.median_radius_err_rel,
        "coverage": sc.coverage,
        "load_s": round(load_s, 4),
        "centerline_s": round(cl_s, 4),
    }
    topo = (m["ends_found"], m["junctions_found"], m["loops_found"]) == (
        truth["ends"],
        truth["junctions"],
        truth["loops"],
    )
    m["topology_right"] = topo
    # Right: the topology, within one local radius everywhere outside the junctions' overlap zones,
    # and (almost) all of the true centerline covered.
    ok = bool(topo and sc.max_dev_rel <= 1.0 and sc.coverage >= 0.95)
    why = "right" if ok else ("wrong topology" if not topo else "off the axis" if sc.max_dev_rel > 1.0 else "gaps")
    return ok, why, m


def _plan(world: World, truth: Mapping[str, Any], goal: str, margin: float) -> tuple[bool | None, str, dict[str, Any]]:
    gt = _goal_truth(truth, goal)
    assets = WorldAssets.of(world)
    d_max = float(gt["max_robot_diameter_mm"])
    exp = _expected(world.robot.diameter_mm, margin, d_max, assets.geometry.pitch_mm)
    m: dict[str, Any] = {
        "expected": exp,
        "true_length_mm": gt.get("route_length_mm"),
        "true_moves": gt.get("moves"),
        "robot_diameter_mm": world.robot.diameter_mm,
        "max_robot_diameter_mm": d_max,
    }
    try:
        route = plan_route(
            assets.centerline,
            np.asarray(world.start.position_mm),
            np.asarray(world.goal(goal).position_mm),
            world.robot,
            RouteSettings(margin_mm=margin),
            index=assets.route_index,
        )
    except InfeasibleRouteError as exc:
        m["found"] = False
        ok = None if exp == "borderline" else exp == "infeasible"
        return ok, f"refused: {exc}".splitlines()[0], m
    length = float(route.arc_length_mm[-1])
    m.update(
        found=True,
        length_mm=round(length, 4),
        length_ratio=round(length / m["true_length_mm"], 5) if m["true_length_mm"] else None,
        min_clearance_mm=round(float(np.min(route.radius_mm)) - route.robot_radius_mm, 4),
        moves=len(route.moves_mm) - 1,
        # Checked against the mesh, not the centerline: the robot's clearance from the wall along the route.
        min_wall_clearance_mm=round(
            float(np.min(assets.geometry.signed_distance(route.points_mm))) - route.robot_radius_mm, 4
        ),
    )
    if exp == "borderline":
        return None, "found (borderline robot size)", m
    if exp == "infeasible":
        return False, "found a route the robot does not fit", m
    # Right: no longer than 1.1 x the true shortest route, and the robot clear of the wall to
    # within a voxel (the mesh-sampled distance's accuracy).
    if m["min_wall_clearance_mm"] < -assets.geometry.pitch_mm:
        return False, "route leaves the lumen", m
    ok = m["length_ratio"] is None or m["length_ratio"] <= 1.1
    return ok, "found" if ok else f"found, {m['length_ratio']:.2f} x the shortest", m


def max_speed_mm_s(world: World) -> float:
    """The robot's top speed, mm/s: the motor limit and step-out at the magnet's nominal distance, and
    the arm's speed (the magnet has to keep up with the robot).

    BARN's t_opt is the true shortest route at this speed: no controller can beat it there.
    """
    limits = ArmLimits.from_world(world)
    act = ActuationMap(
        params_from_spec(world.robot, world.fluid.viscosity_Pa_s), limits, ControlSettings(), world.magnet.moment_A_m2
    )
    return float(min(act.max_speed_mm_s(), limits.max_speed_mm_s))


def _feasibility(world: World, gt: Mapping[str, Any], assets: WorldAssets) -> tuple[str, bool | None]:
    """What the truth expects of a run to this goal, and whether a refusal is right (None: borderline)."""
    exp = _expected(
        world.robot.diameter_mm, RouteSettings().margin_mm, float(gt["max_robot_diameter_mm"]), assets.geometry.pitch_mm
    )
    return exp, (None if exp == "borderline" else exp == "infeasible")  # a refusal is right when it cannot fit


def _loop(
    world: World, truth: Mapping[str, Any], task: Mapping[str, Any], dl: Deadline | None = None
) -> tuple[bool | None, str, dict[str, Any], list]:
    goal = task["goal"]
    gt = _goal_truth(truth, goal)
    assets = WorldAssets.of(world)
    rs = RunSettings(
        goal=goal,
        controller=task["controller"],
        seed=int(task["seed"]),
        max_time_s=float(task["max_time_s"]),
        perception=task["perception"],
        detector=task.get("detector", "learned"),
        dose_photons_per_px=float(task.get("dose_photons_per_px", 2000.0)),
        faults=FaultSettings.parse(task.get("faults") or None),
    )
    exp, refused_ok = _feasibility(world, gt, assets)
    try:
        s, log = run_episode(world, rs, assets=assets, on_frame=dl.check if dl is not None else None)
    except InfeasibleRouteError as exc:
        why = f"refused: {exc}".splitlines()[0]
        return refused_ok, why, {"success": False, "reason": why}, []
    if str(s["reason"]).startswith("no feasible route"):  # the episode refused before moving the magnet
        return refused_ok, f"refused: {s['reason']}", {"success": False, "reason": s["reason"]}, []
    l_opt = float(gt.get("route_length_mm") or s["route_length_mm"] or 0.0)
    t_opt = l_opt / max_speed_mm_s(world)
    t = s["time_to_goal_s"]
    ok = bool(s["success"])
    barn = (t_opt / min(max(t, 2 * t_opt), 8 * t_opt)) if ok and t and t_opt > 0 else 0.0
    spl = (l_opt / max(s["path_length_mm"], l_opt)) if ok and l_opt > 0 else 0.0
    lat = s["latency_ms"]
    m = {
        "success": ok,
        "reason": s["reason"],
        "time_to_goal_s": t,
        "t_opt_s": round(t_opt, 4),
        "barn_score": round(barn, 5),
        "spl": round(spl, 5),
        "path_ratio": round(s["path_length_mm"] / l_opt, 5) if l_opt > 0 else None,
        "route_length_mm": s["route_length_mm"],
        "lateral_error_rms_mm": s["lateral_error_rms_mm"],
        "lateral_error_max_mm": s["lateral_error_max_mm"],
        "twin_error_rms_mm": s["twin_error_rms_mm"],
        "wall_contact_s": s["wall_contact_s"],
        "wall_penetrations": s["wall_penetrations"],
        "clipped_commands": s["clipped_commands"],
        "solver_failures": s["solver_failures"],
        "safety_stops": len(s["safety_events"]),
        "commands_beyond_limits": s.get("commands_beyond_limits"),
        "lost_stops": s.get("lost_stops"),
        "lost_stops_missed": s.get("lost_stops_missed"),
        "lost_stop_delay_max_s": s.get("lost_stop_delay_max_s"),
        "frame_period_s": s.get("frame_period_s"),
        "replans": s["replans"],
        "control_p50_ms": lat.get("control", {}).get("p50"),
        "control_p99_ms": lat.get("control", {}).get("p99"),
        "step_p50_ms": lat.get("total", {}).get("p50"),
        "step_p99_ms": lat.get("total", {}).get("p99"),
        "frames": s["frames"],
        "sim_time_s": round(float(log.t_s[-1]), 4) if log.t_s else 0.0,
        "final_distance_mm": s["final_distance_to_goal_mm"],
    }
    progress = []
    next_t = 0.0
    for i, ts in enumerate(log.t_s):
        if ts + 1e-9 >= next_t:
            p = log.truth_mm[i]
            step = log.total_ms[i] if i < len(log.total_ms) else float("nan")
            progress.append((round(ts, 4), float(p[0]), float(p[1]), float(p[2]), float(log.frequency_hz[i]), step))
            next_t = ts + PROGRESS_PERIOD_S
    if exp == "infeasible":
        return False, "reached a goal the robot does not fit" if ok else s["reason"], m, progress
    if exp == "borderline":
        return None, s["reason"], m, progress
    return ok, s["reason"], m, progress


def _assist(
    world: World, truth: Mapping[str, Any], task: Mapping[str, Any], dl: Deadline | None = None
) -> tuple[bool | None, str, dict[str, Any], list]:
    """A simulated operator at the controls (``autonav assist --operator sim``): right = the intended goal reached."""
    from autonav.assist.run import ASSIST_METRICS, AssistRunSettings, run_assist, sim_operator

    goal = task["goal"]
    gt = _goal_truth(truth, goal)
    assets = WorldAssets.of(world)
    exp, refused_ok = _feasibility(world, gt, assets)
    seed = int(task["seed"])
    op = sim_operator(world, goal, task["operator"], float(task["operator_noise"]), float(task["operator_lag_s"]), seed)
    rs = RunSettings(seed=seed, perception=task["perception"], max_time_s=float(task["max_time_s"]))
    s, log = run_assist(
        world,
        AssistRunSettings(mode=task["mode"], goal=goal, run=rs),
        op,
        on_frame=dl.check if dl is not None else None,
    )
    if str(s["reason"]).startswith("no feasible route"):
        return refused_ok, f"refused: {s['reason']}", {"success": False, "reason": s["reason"]}, []
    l_opt = float(gt.get("route_length_mm") or s["route_length_mm"] or 0.0)
    ok = bool(s["success"])
    m: dict[str, Any] = {k: s.get(k) for k in ASSIST_METRICS}
    m["success"] = ok
    m["goal_inferred_right"] = (s.get("goal_inferred") == goal) if task["mode"] == "assist" else None
    m["spl"] = round(l_opt / max(s["path_length_mm"], l_opt), 5) if ok and l_opt > 0 else 0.0
    m["sim_time_s"] = round(float(log.t_s[-1]), 4) if log.t_s else 0.0
    m["final_distance_mm"] = s["final_distance_to_goal_mm"]
    for k in ("operator_noise", "operator_lag_s", "max_time_s"):  # for the report's command that reruns it
        m[k] = float(task[k])
    if exp == "infeasible":
        return False, "reached a goal the robot does not fit" if ok else s["reason"], m, []
    if exp == "borderline":
        return None, s["reason"], m, []
    return ok, s["reason"], m, []


# ----------------------------------------------------------------------------- one unit


def _base(p: Mapping[str, Any]) -> dict[str, Any]:
    t = p["task"]
    return {
        "problem_id": p["id"],
        "world_key": p["world_key"],
        "world_id": None,
        "family": p["world"]["family"],
        "stratum": p["stratum"],
        "task": t["kind"],
        "goal": t.get("goal"),
        "controller": t.get("controller"),
        "perception": t.get("perception"),
        "faults": t.get("faults"),
        "seed": t.get("seed"),
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


def _finish(
    rec: dict[str, Any],
    status: str,
    ok: bool | None,
    outcome: str,
    metrics: dict[str, Any],
    t0: float,
    mem0: float,
    error: str | None = None,
    progress: Sequence[tuple] = (),
) -> dict[str, Any]:
    rec.update(
        status=status,
        ok=ok,
        outcome=outcome,
        seconds=round(time.perf_counter() - t0, 4),
        peak_mem_mb=round(max(0.0, _status_mb("VmHWM") - mem0), 1),
        error=error,
        metrics=metrics,
        progress=list(progress),
    )
    return rec


def run_unit(problems: Sequence[Mapping[str, Any]], worlds_dir: str, timeout_s: float | None) -> list[dict[str, Any]]:
    """Run the problems of one unit (all on one world); returns one record per problem, never raises.

    Parameters
    ----------
    problems : list of dict
        :meth:`~autonav.bench.suite.Problem.to_json` of each problem (all the same world).
    worlds_dir : str
        ``OUT/worlds``: the world is generated there on first use.
    timeout_s : float or None
        Wall-clock limit per problem, s.
    """
    out = []
    first = problems[0]
    folder = Path(worlds_dir) / first["world_key"]
    world: World | None = None
    load_error: tuple[str, str] | None = None
    truth: Mapping[str, Any] = {}
    load_s = 0.0
    for p in problems:
        rec = _base(p)
        kind = p["task"]["kind"]
        t0 = time.perf_counter()
        mem0 = _reset_peak()
        try:
            # Loops check the limit every frame; the asynchronous backstop waits 30 s more for them.
            with deadline(timeout_s, grace_s=30.0 if kind in ("loop", "assist") else 0.0) as dl:
                if world is None and load_error is None:
                    w = p["world"]
                    try:
                        ensure_world(folder, w["family"], w["params"], w["seed"], w["setup"])
                    except AutonavError as exc:  # the generator refused this draw: not a valid problem
                        out.append(_finish(rec, "invalid-world", None, f"generator: {exc}", {}, t0, mem0, str(exc)))
                        load_error = ("invalid-world", str(exc))
                        continue
                    truth = read_truth(folder)
                    dl.check()
                    try:
                        tl = time.perf_counter()
                        world = _load(folder, fresh=kind == "centerline")
                        load_s = time.perf_counter() - tl
                    except AutonavError as exc:  # a valid generated mesh refused: wrong, and named
                        load_error = ("done", f"refused: {type(exc).__name__}: {exc}".splitlines()[0])
                if load_error is not None:
                    status, why = load_error
                    if status == "invalid-world":
                        out.append(_finish(rec, status, None, f"generator: {why}", {}, t0, mem0, why))
                    else:
                        out.append(_finish(rec, "done", False, why, {}, t0, mem0, why))
                    continue
                if world is None:  # unreachable (set above unless load_error); narrows the type
                    raise RuntimeError("world not loaded")
                rec["world_id"] = world.id
                dl.check()
                if kind == "centerline":
                    ok, why, m = _centerline(world, truth, load_s)
                    out.append(_finish(rec, "done", ok, why, m, t0, mem0))
                elif kind == "plan":
                    ok2, why, m = _plan(world, truth, p["task"]["goal"], float(p["task"].get("margin_mm", 0.1)))
                    out.append(_finish(rec, "done", ok2, why, m, t0, mem0))
                elif kind == "assist":
                    ok2, why, m, prog = _assist(world, truth, p["task"], dl)
                    out.append(_finish(rec, "done", ok2, why, m, t0, mem0, progress=prog))
                else:
                    ok2, why, m, prog = _loop(world, truth, p["task"], dl)
                    out.append(_finish(rec, "done", ok2, why, m, t0, mem0, progress=prog))
        except RunTimeout:
            out.append(
                _finish(
                    rec,
                    "timeout",
                    None,
                    f"timed out after {timeout_s:g} s",
                    {},
                    t0,
                    mem0,
                    f"wall-clock limit {timeout_s:g} s",
                )
            )
        except AutonavError as exc:
            msg = f"{type(exc).__name__}: {exc}".splitlines()[0]
            out.append(_finish(rec, "done", False, f"refused: {msg}", {}, t0, mem0, msg))
        except Exception as exc:  # a bug or a library failure: recorded with where it happened
            tb = traceback.extract_tb(exc.__traceback__)[-1]
            msg = f"{type(exc).__name__}: {exc} ({Path(tb.filename).name}:{tb.lineno})".splitlines()[0]
            out.append(_finish(rec, "error", None, "error", {}, t0, mem0, msg))
    return out


def worker_failed(problems: Sequence[Mapping[str, Any]], exc: BaseException) -> list[dict[str, Any]]:
    """Error records for a unit whose worker failed before it could report (a crash, a lost worker)."""
    msg = f"worker failed: {type(exc).__name__}: {exc}".splitlines()[0]
    out = []
    for p in problems:
        rec = _base(p)
        rec.update(
            status="error", ok=None, outcome="error", seconds=None, peak_mem_mb=None, error=msg, metrics={}, progress=[]
        )
        out.append(rec)
    return out
