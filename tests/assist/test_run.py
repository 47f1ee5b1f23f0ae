"""Closed-loop ``autonav assist`` runs on branch-v1 with simulated operators (truth perception: the
assist, not the detector, is under test), and the command-line contract."""

from __future__ import annotations

import json

import pytest

from autonav.assist.run import AssistRunSettings, run_assist, sim_operator
from autonav.cli import main
from autonav.runner import RunSettings
from tests.assist.conftest import assert_b1_too_narrow

CONTRACT = (
    "success",
    "reason",
    "mode",
    "goal_intended",
    "goal_inferred",
    "goal_inferred_at_s",
    "time_to_goal_s",
    "lateral_error_rms_mm",
    "wall_contact_s",
    "wall_penetrations",
    "forbidden_entries",
    "operator_effort",
    "authority_share",
)


def _run(world, goal, mode, kind="goal", forbid=(), max_time_s=60.0, seed=0):
    op = sim_operator(world, goal, kind, 0.6, 0.2, seed)
    rs = RunSettings(seed=seed, perception="truth", max_time_s=max_time_s)
    return run_assist(world, AssistRunSettings(mode=mode, goal=goal, forbid=forbid, run=rs), op)[0]


def test_assist_infers_the_goal_before_the_junction_and_reaches_it(branch):
    s = _run(branch, "END_B3", "assist")
    assert s["success"] and s["goal_intended"] == "END_B3" and s["goal_inferred"] == "END_B3"
    assert s["inferred_before_last_junction"] is True
    assert s["goal_inferred_at_s"] <= s["last_junction_at_s"] < s["time_to_goal_s"]
    assert 0.2 < s["authority_share"] <= 0.8  # shared: never more than authority_max
    assert s["wall_penetrations"] == 0 and s["forbidden_entries"] == 0
    # Effort: the integral of |command| over the run; the operator asks 6 mm/s plus noise of 0.6 of
    # that in x and y, so E|u| lies between 6 and sqrt(36 + 2 (0.6 * 6)^2) = 7.9 mm/s.
    t = s["time_to_goal_s"]
    assert 6.0 * (t - 0.3) < s["operator_effort"] < 1.1 * 7.9 * t
    assert len(s["forbidden"]) == 1 and s["forbidden"][0].startswith("END_B1 (")
    assert_b1_too_narrow(s["forbidden"][0][len("END_B1 (") : -1])


def test_a_forbidden_branch_is_not_entered_even_by_an_operator_pushing_into_it(branch):
    # The pusher's intention is the forbidden branch itself: teleop (no fixtures) lets it in. (Its
    # push into the side wall is carried out as asked, the slide back down made up for: it takes
    # the pusher longer than 22 s to get there.)
    teleop = _run(branch, "END_B2", "teleop", "pusher", ("END_B2",), max_time_s=45.0)
    assert teleop["forbidden_entries"] >= 1
    # Seed 1: there the pusher gets into the branch's doorway against the guidance and the gate
    # acts 58 times (on seeds 2, 4, 5 and 6, slowed at the undecided fork, it stalls at the
    # carina, short of the gate's margin, and the gate never has to act).
    held = _run(branch, "END_B2", "assist", "pusher", ("END_B2",), max_time_s=45.0, seed=1)
    assert held["forbidden_entries"] == 0 and not held["success"]
    assert held["reason"] == "goal not reached in 45 s"
    assert held["interventions"] >= 1 and held["wall_penetrations"] == 0


def test_cli_json_keeps_the_contract_and_exit_codes(capsys):
    argv = ["assist", "branch-v1", "--operator", "sim", "--goal", "END_B2", "--mode", "auto", "--perception", "truth"]
    code = main([*argv, "--max-time", "3", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 4 and not out["success"] and out["reason"] == "goal not reached in 3 s"
    missing = [k for k in CONTRACT if k not in out]
    assert not missing
    assert out["mode"] == "auto" and out["goal_inferred"] == "END_B2" and out["authority_share"] == 1.0
    assert out["final_position_mm"][0] > 15.0  # the policy drove (start at x = 5 mm, about 6 mm/s)
    assert main(["assist", "branch-v1", "--operator", "sim", "--forbid", "NOPE"]) == 2
    assert "--forbid: no goal named 'NOPE' in branch-v1" in capsys.readouterr().err
    assert main(["assist", "branch-v1", "--operator", "sim", "--goal", "NOPE"]) == 2
    assert main(["assist", "branch-v1", "--operator", "web", "--operator-kind", "pusher"]) == 2


@pytest.mark.parametrize("mode", ["assist"])
def test_two_runs_with_one_seed_match(branch, mode):
    a = _run(branch, "END_B2", mode, max_time_s=4.0, seed=3)
    b = _run(branch, "END_B2", mode, max_time_s=4.0, seed=3)
    assert a["final_position_mm"] == b["final_position_mm"] and a["operator_effort"] == b["operator_effort"]


def test_default_goal_is_the_first_the_robot_can_reach(branch):
    from autonav.assist.run import default_goal
    from autonav.errors import SettingsError

    assert branch.goals[0].name == "END_B1"  # too narrow for the 1.5 mm helix
    assert default_goal(branch) == "END_B2"
    assert default_goal(branch, ("END_B2",)) == "END_B3"
    with pytest.raises(SettingsError, match=r"no goal of branch-v1 is open.*END_B1 \(too narrow"):
        default_goal(branch, ("END_B2", "END_B3"))
