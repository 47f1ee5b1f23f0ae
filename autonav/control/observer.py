"""The climb observer: the speed a robot loses on a sloped wall, measured and made up for.

The actuation map adds the slide its load model predicts on the wall the contact model finds
(:meth:`~autonav.control.actuation.ActuationMap.slide_mm_s`). On a real mesh that wall is found
at the *estimate*, whose depth a single plane knows only to about a millimetre: near a junction
the wall found can be 16 degrees steep where the robot sits on 27 (aorta-v1, where the trunk
climbs into an iliac), friction holds in the model and not in the water, and the robot stalls
at the speed it was asked for. The observer closes that loop as offset-free MPC does with a
disturbance state: on a sloped wall it integrates the shortfall of the measured speed along
the direction asked (the estimates' displacement) and adds it to the next command, within a
cap. On a floor (the wall's normal within ``climb_slope_deg`` of the support's) it does
nothing, so flat phantoms are driven exactly as without it; off the wall, on a hold or when
the robot is not seen it forgets. Only autonomous stacks have it
(:func:`~autonav.control.stack.make_control`): behind an operator's arbiter the fixtures'
command is final.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from autonav.control.arm import ArmState
from autonav.control.protocols import Actuator
from autonav.control.settings import ControlSettings
from autonav.messages import Actuation, Contact, ControlStatus, DesiredMotion, Estimate


def on_slope(contact: Contact, slope_deg: float) -> bool:
    """Whether the wall the robot rests on is tilted from the support plane by more than ``slope_deg``."""
    if contact.normal is None or contact.support_normal is None:
        return False
    c = float(np.asarray(contact.normal, float) @ np.asarray(contact.support_normal, float))
    return c < math.cos(math.radians(slope_deg))


class ClimbObserver:
    """An :class:`~autonav.control.protocols.Actuator` that adds the measured climbing shortfall to ``inner``'s command.

    Parameters
    ----------
    inner : Actuator
        The actuator that turns the (boosted) velocity into a magnet command.
    settings : ControlSettings
        ``climb_gain_1_s``, ``climb_boost_max_mm_s``, ``climb_slope_deg``, ``period_s``.
    """

    def __init__(self, inner: Actuator, settings: ControlSettings) -> None:
        self.inner = inner
        self.s = settings
        self.boost_mm_s = 0.0  # the speed added along the direction asked, mm/s
        self._last: tuple[float, np.ndarray, np.ndarray, float] | None = None  # t, p (mm), u, speed wanted (mm/s)

    @property
    def name(self) -> str:
        return self.inner.name

    def reset(self) -> None:
        self.boost_mm_s = 0.0
        self._last = None
        self.inner.reset()

    def __call__(self, motion: DesiredMotion, est: Estimate, arm: ArmState, contact: Contact, t_s: float) -> Actuation:
        s = self.s
        v = np.asarray(motion.velocity_mm_s, float)
        speed = float(np.linalg.norm(v))
        if motion.status is not ControlStatus.OK or not est.valid or speed <= 1e-9 or s.climb_gain_1_s <= 0:
            self.boost_mm_s, self._last = 0.0, None
            return self.inner(motion, est, arm, contact, t_s)
        p = np.asarray(est.position_mm, float)
        u = v / speed
        if not on_slope(contact, s.climb_slope_deg):
            self.boost_mm_s = 0.0
        elif self._last is not None and 0.0 < t_s - self._last[0] <= 3.0 * s.period_s:
            t0, p0, u0, wanted = self._last
            dt = t_s - t0
            measured = float((p - p0) @ u0) / dt
            b = self.boost_mm_s + s.climb_gain_1_s * (wanted - measured) * dt
            self.boost_mm_s = min(max(b, 0.0), s.climb_boost_max_mm_s)
        self._last = (t_s, p, u, speed)  # the speed wanted, not the boosted one: the shortfall is against it
        if self.boost_mm_s > 0.0:
            motion = replace(motion, velocity_mm_s=v + self.boost_mm_s * u)
        return self.inner(motion, est, arm, contact, t_s)
