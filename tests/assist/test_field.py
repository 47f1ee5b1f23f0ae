"""The assist map on branch-v1: candidates, gates, directions along the centerline, lumen widths."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.assist.field import build_assist_map
from autonav.episode.assets import WorldAssets
from autonav.errors import SettingsError
from tests.assist.conftest import assert_b1_too_narrow, goals_of

B3_DIR = np.array([np.cos(np.radians(-30.0)), np.sin(np.radians(-30.0)), 0.0])  # the lower branch


def test_candidates_are_the_open_goals_and_the_start_end(branch_map):
    names = [c.name for c in branch_map.candidates]
    assert names[:2] == ["END_B2", "END_B3"]
    assert len(names) == 3 and names[2].startswith("end ")  # the trunk's open start
    start_end = branch_map.candidates[2].position_mm
    assert 0.0 <= start_end[0] <= 3.5 and abs(start_end[1]) < 0.5  # within a radius of the open end at x = 0


def test_too_narrow_branch_is_gated_past_the_junction(branch_map, branch):
    (gate,) = branch_map.gates
    assert gate.name == "END_B1" and gate.why.startswith("too narrow")
    # The upper branch leaves the junction (60, 0) at +30 degrees; the gate is on it, just past
    # the junction's inscribed sphere, its normal pointing up the branch.
    d = gate.point_mm[:2] - np.array([60.0, 0.0])
    assert np.degrees(np.arctan2(d[1], d[0])) == pytest.approx(30.0, abs=6.0)
    assert 2.0 < np.linalg.norm(d) < 10.0
    assert gate.normal @ np.array([np.cos(np.radians(30)), np.sin(np.radians(30)), 0.0]) > 0.95
    behind = branch_map.points_mm[branch_map.forbidden]
    assert np.all(behind[:, 1] > 0.5) and behind[:, 0].max() > 100.0


def test_direction_follows_the_centerline_to_each_goal(branch_map):
    names = [c.name for c in branch_map.candidates]
    k3, k2 = names.index("END_B3"), names.index("END_B2")
    on_trunk = np.array([30.0, 0.0, 0.0])
    assert branch_map.direction(k3, on_trunk, 6.0) @ np.array([1.0, 0, 0]) > 0.99
    in_b3 = np.array([60.0, 0.0, 0.0]) + 20.0 * B3_DIR
    assert branch_map.direction(k3, in_b3, 6.0) @ B3_DIR > 0.99
    # From inside branch 3, END_B2 lies back through the junction.
    assert branch_map.direction(k2, in_b3, 6.0) @ B3_DIR < -0.9
    assert branch_map.cost_mm[k3, branch_map.nearest(in_b3)] == pytest.approx(
        np.linalg.norm(branch_map.candidates[k3].position_mm - in_b3), rel=0.05
    )


def test_half_widths_are_the_lumen_radius_on_the_trunk(branch_map):
    trunk = (branch_map.points_mm[:, 0] > 10) & (branch_map.points_mm[:, 0] < 50)
    hw = branch_map.half_width_mm[trunk]
    r = branch_map.radius_mm[trunk]
    assert np.allclose(hw[:, 0], r, atol=0.3) and np.allclose(hw[:, 1], r, atol=0.3)
    assert np.allclose(np.abs(branch_map.lateral[trunk] @ np.array([0.0, 1.0, 0.0])), 1.0, atol=1e-6)


def test_forbid_adds_a_gate_and_unknown_names_are_refused(branch):
    cl = WorldAssets.of(branch).centerline
    m = build_assist_map(cl, goals_of(branch), branch.robot.radius_mm, ("END_B2",))
    why = {g.name: g.why for g in m.gates}
    assert set(why) == {"END_B1", "END_B2"} and why["END_B2"] == "forbidden"
    assert_b1_too_narrow(why["END_B1"])
    assert [c.name for c in m.candidates][0] == "END_B3"
    with pytest.raises(SettingsError, match="no goal or branch end named 'NOPE'.*END_B1"):
        build_assist_map(cl, goals_of(branch), branch.robot.radius_mm, ("NOPE",))
    with pytest.raises(SettingsError, match="every goal and branch end is forbidden"):
        build_assist_map(cl, goals_of(branch), branch.robot.radius_mm, ("END_B2", "END_B3", m.candidates[-1].name))


def test_anatomy_map_keeps_narrow_branches_open(branch):
    m = build_assist_map(WorldAssets.of(branch).centerline, goals_of(branch), branch.robot.radius_mm, gate_narrow=False)
    assert "END_B1" in [c.name for c in m.candidates] and not m.gates
    assert m.points_mm.flags.writeable is False


def test_behind_gate_means_past_its_plane_not_only_nearest_to_a_sample_behind_it(branch_map):
    (gate,) = branch_map.gates
    assert branch_map.behind_gate(gate.point_mm + 0.3 * gate.normal) is gate
    # In front of the plane on the floor (z = -1.8 mm), where a sample behind the gate can be the
    # nearest one in 3-D: not entered.
    floor = gate.point_mm - 0.4 * gate.normal + np.array([0.0, 0.0, -1.8])
    assert branch_map.behind_gate(floor) is None
    assert branch_map.behind_gate(np.array([30.0, 0.0, 0.0])) is None


def test_a_branch_narrowing_only_beyond_its_goal_stays_open(branch):
    # END_B1's cone narrows to r = 0.5 mm at its tip and to 0.68 mm at its goal: closed for the
    # 0.75 mm helix either way. For a robot of r = 0.55 mm the goal fits (the tip does not).
    cl = WorldAssets.of(branch).centerline
    assert [g.name for g in build_assist_map(cl, goals_of(branch), 0.75).gates] == ["END_B1"]
    m = build_assist_map(cl, goals_of(branch), 0.55)
    assert not m.gates and "END_B1" in [c.name for c in m.candidates]
