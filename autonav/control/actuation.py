"""The actuation map: a desired robot velocity -> field axis and signed frequency -> magnet command.

The locomotion model (:mod:`autonav.control.locomotion`) gives the field axis and frequency
for the velocity on the wall the robot rests on (:class:`~autonav.messages.Contact`); the
Mahoney-Abbott inverse (:mod:`autonav.control.magnetics`) gives the magnet's spin axis that
produces that field axis at the robot; a placement loop moves the magnet towards its nominal
offset from the robot. Every command is rate-limited to what the arm can do in one period,
projected into the workspace and capped at gamma x step-out, so nothing beyond a limit is
ever sent. Units: mm, s, Hz, rad; SI only inside the magnetics.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autonav.control import magnetics as mg
from autonav.control.arm import ArmLimits, ArmState
from autonav.control.contact import load_N
from autonav.control.locomotion import Locomotion, field_for_velocity, slide_velocity_mm_s
from autonav.control.reference import unit
from autonav.control.robots import RobotParams
from autonav.control.settings import ControlSettings
from autonav.messages import Actuation, Contact, ControlStatus, DesiredMotion, Estimate, MagnetCommand

FloatArray = NDArray[np.float64]


def slerp(a: FloatArray, b: FloatArray, t: float) -> FloatArray:
    """Unit vector a fraction ``t`` of the way from unit ``a`` to unit ``b`` on the great circle."""
    ang = math.acos(float(np.clip(a @ b, -1.0, 1.0)))
    if ang < 1e-9:
        return b
    if abs(ang - math.pi) < 1e-6:
        perp = unit(np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0]))
        return unit(a * math.cos(t * ang) + perp * math.sin(t * ang))
    return unit((math.sin((1 - t) * ang) * a + math.sin(t * ang) * b) / math.sin(ang))


def current_field_axis(robot_mm: FloatArray, arm: ArmState) -> FloatArray:
    """Rotation axis of the field at the robot from the arm's present magnet pose (unit)."""
    return np.asarray(mg.field_axis_for_magnet_axis((robot_mm - arm.position_mm) * 1e-3, arm.axis))


def hold_command(arm: ArmState, t_s: float, limits: ArmLimits | None = None) -> MagnetCommand:
    """No rotation; the magnet stays at the arm's current pose (moved into ``limits``' workspace).

    The arm follows straight steps between commanded poses, and a step around the keep-out
    margin's rounded corner cuts it by up to a few hundredths of a millimetre: a hold at that
    pose would itself be refused, so with ``limits`` it holds at the nearest allowed pose.
    """
    pos = arm.position_mm if limits is None else limits.project_workspace(arm.position_mm)
    return MagnetCommand(pos, arm.axis, 0.0, t_s)


@dataclass(frozen=True)
class ActuationMap:
    """Maps a desired robot velocity to a magnet command, within the arm's limits.

    Parameters
    ----------
    robot : RobotParams
    limits : ArmLimits
    settings : ControlSettings
    magnet_moment_A_m2 : float
    """

    robot: RobotParams
    limits: ArmLimits
    settings: ControlSettings
    magnet_moment_A_m2: float
    locomotion: Locomotion = field(init=False)
    name: str = "map"
    # The load's slide on a sloped wall, where it opposes the wanted velocity, is made up for in
    # the speed asked of the field (:meth:`slide_mm_s`); water and gravity along -z by default.
    fluid_density_kg_m3: float = 1000.0
    gravity: tuple[float, float, float] = (0.0, 0.0, -1.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "locomotion", Locomotion.of(self.robot))

    @property
    def mm_per_rev(self) -> float:
        """Advance per revolution, mm: k_v for the helix, eta 2 pi R for a rolling bead."""
        return self.locomotion.mm_per_rev

    def max_speed_mm_s(self, distance_mm: float | None = None) -> float:
        """Speed bound from the motor limit and gamma x step-out at this magnet distance (nominal offset when None)."""
        if distance_mm is None:
            distance_mm = float(np.linalg.norm(np.asarray(self.settings.magnet_offset_mm)))
        f_so = self.robot.step_out_hz(
            float(mg.min_field_over_cycle(self.magnet_moment_A_m2, np.array([distance_mm * 1e-3, 0, 0])))
        )
        f_lim = min(self.limits.max_frequency_hz, self.settings.gamma * f_so)
        return self.mm_per_rev * f_lim

    def field_for_velocity(
        self, v_mm_s: FloatArray, current_n_h: FloatArray, contact_normal: FloatArray | None
    ) -> tuple[FloatArray, float]:
        """(n_h, signed f) that moves the robot at ``v_mm_s`` (:func:`~autonav.control.locomotion.field_for_velocity`)."""
        return field_for_velocity(self.locomotion, v_mm_s, current_n_h, contact_normal)

    def command(
        self,
        robot_mm: FloatArray,
        arm: ArmState,
        n_h: FloatArray,
        f_hz: float,
        t_s: float,
        offset_mm: FloatArray | None = None,
    ) -> tuple[MagnetCommand, dict[str, Any]]:
        """Magnet command: placement loop, Mahoney-Abbott axis, every limit respected."""
        s = self.settings
        lim = self.limits
        dt = s.period_s
        target = robot_mm + (np.asarray(s.magnet_offset_mm) if offset_mm is None else offset_mm)
        target = lim.project_workspace(target)
        step = target - arm.position_mm
        # One command per period: a step the arm can make within the period is never clipped.
        vmax = 0.9 * lim.max_speed_mm_s * dt
        n = float(np.linalg.norm(step))
        pos = arm.position_mm + (step * (vmax / n) if n > vmax else step)
        pos = lim.project_workspace(pos)
        # Axis for the desired field axis at the robot, from where the magnet will be.
        want = np.asarray(mg.magnet_axis_for_field_axis((robot_mm - pos) * 1e-3, n_h))
        ang = math.acos(float(np.clip(want @ arm.axis, -1.0, 1.0)))
        max_ang = 0.9 * lim.max_axis_rate_rad_s * dt
        axis = want if ang <= max_ang else slerp(arm.axis, want, max_ang / ang)
        r_mm = float(np.linalg.norm(robot_mm - pos))
        c = float(mg.min_field_over_cycle(self.magnet_moment_A_m2, np.array([r_mm * 1e-3, 0, 0])))
        f_lim = min(lim.max_frequency_hz, s.gamma * self.robot.step_out_hz(c))
        f = float(np.clip(f_hz, -f_lim, f_lim))
        # While the axis is still turning the field points elsewhere: scale the speed down.
        achieved = np.asarray(mg.field_axis_for_magnet_axis((robot_mm - pos) * 1e-3, axis))
        align = float(achieved @ n_h)
        if align < 0.7:
            f *= max(0.0, align)
        return MagnetCommand(pos, unit(axis), f, t_s), {
            "f_limit_hz": f_lim,
            "magnet_distance_mm": r_mm,
            "axis_alignment": align,
        }

    def slide_mm_s(self, robot_mm: FloatArray, arm: ArmState, contact: Contact) -> FloatArray:
        """How the load would slide the robot along the wall it rests on, mm/s, twin frame.

        The load is the submerged weight and the spinning magnet's cycle-averaged pull from the
        arm's present pose, the simulator's; the friction is static (no slide where it holds).
        On a slope that friction cannot hold, rolling must outrun the slide: the actuation adds
        the part of it that opposes the desired velocity to the speed it asks of the field.
        """
        if contact.normal is None:
            return np.zeros(3)
        load = load_N(
            self.robot,
            self.fluid_density_kg_m3,
            self.magnet_moment_A_m2,
            np.asarray(arm.position_mm, float) - robot_mm,
            arm.axis,
            self.gravity,
        )
        lx, ly, lz = (float(c) for c in load)
        nx, ny, nz = (float(c) for c in contact.normal)
        vx, vy, vz, _ = slide_velocity_mm_s(
            (lx, ly, lz), (nx, ny, nz), self.robot.mu_static, self.robot.slide_drag_N_s_m
        )
        return np.array([vx, vy, vz])

    def reset(self) -> None:
        return None

    def __call__(self, motion: DesiredMotion, est: Estimate, arm: ArmState, contact: Contact, t_s: float) -> Actuation:
        """The :class:`~autonav.control.protocols.Actuator` stage: hold unless the motion is OK."""
        t0 = time.perf_counter()
        if motion.status is not ControlStatus.OK:
            return Actuation(hold_command(arm, t_s, self.limits), motion.status, motion.detail)
        p = est.position_mm
        v = np.asarray(motion.velocity_mm_s, float)
        speed = float(np.linalg.norm(v))
        if speed > 0:
            # Only the slide against the wanted direction is made up for, along that direction:
            # the robot climbs where it is asked to go, and no motion is added across it (a
            # fixture's held direction, a curved wall's side the robot would settle from).
            u = v / speed
            v = v + max(0.0, -float(self.slide_mm_s(p, arm, contact) @ u)) * u
        n_h, f = self.field_for_velocity(v, current_field_axis(p, arm), contact.support_normal)
        cmd, info = self.command(p, arm, n_h, f, t_s)
        return Actuation(cmd, ControlStatus.OK, "", 1e3 * (time.perf_counter() - t0), info)
