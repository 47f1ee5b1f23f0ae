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
        # Reversal is a negative frequency, never an axis flip: the axis stays within 120
        # degrees of where it is (the hysteresis that keeps a right-angle turn from chattering).
        assert float(n_h @ cur) >= -0.5


def test_a_right_angle_turn_does_not_chatter(worlds):
    """A bead rolling along +x turns to +y under a command that wobbles by +-17 degrees about +y."""
    loc = Locomotion.of(params_from_spec(worlds["maze-v1"].robot))
    floor = np.array([0.0, 0.0, 1.0])
    v_x = np.array([4.0, 0.0, 0.0])
    cur, _ = field_for_velocity(loc, v_x, np.array([0.0, 1.0, 0.0]), floor)
    targets = []
    for k in range(6):
        v = np.array([1.2 * (-1) ** k, 4.0, 0.0])
        n_h, f = field_for_velocity(loc, v, cur, floor)
        assert np.allclose(velocity_mm_s(loc, n_h, floor, f), v, atol=1e-9)
        targets.append(n_h)
    # One side for every wobble: the arm's axis turns one way instead of chasing both.
    assert min(float(a @ targets[0]) for a in targets) > 0.8
    # A command straight back is still a reversal, not a half turn of the axis.
    n_h, f = field_for_velocity(loc, -v_x, cur, floor)
    assert f < 0 and float(n_h @ cur) > 0.99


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


def test_sliding_is_coulomb_friction_then_drag_on_the_excess():
    from autonav.control.locomotion import slide_velocity_mm_s

    w, drag = 1e-4, 0.01  # N, N s / m
    for deg in (10.0, 20.0, 35.0, 60.0):
        th = np.radians(deg)
        n = (0.0, -np.sin(th), np.cos(th))  # a floor rising towards +y
        vx, vy, vz, sliding = slide_velocity_mm_s((0.0, 0.0, -w), n, 0.3, drag)
        excess = w * np.sin(th) - 0.3 * w * np.cos(th)
        assert sliding == (excess > 0)
        speed = 1e3 * max(excess, 0.0) / drag
        assert np.hypot(np.hypot(vx, vy), vz) == pytest.approx(speed, abs=1e-12)
        if sliding:  # down the slope: along -y and down
            assert vy < 0 and vz < 0 and abs(vx) < 1e-15
            assert vy * n[1] + vz * n[2] == pytest.approx(0.0, abs=1e-12)  # along the wall


def test_the_actuation_rolls_faster_up_a_slope_it_would_slide_down(worlds):
    from autonav.control.actuation import ActuationMap
    from autonav.control.arm import ArmLimits, ArmState
    from autonav.control.settings import ControlSettings
    from autonav.messages import Contact

    w = worlds["aorta-v1"]
    act = ActuationMap(
        params_from_spec(w.robot),
        ArmLimits.from_world(w),
        ControlSettings(),
        w.magnet.moment_A_m2,
        fluid_density_kg_m3=1000.0,
    )
    p = np.array([0.0, 0.0, 0.0])
    arm = ArmState(p + np.array([0.0, 0.0, -80.0]), np.array([0.0, 1.0, 0.0]), 0.0, 0.0)  # magnet straight below
    level = Contact(np.array([0.0, 0.0, 1.0]))
    assert np.allclose(act.slide_mm_s(p, arm, level), 0.0)  # weight and pull into the floor: nothing slides
    assert np.allclose(act.slide_mm_s(p, arm, Contact(None)), 0.0)
    th = np.radians(40.0)
    slope = Contact(np.array([0.0, -np.sin(th), np.cos(th)]))  # rising towards +y
    slide = act.slide_mm_s(p, arm, slope)
    assert slide[1] < 0  # it would slide back down, towards -y
    # Asked to climb at 2 mm/s along +y, the field is asked for more than 2 mm/s of rolling.
    from autonav.messages import DesiredMotion, Estimate

    est = Estimate(0.0, p, np.zeros(3), np.zeros((3, 3)), True, "truth")
    up = act(DesiredMotion(0.0, np.array([0.0, 2.0, 0.0])), est, arm, slope, 0.0)
    flat = act(DesiredMotion(0.0, np.array([0.0, 2.0, 0.0])), est, arm, level, 0.0)
    assert abs(up.command.frequency_hz) > abs(flat.command.frequency_hz)
