"""Closed-form checks of the shared magnet physics."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from autonav.control import magnetics as mg
from autonav.sim.field import CylinderField, DipoleField

RNG = np.random.default_rng(7)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def test_on_axis_and_equatorial_field():
    m = 113.0
    for z in (0.1, 0.2, 0.35):
        B = mg.dipole_field(np.array([0, 0, m]), np.array([0, 0, z]))
        assert B == pytest.approx([0, 0, mg.MU0 * m / (2 * math.pi * z**3)], rel=1e-12)
        Be = mg.dipole_field(np.array([0, 0, m]), np.array([z, 0, 0]))
        assert Be == pytest.approx([0, 0, -mg.MU0 * m / (4 * math.pi * z**3)], rel=1e-12)


def test_gradient_and_force_match_finite_differences():
    h = 1e-7
    for _ in range(20):
        m = RNG.normal(size=3) * 50
        ms = RNG.normal(size=3) * 1e-3
        p = unit(RNG.normal(size=3)) * RNG.uniform(0.08, 0.3)
        G = mg.dipole_field_gradient(m, p)
        Gfd = np.column_stack(
            [(mg.dipole_field(m, p + h * e) - mg.dipole_field(m, p - h * e)) / (2 * h) for e in np.eye(3)]
        )
        assert np.allclose(G, Gfd, rtol=1e-6, atol=1e-12)
        F = mg.dipole_force(ms, m, p)
        Ffd = np.array(
            [(ms @ mg.dipole_field(m, p + h * e) - ms @ mg.dipole_field(m, p - h * e)) / (2 * h) for e in np.eye(3)]
        )
        assert np.allclose(F, Ffd, rtol=1e-6, atol=1e-15)


def test_torque_is_cross_product():
    assert mg.torque(np.array([1.0, 0, 0]), np.array([0, 1.0, 0])) == pytest.approx([0, 0, 1.0])


def test_axis_maps_are_inverse_and_match_special_cases():
    for _ in range(50):
        p = unit(RNG.normal(size=3)) * 0.15
        n_h = unit(RNG.normal(size=3))
        n_a = mg.magnet_axis_for_field_axis(p, n_h)
        assert np.allclose(mg.field_axis_for_magnet_axis(p, n_a), n_h, atol=1e-12)
    p = np.array([0, 0, 0.15])
    assert np.allclose(mg.field_axis_for_magnet_axis(p, np.array([0, 0, 1.0])), [0, 0, 1])  # axial: same axis
    assert np.allclose(mg.field_axis_for_magnet_axis(p, np.array([1.0, 0, 0])), [-1, 0, 0])  # radial: reversed


def test_rotating_field_turns_about_n_h_with_weakest_value_c():
    for _ in range(20):
        p = unit(RNG.normal(size=3)) * RNG.uniform(0.1, 0.25)
        n_a = unit(RNG.normal(size=3))
        th = np.linspace(0, 2 * np.pi, 1441)
        B = np.array([mg.rotating_field(113.0, p, n_a, t) for t in th])
        c = mg.min_field_over_cycle(113.0, p)
        assert np.linalg.norm(B, axis=1).min() == pytest.approx(c, rel=1e-5)
        assert np.linalg.norm(B, axis=1).max() <= 2 * c * (1 + 1e-9)
        n_h = mg.field_axis_for_magnet_axis(p, n_a)
        assert np.abs(B @ n_h).max() < 1e-12 * np.abs(B).max() + 1e-15  # the field stays in the plane normal to n_h
        turn = np.cross(B[:-1], B[1:]) @ n_h
        assert np.all(turn > 0)  # and turns right-handed about n_h


def test_casadi_symbols_give_the_same_numbers():
    p = ca.SX.sym("p", 3)
    n = ca.SX.sym("n", 3)
    f = ca.Function(
        "f",
        [p, n],
        [mg.field_axis_for_magnet_axis(p, n), mg.magnet_axis_for_field_axis(p, n), mg.min_field_over_cycle(113.0, p)],
    )
    pv, nv = np.array([0.05, -0.1, 0.12]), unit([0.3, 0.2, 0.9])
    a, b, c = f(pv, nv)
    assert np.allclose(np.array(a).ravel(), mg.field_axis_for_magnet_axis(pv, nv))
    assert np.allclose(np.array(b).ravel(), mg.magnet_axis_for_field_axis(pv, nv))
    assert float(c) == pytest.approx(mg.min_field_over_cycle(113.0, pv))
    m = ca.SX.sym("m", 3)
    g = ca.Function("g", [m, p], [mg.dipole_field(m, p), mg.dipole_field_gradient(m, p)])
    B, G = g([1.0, 2.0, 3.0], pv)
    assert np.allclose(np.array(B).ravel(), mg.dipole_field(np.array([1.0, 2, 3]), pv))
    assert np.allclose(np.array(G), mg.dipole_field_gradient(np.array([1.0, 2, 3]), pv))


def test_mean_attractive_force_axial_closed_form():
    p = np.array([0, 0, 0.15])  # robot 15 cm along the spin axis
    F = mg.mean_attractive_force(113.0, 1e-3, p, np.array([0, 0, 1.0]), samples=64)
    c = mg.min_field_over_cycle(113.0, p)
    assert F == pytest.approx([0, 0, -3 * 1e-3 * c / 0.15], rel=1e-6)  # toward the magnet, 3 |m| c / r


def test_step_out_and_mean_spin_rate():
    f_so = mg.step_out_frequency(1e-3, 1e-3, 1e-9)
    assert f_so == pytest.approx(1e-6 / (2 * math.pi * 1e-9))
    assert mg.mean_spin_frequency(0.5 * f_so, f_so) == 0.5 * f_so
    assert mg.mean_spin_frequency(2 * f_so, f_so) == pytest.approx(2 * f_so - math.sqrt(3) * f_so)
    assert mg.mean_spin_frequency(-2 * f_so, f_so) == pytest.approx(-(2 - math.sqrt(3)) * f_so)


def test_magnet_moment_of_n52_cylinder():
    assert mg.magnet_moment(1.45, 0.05, 0.05) == pytest.approx(113, rel=0.01)  # physics.md table


def test_cylinder_converges_to_dipole_far_away():
    cyl = CylinderField(113.0, 0.05, 0.05)
    n_a = unit([0.2, 0.1, 1.0])
    errs = []
    for r in (0.06, 0.12, 0.3):
        p = unit([1.0, 0.4, 0.7]) * r
        b_cyl = cyl.exact_field(p, n_a, 0.3)
        b_dip = mg.rotating_field(113.0, p, n_a, 0.3)
        errs.append(np.linalg.norm(b_cyl - b_dip) / np.linalg.norm(b_dip))
    assert errs[0] > errs[1] > errs[2]
    # A realistic near-field mismatch that vanishes like (size / r)^2 far away.
    assert errs[0] > 0.02 and errs[2] < 5e-3
    assert errs[1] / errs[2] > 3.0
    # The tabulated cycle averages agree with the dipole far away too.
    dip = DipoleField(113.0)
    p = unit([1.0, 0.4, 0.7]) * 0.3
    a, b = cyl.at(p, n_a, 0.0), dip.at(p, n_a, 0.0)
    assert a.b_min_T == pytest.approx(b.b_min_T, rel=5e-3)
    assert float(a.n_h @ b.n_h) > 0.9999
