"""Controllers: limits on random states, solver-failure fallback, reversal, closed-loop runs."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from autonav.control.actuation import current_field_axis
from autonav.control.arm import ArmLimits, ArmState, command_clips
from autonav.control.cmpc import CascadedMPC
from autonav.control.robots import params_from_spec
from autonav.control.settings import ControlSettings
from autonav.control.stack import make_control
from autonav.episode.assets import WorldAssets, centerline_for
from autonav.messages import ControlStatus, Estimate
from autonav.planning.route import plan_route
from autonav.runner import RunSettings, run_episode


@pytest.fixture(scope="module")
def branch_setup(worlds):
    w = worlds["branch-v1"]
    cl = centerline_for(w)
    route = plan_route(cl, np.array(w.start.position_mm), np.array(w.goal("END_B3").position_mm), w.robot)
    return w, route, ArmLimits.from_world(w), params_from_spec(w.robot)


def _floor(w, p):
    return WorldAssets.of(w).contact_model(ControlSettings().magnet_offset_mm).at(p)


@pytest.mark.parametrize("name", ["mpc", "pursuit"])
def test_commands_stay_within_limits_on_random_states(branch_setup, name):
    w, route, limits, robot = branch_setup
    ctrl = make_control(name, robot, limits, w.magnet.moment_A_m2, ControlSettings())
    rng = np.random.default_rng(5)
    period = ControlSettings().period_s
    for _ in range(60):
        i = rng.integers(0, len(route.points_mm))
        p = route.points_mm[i] + rng.normal(0, 0.3, 3)
        arm_pos = limits.project_workspace(p + rng.normal(0, 80, 3) + [0, 0, -150])
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        arm = ArmState(arm_pos, axis, float(rng.uniform(-50, 50)), 0.0)
        est = Estimate(0.0, p, rng.normal(0, 3, 3), np.eye(3) * 0.01)
        out = ctrl(est, route, arm, _floor(w, p), 0.0).actuation
        assert limits.violations(out.command) == [], out.detail
        assert command_clips(arm, out.command, limits, period, 0.0) == [], out.detail


def test_solver_failure_falls_back_to_a_safe_command(branch_setup, monkeypatch):
    w, route, limits, robot = branch_setup
    stack = make_control("mpc", robot, limits, w.magnet.moment_A_m2, ControlSettings())
    ctrl = stack.policy
    assert isinstance(ctrl, CascadedMPC)
    arm = ArmState(np.array([20.0, 0.0, -150.0]), np.array([0.0, 0.0, 1.0]), 10.0, 0.0)
    est = Estimate(0.0, route.points_mm[20], np.zeros(3), np.eye(3))
    (qp,) = ctrl._problems.values()  # the flat floor's QP, built up front
    real = qp.solver

    class Failing:
        def __call__(self, **kw):
            return real(**{**kw, "lbx": kw["ubx"] + 1.0})  # infeasible bounds

        def stats(self):
            return {"success": False, "return_status": "infeasible (injected)"}

    contact = _floor(w, est.position_mm)
    qp.solver = Failing()
    out = stack(est, route, arm, contact, 1.0).actuation
    assert out.status is ControlStatus.FALLBACK and "rotation stopped" in out.detail
    assert out.command.frequency_hz == 0.0 and np.allclose(out.command.position_mm, arm.position_mm)
    assert ctrl.failures == 1
    qp.solver = real
    out = stack(est, route, arm, contact, 1.1).actuation
    assert out.status is ControlStatus.OK and out.command.frequency_hz != 0.0


def test_reversal_uses_negative_frequency_not_an_axis_flip(branch_setup):
    w, route, limits, robot = branch_setup
    ctrl = make_control("pursuit", robot, limits, w.magnet.moment_A_m2, ControlSettings())
    p = route.points_mm[40]
    tangent = route.tangent[40]
    # An arm axis whose field at the robot points backwards along the route.
    from autonav.control.magnetics import magnet_axis_for_field_axis

    pos = p + np.array([0, 0, -150.0])
    n_h_back = -tangent
    axis = np.asarray(magnet_axis_for_field_axis((p - pos) * 1e-3, n_h_back))
    arm = ArmState(pos, axis, 0.0, 0.0)
    out = ctrl(Estimate(0.0, p, np.zeros(3), np.eye(3)), route, arm, _floor(w, p), 0.0).actuation
    assert out.command.frequency_hz < 0
    # The field axis stays roughly where it was (no 180-degree flip).
    new_field = current_field_axis(p, ArmState(out.command.position_mm, out.command.axis, 0.0, 0.0))
    assert float(new_field @ n_h_back) > 0.5


def test_runs_are_deterministic(worlds):
    w = worlds["branch-v1"]
    a, _ = run_episode(w, RunSettings(goal="END_B2", seed=3, max_time_s=8.0, perception="truth"))
    b, _ = run_episode(w, RunSettings(goal="END_B2", seed=3, max_time_s=8.0, perception="truth"))
    for s in (a, b):
        s.pop("_control_ms")
        s.pop("_total_ms")
        s.pop("latency_ms")
    assert a == b


def test_helix_reaches_b2_and_bead_solves_the_maze(worlds):
    s, _ = run_episode(worlds["branch-v1"], RunSettings(goal="END_B2", seed=1, perception="truth"))
    assert s["success"] and s["clipped_commands"] == 0 and s["solver_failures"] == 0
    assert s["lateral_error_rms_mm"] <= 0.5
    # The bead follows its route, slowed for the corners its axis must turn (stepwise moves
    # overshot each corner by about 1.4 mm: 0.49 mm RMS, X-ray).
    m, _ = run_episode(worlds["maze-v1"], RunSettings(seed=1, perception="truth"))
    assert m["success"] and m["clipped_commands"] == 0 and m["moves"] is None
    assert m["lateral_error_rms_mm"] <= 0.35 and m["lateral_error_max_mm"] <= 1.0
    # As the seed's operator did: one straight move at a time.
    cs = ControlSettings(period_s=1.0 / worlds["maze-v1"].imaging.pulse_rate_pps, bead_path="stepwise")
    m, _ = run_episode(worlds["maze-v1"], RunSettings(seed=1, perception="truth"), control=cs)
    assert m["success"] and m["moves"] <= 7 and m["clipped_commands"] == 0


def test_infeasible_goal_is_reported_not_run(worlds):
    s, _ = run_episode(worlds["branch-v1"], RunSettings(goal="END_B1"))
    assert s["success"] is False and s["reason"].startswith("no feasible route") and "does not fit" in s["reason"]


def test_cli_run_json_contract():
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "run", "branch-v1", "--goal", "END_B2", "--perception", "truth", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    keys = {
        "success",
        "reason",
        "time_to_goal_s",
        "path_length_mm",
        "lateral_error_rms_mm",
        "lateral_error_max_mm",
        "wall_contact_s",
        "clipped_commands",
        "moves",
        "solver_failures",
        "latency_ms",
        "safety_events",
    }
    assert keys <= set(s)
    assert {"p50", "p99", "max"} <= set(s["latency_ms"]["control"])
    bad = subprocess.run(
        [sys.executable, "-m", "autonav", "run", "branch-v1", "--goal", "END_B1", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert bad.returncode == 4 and json.loads(bad.stdout)["success"] is False
    bad = subprocess.run(
        [sys.executable, "-m", "autonav", "run", "branch-v1", "--goal", "NOPE"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert bad.returncode == 2 and "no goal named 'NOPE'" in bad.stderr


def test_only_an_autonomous_stack_has_the_climb_observer(branch_setup):
    # Behind an operator's arbiter the fixtures' command is final: a boost along it would carry
    # the robot through a gate it holds (found so: 37 entries into a closed branch, one seed).
    from autonav.control.actuation import ActuationMap
    from autonav.control.arbiter import IdentityArbiter
    from autonav.control.observer import ClimbObserver

    w, _, limits, robot = branch_setup
    auto = make_control("mpc", robot, limits, w.magnet.moment_A_m2, ControlSettings())
    assert isinstance(auto.actuator, ClimbObserver) and isinstance(auto.actuator.inner, ActuationMap)
    held = make_control("mpc", robot, limits, w.magnet.moment_A_m2, ControlSettings(), arbiter=IdentityArbiter())
    assert isinstance(held.actuator, ActuationMap)
    off = make_control("mpc", robot, limits, w.magnet.moment_A_m2, ControlSettings(climb_gain_1_s=0.0))
    assert isinstance(off.actuator, ActuationMap)
