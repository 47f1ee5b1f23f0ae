"""The three control stages, one small Protocol each: Policy -> Arbiter -> Actuator.

A policy says how the robot should move (a velocity, and the horizon it expects), an
arbiter may blend or constrain that (a person's command, virtual fixtures; identity by
default), and an actuator turns the result into a magnet command within the arm's limits.
The loop (:class:`autonav.loop.Navigator`) calls them in that order each frame, so a fake of
any one can stand in for it in tests.
"""

from __future__ import annotations

from typing import Protocol

from autonav.control.arm import ArmState
from autonav.messages import Actuation, Contact, DesiredMotion, Estimate, OperatorInput, Route


class Policy(Protocol):
    """Estimate and route in, desired motion out (state: warm starts, the current move)."""

    name: str

    def reset(self) -> None: ...

    def __call__(self, est: Estimate, route: Route, arm: ArmState, contact: Contact, t_s: float) -> DesiredMotion: ...


class Arbiter(Protocol):
    """Blends or constrains the policy's motion, e.g. with an operator's input."""

    name: str

    def __call__(
        self, motion: DesiredMotion, est: Estimate, operator: OperatorInput | None, t_s: float
    ) -> DesiredMotion: ...


class Actuator(Protocol):
    """Desired motion in, a magnet command within the arm's limits out."""

    @property
    def name(self) -> str: ...

    def reset(self) -> None: ...

    def __call__(
        self, motion: DesiredMotion, est: Estimate, arm: ArmState, contact: Contact, t_s: float
    ) -> Actuation: ...
