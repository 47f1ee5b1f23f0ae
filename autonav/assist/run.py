"""A run with a person (or a simulated one) at the controls: ``autonav assist``.

:func:`run_assist` builds the episode with the :class:`~autonav.assist.arbiter.AssistArbiter`
as the control stack's arbiter, runs the same loop as ``autonav run`` with the operator as its
input, and adds to the summary what a user study of shared control reports: whether and
when the goal was inferred (and whether before the last junction), the lateral error from the
route to the *intended* goal, operator effort, interventions of the fixtures, entries into
forbidden branches and the assist's share of authority.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autonav.assist.arbiter import AssistArbiter, AssistSettings
from autonav.assist.field import AssistMap, build_assist_map
from autonav.errors import SettingsError
from autonav.runner import RunSettings
from autonav.world import World

# The shared-control figures of a run, beside the run's own (the benchmark and the sweep keep these).
ASSIST_METRICS = (
    "success",
    "reason",
    "time_to_goal_s",
    "lateral_error_rms_mm",
    "lateral_error_max_mm",
    "twin_error_rms_mm",
    "wall_contact_s",
    "side_wall_contact_s",
    "wall_penetrations",
    "commands_beyond_limits",
    "goal_inferred",
    "goal_inferred_at_s",
    "last_junction_at_s",
    "inferred_before_last_junction",
    "forbidden_entries",
    "operator_effort_mm",
    "interventions",
    "authority_share",
    "frames",
)


@dataclass(frozen=True)
class AssistRunSettings:
    """One ``autonav assist`` run (validated on construction).

    Attributes
    ----------
    mode : str
        "teleop" | "assist" | "auto".
    goal : str or None
        The goal the run ends at. With a simulated operator: its intention (the assist is not
        told). In ``auto``: the goal the operator picked. A world goal name; when None the
        world's first goal the robot can reach (:func:`default_goal`).
    forbid : tuple of str
        Goals or branch ends (``end N``) whose branches are closed.
    run : RunSettings
        Seed, time limit, perception... as for ``autonav run`` (its goal is replaced by ``goal``).
    assist : AssistSettings
        The arbiter's settings (its ``mode`` is replaced by ``mode``).
    """

    mode: str = "assist"
    goal: str | None = None
    forbid: tuple[str, ...] = ()
    run: RunSettings = field(default_factory=RunSettings)
    assist: AssistSettings = field(default_factory=AssistSettings)

    def __post_init__(self) -> None:
        AssistSettings(**{**self.assist.__dict__, "mode": self.mode})  # validates the mode
        if not isinstance(self.forbid, tuple) or not all(isinstance(f, str) and f for f in self.forbid):
            raise SettingsError("forbid must be a tuple of goal or branch-end names")


class _AssistLog:
    """A run sink that keeps the arbiter's decisions and the truth per frame."""

    def __init__(self, arbiter: AssistArbiter, amap: AssistMap, keep_rows: bool = False) -> None:
        self.arbiter = arbiter
        self.map = amap
        self.t: list[float] = []
        self.goal: list[str | None] = []
        self.p_goal: list[float] = []
        self.authority: list[float] = []
        self.deadman: list[bool] = []
        self.fixture: list[str] = []
        self.truth: list[np.ndarray] = []
        self.forbidden: list[bool] = []
        self.keep_rows = keep_rows  # only with --log-csv: no row building on the per-frame path otherwise
        self.rows: list[dict[str, Any]] = []  # the CSV of a run: inputs, commands, estimates

    def start(self, world: object, route: object, calibration: object) -> None:
        return None

    def frame(self, rec: Any) -> None:
        st = self.arbiter.state
        p = np.asarray(rec.truth.robot_position_mm, float)
        self.t.append(float(rec.truth.time_s))
        self.goal.append(st.goal_inferred)
        self.p_goal.append(float(st.posterior.get(st.goal_inferred, 0.0)) if st.goal_inferred else 0.0)
        self.authority.append(float(st.authority))
        self.deadman.append(bool(st.deadman))
        self.fixture.append(st.fixture)
        self.truth.append(p)
        self.forbidden.append(self.map.behind_gate(p) is not None)
        if not self.keep_rows:
            return
        est = rec.step.estimate
        row: dict[str, Any] = {"t_s": round(float(rec.step.time_s), 4), "mode": self.arbiter.mode}
        row["deadman"] = int(st.deadman)
        for name, vec in (
            ("operator", st.operator_mm_s),
            ("command", st.command_mm_s),
            ("estimate", est.position_mm),
            ("truth", p),
        ):
            unit = "mm_s" if name in ("operator", "command") else "mm"
            for axis, x in zip("xyz", np.asarray(vec, float), strict=True):
                row[f"{name}_{axis}_{unit}"] = round(float(x), 4)
        row["estimate_valid"] = int(bool(est.valid))
        row["goal_inferred"] = st.goal_inferred or ""
        row["p_goal_inferred"] = round(self.p_goal[-1], 4)
        row["authority"] = round(float(st.authority), 4)
        row["in_charge"] = st.in_charge
        row["fixture"] = st.fixture
        row["behind_gate"] = int(self.forbidden[-1])
        self.rows.append(row)

    def write_csv(self, path: str) -> None:
        """The run's inputs, commands and estimates, one row per frame (written whole or not at all)."""
        import csv
        import io

        from autonav.fileio import write_text_atomic

        buf = io.StringIO()
        if self.rows:
            w = csv.DictWriter(buf, fieldnames=list(self.rows[0]))
            w.writeheader()
            w.writerows(self.rows)
        write_text_atomic(path, buf.getvalue(), "--log-csv")

    def close(self, summary: object) -> None:
        return None


def _onsets(flags: Sequence[bool]) -> int:
    """How many times ``flags`` turns from False to True."""
    n, prev = 0, False
    for f in flags:
        if f and not prev:
            n += 1
        prev = bool(f)
    return n


def check_names(world: World, names: Sequence[str], what: str) -> None:
    """Refuse, before any geometry is built, a name that is neither a goal of ``world`` nor ``end N``."""
    import re

    goals = [g.name for g in world.goals]
    bad = [n for n in names if n not in goals and not re.fullmatch(r"end \d+", n)]
    if bad:
        raise SettingsError(
            f"{what}: no goal named {', '.join(map(repr, bad))} in {world.id} "
            f"(goals: {', '.join(goals)}; a branch end is 'end N', as `autonav centerline --html` labels them)"
        )


def world_map(world: World, forbid: Sequence[str] = (), gate_narrow: bool = True) -> AssistMap:
    """The assist map of ``world``'s centerline with its goals (see :func:`build_assist_map`)."""
    from autonav.episode.assets import WorldAssets

    return build_assist_map(
        WorldAssets.of(world).centerline,
        [(g.name, np.asarray(g.position_mm, float)) for g in world.goals],
        world.robot.radius_mm,
        tuple(forbid),
        gate_narrow=gate_narrow,
    )


def default_goal(world: World, forbid: Sequence[str] = ()) -> str:
    """The goal a run ends at when none is named: the world's first goal the robot can reach (open, fits)."""
    amap = world_map(world, forbid)
    open_names = {c.name for c in amap.candidates}
    for g in world.goals:
        if g.name in open_names:
            return g.name
    closed = ", ".join(f"{g.name} ({g.why})" for g in amap.gates)
    raise SettingsError(f"no goal of {world.id} is open to the robot (closed: {closed}); name one with --goal")


def sim_operator(
    world: World, goal: str | None, kind: str = "goal", noise: float = 0.6, lag_s: float = 0.2, seed: int = 0
) -> Any:
    """A simulated operator heading for ``goal`` (the world's first when None) on ``world``.

    It knows the anatomy as a person does: every goal and branch end, closed or not (it
    may want to go where the assist will not let it).
    """
    from autonav.assist.operators import SimOperator, SimOperatorSettings

    check_names(world, [goal] if goal else [], "operator goal")
    omap = world_map(world, gate_narrow=False)
    return SimOperator(
        SimOperatorSettings(goal=goal or world.goals[0].name, kind=kind, noise=noise, lag_s=lag_s), omap, seed
    )


def run_assist(
    world: World,
    settings: AssistRunSettings,
    operator: Any,
    sinks: Sequence[Any] = (),
    *,
    clock: Any = None,
    on_frame: Any = None,
    log_csv: str | None = None,
) -> tuple[dict[str, Any], Any]:
    """Run ``world`` with ``operator`` at the controls; the summary (``autonav assist --json``) and the log.

    ``operator`` is an :class:`~autonav.episode.loop.OperatorSource`; one that is also a run
    sink (a simulated operator watching the twin) is given the frames too. ``log_csv``: a CSV
    of every frame's operator input, arbitrated command, estimate, truth, inferred goal and
    authority (``autonav assist --log-csv``), written also when the run is interrupted.
    """
    from autonav.control.arm import ArmLimits
    from autonav.control.robots import params_from_spec
    from autonav.control.settings import ControlSettings
    from autonav.control.stack import make_control
    from autonav.episode.assets import WorldAssets
    from autonav.episode.builder import build_episode
    from autonav.episode.loop import run_loop
    from autonav.planning.route import plan_route

    check_names(world, settings.forbid, "--forbid")
    goal = settings.goal or default_goal(world, settings.forbid)
    world.goal(goal)  # a named error for an unknown goal, before anything runs
    wa = WorldAssets.of(world)
    amap = world_map(world, settings.forbid)
    a_set = AssistSettings(**{**settings.assist.__dict__, "mode": settings.mode})
    rs = RunSettings(**{**settings.run.__dict__, "goal": goal})
    spec = rs.spec(world.id)
    pps = spec.pps or world.imaging.pulse_rate_pps
    cs = ControlSettings(period_s=1.0 / pps)
    if settings.mode == "auto" and goal not in {c.name for c in amap.candidates}:
        raise SettingsError(f"goal {goal!r} is behind a closed gate ({', '.join(g.name for g in amap.gates)})")
    arbiter = AssistArbiter(amap, a_set, world.robot.radius_mm, auto_goal=goal if settings.mode == "auto" else None)
    robot = params_from_spec(world.robot, world.fluid.viscosity_Pa_s)
    stack = make_control(
        spec.policy.controller,
        robot,
        ArmLimits.from_world(world),
        world.magnet.moment_A_m2,
        cs,
        arbiter=arbiter,
        fluid_density_kg_m3=world.fluid.density_kg_m3,
    )
    stack.name = f"{settings.mode}+{stack.policy.name}"
    ep = build_episode(spec, world=world, assets=wa, control=stack, control_settings=cs)
    arbiter.set_goal = ep.navigator.set_goal
    if hasattr(operator, "attach"):
        operator.attach(arbiter)  # the operator page shows and sets the arbiter
    if ep.infeasible is None:
        arbiter.start()  # the policy's first target: the prior's (the intention is not told)
    log_sink = _AssistLog(arbiter, amap, keep_rows=bool(log_csv))
    watchers = [operator] if all(hasattr(operator, k) for k in ("start", "frame", "close")) else []
    try:
        result, log = run_loop(
            ep, clock=clock, operator=operator, sinks=[*watchers, log_sink, *sinks], on_frame=on_frame
        )
    finally:
        if log_csv:
            log_sink.write_csv(log_csv)
    summary = result.to_json()
    if log_csv:
        summary["log_csv"] = str(log_csv)
    summary.update(_assist_metrics(world, amap, goal, settings, log_sink, log, wa, ep, operator, plan_route))
    return summary, log


def _assist_metrics(world, amap, goal, settings, lg, log, wa, ep, operator, plan_route) -> dict[str, Any]:  # noqa: ANN001
    """The shared-control figures of a run (see the module docstring)."""
    from autonav.episode import metrics as mt
    from autonav.errors import InfeasibleRouteError, NoRouteError

    out: dict[str, Any] = {
        "mode": settings.mode,
        "goal_intended": goal,
        "goal_inferred": None,
        "goal_inferred_at_s": None,
        "last_junction_at_s": None,
        "inferred_before_last_junction": None,
        "forbidden": [f"{g.name} ({g.why})" for g in amap.gates],
        "forbidden_entries": _onsets(lg.forbidden),
        "operator_effort_mm": round(float(getattr(operator, "effort_mm", 0.0)), 3),
        "interventions": _onsets([bool(f) for f in lg.fixture]),
        "authority_share": None,
    }
    out["operator_effort"] = out["operator_effort_mm"]  # the name; the unit in the other
    if settings.mode != "auto" and lg.goal:
        out["goal_inferred"] = lg.goal[-1]
    elif settings.mode == "auto":
        out["goal_inferred"] = goal  # picked, not inferred
    # Since when the intended goal has been the most likely one, and stayed so to the end.
    since = None
    for t, g in zip(lg.t, lg.goal, strict=True):
        if g == goal:
            since = t if since is None else since
        else:
            since = None
    out["goal_inferred_at_s"] = None if since is None else round(since, 4)
    active = [a for a, d in zip(lg.authority, lg.deadman, strict=True) if d]
    out["authority_share"] = round(float(np.mean(active)), 4) if active else 0.0
    # The route to the intended goal from the start: the lateral error and the last junction on it.
    try:
        route = plan_route(
            wa.centerline,
            np.asarray(ep.state.robot_position_mm),
            np.asarray(world.goal(goal).position_mm),
            world.robot,
            index=wa.route_index,
        )
    except (NoRouteError, InfeasibleRouteError):
        route = None
    if route is not None and lg.truth:
        lat = [mt.lateral_errors(route, p)[0] for p in lg.truth]
        out["lateral_error_rms_mm"] = mt.rms(lat)
        out["lateral_error_max_mm"] = round(float(np.max(lat)), 4)
        g = wa.centerline.graph
        junctions = [n for n, d in g.nodes(data=True) if d["kind"] == "junction"]
        s_j = None
        for n in junctions:
            k, dist = route.closest(np.asarray(g.nodes[n]["position_mm"], float))
            if dist <= float(g.nodes[n]["radius_mm"]) + 1e-6:
                s = float(route.arc_length_mm[k])
                s_j = s if s_j is None else max(s_j, s)
        if s_j is not None:
            for t, p in zip(lg.t, lg.truth, strict=True):
                k, _ = route.closest(p)
                if float(route.arc_length_mm[k]) >= s_j:
                    out["last_junction_at_s"] = round(t, 4)
                    break
        if settings.mode == "assist" and out["last_junction_at_s"] is not None:
            out["inferred_before_last_junction"] = bool(
                out["goal_inferred_at_s"] is not None and out["goal_inferred_at_s"] <= out["last_junction_at_s"]
            )
    if not math.isfinite(float(out["operator_effort_mm"])):
        out["operator_effort_mm"] = None
    return out
