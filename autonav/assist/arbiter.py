"""Shared autonomy between the autonomous policy and a person: goal inference, blending, fixtures.

The :class:`AssistArbiter` is the control stack's arbiter stage (policy -> **arbiter** ->
actuation): each frame it takes the policy's motion toward the currently most likely goal and
the operator's command, and returns what the actuation map turns into a magnet command.

- ``teleop``: the operator's velocity (capped at the speed limit); the actuation map's limits
  and the supervisor still apply. No inference, no fixtures.
- ``assist``: *prediction* (a posterior over the candidates, :class:`GoalPosterior`), *arbitration*
  (toward the way that the most posterior mass takes; authority = confidence x agreement,
  Dragan & Srinivasa's policy blending), *guidance* (the
  operator's part steered along the centerline, its lateral part damped and pulled back) and
  *forbidden regions* (gates at forbidden or too-narrow branches and the side walls, which the
  operator cannot push through).
- ``auto``: the policy drives toward the goal the operator picked; any operator input takes
  over (``on_input="takeover"``, the operator's command with the fixtures on) or pauses
  (``"pause"``) for ``takeover_s``.

A released deadman holds the magnet in the same frame (the motion's status is HOLD).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from autonav.assist.field import AssistMap
from autonav.errors import SettingsError
from autonav.messages import ControlStatus, DesiredMotion, Estimate, OperatorInput

FloatArray = NDArray[np.float64]
MODES = ("teleop", "assist", "auto")


@dataclass(frozen=True)
class AssistSettings:
    """How much the assist helps (validated on construction).

    Attributes
    ----------
    mode : str
        "teleop" | "assist" | "auto".
    speed_limit_mm_s : float
        The operator's top speed (the command is capped to it in every mode), mm/s.
    beta_per_s : float
        Rationality of the operator model: how fast consistent commands move the posterior, 1/s.
    p_max : float
        Cap of any one goal's probability (runaway confidence is the method's known failure).
    forget_per_s : float
        Pull of the log-posterior back toward uniform, 1/s (so a wrong belief can be unlearned).
    authority_max : float
        The assist's largest share of the command, in [0, 1].
    guidance : float
        Share of the operator's motion across the way to the likely goal removed by the
        guidance fixture (at full confidence), in [0, 1].
    wall_margin_mm : float
        Clearance from the side walls the fixtures keep (beyond the robot's radius), mm.
    gate_margin_mm : float
        How far before a gate's plane the forbidden-region fixture holds the robot, mm: the
        robot coasts on after a command stops (the magnet's lag), so the fixture stops short.
    lookahead_mm : float
        How far ahead along the centerline the direction to a goal is taken, mm.
    on_input : str
        In ``auto``: "takeover" or "pause" when the operator moves.
    takeover_s : float
        How long one input keeps the operator in charge in ``auto``, s.
    input_threshold : float
        An operator command faster than this share of the speed limit counts as input.
    auto_needs_deadman : bool
        In ``auto`` too the robot moves only while the deadman is held (an enabling switch);
        False lets the policy drive with nobody at the controls (a simulation).
    fork_slowdown : float
        At a fork whose ways the posterior has not decided between, the operator's pace is cut
        by up to this share, in [0, 1): the robot does not rush past the branch the operator
        means while the inference (and the arm's axis) catches up.
    """

    mode: str = "assist"
    speed_limit_mm_s: float = 8.0
    beta_per_s: float = 3.0
    p_max: float = 0.99
    forget_per_s: float = 0.05
    authority_max: float = 0.8
    guidance: float = 0.8
    wall_margin_mm: float = 0.2
    gate_margin_mm: float = 2.0
    lookahead_mm: float = 6.0
    on_input: str = "takeover"
    takeover_s: float = 1.0
    input_threshold: float = 0.2
    auto_needs_deadman: bool = True
    fork_slowdown: float = 0.5

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise SettingsError(f"unknown assist mode {self.mode!r} ({', '.join(MODES)})")
        if self.on_input not in ("takeover", "pause"):
            raise SettingsError(f"on_input must be 'takeover' or 'pause', got {self.on_input!r}")
        checks = {
            "speed_limit_mm_s": (0.0, 100.0, False),
            "beta_per_s": (0.0, 1000.0, False),
            "forget_per_s": (0.0, 100.0, True),
            "wall_margin_mm": (0.0, 50.0, True),
            "gate_margin_mm": (0.0, 50.0, True),
            "lookahead_mm": (0.0, 1000.0, False),
            "takeover_s": (0.0, 3600.0, True),
        }
        for name, (lo, hi, closed) in checks.items():
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and math.isfinite(v) and (lo <= v if closed else lo < v) and v <= hi
            if not ok:
                raise SettingsError(f"{name} must be in {'[' if closed else '('}{lo:g}, {hi:g}], got {v!r}")
        for name in ("authority_max", "guidance", "input_threshold"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise SettingsError(f"{name} must be in [0, 1], got {v!r}")
        v = self.fork_slowdown
        if not (isinstance(v, (int, float)) and 0.0 <= v < 1.0):
            raise SettingsError(f"fork_slowdown must be in [0, 1), got {v!r}")
        if not isinstance(self.auto_needs_deadman, bool):
            raise SettingsError(f"auto_needs_deadman must be true or false, got {self.auto_needs_deadman!r}")
        if not (0.5 <= self.p_max < 1.0):
            raise SettingsError(f"p_max must be in [0.5, 1), got {self.p_max!r}")


class GoalPosterior:
    """P(goal | the operator's commands so far), Boltzmann-rational operator, capped maximum.

    Each frame, ``log P(g) += beta dt w (u_hat . d_g)``: a command along the centerline toward
    ``g`` raises it, one away lowers it (``d_g`` from :meth:`AssistMap.direction`, ``w`` the
    command's speed as a share of the limit). Then it is pulled toward uniform by
    ``forget_per_s``, normalised, and no goal may exceed ``p_max``.
    """

    def __init__(self, amap: AssistMap, settings: AssistSettings) -> None:
        self.map = amap
        self.s = settings
        self.names = tuple(c.name for c in amap.candidates)
        self.reset()

    def reset(self) -> None:
        n = len(self.names)
        self.log_p = np.full(n, -math.log(n))

    @property
    def p(self) -> FloatArray:
        return np.exp(self.log_p)

    def directions(self, p_mm: FloatArray) -> FloatArray:
        """Unit direction toward each candidate along the centerline from ``p_mm``, (n, 3)."""
        return np.array([self.map.direction(k, p_mm, self.s.lookahead_mm) for k in range(len(self.names))])

    def update(self, p_mm: FloatArray, u_mm_s: FloatArray, dt_s: float, dirs: FloatArray | None = None) -> FloatArray:
        """Take one command (at the estimate ``p_mm``) into account; the posterior (n,)."""
        speed = float(np.linalg.norm(u_mm_s))
        if speed > 1e-9 and dt_s > 0:
            u_hat = np.asarray(u_mm_s, float) / speed
            w = min(1.0, speed / self.s.speed_limit_mm_s)
            D = self.directions(p_mm) if dirs is None else dirs
            self.log_p = self.log_p + self.s.beta_per_s * dt_s * w * (D @ u_hat)
        keep = math.exp(-self.s.forget_per_s * max(dt_s, 0.0))
        self.log_p = keep * self.log_p  # toward uniform (all zeros) before normalising
        self.log_p -= np.logaddexp.reduce(self.log_p)
        self._cap()
        return self.p

    def _cap(self) -> None:
        p = self.p
        k = int(np.argmax(p))
        if p[k] > self.s.p_max and len(p) > 1:
            rest = p.sum() - p[k]
            scale = (1.0 - self.s.p_max) / max(rest, 1e-300)
            p = p * scale
            p[k] = self.s.p_max
            self.log_p = np.log(np.maximum(p, 1e-300))

    def best(self) -> tuple[int, float, float]:
        """(index of the most likely goal, its probability, the gap to the second)."""
        p = self.p
        order = np.argsort(p)[::-1]
        second = float(p[order[1]]) if len(p) > 1 else 0.0
        return int(order[0]), float(p[order[0]]), float(p[order[0]]) - second


@dataclass
class AssistState:
    """What the arbiter decided this frame (for the twin, the operator page and the log)."""

    posterior: dict[str, float] = field(default_factory=dict)
    goal_inferred: str | None = None
    authority: float = 0.0
    operator_mm_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    command_mm_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    fixture: str = ""  # which fixture changed the command ("" none, "wall", "gate NAME")
    deadman: bool = False
    in_charge: str = "operator"


class AssistArbiter:
    """The control stack's arbiter for a person at the controls (see the module docstring).

    Parameters
    ----------
    amap : AssistMap
    settings : AssistSettings
    robot_radius_mm : float
    set_goal : callable or None
        Called with a candidate's position (mm) when the assist's target changes (the likeliest
        goal on the way of most posterior mass, :func:`way_of_most_mass`), so the policy's route
        follows the inference (the navigator's ``set_goal``).
    auto_goal : str or None
        In ``auto``: the goal the operator picked (a candidate name).
    """

    def __init__(
        self,
        amap: AssistMap,
        settings: AssistSettings,
        robot_radius_mm: float,
        set_goal: Callable[[FloatArray], None] | None = None,
        auto_goal: str | None = None,
    ) -> None:
        self.map = amap
        self.s = settings
        self.name = settings.mode
        self.r = float(robot_radius_mm)
        self.set_goal = set_goal
        self.posterior = GoalPosterior(amap, settings)
        self.state = AssistState()
        self._t_last: float | None = None
        self._target: int | None = None
        self._takeover_until = -math.inf
        names = self.posterior.names
        if auto_goal is not None and auto_goal not in names:
            raise SettingsError(f"goal {auto_goal!r} is not an open goal or branch end (have: {', '.join(names)})")
        self.auto_goal = auto_goal
        self._lock = threading.Lock()
        self._pending: dict[str, object] = {}

    @property
    def mode(self) -> str:
        return self.s.mode

    def request(
        self, *, mode: str | None = None, goal: str | None = None, speed_limit_mm_s: float | None = None
    ) -> None:
        """Switch mode, pick the goal of ``auto`` or change the speed limit, live (any thread).

        Validated here (a SettingsError names what is wrong); applied at the start of the next
        frame, so a frame never mixes two settings.
        """
        changes: dict[str, object] = {}
        if mode is not None:
            changes["mode"] = mode
        if speed_limit_mm_s is not None:
            changes["speed_limit_mm_s"] = speed_limit_mm_s
        with self._lock:
            settings = {k: v for k, v in self._pending.items() if k != "auto_goal"}
            AssistSettings(**{**self.s.__dict__, **settings, **changes})  # validates
            if goal is not None and goal not in self.posterior.names:
                raise SettingsError(
                    f"goal {goal!r} is not an open goal or branch end (have: {', '.join(self.posterior.names)})"
                )
            self._pending.update(changes)
            if goal is not None:
                self._pending["auto_goal"] = goal

    def _apply_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, {}
        if not pending:
            return
        goal = pending.pop("auto_goal", None)
        if pending:
            old = self.s.mode
            self.s = replace(self.s, **pending)  # type: ignore[arg-type]
            self.posterior.s = self.s
            self.name = self.s.mode
            if old != self.s.mode:
                self._takeover_until = -math.inf
        if goal is not None:
            self.auto_goal = str(goal)
        elif self.s.mode == "auto" and self.auto_goal is None and self.state.goal_inferred is not None:
            self.auto_goal = self.state.goal_inferred  # from assist to auto: the goal it had inferred
        if self.s.mode == "auto" and self.auto_goal is not None and (goal is not None or pending.get("mode")):
            self._retarget(self.posterior.names.index(self.auto_goal))

    def start(self) -> None:
        """Point the policy at the initial target (the picked goal in ``auto``, else the prior's first)."""
        k = self.posterior.names.index(self.auto_goal) if self.auto_goal is not None else 0
        self._retarget(k)

    def _retarget(self, k: int) -> None:
        if k != self._target:
            self._target = k
            if self.set_goal is not None:
                self.set_goal(np.asarray(self.map.candidates[k].position_mm, float))

    # -- fixtures ------------------------------------------------------------

    def guide(self, u: FloatArray, d: FloatArray, strength: float) -> FloatArray:
        """Guidance fixture: the part of ``u`` across the preferred direction ``d`` damped by ``strength``.

        ``d`` aims at a point ahead on the centerline, so motion along it also brings the robot
        back to the centerline (an open- and closed-loop fixture in one).
        """
        along = float(u @ d)
        if along <= 0:  # the operator backs up or turns away: not guided
            return u
        across = u - along * d
        return along * d + (1.0 - self.s.guidance * strength) * across

    def constrain(self, p: FloatArray, v: FloatArray, dt_s: float) -> tuple[FloatArray, str]:
        """Forbidden-region fixtures: no motion through a gate, none into a side wall."""
        m = self.map
        why = ""
        for g in m.gates:
            # In the branch's doorway (within its lumen radius of the axis through the gate) and
            # closer to the plane than the margin: no motion on toward it, and back out if past.
            d = float((p - g.point_mm) @ g.normal)  # > 0: past the plane
            off = p - g.point_mm - d * g.normal
            inside = m.gate_of(m.nearest(p)) is g and d > 0
            if not inside and (d <= -self.s.gate_margin_mm or float(np.linalg.norm(off)) > g.radius_mm):
                continue
            # Before the plane: no motion on toward it (backing out is free); past it (the robot
            # coasted): back out. Reversing the helix at every frame makes it roll on, so
            # inside the margin it is held rather than pushed.
            v_max = 0.0 if d <= 0 else -(d + self.s.gate_margin_mm) / 0.25
            into = float(v @ g.normal)
            if into > v_max:
                # Motion along the gate is damped too, the more the nearer the plane: a robot
                # pushed sideways there rolls on along the floor and creeps through.
                w = min(1.0, (d + self.s.gate_margin_mm) / self.s.gate_margin_mm) if self.s.gate_margin_mm else 1.0
                v = (v - into * g.normal) * (1.0 - 0.7 * w) + v_max * g.normal
                why = f"gate {g.name}"
        i = m.nearest(p)
        lat = m.lateral[i]
        e = float((p - m.points_mm[i]) @ lat)
        room_pos = float(m.half_width_mm[i, 0]) - self.r - self.s.wall_margin_mm
        room_neg = float(m.half_width_mm[i, 1]) - self.r - self.s.wall_margin_mm
        v_lat = float(v @ lat)
        step = v_lat * max(dt_s, 1e-3) * 2.0
        if v_lat > 0 and e + step > room_pos:
            v = v - (v_lat - max(0.0, room_pos - e) / max(dt_s * 2.0, 1e-3)) * lat
            why = why or "wall"
        elif v_lat < 0 and -(e + step) > room_neg:
            v = v - (v_lat + max(0.0, room_neg + e) / max(dt_s * 2.0, 1e-3)) * lat
            why = why or "wall"
        return v, why

    # -- the arbiter stage ---------------------------------------------------

    def _cap(self, v: FloatArray) -> FloatArray:
        n = float(np.linalg.norm(v))
        lim = self.s.speed_limit_mm_s
        return v * (lim / n) if n > lim else v

    def __call__(
        self, motion: DesiredMotion, est: Estimate, operator: OperatorInput | None, t_s: float
    ) -> DesiredMotion:
        self._apply_pending()
        dt = 0.0 if self._t_last is None else max(0.0, t_s - self._t_last)
        self._t_last = t_s
        st = self.state
        u = np.zeros(3) if operator is None else np.asarray(operator.velocity_mm_s, float)
        st.deadman = operator is not None and bool(operator.deadman)
        st.operator_mm_s = u if st.deadman else np.zeros(3)
        st.fixture = ""
        mode = self.s.mode
        if mode == "auto":
            return self._auto(motion, est, u, st, t_s, dt)
        if not st.deadman:
            st.authority, st.command_mm_s, st.in_charge = 0.0, np.zeros(3), "nobody (deadman released)"
            return _hold(motion, "deadman released")
        if not est.valid:
            return _hold(motion, "robot not seen")
        p = np.asarray(est.position_mm, float)
        u = self._cap(u)
        if mode == "teleop":
            st.authority, st.command_mm_s, st.in_charge = 0.0, u, "operator"
            return _moving(motion, u, "teleop")
        dirs = self.posterior.directions(p)
        post = self.posterior.update(p, u, dt, dirs)
        k_map, _pk, _gap = self.posterior.best()
        st.posterior = dict(zip(self.posterior.names, (round(float(x), 4) for x in post), strict=True))
        st.goal_inferred = self.posterior.names[k_map]
        k, mass, lead = way_of_most_mass(post, dirs)
        self._retarget(k)
        d = dirs[k]
        # Confidence: the lead of the way with the most posterior mass over the next way, or
        # (hindsight) that mass itself: on a shared trunk the assist may help before it knows
        # the goal, and past a side branch that one goal alone leads by a little it keeps
        # to the way most goals take (a maze's dead ends are many, each a little likely).
        conf = min(1.0, max(max(0.0, lead) / 0.5, (mass - 0.5) / 0.45, 0.0))
        nu = float(np.linalg.norm(u))
        agree = max(0.0, float(u @ d) / nu) if nu > 1e-9 else 0.0
        alpha = self.s.authority_max * conf * agree
        a = np.asarray(motion.velocity_mm_s, float) if motion.status is ControlStatus.OK else np.zeros(3)
        na = float(np.linalg.norm(a))
        # The operator sets the pace (the stick's deflection), the blend the direction: the
        # assist's part at the operator's speed, and the blend keeps that speed (the
        # magnitude-preserving blend of the HOP reference code) unless the operator backs up.
        # Where the policy is slower (before a turn the arm's axis must make, before the goal)
        # the pace is blended too, with the same authority: the assist never speeds the
        # operator up, but a bend taken at the stick's full speed is overshot while the axis
        # turns (the maze's corners).
        # A policy at a near stop (braking for a sharp turn, creeping back out of a branch the
        # operator overshot) has no direction worth the operator's speed: scaled up, its
        # sub-mm/s wander pushed against an operator backing out (branch-v1: part of the
        # 1-1.6 mm RMS of several seeds). Below half the operator's speed its direction gives way to
        # the way to the inferred goal from here (the posterior's d).
        w = min(1.0, na / (0.5 * nu)) if nu > 1e-9 else 1.0
        a_dir = w * (a / na if na > 1e-9 else np.zeros(3)) + (1.0 - w) * d
        nd = float(np.linalg.norm(a_dir))
        a_scaled = a_dir * (nu / nd) if nd > 1e-9 else np.zeros(3)
        v = alpha * a_scaled + (1.0 - alpha) * self.guide(u, d, conf)
        nv = float(np.linalg.norm(v))
        if agree > 0 and nv > 1e-9:
            pace = nu if motion.status is not ControlStatus.OK else (1.0 - alpha) * nu + alpha * min(nu, na)
            # Undecided at a fork: the posterior's mass whose way leaves this one (1 - mass)
            # while this way's lead is small. On a shared trunk nothing changes.
            undecided = min(1.0, max(0.0, 1.0 - mass) / 0.5) * (1.0 - conf)
            v = v * (pace * (1.0 - self.s.fork_slowdown * undecided) / nv)
        v, why = self.constrain(p, self._cap(v), dt or motion_period(motion))
        st.authority, st.command_mm_s, st.fixture = alpha, v, why
        st.in_charge = "shared"
        return _moving(motion, v, f"assist {alpha:.2f}")

    def _auto(
        self, motion: DesiredMotion, est: Estimate, u: FloatArray, st: AssistState, t_s: float, dt: float
    ) -> DesiredMotion:
        if self.auto_goal is None:
            st.authority, st.command_mm_s, st.in_charge = 0.0, np.zeros(3), "nobody (no goal picked)"
            return _hold(motion, "no goal picked")
        if self.s.auto_needs_deadman and not st.deadman:
            st.authority, st.command_mm_s, st.in_charge = 0.0, np.zeros(3), "nobody (deadman released)"
            return _hold(motion, "deadman released")
        moving = st.deadman and float(np.linalg.norm(u)) > self.s.input_threshold * self.s.speed_limit_mm_s
        if moving:
            self._takeover_until = t_s + self.s.takeover_s
        if t_s < self._takeover_until:
            if self.s.on_input == "pause" or not st.deadman or not est.valid:
                st.authority, st.command_mm_s, st.in_charge = 0.0, np.zeros(3), "paused by the operator"
                return _hold(motion, "paused by the operator")
            p = np.asarray(est.position_mm, float)
            v, why = self.constrain(p, self._cap(u), dt or motion_period(motion))
            st.authority, st.command_mm_s, st.fixture, st.in_charge = 0.0, v, why, "operator (took over)"
            return _moving(motion, v, "operator took over")
        st.authority, st.in_charge = 1.0, "autonomous"
        st.command_mm_s = np.asarray(motion.velocity_mm_s, float)
        return motion


def way_of_most_mass(post: FloatArray, dirs: FloatArray, same: float = 0.95) -> tuple[int, float, float]:
    """The way (direction from here) that the most posterior mass takes: hindsight's choice.

    Goals whose directions from here agree (cosine > ``same``) share a way until they part.
    Acting for the expected cost over the goals (QMDP, Javdani et al.) follows the way of
    most mass, not the one most likely goal: at a side branch whose goal leads the others by
    a little, the goals on along the corridor together outweigh it.

    Parameters
    ----------
    post : (n,) float
        The posterior over the candidates.
    dirs : (n, 3) float
        Unit direction toward each candidate from the robot (zero where there is none).

    Returns
    -------
    (k, mass, lead) : the likeliest goal on that way, the way's mass, and its lead over the
        mass of the best way that parts from it.
    """
    post = np.asarray(post, float)
    valid = np.linalg.norm(dirs, axis=1) > 0
    agree = (dirs @ dirs.T) > same
    agree &= valid[:, None] & valid[None, :]
    mass = np.where(valid, agree.astype(float) @ post, post)
    # Ties (goals on one way share its mass) go to the likelier goal.
    k = int(np.lexsort((post, mass))[-1])
    parts = ~agree[k] if valid[k] else np.arange(len(post)) != k
    other = float(mass[parts].max()) if parts.any() else 0.0
    return k, float(mass[k]), float(mass[k]) - other


def motion_period(motion: DesiredMotion) -> float:
    """A frame period for the fixtures' look-ahead when no previous frame is known (1/15 s)."""
    return 1.0 / 15.0


def _hold(motion: DesiredMotion, why: str) -> DesiredMotion:
    return replace(motion, velocity_mm_s=np.zeros(3), status=ControlStatus.HOLD, detail=why)


def _moving(motion: DesiredMotion, v: FloatArray, why: str) -> DesiredMotion:
    # The policy's horizon is not the operator's: drop it (the NMPC would track it).
    return replace(
        motion,
        velocity_mm_s=np.asarray(v, float),
        status=ControlStatus.OK,
        detail="",
        horizon_mm=np.zeros((0, 3)),
        corridor_mm=np.zeros(0),
        info={**dict(motion.info), "arbiter": why},
    )
