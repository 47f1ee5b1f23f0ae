"""Bead mode: one straight move of the route at a time, as the seed solved its maze."""

from __future__ import annotations

import dataclasses

import numpy as np

from autonav.control.arm import ArmState
from autonav.control.protocols import Policy
from autonav.control.reference import plane_distance, unit
from autonav.messages import Contact, DesiredMotion, Estimate, Route


def move_segment(route: Route, k: int, spacing_mm: float = 0.5) -> Route:
    """Move ``k`` of the route (its straight segment ``moves_mm[k] -> moves_mm[k + 1]``) as a route.

    The lumen radius along the move comes from the route points nearest to it.
    """
    a, b = route.moves_mm[k], route.moves_mm[k + 1]
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing_mm)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = a + t * (b - a)
    d = np.linalg.norm(route.points_mm[None, :, :] - pts[:, None, :], axis=2)
    rad = route.radius_mm[np.argmin(d, axis=1)]
    arc = np.linalg.norm(pts - a, axis=1)
    tan = np.repeat(unit(b - a)[None], n, axis=0)
    return Route(pts, rad, arc, tan, np.zeros(n), np.array([a, b]), route.robot_radius_mm, route.margin_mm)


class StepwiseMoves:
    """Wraps a policy: it tracks the current move's segment; the move ends when the robot is
    within ``goal_tolerance_mm`` of its end point (in the contact plane), and the next one starts from there.

    The move being made (1-based) is reported in :attr:`DesiredMotion.move`.
    """

    def __init__(self, inner: Policy, goal_tolerance_mm: float) -> None:
        self.inner = inner
        self.name = f"stepwise+{inner.name}"
        self.tol = goal_tolerance_mm
        self.move = 0
        self._sub: Route | None = None

    def reset(self) -> None:
        self.move = 0
        self._sub = None
        self.inner.reset()

    def __call__(self, est: Estimate, route: Route, arm: ArmState, contact: Contact, t_s: float) -> DesiredMotion:
        last = len(route.moves_mm) - 2
        # A move's end counts as reached in the plane of the wall the robot rests on (its centre
        # rides a radius above the wall, off the centerline's depth).
        while (
            self.move < last
            and plane_distance(est.position_mm - route.moves_mm[self.move + 1], contact.support_normal) <= self.tol
        ):
            self.move += 1
            self._sub = None
            self.inner.reset()
        if self._sub is None:
            self._sub = move_segment(route, min(self.move, last))
        out = self.inner(est, self._sub, arm, contact, t_s)
        return dataclasses.replace(out, move=self.move + 1)
