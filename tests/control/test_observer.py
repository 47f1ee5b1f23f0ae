"""The climb observer against a robot whose speed on a slope falls short by a known amount."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonav.control.arm import ArmState
from autonav.control.observer import ClimbObserver, on_slope
from autonav.control.settings import ControlSettings
from autonav.errors import SettingsError
from autonav.messages import Actuation, Contact, DesiredMotion, Estimate, MagnetCommand

UP = np.array([0.0, 0.0, 1.0])
ARM = ArmState(np.array([0.0, 0.0, 100.0]), np.array([1.0, 0.0, 0.0]), 0.0, 0.0)


def tilted(deg: float) -> Contact:
    """A wall rising along +y by ``deg``: its normal tilted from the support (up) toward -y."""
    a = math.radians(deg)
    return Contact(np.array([0.0, -math.sin(a), math.cos(a)]), support_normal=UP)


class Recorder:
    """A fake actuator: records the velocities it is asked for."""

    name = "fake"

    def __init__(self) -> None:
        self.asked: list[np.ndarray] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def __call__(self, motion, est, arm, contact, t_s):  # noqa: ANN001
        self.asked.append(np.asarray(motion.velocity_mm_s, float))
        return Actuation(MagnetCommand(arm.position_mm, arm.axis, 0.0, t_s), motion.status)


def drive(obs: ClimbObserver, rec: Recorder, contact: Contact, loss_mm_s: float, frames: int, dt: float):
    """The robot moves along +y at what it is asked for minus ``loss_mm_s``; returns its speeds (mm/s)."""
    p = np.zeros(3)
    speeds = []
    for k in range(frames):
        t = k * dt
        obs(DesiredMotion(t, np.array([0.0, 6.0, 0.0])), Estimate(t, p.copy(), np.zeros(3), np.eye(3)), ARM, contact, t)
        v = max(0.0, float(rec.asked[-1][1]) - loss_mm_s)
        speeds.append(v)
        p = p + np.array([0.0, v * dt, 0.0])
    return np.array(speeds)


def test_on_a_slope_the_shortfall_is_made_up_within_a_second():
    cs = ControlSettings()  # gain 2/s: the shortfall decays as exp(-2 t)
    rec = Recorder()
    obs = ClimbObserver(rec, cs)
    v = drive(obs, rec, tilted(20.0), 4.0, 45, cs.period_s)
    assert v[0] == pytest.approx(2.0)  # first frame: nothing measured yet
    assert v[15] == pytest.approx(6.0 - 4.0 * math.exp(-2.0), abs=0.25)  # after 1 s
    assert v[-1] == pytest.approx(6.0, abs=0.02) and obs.boost_mm_s == pytest.approx(4.0, abs=0.02)


def test_the_boost_is_capped_and_never_negative():
    cs = ControlSettings(climb_boost_max_mm_s=3.0)
    rec = Recorder()
    obs = ClimbObserver(rec, cs)
    drive(obs, rec, tilted(20.0), 5.0, 60, cs.period_s)
    assert obs.boost_mm_s == pytest.approx(3.0)
    assert max(float(a[1]) for a in rec.asked) == pytest.approx(9.0)
    rec2 = Recorder()
    obs2 = ClimbObserver(rec2, cs)
    drive(obs2, rec2, tilted(20.0), -2.0, 30, cs.period_s)  # flow helps: faster than asked
    assert obs2.boost_mm_s == 0.0 and all(float(a[1]) == 6.0 for a in rec2.asked)


def test_on_a_floor_it_changes_nothing():
    cs = ControlSettings()
    assert not on_slope(tilted(4.0), cs.climb_slope_deg) and on_slope(tilted(6.0), cs.climb_slope_deg)
    assert not on_slope(Contact(None), cs.climb_slope_deg)
    rec = Recorder()
    obs = ClimbObserver(rec, cs)
    drive(obs, rec, tilted(0.0), 4.0, 30, cs.period_s)  # slowed, but not by a slope: not its business
    assert obs.boost_mm_s == 0.0 and all(np.array_equal(a, [0.0, 6.0, 0.0]) for a in rec.asked)


def test_a_hold_or_a_lost_robot_forgets_the_boost():
    cs = ControlSettings()
    rec = Recorder()
    obs = ClimbObserver(rec, cs)
    drive(obs, rec, tilted(20.0), 4.0, 30, cs.period_s)
    assert obs.boost_mm_s > 3.0
    obs(DesiredMotion.hold(3.0, "robot not seen"), Estimate(3.0, np.zeros(3), np.zeros(3), np.eye(3), False), ARM, tilted(20.0), 3.0)
    assert obs.boost_mm_s == 0.0 and np.array_equal(rec.asked[-1], np.zeros(3))
    obs.reset()
    assert rec.resets == 1


@pytest.mark.parametrize("field,value", [("climb_gain_1_s", -1.0), ("climb_boost_max_mm_s", -0.1), ("climb_slope_deg", 0.0)])
def test_settings_refuse_bad_values(field, value):
    with pytest.raises(SettingsError, match=field):
        ControlSettings(**{field: value})
