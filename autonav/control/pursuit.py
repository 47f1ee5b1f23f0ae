"""Pure pursuit, the baseline policy: head for the route point one look-ahead ahead, at the cruise speed."""

from __future__ import annotations

import time

import numpy as np

from autonav.control.actuation import ActuationMap
from autonav.control.arm import ArmState
from autonav.control.reference import progress, stop_reason, target_speed, unit
from autonav.messages import Contact, DesiredMotion, Estimate, Route


class PurePursuit:
    """The ``"pursuit"`` policy."""

    name = "pursuit"

    def __init__(self, actuation: ActuationMap) -> None:
        self.settings = actuation.settings
        self.v_cap = actuation.max_speed_mm_s()

    def reset(self) -> None:
        return None

    def __call__(self, est: Estimate, route: Route, arm: ArmState, contact: Contact, t_s: float) -> DesiredMotion:
        t0 = time.perf_counter()
        s = self.settings
        why = stop_reason(est, route, s, contact.support_normal)
        if why:
            return DesiredMotion.hold(t_s, why)
        p = est.position_mm
        _, s_here, _ = progress(route, p, contact.support_normal)
        j = int(np.searchsorted(route.arc_length_mm, s_here + s.lookahead_mm))
        target = route.points_mm[min(j, len(route.points_mm) - 1)]
        v = unit(target - p) * target_speed(s, route.length_mm - s_here, self.v_cap)
        return DesiredMotion(t_s, v, solve_ms=1e3 * (time.perf_counter() - t0))
