"""How a spinning field moves the robot, written once for the simulator, the actuation map and the NMPC.

Cycle-averaged model (shared/reference/physics.md, sections 2-3): a helix swims along the
field's rotation axis ``n_h`` at ``a f_bar`` (``a`` = handedness x advance per revolution,
``f_bar`` the mean spin frequency, which drops past step-out), and whatever rests on a wall
with inward normal ``n`` rolls at ``b f (n_h x n)`` (``b`` = rolling efficiency x 2 pi R). A
bead only rolls. "No contact" is a zero normal: nothing rolls, a helix still swims.

:func:`velocity_mm_s` takes floats, NumPy arrays or CasADi symbols (component-wise
arithmetic, like :mod:`autonav.control.magnetics`), so the simulator's hot loop and the
NMPC's model are one expression. :func:`field_for_velocity` is its inverse for the actuation
map (NumPy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autonav.control.robots import RobotParams

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Locomotion:
    """The two coefficients of the model, mm per revolution.

    Attributes
    ----------
    swim_mm_per_rev : float
        ``a``: signed advance along ``n_h`` per revolution (handedness included; 0 for a bead).
    roll_mm_per_rev : float
        ``b``: advance per revolution when rolling on a wall.
    """

    swim_mm_per_rev: float
    roll_mm_per_rev: float

    @classmethod
    def of(cls, robot: RobotParams) -> Locomotion:
        b = robot.roll_efficiency * 2 * math.pi * robot.radius_m * 1e3
        a = robot.handedness * robot.m_per_rev * 1e3 if robot.kind == "helix" else 0.0
        return cls(a, b)

    @property
    def mm_per_rev(self) -> float:
        """Advance per revolution of the main mode: swimming for a helix, rolling for a bead."""
        return abs(self.swim_mm_per_rev) if self.swim_mm_per_rev else self.roll_mm_per_rev


def velocity_mm_s(loc: Locomotion, n_h: Any, n_contact: Any, f_swim_hz: Any, f_roll_hz: Any | None = None) -> tuple:
    """Robot velocity from the spinning field, mm/s: ``a f_swim n_h + b f_roll (n_h x n_contact)``.

    Parameters
    ----------
    loc : Locomotion
    n_h : (3,) float or CasADi
        Unit rotation axis of the field at the robot.
    n_contact : (3,) float or CasADi
        Unit inward normal of the wall the robot rests on; zeros for no contact.
    f_swim_hz : float or CasADi
        Spin frequency the helix follows (the mean one past step-out), Hz.
    f_roll_hz : float or CasADi, optional
        Frequency of rolling (the magnet's), Hz; ``f_swim_hz`` when omitted.

    Returns
    -------
    tuple of 3 (floats or CasADi expressions), mm/s, twin frame
    """
    fr = f_swim_hz if f_roll_hz is None else f_roll_hz
    a, b = loc.swim_mm_per_rev, loc.roll_mm_per_rev
    hx, hy, hz = n_h[0], n_h[1], n_h[2]
    nx, ny, nz = n_contact[0], n_contact[1], n_contact[2]
    ks, kr = a * f_swim_hz, b * fr
    return (
        ks * hx + kr * (hy * nz - hz * ny),
        ks * hy + kr * (hz * nx - hx * nz),
        ks * hz + kr * (hx * ny - hy * nx),
    )


def _unit(v: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


_REVERSE_BELOW = -0.5  # cos 120 degrees: see field_for_velocity


def field_for_velocity(
    loc: Locomotion, v_mm_s: FloatArray, current_n_h: FloatArray, n_contact: FloatArray | None
) -> tuple[FloatArray, float]:
    """The inverse of :func:`velocity_mm_s` below step-out: (n_h, signed f) that moves the robot at ``v_mm_s``.

    On a wall a spinning helix also rolls sideways, so its field axis is turned by
    ``atan(b / a)`` for the sum to point where wanted; a bead rolls along ``n_h x n``. The
    sign of ``f`` keeps ``n_h`` near ``current_n_h`` (reversing is a negative frequency, not
    an axis flip), with hysteresis: it reverses only when the forward axis is more than 120
    degrees away. At a right-angle turn the forward axis lies near 90 degrees from the present
    one, and a plain sign test flipped the target with every small wobble of the command: the
    arm's axis, turning at its rate limit, chased targets on opposite sides and the bead rocked
    on the spot at the corner (the maze's corners under a noisy operator: 8 s each). Without
    contact a helix swims along ``v``; a bead cannot be moved by rotation (``f = 0``).
    """
    speed = float(np.linalg.norm(v_mm_s))
    if speed < 1e-9:
        return current_n_h, 0.0
    a, b = loc.swim_mm_per_rev, loc.roll_mm_per_rev
    hand = 1.0 if a >= 0 else -1.0
    if a != 0.0:
        if n_contact is None:
            n_h, f = _unit(v_mm_s) * hand, speed / abs(a)
        else:
            n = _unit(np.asarray(n_contact, float))
            v_t = v_mm_s - float(v_mm_s @ n) * n
            if float(np.linalg.norm(v_t)) < 1e-9:
                n_h, f = _unit(v_mm_s) * hand, speed / abs(a)
            else:
                u = _unit(v_t)
                w = np.cross(n, u)
                # Swimming a along n_h, rolling b along n_h x n (signs flip together with f and handedness).
                psi = math.atan2(b, abs(a) * hand)
                n_h = _unit(math.cos(psi) * u * hand + math.sin(psi) * w)
                f = float(np.linalg.norm(v_t)) / math.hypot(a, b)
    else:
        if n_contact is None:
            return current_n_h, 0.0
        n_h = _unit(np.cross(_unit(np.asarray(n_contact, float)), _unit(v_mm_s)))
        f = speed / b
    if float(n_h @ current_n_h) < _REVERSE_BELOW:
        n_h, f = -n_h, -f  # reverse with a negative frequency instead of flipping the axis
    return n_h, f


def slide_velocity_mm_s(
    load_N: tuple[float, float, float],
    normal: tuple[float, float, float],
    mu: float,
    slide_drag_N_s_m: float,
) -> tuple[float, float, float, bool]:
    """Sliding of a robot pressed on a wall: Coulomb friction, then linear drag on the excess.

    Written once for the simulator (its hot loop: plain floats) and the actuation map (which
    subtracts it from the velocity it asks of the field, so the robot climbs where the route
    climbs).

    Parameters
    ----------
    load_N : (3,) float, N, twin frame
        Submerged weight plus the magnet's pull on the robot.
    normal : (3,) float
        Unit inward normal of the supporting wall.
    mu : float
        Friction coefficient (static when at rest, kinetic when sliding).
    slide_drag_N_s_m : float
        Drag of the sliding contact, N s / m.

    Returns
    -------
    vx, vy, vz : float, mm/s
        Velocity along the wall (zero while friction holds).
    sliding : bool
    """
    lx, ly, lz = load_N
    nx, ny, nz = normal
    f_n = lx * nx + ly * ny + lz * nz
    tx, ty, tz = lx - f_n * nx, ly - f_n * ny, lz - f_n * nz
    ft = math.sqrt(tx * tx + ty * ty + tz * tz)
    excess = ft - mu * max(0.0, -f_n)
    if excess <= 0 or ft <= 0:
        return 0.0, 0.0, 0.0, False
    c = 1e3 * excess / (ft * slide_drag_N_s_m)
    return c * tx, c * ty, c * tz, True
