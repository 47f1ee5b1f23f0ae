"""Rotating-permanent-magnet physics, written once for the simulator and the MPC.

Every function takes NumPy arrays *or* CasADi symbols (SX/MX/DM) and returns the same kind,
so the simulator evaluates exactly the expressions the MPC differentiates. SI units
throughout: moments in A m^2, positions in m (``p`` is the field point minus the magnet
centre), fields in T, forces in N, torques in N m, frequencies in Hz.

References: Abbott, Diller, Petruska, Annu. Rev. Control Robot. Auton. Syst. 3:57 (2020)
for the dipole field, force and torque; Mahoney & Abbott, IEEE TRO 30(2):411 (2014) for the
rotating-dipole field axis and its inverse (see shared/reference/physics.md).
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

MU0 = 4e-7 * math.pi  # T m / A

Vec = Any  # (3,) ndarray or a 3x1 CasADi expression


def _is_casadi(*xs: Any) -> bool:
    return any(isinstance(x, (ca.SX, ca.MX, ca.DM)) for x in xs)


def _dot(a: Vec, b: Vec) -> Any:
    return ca.dot(a, b) if _is_casadi(a, b) else float(np.dot(a, b)) if np.ndim(a) == 1 else np.sum(a * b, axis=-1)


def _norm(a: Vec) -> Any:
    return ca.norm_2(a) if _is_casadi(a) else np.linalg.norm(a, axis=-1)


def _cross(a: Vec, b: Vec) -> Vec:
    return ca.cross(a, b) if _is_casadi(a, b) else np.cross(a, b)


def _col(a: Vec) -> Vec:
    if _is_casadi(a):
        return a
    return np.asarray(a, dtype=float)


def dipole_field(m: Vec, p: Vec) -> Vec:
    """Field of a point dipole, B = mu0 / (4 pi r^3) (3 p^ p^T - I) m.

    Parameters
    ----------
    m : (3,) float, A m^2
        Dipole moment.
    p : (3,) float, m
        Field point relative to the dipole.

    Returns
    -------
    (3,) float, T
    """
    m, p = _col(m), _col(p)
    r = _norm(p)
    pm = _dot(p, m)
    return MU0 / (4 * math.pi) * (3 * p * pm / r**5 - m / r**3)


def dipole_field_gradient(m: Vec, p: Vec) -> Vec:
    """Jacobian dB_i/dp_j of :func:`dipole_field`, (3, 3), T/m.

    dB_i/dp_j = 3 mu0 / (4 pi r^5) [m_i p_j + m_j p_i + (p.m) delta_ij - 5 (p.m) p_i p_j / r^2]
    """
    m, p = _col(m), _col(p)
    r = _norm(p)
    pm = _dot(p, m)
    k = 3 * MU0 / (4 * math.pi * r**5)
    if _is_casadi(m, p):
        return k * (ca.mtimes(m, p.T) + ca.mtimes(p, m.T) + pm * ca.DM.eye(3) - 5 * pm * ca.mtimes(p, p.T) / r**2)
    return k * (np.outer(m, p) + np.outer(p, m) + pm * np.eye(3) - 5 * pm * np.outer(p, p) / r**2)


def dipole_force(m_robot: Vec, m_magnet: Vec, p: Vec) -> Vec:
    """Force on a dipole ``m_robot`` at ``p`` from ``m_magnet``: F = grad(m_robot . B), N."""
    G = dipole_field_gradient(m_magnet, p)
    if _is_casadi(G, m_robot):
        return ca.mtimes(G.T, m_robot)
    return G.T @ np.asarray(m_robot, float)


def torque(m_robot: Vec, B: Vec) -> Vec:
    """Magnetic torque m x B, N m."""
    return _cross(m_robot, B)


def _H_times(p: Vec, v: Vec) -> Vec:
    """(3 p^ p^T - I) v."""
    r = _norm(p)
    return 3 * p * _dot(p, v) / r**2 - v


def _Hinv_times(p: Vec, v: Vec) -> Vec:
    """(3/2 p^ p^T - I) v, the inverse of H = 3 p^ p^T - I."""
    r = _norm(p)
    return 1.5 * p * _dot(p, v) / r**2 - v


def field_axis_for_magnet_axis(p: Vec, n_a: Vec) -> Vec:
    """Axis n_h about which the field at ``p`` rotates when the magnet spins about ``n_a``.

    n_h = H^-1 n_a / |H^-1 n_a| (the sense of rotation is kept because det H > 0).
    """
    p, n_a = _col(p), _col(n_a)
    v = _Hinv_times(p, n_a)
    return v / _norm(v)


def magnet_axis_for_field_axis(p: Vec, n_h: Vec) -> Vec:
    """Mahoney-Abbott inverse: the magnet spin axis n_a = H n_h / |H n_h| giving field axis ``n_h`` at ``p``."""
    p, n_h = _col(p), _col(n_h)
    v = _H_times(p, n_h)
    return v / _norm(v)


def min_field_over_cycle(m_norm: float | Any, p: Vec) -> Any:
    """Weakest field over one revolution, c(r) = mu0 |m| / (4 pi r^3), T (any spin axis)."""
    return MU0 * m_norm / (4 * math.pi * _norm(_col(p)) ** 3)


def rotating_field(m_norm: float, p: Vec, n_a: Vec, theta: float | Any) -> Vec:
    """Field at ``p`` when the moment points along u cos(theta) + v sin(theta), with (u, v, n_a) right-handed."""
    n_a = _col(n_a)
    u, v = perpendicular_basis(n_a)
    m = (
        m_norm * (u * np.cos(theta) + v * np.sin(theta))
        if not _is_casadi(n_a, theta)
        else m_norm * (u * ca.cos(theta) + v * ca.sin(theta))
    )
    return dipole_field(m, p)


def perpendicular_basis(n: Vec) -> tuple[Vec, Vec]:
    """Unit u, v with (u, v, n) right-handed; smooth away from n = +-y."""
    if _is_casadi(n):
        # Symbolic: a fixed reference (y) keeps the expression smooth; singular only for n = +-y.
        ref = ca.DM([0.0, 1.0, 0.0])
        uc = ca.cross(ref, n)
        uc = uc / ca.norm_2(uc)
        return uc, ca.cross(n, uc)
    nn = np.asarray(n, float)
    a = np.array([0.0, 1.0, 0.0]) if abs(nn[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(a, nn)
    u /= np.linalg.norm(u)
    return u, np.cross(nn, u)


def mean_attractive_force(m_magnet_norm: float, m_robot_norm: float, p: Vec, n_a: Vec, samples: int = 16) -> Vec:
    """Cycle-averaged force on a robot whose moment follows the rotating field (m_r || B), N.

    F(theta) = |m_r| grad|B|; averaged over ``samples`` phases of one revolution.
    """
    p, n_a = _col(p), _col(n_a)
    cas = _is_casadi(p, n_a)
    acc: Any = ca.DM.zeros(3) if cas else np.zeros(3)
    for k in range(samples):
        th = 2 * math.pi * k / samples
        B = rotating_field(m_magnet_norm, p, n_a, th)
        u, v = perpendicular_basis(n_a)
        m = m_magnet_norm * (u * math.cos(th) + v * math.sin(th))
        G = dipole_field_gradient(m, p)
        bhat = B / _norm(B)
        # grad|B| = G^T B^ ; force on an aligned moment of fixed size.
        acc = acc + (ca.mtimes(G.T, bhat) if cas else G.T @ bhat)
    return m_robot_norm * acc / samples


def step_out_frequency(m_robot_norm: float | Any, field_T: float | Any, rot_drag_N_m_s: float) -> Any:
    """Step-out frequency f_so = |m| B / (2 pi c_eff), Hz."""
    return m_robot_norm * field_T / (2 * math.pi * rot_drag_N_m_s)


def mean_spin_frequency(f_hz: float, f_so_hz: float) -> float:
    """Mean robot spin rate for a field spinning at ``f_hz`` (signed): f below step-out, f - sqrt(f^2 - f_so^2) above."""
    a = abs(f_hz)
    if a <= f_so_hz:
        return f_hz
    return math.copysign(a - math.sqrt(a * a - f_so_hz * f_so_hz), f_hz)


def magnet_moment(remanence_T: float, diameter_m: float, length_m: float) -> float:
    """Moment of a uniformly magnetized cylinder, |m| = B_r V / mu0, A m^2."""
    return remanence_T * math.pi * (diameter_m / 2) ** 2 * length_m / MU0
