"""The full NMPC as actuator: a short solve on a known state, and the fallback when ipopt fails."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.control import magnetics as mg
from autonav.control.actuation import ActuationMap, current_field_axis
from autonav.control.arm import ArmLimits, ArmState
from autonav.control.nmpc import NonlinearMPC
from autonav.control.robots import params_from_spec
from autonav.control.settings import ControlSettings, MPCSettings
from autonav.messages import Contact, ControlStatus, DesiredMotion, Estimate
from autonav.runner import RunSettings, run_episode


@pytest.fixture(scope="module")
def setup(worlds):
    w = worlds["branch-v1"]
    limits = ArmLimits.from_world(w)
    act = ActuationMap(
        params_from_spec(w.robot, w.fluid.viscosity_Pa_s), limits, ControlSettings(), w.magnet.moment_A_m2
    )
    nmpc = NonlinearMPC(act, MPCSettings(horizon=8, solver="ipopt"))
    p = np.array(w.start.position_mm, float)
    pos = limits.project_workspace(p + np.array([0.0, 0.0, -150.0]))
    # The magnet's axis that makes the field at the robot turn about +x (the channel's axis).
    axis = np.asarray(mg.magnet_axis_for_field_axis((p - pos) * 1e-3, np.array([1.0, 0.0, 0.0])))
    return w, limits, nmpc, p, ArmState(pos, axis, 0.0, 0.0)


def test_a_short_solve_drives_the_helix_along_the_reference(setup):
    w, limits, nmpc, p, arm = setup
    dt = ControlSettings().period_s
    v = np.array([4.0, 0.0, 0.0])  # mm/s along the channel
    motion = DesiredMotion(0.0, v, horizon_mm=p + np.outer(dt * np.arange(1, 9), v), corridor_mm=np.full(8, 3.0))
    out = nmpc(motion, Estimate(0.0, p, np.zeros(3), np.eye(3) * 0.01), arm, Contact(np.array([0.0, 0.0, 1.0])), 0.0)
    assert out.status is ControlStatus.OK, out.detail
    assert limits.violations(out.command) == []
    # The model moves the helix along +x: the field axis the command makes, times the signed
    # frequency and the handedness, points forward (the NMPC and the simulator share this model).
    n_h = current_field_axis(p, ArmState(out.command.position_mm, out.command.axis, 0.0, 0.0))
    forward = float(n_h @ [1.0, 0.0, 0.0]) * out.command.frequency_hz * w.robot.handedness
    assert forward > 0.0
    assert abs(out.command.frequency_hz) <= limits.max_frequency_hz
    # Warm start: the next solve uses SQP/ipopt from the shifted solution and still succeeds.
    out2 = nmpc(motion, Estimate(dt, p + dt * v, v, np.eye(3) * 0.01), arm, Contact(np.array([0.0, 0.0, 1.0])), dt)
    assert out2.status is ControlStatus.OK


def test_a_failed_solve_falls_back_to_a_held_magnet(setup, monkeypatch):
    _, _, nmpc, p, arm = setup
    nmpc.reset()

    class Failing:
        def __call__(self, **kw):
            raise RuntimeError("Error in Function::call for 'nmpc_ipopt'\ninjected failure")

        def stats(self):
            return {"success": False}

    monkeypatch.setattr(nmpc, "_ipopt", Failing())
    motion = DesiredMotion(0.0, np.array([4.0, 0.0, 0.0]))
    out = nmpc(motion, Estimate(0.0, p, np.zeros(3), np.eye(3)), arm, Contact(np.array([0.0, 0.0, 1.0])), 1.0)
    assert out.status is ControlStatus.FALLBACK and "injected failure" in out.detail
    assert out.command.frequency_hz == 0.0 and np.array_equal(out.command.position_mm, arm.position_mm)
    assert nmpc.failures == 1


def test_a_held_motion_is_not_solved(setup):
    _, _, nmpc, p, arm = setup
    out = nmpc(DesiredMotion.hold(0.0, "at goal"), Estimate(0.0, p, np.zeros(3), np.eye(3)), arm, Contact(None), 0.0)
    assert out.status is ControlStatus.HOLD and out.detail == "at goal" and out.command.frequency_hz == 0.0


def test_in_closed_loop_the_nmpc_follows_the_route(worlds):
    """Four simulated seconds on branch-v1 with the NMPC as actuator: the helix makes way along the route."""
    s, log = run_episode(
        worlds["branch-v1"], RunSettings(goal="END_B2", controller="nmpc", perception="truth", max_time_s=4.0)
    )
    assert s["controller"] == "nmpc" and s["solver_failures"] == 0 and s["clipped_commands"] == 0
    assert s["wall_penetrations"] == 0
    start = np.asarray(log.truth_mm[0])
    assert float(log.truth_mm[-1][0] - start[0]) > 10.0  # mm along the main channel (+x)
    assert s["lateral_error_rms_mm"] < 1.0
