"""One problem run: scored against the generated truth; refusals are results, errors are recorded."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from autonav.bench.execute import units
from autonav.bench.families import ensure_world, generate, normalized_truth
from autonav.bench.suite import parse_suite
from autonav.bench.tasks import deadline, run_unit
from autonav.episode.assets import WorldAssets
from autonav.errors import InfeasibleRouteError, RunTimeout, SettingsError
from autonav.planning.route import RouteSettings, plan_route
from autonav.world import load_world


@pytest.fixture(scope="module")
def tiny_records(tmp_path_factory):
    from tests.bench.conftest import TINY

    s = parse_suite(TINY)
    out = tmp_path_factory.mktemp("tiny")
    recs = [r for u in units(s.problems) for r in run_unit(u, str(out / "worlds"), 120)]
    return s, out, recs


def test_centerline_and_plan_are_right_on_small_worlds(tiny_records):
    _, _, recs = tiny_records
    cl = [r for r in recs if r["task"] == "centerline"]
    assert len(cl) == 3 and all(r["status"] == "done" for r in cl)
    for r in cl:
        m = r["metrics"]
        assert (m["ends_found"], m["junctions_found"], m["loops_found"]) == (m["ends_true"], m["junctions_true"], 0)
        assert r["ok"] and m["mean_dev_rel"] < 0.2 and m["coverage"] > 0.95
    plans = [r for r in recs if r["task"] == "plan"]
    assert len(plans) == 4 and all(r["ok"] for r in plans)
    for r in plans:
        m = r["metrics"]
        assert m["expected"] == "feasible" and m["found"]
        assert 0.95 < m["length_ratio"] < 1.05  # against the exact shortest route from START
        assert m["min_wall_clearance_mm"] > 0


def test_loop_runs_reach_the_goal_and_score(tiny_records):
    _, _, recs = tiny_records
    loops = [r for r in recs if r["task"] == "loop"]
    assert {r["controller"] for r in loops} == {"mpc", "pursuit"}
    for r in loops:
        m = r["metrics"]
        assert r["ok"] and m["success"] and m["reason"] == "goal reached"
        assert 0 < m["barn_score"] <= 0.5  # success x t_opt / clip(t, 2 t_opt, 8 t_opt)
        assert 0 < m["spl"] <= 1.0 and m["wall_penetrations"] == 0
        assert m["time_to_goal_s"] >= m["t_opt_s"]
        ts = [row[0] for row in r["progress"]]  # the time series, from the first frame, every 0.5 s
        assert ts[0] < 0.2 and all(0.49 < b - a < 0.6 for a, b in zip(ts[:-1], ts[1:], strict=False))


def test_world_truth_files_are_written_once(tmp_path):
    params = {"rows": 2, "cols": 2}
    folder = tmp_path / "w"
    barrier = threading.Barrier(3)

    def make():
        barrier.wait()
        ensure_world(folder, "maze", params, 1, {})

    ts = [threading.Thread(target=make) for _ in range(3)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert sorted(p.name for p in folder.iterdir()) == ["lumen.stl", "truth.json", "twin.obj", "world.toml"]
    assert [p.name for p in tmp_path.iterdir()] == ["w"]  # no temporary folders left behind
    mtime = (folder / "world.toml").stat().st_mtime_ns
    ensure_world(folder, "maze", params, 1, {})
    assert (folder / "world.toml").stat().st_mtime_ns == mtime


def test_normalized_truth_of_every_family():
    m = normalized_truth(generate("maze", {"rows": 2, "cols": 3}, 0, {}))
    assert m["ends"] + m["junctions"] >= 2 and m["loops"] == 0 and set(m["goals"]) == {"END"}
    t = normalized_truth(generate("murray", {"depth": 2}, 0, {}))
    assert (t["ends"], t["junctions"], len(t["goals"])) == (5, 3, 4)
    u = normalized_truth(generate("tube", {"length_mm": 40.0, "bends": 1}, 0, {"pulse_rate_pps": 10.0}))
    assert (u["ends"], u["junctions"]) == (2, 0) and u["goals"]["END"]["route_length_mm"] > 30.0
    with pytest.raises(SettingsError, match="unknown generator"):
        generate("spiral", {}, 0, {})


def test_an_infeasible_goal_refused_is_right(tmp_path):
    # Cones whose tips (0.5 mm) are narrower than the 1.5 mm helix: the planner must refuse.
    s = parse_suite("""
name = "narrow"
[[worlds]]
family = "cones"
params = { n_cones = 1, tip_diameters_mm = [0.5], trunk_length_mm = 30.0, cone_length_mm = 30.0 }
[[tasks]]
kind = "plan"
""")
    (rec,) = run_unit([p.to_json() for p in s.problems], str(tmp_path), 120)
    assert rec["metrics"]["expected"] == "infeasible" and rec["metrics"]["found"] is False
    assert rec["ok"] is True and rec["outcome"].startswith("refused")


def test_a_broken_problem_is_recorded_not_raised(tmp_path):
    s = parse_suite(
        'name = "x"\n[[worlds]]\nfamily = "maze"\nparams = { rows = 2, cols = 2 }\n[[tasks]]\nkind = "plan"\n'
    )
    p = s.problems[0].to_json()
    p["task"]["goal"] = "NOWHERE"  # a goal the world does not have
    (rec,) = run_unit([p], str(tmp_path), 60)
    assert rec["status"] in ("done", "error") and rec["ok"] in (False, None) and rec["error"]


def test_deadline_interrupts_python_code_in_any_thread():
    out = {}

    def work():
        t0 = time.perf_counter()
        try:
            with deadline(0.2):
                while time.perf_counter() - t0 < 5:
                    pass
        except RunTimeout:
            out["after_s"] = time.perf_counter() - t0

    t = threading.Thread(target=work)
    t.start()
    t.join(10)
    assert 0.15 < out["after_s"] < 2.0
    with deadline(5.0):  # a block that ends in time is untouched, and nothing fires later
        pass
    time.sleep(0.05)


@pytest.mark.parametrize("delta_mm", [-0.4, 0.4])
def test_feasibility_flips_at_the_narrowest_place(tmp_path, delta_mm):
    """A stenosed tube: a robot 0.4 mm under the truth's largest diameter passes, 0.4 mm over is refused there."""
    base = {"length_mm": 60.0, "bends": 1, "radius_mm": 2.5, "stenosis": 0.5, "three_d": False}
    d_max = normalized_truth(generate("tube", base, 3, {}))["goals"]["END"]["max_robot_diameter_mm"]
    robot_d = round(d_max + delta_mm, 3)
    w = load_world(ensure_world(tmp_path / "w", "tube", {**base, "robot_diameter_mm": robot_d}, 3, {}))
    a = WorldAssets.of(w)

    def plan():
        return plan_route(
            a.centerline,
            np.asarray(w.start.position_mm),
            np.asarray(w.goal("END").position_mm),
            w.robot,
            RouteSettings(margin_mm=0.0),
            index=a.route_index,
        )

    if delta_mm < 0:
        assert plan().robot_radius_mm == pytest.approx(0.5 * robot_d)
    else:
        with pytest.raises(InfeasibleRouteError) as e:
            plan()
        # Refused at the stenosis: the narrowest radius named is the truth's, to within a quarter mm.
        assert abs(e.value.radius_mm - 0.5 * d_max) < 0.25


def test_a_run_past_its_time_limit_is_recorded_as_timeout(tmp_path):
    from tests.bench.conftest import TINY

    # With X-ray perception the loop runs at about real time: 30 simulated seconds take far more than 1 s.
    s = parse_suite(TINY.replace('perception = "truth"', 'perception = "xray"'))
    loop = next(p for p in s.problems if p.task.kind == "loop")
    (rec,) = run_unit([loop.to_json()], str(tmp_path), 1.0)
    assert rec["status"] == "timeout" and rec["ok"] is None and "1 s" in rec["error"]
    assert rec["seconds"] < 5.0  # stopped at the next frame, not at the 30 s backstop


def test_a_crashed_worker_becomes_error_records():
    from autonav.bench.tasks import worker_failed
    from tests.bench.conftest import TINY

    s = parse_suite(TINY)
    unit = [p.to_json() for p in s.problems[:2]]
    recs = worker_failed(unit, RuntimeError("process died"))
    assert [r["problem_id"] for r in recs] == [p.id for p in s.problems[:2]]
    assert all(r["status"] == "error" and "process died" in r["error"] for r in recs)


ASSIST = """
name = "assist-tiny"
timeout_s = 120
[[worlds]]
name = "murray"
family = "murray"
params = { depth = 1, root_diameter_mm = 4.0, length_per_radius = 6.0 }
[[tasks]]
kind = "assist"
modes = ["teleop", "assist"]
operators = ["goal"]
seeds = [0]
perception = "truth"
max_time_s = 40.0
"""


def test_assist_task_runs_simulated_operators_and_reports_them(tmp_path):
    from autonav.bench.report import rates, reproduce

    s = parse_suite(ASSIST)
    assert [p.task.controller for p in s.problems] == ["teleop/goal", "assist/goal"]
    recs = [r for u in units(s.problems) for r in run_unit(u, str(tmp_path / "worlds"), 120)]
    by = {r["controller"]: r for r in recs}
    for r in recs:
        assert r["status"] == "done" and r["ok"], r["outcome"]
        assert r["metrics"]["wall_penetrations"] == 0 and r["metrics"]["forbidden_entries"] == 0
    a = by["assist/goal"]["metrics"]
    # One split: the operator's goal END_1 is inferred, and before the robot passes the split.
    assert a["goal_inferred"] == "END_1" and a["goal_inferred_right"] is True
    assert a["inferred_before_last_junction"] is True and 0 < a["authority_share"] <= 0.8
    assert by["teleop/goal"]["metrics"]["authority_share"] == 0.0
    rows = [{**r, **r["metrics"]} for r in recs]
    table = {d["controller"]: d for d in rates(rows)}
    assert table["assist/goal"]["rate"] == 1.0 and table["assist/goal"]["inferred_before_last_junction"] == 1.0
    cmd = reproduce(rows[1], tmp_path)
    assert cmd.startswith("autonav assist ") and "--operator sim --mode assist --operator-kind goal --goal END_1" in cmd


def test_assist_task_settings_are_validated():
    bad = ASSIST.replace('operators = ["goal"]', 'operators = ["sleepy"]')
    with pytest.raises(SettingsError, match="operators"):
        parse_suite(bad)
    with pytest.raises(SettingsError, match="operator_noise"):
        parse_suite(ASSIST + "operator_noise = -1.0\n")
    with pytest.raises(SettingsError, match="faults are for loop tasks"):
        parse_suite(ASSIST + 'faults = ["drop=0.3"]\n')
