"""The arbiter stage on branch-v1's map: inference, blending, fixtures, deadman, modes, live requests."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.assist.arbiter import AssistArbiter, AssistSettings, GoalPosterior, way_of_most_mass
from autonav.assist.field import build_assist_map
from autonav.episode.assets import WorldAssets
from autonav.errors import SettingsError
from autonav.messages import ControlStatus, DesiredMotion, Estimate, OperatorInput

B3_DIR = np.array([np.cos(np.radians(-30.0)), np.sin(np.radians(-30.0)), 0.0])
DT = 1.0 / 15.0


def est(p, valid=True):
    return Estimate(0.0, np.asarray(p, float), np.zeros(3), np.eye(3) * 0.01, valid)


def policy(v=(6.0, 0.0, 0.0)):
    return DesiredMotion(0.0, np.asarray(v, float))


def op(v, dead=True):
    return OperatorInput(0.0, np.asarray(v, float), dead)


def drive(arb, p, u, n, a=(6.0, 0.0, 0.0), t0=0.0):
    out = None
    for i in range(n):
        out = arb(policy(a), est(p), op(u), t0 + i * DT)
    return out


def test_posterior_rises_for_the_goal_the_operator_heads_for_and_is_capped(branch_map):
    s = AssistSettings(p_max=0.9)
    post = GoalPosterior(branch_map, s)
    names = post.names
    p = np.array([60.0, 0.0, 0.0]) + 8.0 * B3_DIR
    for _ in range(150):
        post.update(p, 6.0 * B3_DIR, DT)
    k, pk, _gap = post.best()
    assert names[k] == "END_B3"
    assert pk == pytest.approx(0.9, abs=1e-9)  # capped, never certain
    assert post.p.sum() == pytest.approx(1.0)
    # Forgetting: with no commands it drifts back toward uniform.
    for _ in range(600):
        post.update(p, np.zeros(3), DT)
    assert post.p.max() < 0.6


def test_on_the_shared_trunk_the_two_forward_goals_stay_tied(branch_map):
    post = GoalPosterior(branch_map, AssistSettings())
    for _ in range(60):
        post.update(np.array([30.0, 0.0, 0.0]), np.array([6.0, 0.0, 0.0]), DT)
    p = dict(zip(post.names, post.p, strict=True))
    assert p["END_B2"] == pytest.approx(p["END_B3"], rel=0.02)
    assert p["END_B2"] > 5 * p[post.names[2]]  # the start end, behind the operator


def test_released_deadman_holds_in_the_same_frame(branch_map):
    arb = AssistArbiter(branch_map, AssistSettings(), 0.75)
    m = drive(arb, [30.0, 0, 0], [6.0, 0, 0], 5)
    assert m.status is ControlStatus.OK and np.linalg.norm(m.velocity_mm_s) > 1
    m = arb(policy(), est([30.0, 0, 0]), op([6.0, 0, 0], dead=False), 5 * DT)
    assert m.status is ControlStatus.HOLD and not np.any(m.velocity_mm_s)
    assert arb(policy(), est([30.0, 0, 0]), None, 6 * DT).status is ControlStatus.HOLD  # no operator at all


def test_teleop_passes_the_operator_capped_at_the_speed_limit(branch_map):
    arb = AssistArbiter(branch_map, AssistSettings(mode="teleop", speed_limit_mm_s=5.0), 0.75)
    m = arb(policy(), est([30.0, 0, 0]), op([0.0, 20.0, 0.0]), 0.0)
    assert np.allclose(m.velocity_mm_s, [0.0, 5.0, 0.0])  # straight into the wall: teleop has no fixtures


def test_assist_blends_toward_the_policy_when_the_operator_agrees(branch_map):
    arb = AssistArbiter(branch_map, AssistSettings(), 0.75)
    u = 6.0 * np.array([np.cos(0.3), np.sin(0.3), 0.0])  # forward, 17 degrees off the trunk's axis
    m = drive(arb, [30.0, 0, 0], u, 30)
    v = m.velocity_mm_s
    assert arb.state.authority > 0.3
    assert np.linalg.norm(v) == pytest.approx(6.0, rel=1e-6)  # the operator sets the pace
    assert abs(v[1]) < 0.5 * abs(u[1])  # the sideways part mostly removed
    # An operator who turns back gets no assist: authority follows agreement.
    m = drive(arb, [30.0, 0, 0], [-6.0, 0, 0], 1, t0=3.0)
    assert arb.state.authority == 0.0 and m.velocity_mm_s[0] < -5.0


def test_a_policy_at_a_near_stop_gives_way_to_the_way_to_the_goal(branch_map):
    # The policy creeping at 0.2 mm/s the wrong way (braking for a sharp turn, its direction
    # noise): scaled up to the operator's speed it used to push against the operator.
    arb = AssistArbiter(branch_map, AssistSettings(), 0.75)
    u = 6.0 * np.array([np.cos(0.1), np.sin(0.1), 0.0])
    m = drive(arb, [30.0, 0, 0], u, 30, a=(-0.15, 0.15, 0.0))
    v = m.velocity_mm_s
    assert arb.state.authority > 0.3
    assert v[0] > 0 and abs(v[1]) / np.linalg.norm(v) < 0.15  # along the trunk, toward both goals
    # A policy that moves is followed as before.
    m = drive(arb, [30.0, 0, 0], u, 5, a=(6.0, 0.0, 0.0), t0=3.0)
    assert m.velocity_mm_s[0] > 5.0 and abs(m.velocity_mm_s[1]) < 0.5 * abs(u[1])


def test_undecided_at_the_fork_the_pace_is_cut_and_on_the_trunk_it_is_not(branch_map):
    u = np.array([6.0, 0.0, 0.0])
    trunk = AssistArbiter(branch_map, AssistSettings(), 0.75)
    v_trunk = drive(trunk, [30.0, 0, 0], u, 30).velocity_mm_s
    assert np.linalg.norm(v_trunk) == pytest.approx(6.0, rel=1e-6)
    fork = AssistArbiter(branch_map, AssistSettings(), 0.75)
    v_fork = drive(fork, [61.0, 0, 0], u, 3).velocity_mm_s  # past the junction, the posterior split
    p = fork.state.posterior
    assert abs(p["END_B2"] - p["END_B3"]) < 0.2
    assert 0.5 * 6.0 - 1e-6 <= np.linalg.norm(v_fork) < 0.8 * 6.0
    off = AssistArbiter(branch_map, AssistSettings(fork_slowdown=0.0), 0.75)
    assert np.linalg.norm(drive(off, [61.0, 0, 0], u, 3).velocity_mm_s) == pytest.approx(6.0, rel=1e-6)


def test_the_way_of_most_mass_outweighs_the_one_likeliest_goal():
    x, y = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    dirs = np.array([x, x, y, -x, np.zeros(3)])  # two goals on ahead, a side branch, one behind, one here
    post = np.array([0.25, 0.2, 0.3, 0.15, 0.1])
    k, mass, lead = way_of_most_mass(post, dirs)
    assert k == 0  # the likelier of the two goals that share the way
    assert mass == pytest.approx(0.45)
    assert lead == pytest.approx(0.45 - 0.3)
    k, mass, lead = way_of_most_mass(np.array([0.2, 0.2, 0.5, 0.05, 0.05]), dirs)
    assert (k, mass, lead) == (2, pytest.approx(0.5), pytest.approx(0.1))


@pytest.fixture(scope="module")
def maze_map(worlds):
    w = worlds["maze-v1"]
    goals = [(g.name, np.asarray(g.position_mm, float)) for g in w.goals]
    return build_assist_map(WorldAssets.of(w).centerline, goals, w.robot.radius_mm)


def test_past_a_dead_end_the_assist_keeps_to_the_corridor_most_goals_take(maze_map):
    # maze-v1: the corridor runs along +x at y = 0; a dead end ("end 6") leaves it at x = 24
    # toward +y. The dead end is the likeliest single goal (0.3), the six goals on along the
    # corridor hold 0.6 together; an operator's command 40 degrees toward the dead end.
    arb = AssistArbiter(maze_map, AssistSettings(fork_slowdown=0.0), 0.75)
    names = arb.posterior.names
    p0 = np.array([21.0, 0.0, 0.0])
    dirs = arb.posterior.directions(p0)
    ahead = [k for k, n in enumerate(names) if n != "end 6" and dirs[k] @ np.array([1.0, 0, 0]) > 0.95]
    assert len(ahead) >= 3 and dirs[names.index("end 6")][1] > 0.5
    p = np.full(len(names), 0.1 / (len(names) - 1 - len(ahead)))
    p[ahead] = 0.6 / len(ahead)
    p[names.index("end 6")] = 0.3
    arb.posterior.log_p = np.log(p)
    u = 6.0 * np.array([np.cos(np.radians(40)), np.sin(np.radians(40)), 0.0])
    m = arb(policy((6.0, 0.0, 0.0)), est(p0), op(u), 0.0)  # the first frame: no new evidence
    assert arb.state.goal_inferred == "end 6"  # the inference reports the likeliest goal...
    v = m.velocity_mm_s
    # ...the assist keeps to the corridor: half the operator's turn at most (steered toward the
    # single likeliest goal, the command kept 31 of the operator's 40 degrees).
    assert np.degrees(np.arctan2(abs(v[1]), v[0])) < 20.0


def test_gate_stops_motion_into_a_closed_branch(branch_map):
    arb = AssistArbiter(branch_map, AssistSettings(), 0.75)
    (gate,) = branch_map.gates
    p = gate.point_mm - 0.3 * gate.normal  # just in front of the gate
    v, why = arb.constrain(p, 6.0 * gate.normal, DT)
    assert why == "gate END_B1"
    assert float(v @ gate.normal) <= 1e-9
    v, why = arb.constrain(gate.point_mm - 2.5 * gate.normal, -6.0 * gate.normal, DT)  # backing out is free
    assert why == "" and float(v @ gate.normal) == pytest.approx(-6.0)
    # Inside the margin (2 mm) it is held; past the plane (the robot coasted) pushed out;
    # farther than the margin it may come on.
    v, _ = arb.constrain(gate.point_mm - 0.3 * gate.normal, 6.0 * gate.normal, DT)
    assert float(v @ gate.normal) == pytest.approx(0.0, abs=1e-9)
    across = np.cross(gate.normal, [0.0, 0.0, 1.0])
    v, _ = arb.constrain(gate.point_mm - 0.3 * gate.normal, 6.0 * gate.normal + 2.0 * across, DT)
    assert float(v @ across) < 2.0 * (1 - 0.7 * 0.85) + 1e-9  # sideways motion damped near the plane
    v, why = arb.constrain(gate.point_mm + 0.2 * gate.normal, 6.0 * gate.normal, DT)
    assert why == "gate END_B1" and float(v @ gate.normal) < -2.0
    v, why = arb.constrain(gate.point_mm - 2.5 * gate.normal, 6.0 * gate.normal, DT)
    assert why == "" and float(v @ gate.normal) == pytest.approx(6.0)


def test_wall_fixture_keeps_the_margin(branch_map):
    s = AssistSettings(wall_margin_mm=0.2)
    arb = AssistArbiter(branch_map, s, 0.75)
    room = 3.0 - 0.75 - 0.2  # trunk radius 3 mm
    p = np.array([30.0, room - 0.05, 0.0])
    v, why = arb.constrain(p, np.array([0.0, 6.0, 0.0]), DT)
    assert why == "wall"
    assert p[1] + 2 * DT * v[1] <= room + 0.05  # it may close the last 0.05 mm, no more
    v, why = arb.constrain(np.array([30.0, 0.0, 0.0]), np.array([0.0, 6.0, 0.0]), DT)
    assert why == "" and v[1] == pytest.approx(6.0)  # far from the wall: untouched


def test_auto_needs_a_goal_and_the_deadman_and_yields_to_input(branch_map):
    arb = AssistArbiter(branch_map, AssistSettings(mode="auto", takeover_s=1.0), 0.75, auto_goal="END_B3")
    m = arb(policy(), est([30.0, 0, 0]), op([0, 0, 0], dead=False), 0.0)
    assert m.status is ControlStatus.HOLD
    m = arb(policy((6.0, 0, 0)), est([30.0, 0, 0]), op([0, 0, 0]), DT)
    assert m.status is ControlStatus.OK and np.allclose(m.velocity_mm_s, [6.0, 0, 0])  # the policy drives
    m = arb(policy((6.0, 0, 0)), est([30.0, 0, 0]), op([0, -4.0, 0]), 2 * DT)
    assert arb.state.in_charge == "operator (took over)" and m.velocity_mm_s[0] == 0.0
    m = arb(policy((6.0, 0, 0)), est([30.0, 0, 0]), op([0, 0, 0]), 2 * DT + 1.01)
    assert arb.state.in_charge == "autonomous"
    with pytest.raises(SettingsError, match="'END_B1' is not an open goal"):
        AssistArbiter(branch_map, AssistSettings(mode="auto"), 0.75, auto_goal="END_B1")


def test_live_requests_apply_at_the_next_frame_and_are_validated(branch_map):
    targets = []
    arb = AssistArbiter(branch_map, AssistSettings(), 0.75, set_goal=targets.append)
    arb.request(mode="teleop", speed_limit_mm_s=3.0)
    assert arb.mode == "assist"  # not yet
    m = arb(policy(), est([30.0, 0, 0]), op([6.0, 0, 0]), 0.0)
    assert arb.mode == "teleop" and np.allclose(m.velocity_mm_s, [3.0, 0, 0])
    arb.request(mode="auto", goal="END_B2")
    arb(policy(), est([30.0, 0, 0]), op([0, 0, 0]), DT)
    assert arb.mode == "auto" and arb.auto_goal == "END_B2"
    assert np.allclose(targets[-1], branch_map.candidates[0].position_mm)  # the policy now heads there
    with pytest.raises(SettingsError, match="unknown assist mode 'fly'"):
        arb.request(mode="fly")
    with pytest.raises(SettingsError, match="speed_limit_mm_s"):
        arb.request(speed_limit_mm_s=-1.0)
    with pytest.raises(SettingsError, match="not an open goal"):
        arb.request(goal="END_B1")
    assert arb.mode == "auto" and arb.s.speed_limit_mm_s == 3.0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("p_max", 1.0),
        ("authority_max", 1.5),
        ("speed_limit_mm_s", 0.0),
        ("on_input", "ignore"),
        ("beta_per_s", float("nan")),
    ],
)
def test_settings_refuse_bad_values(field, value):
    with pytest.raises(SettingsError, match=field):
        AssistSettings(**{field: value})
