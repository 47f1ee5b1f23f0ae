"""The navigator: frame -> detect -> twin -> track -> (re)plan -> policy -> arbiter -> actuation -> supervisor.

The loop owns no physics and no drawing. :class:`Navigator` turns one frame (or a dropped
frame, or a truth estimate when debugging) and, optionally, an operator's input into one
validated magnet command and the stage timings; :class:`Supervisor` sits between the
actuation and the command sink and stops the rotation within the frame in which the robot
has been lost for longer than its timeout, or a planning, calibration or solver fault
happens, and re-validates every command against the arm's limits. The simulator run that
wires these to the camera, the physics and the sinks is :mod:`autonav.episode`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from autonav.control.actuation import hold_command
from autonav.control.arm import ArmLimits, ArmState
from autonav.control.stack import ControlStack, ControlStep
from autonav.errors import InfeasibleRouteError, NoRouteError, PointOutsideLumenError, SettingsError
from autonav.messages import NO_CONTACT, Contact, ControlStatus, Estimate, Frame, MagnetCommand, OperatorInput, Route
from autonav.perception.localize import FrameLocalizer, Localization
from autonav.perception.track import Estimator
from autonav.planning.centerline import CenterlineGraph
from autonav.planning.route import RouteIndex, plan_route
from autonav.world import RobotSpec

FloatArray = NDArray[np.float64]
STAGES = ("perception", "estimation", "planning", "control", "total")


@dataclass(frozen=True)
class SupervisorSettings:
    """Settings of :class:`Supervisor`.

    Attributes
    ----------
    lost_timeout_s : float
        The robot may go unseen this long before the magnet is stopped, s.
    """

    lost_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        if not (0.0 < self.lost_timeout_s <= 30.0):
            raise SettingsError(f"lost_timeout_s must be in (0, 30] s, got {self.lost_timeout_s}")


@dataclass(frozen=True)
class SafetyEvent:
    """A change of the supervisor's state (time s, what, why)."""

    time_s: float
    kind: str  # "stop" or "resume"
    reason: str

    def __str__(self) -> str:
        return f"{self.time_s:.2f} s: {self.kind}: {self.reason}"


class Supervisor:
    """Lets a command through, or replaces it by a hold (no rotation, magnet where it is)."""

    def __init__(self, limits: ArmLimits, settings: SupervisorSettings | None = None) -> None:
        self.limits = limits
        self.s = settings or SupervisorSettings()
        self.events: list[SafetyEvent] = []
        self.stopped_reason: str | None = None

    def reset(self) -> None:
        self.events = []
        self.stopped_reason = None

    def hold(self, arm: ArmState, t_s: float) -> MagnetCommand:
        """No rotation; the magnet stays at the arm's current pose (the nearest allowed one)."""
        return hold_command(arm, t_s, self.limits)

    def __call__(
        self,
        t_s: float,
        proposed: MagnetCommand | None,
        arm: ArmState,
        last_seen_s: float | None,
        fault: str | None = None,
    ) -> tuple[MagnetCommand, str | None]:
        """The command to send and, when it is a safety hold, why."""
        why = fault
        if why is None and (last_seen_s is None or t_s - last_seen_s > self.s.lost_timeout_s + 1e-9):
            unseen = math.inf if last_seen_s is None else t_s - last_seen_s
            why = f"robot lost for {unseen:.2f} s (> {self.s.lost_timeout_s:g} s)" if last_seen_s else "robot not found"
        if why is None and proposed is not None:
            bad = self.limits.violations(proposed)
            if bad:
                why = f"command refused ({'; '.join(bad)})"
        if why is None and proposed is None:
            why = "no command"
        if why is not None:
            if self.stopped_reason is None:
                self.events.append(SafetyEvent(t_s, "stop", why))
            self.stopped_reason = why
            return self.hold(arm, t_s), why
        if self.stopped_reason is not None:
            self.events.append(SafetyEvent(t_s, "resume", f"after {self.stopped_reason}"))
            self.stopped_reason = None
        if proposed is None:  # unreachable: "no command" is a hold above
            raise SettingsError("supervisor: no command to pass")
        return proposed, None


@dataclass(frozen=True)
class NavigatorSettings:
    """Settings of :class:`Navigator`.

    Attributes
    ----------
    replan_margin_mm : float
        Replan when the estimate is further from the route than the local lumen radius plus
        this margin (the robot took a wrong branch), mm.
    replan_interval_s : float
        At most one replan per this interval, s.
    """

    replan_margin_mm: float = 1.0
    replan_interval_s: float = 0.5

    def __post_init__(self) -> None:
        if self.replan_margin_mm < 0 or self.replan_interval_s < 0:
            raise SettingsError("replan_margin_mm and replan_interval_s must be >= 0")


class ContactQuery(Protocol):
    """The wall the load presses the robot onto at a position (:class:`autonav.control.contact.ContactModel`)."""

    def at(self, p_mm: FloatArray) -> Contact: ...


@dataclass(frozen=True)
class NavStep:
    """What the navigator did with one frame.

    Attributes
    ----------
    time_s : float
    command : MagnetCommand
        The validated command that went to the sink.
    estimate : Estimate
        Robot estimate, mm, twin frame.
    localization : Localization or None
        Perception's answer (None with truth feedback or a dropped frame).
    status : str
        "ok", "hold: <why>" (the policy's or the supervisor's), "fallback: <why>", or "idle".
    safety_hold : str or None
        Why the supervisor held the magnet.
    replanned : bool
    timings_ms : dict
        Wall time of each stage, ms: perception, estimation, planning, control, total.
    control : ControlStep or None
        The policy's, arbiter's and actuation's answers (None without a route).
    control_status : ControlStatus
        The control stages' status (HOLD also when there was nothing to control).
    contact : Contact
        The wall the control assumed the robot rests on.
    last_seen_s : float or None
        When perception last saw the robot, as the supervisor judged it at this frame, s.
    """

    time_s: float
    command: MagnetCommand
    estimate: Estimate
    localization: Localization | None
    status: str
    safety_hold: str | None
    replanned: bool
    timings_ms: dict[str, float]
    control: ControlStep | None = None
    control_status: ControlStatus = ControlStatus.HOLD
    contact: Contact = NO_CONTACT
    last_seen_s: float | None = None


def _status_text(c: ControlStep | None) -> str:
    if c is None:
        return "idle"
    a = c.actuation
    return "ok" if a.status is ControlStatus.OK else f"{a.status.value}: {a.detail}"


class Navigator:
    """One frame in, one command out (state: the route, the control stack's and the estimator's).

    Parameters
    ----------
    graph : CenterlineGraph
        Where routes are planned.
    robot : RobotSpec
    control : ControlStack
        Policy -> arbiter -> actuator.
    supervisor : Supervisor
    goal_mm : (3,) float
    localizer : FrameLocalizer, optional
        Perception (detector, calibration, search); without it each step takes a truth estimate.
    settings : NavigatorSettings, optional
    contact : ContactQuery, optional
        The contact model; without it the control assumes no contact.
    estimator : Estimator, optional
        What predicts through dropped frames; the localizer's tracker when omitted.
    route_index : RouteIndex, optional
        The graph's planning index (built once per world); built here when omitted.
    """

    def __init__(
        self,
        graph: CenterlineGraph,
        robot: RobotSpec,
        control: ControlStack,
        supervisor: Supervisor,
        goal_mm: FloatArray,
        localizer: FrameLocalizer | None = None,
        settings: NavigatorSettings | None = None,
        contact: ContactQuery | None = None,
        estimator: Estimator | None = None,
        route_index: RouteIndex | None = None,
    ) -> None:
        self.graph = graph
        self.robot = robot
        self.control = control
        self.supervisor = supervisor
        self.localizer = localizer
        self.estimator: Estimator | None = (
            estimator if estimator is not None else (localizer.tracker if localizer is not None else None)
        )
        self.contact = contact
        self.index = route_index if route_index is not None else RouteIndex.of(graph)
        self.s = settings or NavigatorSettings()
        self.goal_mm = np.asarray(goal_mm, float)
        self.route: Route | None = None
        self.replans = 0
        self.moves_done = 0
        self.plan_error: str | None = None
        self._move: int | None = None  # 0-based straight move of the current route (stepwise policies)
        self._last_plan_t = -math.inf

    def set_goal(self, goal_mm: FloatArray) -> None:
        """A new goal: the next frame replans."""
        self.goal_mm = np.asarray(goal_mm, float)
        self.route = None

    def plan(self, from_mm: FloatArray, t_s: float) -> Route:
        """Plan from ``from_mm`` to the goal (raises NoRouteError / InfeasibleRouteError)."""
        route = plan_route(self.graph, from_mm, self.goal_mm, self.robot, index=self.index)
        if self.route is not None:
            self.moves_done += self._move or 0
            self.replans += 1
        if self._move is not None:
            self._move = 0
        self.control.reset()
        self.route = route
        self._last_plan_t = t_s
        return route

    def _needs_replan(self, est: Estimate, t_s: float) -> bool:
        if self.route is None:
            return True
        if not est.valid or t_s - self._last_plan_t < self.s.replan_interval_s:
            return False
        k, d = self.route.closest(est.position_mm)
        return bool(d > float(self.route.radius_mm[k]) + self.s.replan_margin_mm)

    def step(
        self,
        t_s: float,
        arm: ArmState,
        frame: Frame | None = None,
        truth: Estimate | None = None,
        fault: str | None = None,
        operator: OperatorInput | None = None,
    ) -> NavStep:
        """Process one frame (None: dropped) or, without a localizer, a truth estimate."""
        tf = time.perf_counter()
        loc: Localization | None = None
        last_seen: float | None
        if self.localizer is not None:
            if frame is not None:
                loc = self.localizer.step(frame)
                est = loc.estimate
                t_perc, t_est = loc.detect_ms, loc.track_ms
            else:  # dropped frame: the estimator only predicts
                if self.estimator is None:
                    raise SettingsError("a navigator with a localizer needs an estimator")
                t0 = time.perf_counter()
                est = self.estimator.update(t_s, None)
                t_perc, t_est = 0.0, 1e3 * (time.perf_counter() - t0)
            last_seen = self.estimator.last_seen_s if self.estimator is not None else None
        else:
            if truth is None:
                raise SettingsError("a navigator without a localizer needs the truth estimate")
            est, t_perc, t_est = truth, 0.0, 0.0
            last_seen = t_s if truth.valid else None
        tp = time.perf_counter()
        replanned = False
        if fault is None and est.valid and self._needs_replan(est, t_s):
            try:
                self.plan(est.position_mm, t_s)
                replanned = True
                self.plan_error = None
            except (NoRouteError, InfeasibleRouteError, PointOutsideLumenError) as exc:
                # An estimate outside the lumen (a false detection) or an unreachable goal: hold, keep going.
                self.plan_error = str(exc)
        t_plan = 1e3 * (time.perf_counter() - tp)
        tc = time.perf_counter()
        ctl: ControlStep | None = None
        contact = NO_CONTACT
        if self.route is not None:
            if self.contact is not None and est.valid:
                contact = self.contact.at(est.position_mm)
            ctl = self.control(est, self.route, arm, contact, t_s, operator)
            if ctl.proposed.move is not None:
                self._move = ctl.proposed.move - 1
        t_ctrl = 1e3 * (time.perf_counter() - tc)
        if fault is None and self.plan_error is not None and self.route is None:
            fault = f"no route: {self.plan_error}"
        if fault is None and ctl is not None and ctl.actuation.status is ControlStatus.FALLBACK:
            fault = f"solver fault ({_status_text(ctl)})"
        cmd, why = self.supervisor(t_s, None if ctl is None else ctl.actuation.command, arm, last_seen, fault)
        total = 1e3 * (time.perf_counter() - tf)
        status = f"hold: {why}" if why is not None else _status_text(ctl)
        cstat = ctl.actuation.status if ctl is not None else ControlStatus.HOLD
        return NavStep(
            t_s,
            cmd,
            est,
            loc,
            status,
            why,
            replanned,
            {"perception": t_perc, "estimation": t_est, "planning": t_plan, "control": t_ctrl, "total": total},
            ctl,
            cstat,
            contact,
            last_seen,
        )

    @property
    def moves(self) -> int | None:
        """Straight moves made so far (0-based: the one being made), across replans; None for a policy without moves."""
        return None if self._move is None else self.moves_done + self._move
