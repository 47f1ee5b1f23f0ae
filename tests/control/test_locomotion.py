"""The locomotion model: written once, the same for floats, NumPy and CasADi; its inverse inverts it."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from autonav.control.locomotion import Locomotion, field_for_velocity, velocity_mm_s
from autonav.control.robots import params_from_spec


@pytest.mark.parametrize("wid", ["branch-v1", "maze-v1"])
def test_the_inverse_gives_the_wanted_velocity_on_the_wall(worlds, wid):
    loc = Locomotion.of(params_from_spec(worlds[wid].robot))
    rng = np.random.default_rng(3)
    floor = np.array([0.0, 0.0, 1.0])
    for _ in range(50):
        v = np.r_[rng.normal(0, 5, 2), 0.0]  # mm/s in the floor's plane
        cur = rng.normal(size=3)
        cur /= np.linalg.norm(cur)
        n_h, f = field_for_velocity(loc, v, cur, floor)
        got = np.array(velocity_mm_s(loc, n_h, floor, f))
        assert np.allclose(got, v, atol=1e-9)
        assert float(n_h @ cur) >= 0  # reversal is a negative frequency, never an axis flip


def test_without_contact_a_helix_swims_and_a_bead_cannot_move(worlds):
    helix = Locomotion.of(params_from_spec(worlds["branch-v1"].robot))
    bead = Locomotion.of(params_from_spec(worlds["maze-v1"].robot))
    v = np.array([1.0, -2.0, 0.5])
    n_h, f = field_for_velocity(helix, v, np.array([1.0, 0.0, 0.0]), None)
    assert np.allclose(velocity_mm_s(helix, n_h, (0.0, 0.0, 0.0), f), v)
    cur = np.array([0.0, 1.0, 0.0])
    n_h, f = field_for_velocity(bead, v, cur, None)
    assert f == 0.0 and np.array_equal(n_h, cur)


def test_casadi_and_numpy_evaluate_one_expression(worlds):
    loc = Locomotion.of(params_from_spec(worlds["branch-v1"].robot))
    h, n, f = ca.SX.sym("h", 3), ca.SX.sym("n", 3), ca.SX.sym("f")
    F = ca.Function("v", [h, n, f], [ca.vertcat(*velocity_mm_s(loc, h, n, f))])
    hv, nv = np.array([0.6, 0.8, 0.0]), np.array([0.0, 0.0, 1.0])
    assert np.allclose(np.array(F(hv, nv, 7.0)).ravel(), velocity_mm_s(loc, hv, nv, 7.0))
