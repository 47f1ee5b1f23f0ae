"""The control stack for a run: policy -> arbiter -> actuator, built by name.

``"mpc"`` (default): the cascaded MPC policy and the actuation map; ``"pursuit"``: pure
pursuit and the actuation map; ``"nmpc"``: the cascaded MPC's plan as the reference of the
full NMPC actuator. A bead follows its route as a helix does, or (``ControlSettings.bead_path``
"stepwise") makes its straight moves one at a time, as the seed's operator did in its maze.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from autonav.control.actuation import ActuationMap
from autonav.control.arbiter import IdentityArbiter
from autonav.control.arm import ArmLimits, ArmState
from autonav.control.cmpc import CascadedMPC
from autonav.control.observer import ClimbObserver
from autonav.control.protocols import Actuator, Arbiter, Policy
from autonav.control.pursuit import PurePursuit
from autonav.control.robots import RobotParams
from autonav.control.settings import ControlSettings, MPCSettings
from autonav.control.stepwise import StepwiseMoves
from autonav.errors import SettingsError
from autonav.messages import Actuation, Contact, DesiredMotion, Estimate, OperatorInput, Route

CONTROLLERS = ("mpc", "nmpc", "pursuit")
ACTUATIONS = ("auto", "map", "nmpc")


@dataclass(frozen=True)
class ControlStep:
    """One pass through the stack: what the policy wanted, what the arbiter let through, what was commanded."""

    proposed: DesiredMotion
    motion: DesiredMotion
    actuation: Actuation
    solve_ms: float


@dataclass
class ControlStack:
    """Policy, arbiter and actuator of a run (state lives in the policy and the actuator)."""

    policy: Policy
    actuator: Actuator
    arbiter: Arbiter = field(default_factory=IdentityArbiter)
    name: str = ""  # the summary's ``controller``; the policy's name when empty

    def __post_init__(self) -> None:
        if not self.name:
            self.name = self.policy.name

    def reset(self) -> None:
        self.policy.reset()
        self.actuator.reset()

    def __call__(
        self,
        est: Estimate,
        route: Route,
        arm: ArmState,
        contact: Contact,
        t_s: float,
        operator: OperatorInput | None = None,
    ) -> ControlStep:
        t0 = time.perf_counter()
        proposed = self.policy(est, route, arm, contact, t_s)
        motion = self.arbiter(proposed, est, operator, t_s)
        act = self.actuator(motion, est, arm, contact, t_s)
        return ControlStep(proposed, motion, act, 1e3 * (time.perf_counter() - t0))


def make_control(
    name: str,
    robot: RobotParams,
    limits: ArmLimits,
    magnet_moment_A_m2: float,
    settings: ControlSettings | None = None,
    mpc: MPCSettings | None = None,
    arbiter: Arbiter | None = None,
    actuation: str = "auto",
    fluid_density_kg_m3: float = 1000.0,
) -> ControlStack:
    """The stack by name: "mpc" (default), "nmpc", "pursuit"; a bead's stepwise moves when asked for.

    ``actuation`` "auto" is the controller's own (the NMPC for "nmpc", the map otherwise);
    "map" or "nmpc" puts that actuator behind any policy.
    """
    cs = settings or ControlSettings()
    act = ActuationMap(robot, limits, cs, magnet_moment_A_m2, fluid_density_kg_m3=fluid_density_kg_m3)
    policy: Policy
    actuator: Actuator = act
    if actuation not in ACTUATIONS:
        raise SettingsError(f"unknown actuation {actuation!r} ({', '.join(ACTUATIONS)})")
    qp = mpc if mpc is None or mpc.solver in ("qrqp", "osqp") else None  # an NLP solver is the NMPC's
    if name in ("mpc", "nmpc"):
        policy = CascadedMPC(act, qp)
    elif name == "pursuit":
        policy = PurePursuit(act)
    else:
        raise SettingsError(f"unknown controller {name!r} ({', '.join(CONTROLLERS)})")
    if cs.climb_gain_1_s > 0 and arbiter is None:
        # Autonomous runs only: behind an operator's arbiter the fixtures' command is final (a
        # boost along it would carry the robot through a gate it holds), and a person at the
        # stick makes up a shortfall on a slope by pushing on.
        actuator = ClimbObserver(act, cs)
    if actuation == "nmpc" or (actuation == "auto" and name == "nmpc"):
        from autonav.control.nmpc import NonlinearMPC  # builds an NLP: only when asked for

        actuator = NonlinearMPC(act, mpc)
    stepwise = robot.kind == "bead" and cs.bead_path == "stepwise"
    if stepwise:
        policy = StepwiseMoves(policy, cs.goal_tolerance_mm)
    label = f"stepwise+{name}" if stepwise else name
    return ControlStack(policy, actuator, arbiter or IdentityArbiter(), label)
