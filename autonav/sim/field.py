"""Cycle-averaged field of the spinning magnet at the robot: dipole model and finite-cylinder truth.

A magnet spinning about its axis n_a gives, at every point, a field rotating about n_h with a
weakest value B_min over the cycle and a mean gradient pull on a robot whose moment follows
the field. These averages are symmetric about n_a, so for the finite cylinder (magpylib,
diametrically magnetized, the simulator's truth) they are tabulated once on a (rho, z) grid
in the magnet's frame and interpolated bilinearly; the dipole model evaluates the shared
closed forms of :mod:`autonav.control.magnetics`. SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from autonav.control import magnetics as mg

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FieldAtRobot:
    """Cycle-averaged field quantities at the robot (SI).

    Attributes
    ----------
    n_h : (3,) float
        Unit axis the field rotates about (right-hand sense), world frame.
    b_min_T : float
        Weakest field over a revolution, T.
    force_per_moment : (3,) float
        Mean pull on a robot of unit moment (multiply by |m_robot|, A m^2) that follows the field, N/(A m^2).
    """

    n_h: FloatArray
    b_min_T: float
    force_per_moment: FloatArray


class FieldModel(Protocol):
    """What the simulator needs from a magnet model."""

    def at(self, p_m: FloatArray, n_a: FloatArray, phase_rad: float) -> FieldAtRobot: ...

    def static_force_per_moment(self, p_m: FloatArray, n_a: FloatArray, phase_rad: float) -> FloatArray: ...


@dataclass(frozen=True)
class DipoleField:
    """The MPC's model: a point dipole (shared closed forms)."""

    moment_A_m2: float

    def at(self, p_m: FloatArray, n_a: FloatArray, phase_rad: float) -> FieldAtRobot:
        n_h = mg.field_axis_for_magnet_axis(p_m, n_a)
        b_min = float(mg.min_field_over_cycle(self.moment_A_m2, p_m))
        f = mg.mean_attractive_force(self.moment_A_m2, 1.0, p_m, n_a, samples=8)
        return FieldAtRobot(np.asarray(n_h), b_min, np.asarray(f))

    def static_force_per_moment(self, p_m: FloatArray, n_a: FloatArray, phase_rad: float) -> FloatArray:
        u, v = mg.perpendicular_basis(n_a)
        m = self.moment_A_m2 * (u * math.cos(phase_rad) + v * math.sin(phase_rad))
        B = mg.dipole_field(m, p_m)
        G = mg.dipole_field_gradient(m, p_m)
        return np.asarray(G.T @ (B / np.linalg.norm(B)))


class CylinderField:
    """Cycle averages of a spinning magnet tabulated on (rho, z): finite cylinder (magpylib) or dipole.

    ``source="cylinder"`` (the simulator's truth) is a diametrically magnetized finite
    cylinder computed by magpylib; ``source="dipole"`` tabulates the shared closed forms the
    same way, so both run at the same speed in the simulator.

    Parameters
    ----------
    moment_A_m2, diameter_m, length_m : float
        The magnet; polarization J = mu0 |m| / V along a diameter.
    extent_m : float
        Table half-size; beyond it the dipole model is used (the cylinder is a dipole there).
    step_m : float
        Table spacing.
    phases : int
        Phases per revolution for the averages.
    """

    def __init__(
        self,
        moment_A_m2: float,
        diameter_m: float,
        length_m: float,
        extent_m: float = 0.45,
        step_m: float = 0.004,
        phases: int = 12,
        source: str = "cylinder",
    ) -> None:
        import magpylib as magpy

        self.moment_A_m2 = float(moment_A_m2)
        self.dipole = DipoleField(moment_A_m2)
        vol = math.pi * (diameter_m / 2) ** 2 * length_m
        J = mg.MU0 * moment_A_m2 / vol
        self._magnet = magpy.magnet.Cylinder(dimension=(diameter_m, length_m), polarization=(J, 0.0, 0.0))
        self.rho = np.arange(0.0, extent_m + step_m / 2, step_m)
        self.z = np.arange(-extent_m, extent_m + step_m / 2, step_m)
        self.step = step_m
        R, Z = np.meshgrid(self.rho, self.z, indexing="ij")
        th = 2 * np.pi * np.arange(phases) / phases
        # Field at phase th at point (rho, 0, z) = R_th B_0(R_-th p).
        c, s = np.cos(th), np.sin(th)
        px = R[None] * c[:, None, None]
        py = -R[None] * s[:, None, None]
        pz = np.broadcast_to(Z[None], px.shape)
        pts = np.stack([px, py, pz], axis=-1).reshape(-1, 3)
        if source == "cylinder":
            B0 = np.asarray(self._magnet.getB(pts)).reshape(phases, *R.shape, 3)
        else:
            m = np.array([moment_A_m2, 0.0, 0.0])
            r = np.maximum(np.linalg.norm(pts, axis=1, keepdims=True), 1e-6)
            B0 = (mg.MU0 / (4 * np.pi) * (3 * pts * (pts @ m)[:, None] / r**5 - m / r**3)).reshape(phases, *R.shape, 3)
        self.source = source
        Bx = c[:, None, None] * B0[..., 0] - s[:, None, None] * B0[..., 1]
        By = s[:, None, None] * B0[..., 0] + c[:, None, None] * B0[..., 1]
        B = np.stack([Bx, By, B0[..., 2]], axis=-1)
        mag = np.linalg.norm(B, axis=-1)
        b_min = mag.min(axis=0)
        # Rotation axis: mean of B(th) x B(th + dth), normalized.
        cr = np.cross(B, np.roll(B, -1, axis=0)).sum(axis=0)
        nh = cr / np.maximum(np.linalg.norm(cr, axis=-1, keepdims=True), 1e-30)
        g_rho, g_z = np.gradient(mag, step_m, step_m, axis=(1, 2))
        self._table = np.stack([b_min, nh[..., 0], nh[..., 2], g_rho.mean(axis=0), g_z.mean(axis=0)], axis=-1)
        self._table.setflags(write=False)
        self._z0 = float(self.z[0])
        self._ni, self._nj = len(self.rho) - 1, len(self.z) - 1

    def _lookup(self, rho: float, z: float) -> list[float] | None:
        fi = rho / self.step
        fj = (z - self._z0) / self.step
        i, j = int(fi), int(fj)
        if i >= self._ni or j < 0 or j >= self._nj:
            return None
        a, b = fi - i, fj - j
        # Plain floats: numpy on 5-vectors costs more than the arithmetic (simulator hot loop).
        (t00, t01), (t10, t11) = self._table[i : i + 2, j : j + 2].tolist()
        wa, wb = 1.0 - a, 1.0 - b
        return [wa * (wb * t00[k] + b * t01[k]) + a * (wb * t10[k] + b * t11[k]) for k in range(5)]

    def at(self, p_m: FloatArray, n_a: FloatArray, phase_rad: float) -> FieldAtRobot:
        px, py, pz = p_m.tolist() if isinstance(p_m, np.ndarray) else (float(c) for c in p_m)
        ax, ay, az = n_a.tolist() if isinstance(n_a, np.ndarray) else (float(c) for c in n_a)
        z = px * ax + py * ay + pz * az
        rx, ry, rz = px - z * ax, py - z * ay, pz - z * az
        rho = math.sqrt(rx * rx + ry * ry + rz * rz)
        v = self._lookup(rho, z)
        if v is None:
            return self.dipole.at(np.asarray(p_m, float), np.asarray(n_a, float), phase_rad)
        if rho < 1e-12:  # on the spin axis: the radial terms vanish, any perpendicular will do
            rx, ry, rz = (float(c) for c in mg.perpendicular_basis(np.array([ax, ay, az]))[0])
        else:
            rx, ry, rz = rx / rho, ry / rho, rz / rho
        b_min, c_rho, c_z, g_rho, g_z = v
        hx, hy, hz = c_rho * rx + c_z * ax, c_rho * ry + c_z * ay, c_rho * rz + c_z * az
        hn = math.sqrt(hx * hx + hy * hy + hz * hz)
        n_h = np.array([hx / hn, hy / hn, hz / hn])
        f = np.array([g_rho * rx + g_z * ax, g_rho * ry + g_z * ay, g_rho * rz + g_z * az])
        return FieldAtRobot(n_h, b_min, f)

    def static_force_per_moment(self, p_m: FloatArray, n_a: FloatArray, phase_rad: float) -> FloatArray:
        # A non-spinning magnet's pull uses the dipole closed form: a magpylib call per
        # simulation step would cost more than the rest of the step (bead pulling mode).
        return self.dipole.static_force_per_moment(p_m, n_a, phase_rad)

    def exact_field(self, p_m: FloatArray, n_a: FloatArray, phase_rad: float) -> FloatArray:
        """magpylib's field of the cylinder at ``p_m`` (for tests and figures), T."""
        u, v = mg.perpendicular_basis(n_a)
        m_dir = u * math.cos(phase_rad) + v * math.sin(phase_rad)
        # Magnet frame: x along the moment, z along the spin axis.
        Rm = np.column_stack([m_dir, np.cross(n_a, m_dir), n_a])
        local = Rm.T @ np.asarray(p_m, float)
        return Rm @ np.asarray(self._magnet.getB(local))
