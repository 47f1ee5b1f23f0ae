"""The navigator and its safety supervisor, with fakes for perception and control."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.control.arm import ArmLimits, ArmState
from autonav.control.stack import ControlStack
from autonav.episode.assets import centerline_for
from autonav.errors import SettingsError
from autonav.loop import Navigator, Supervisor, SupervisorSettings
from autonav.messages import Actuation, DesiredMotion, Detection, Estimate, Frame, MagnetCommand
from autonav.perception.localize import Localizer
from autonav.sim.xray import world_calibration


@pytest.fixture
def limits(worlds):
    return ArmLimits.from_world(worlds["branch-v1"])


def _arm(limits):
    return ArmState(limits.project_workspace(np.array([20.0, 0.0, -150.0])), np.array([0.0, 0.0, 1.0]), 0.0, 0.0)


class ForwardPolicy:
    """A fake policy: always asks to move along +x at 1 mm/s."""

    name = "fake"

    def __init__(self) -> None:
        self.calls = 0

    def reset(self) -> None:
        return None

    def __call__(self, est, route, arm, contact, t_s):
        self.calls += 1
        return DesiredMotion(t_s, np.array([1.0, 0.0, 0.0]))


class SpinActuator:
    """A fake actuator: always asks for a fixed frequency at the arm's pose."""

    name = "spin"

    def __init__(self, f_hz: float = 10.0) -> None:
        self.f = f_hz

    def reset(self) -> None:
        return None

    def __call__(self, motion, est, arm, contact, t_s):
        return Actuation(MagnetCommand(arm.position_mm, arm.axis, self.f, t_s))


def SpinController(f_hz: float = 10.0) -> ControlStack:
    return ControlStack(ForwardPolicy(), SpinActuator(f_hz))


class ScriptedDetector:
    """A fake detector: the robot at a given pixel, or nothing."""

    name = "scripted"

    def __init__(self) -> None:
        self.center = None

    def __call__(self, image, roi=None, scale=None):
        c = self.center
        return Detection(None if c is None else np.array(c, float), None if c is None else (0, 0, 1, 1), 1.0, self.name)


def test_supervisor_stops_when_lost_and_resumes(limits):
    sup = Supervisor(limits, SupervisorSettings(lost_timeout_s=0.5))
    arm = _arm(limits)
    go = MagnetCommand(arm.position_mm, arm.axis, 12.0, 0.0)
    cmd, why = sup(1.0, go, arm, last_seen_s=0.6)
    assert why is None and cmd.frequency_hz == 12.0
    cmd, why = sup(1.2, go, arm, last_seen_s=0.6)  # 0.6 s unseen > 0.5 s
    assert cmd.frequency_hz == 0.0 and "lost for 0.60 s" in why
    assert np.array_equal(cmd.position_mm, arm.position_mm)
    cmd, why = sup(1.3, go, arm, last_seen_s=1.3)
    assert why is None and [e.kind for e in sup.events] == ["stop", "resume"]
    too_fast = MagnetCommand(arm.position_mm, arm.axis, limits.max_frequency_hz + 5.0, 2.0)
    cmd, why = sup(2.0, too_fast, arm, last_seen_s=2.0)
    assert cmd.frequency_hz == 0.0 and "frequency" in why
    cmd, why = sup(2.1, go, arm, last_seen_s=2.1, fault="calibration fault")
    assert cmd.frequency_hz == 0.0 and why == "calibration fault"
    with pytest.raises(SettingsError):
        SupervisorSettings(lost_timeout_s=0.0)


def test_a_hold_where_the_arm_cut_the_keepout_corner_is_a_command_the_arm_accepts(limits):
    """The arm steps straight between allowed poses; around the keep-out margin's rounded corner a
    step cuts it by a few hundredths of a millimetre. Holding there must not be refused (that
    ended a run with CommandLimitError from the command sink)."""
    corner = np.asarray(limits.keepout_hi_mm, float)
    d = np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)
    arm = ArmState(corner + d * (limits.min_distance_mm - 0.05), np.array([0.0, 0.0, 1.0]), 0.0, 0.0)
    assert limits.keepout_distance(arm.position_mm) == pytest.approx(limits.min_distance_mm - 0.05)
    sup = Supervisor(limits, SupervisorSettings(lost_timeout_s=0.5))
    cmd, why = sup(1.0, None, arm, last_seen_s=None)
    assert why == "robot not found" and cmd.frequency_hz == 0.0
    assert limits.violations(cmd) == []
    assert float(np.linalg.norm(cmd.position_mm - arm.position_mm)) == pytest.approx(0.05, abs=1e-6)


def test_navigator_plans_from_the_first_estimate_and_holds_when_the_robot_vanishes(worlds, limits):
    w = worlds["branch-v1"]
    cal = world_calibration(w)
    det = ScriptedDetector()
    loc = Localizer(det, cal)
    ctrl = SpinController()
    sup = Supervisor(limits, SupervisorSettings(lost_timeout_s=0.3))
    nav = Navigator(centerline_for(w), w.robot, ctrl, sup, np.array(w.goal("END_B2").position_mm), loc)
    arm = _arm(limits)
    img = np.full((480, 640), 180, np.uint8)
    start = np.array(w.start.position_mm)
    dt = 1 / 15
    held = []
    for k in range(20):
        t = k * dt
        p = start + [2.0 * t, 0.0, 0.0]
        det.center = None if t >= 0.5 else cal.twin_to_image(p[None])[0]
        frame = Frame(img + (k % 2), t, k, k)  # each pulse differs
        step = nav.step(t, arm, frame)
        held.append(step.safety_hold)
        if k == 0:
            assert step.replanned and nav.route is not None
            assert np.linalg.norm(nav.route.points_mm[0, :2] - start[:2]) < 1.0
        assert set(step.timings_ms) == {"perception", "estimation", "planning", "control", "total"}
    last_seen = max(k * dt for k in range(20) if k * dt < 0.5)
    first_hold = next(k * dt for k, h in enumerate(held) if h is not None)
    # Stopped on the first frame after the timeout, i.e. within one frame period of it.
    assert 0.3 < first_hold - last_seen <= 0.3 + dt + 1e-9
    assert all(h is not None for h in held[int(round(first_hold / dt)) :])


def test_navigator_needs_truth_without_a_localizer(worlds, limits):
    w = worlds["branch-v1"]
    nav = Navigator(centerline_for(w), w.robot, SpinController(), Supervisor(limits), np.zeros(3))
    with pytest.raises(SettingsError, match="truth"):
        nav.step(0.0, _arm(limits))
    est = Estimate(0.0, np.array(w.start.position_mm), np.zeros(3), np.zeros((3, 3)), True, "truth")
    nav.set_goal(np.array(w.goal("END_B2").position_mm))
    step = nav.step(0.0, _arm(limits), truth=est)
    assert step.safety_hold is None and step.command.frequency_hz == 10.0
