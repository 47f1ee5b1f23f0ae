"""Suite files: expansion, stable ids, the built-in suites' promises, and named errors for bad files."""

from __future__ import annotations

import math

import pytest

from autonav.bench.suite import load_suite, parse_suite
from autonav.errors import SettingsError
from autonav.sim.faults import FaultSettings


def test_grid_times_count_worlds_and_tasks_make_the_problems(tiny_text):
    s = parse_suite(tiny_text)
    assert len(s.worlds) == 3  # 2 maze algorithms x 1, 1 murray
    kinds = [p.task.kind for p in s.problems]
    # centerline: one per world; plan: one per goal (maze END; murray END_1, END_2); loop: 1 maze x 2 controllers.
    assert kinds.count("centerline") == 3 and kinds.count("plan") == 4 and kinds.count("loop") == 2
    assert len({p.id for p in s.problems}) == len(s.problems)


def test_ids_are_stable_and_follow_the_spec_only(tiny_text):
    a, b = parse_suite(tiny_text), parse_suite(tiny_text.replace('name = "tiny"', 'name = "other"'))
    assert [p.id for p in a.problems] == [p.id for p in b.problems]
    c = parse_suite(tiny_text.replace("rows = 2", "rows = 3"))
    assert {p.id for p in c.problems if p.world.family == "maze"}.isdisjoint(
        {p.id for p in a.problems if p.world.family == "maze"}
    )
    # The murray worlds did not change, so their problems keep their ids.
    assert {p.id for p in c.problems if p.world.family == "murray"} == {
        p.id for p in a.problems if p.world.family == "murray"
    }


def test_ranges_are_drawn_within_bounds_deterministically():
    text = """
name = "r"
[[worlds]]
family = "maze"
count = 40
ranges = { rows = [2, 4], cell_mm = [10.0, 14.0] }
setup = { pulse_rate_pps = [7.5, 15.0] }
[[tasks]]
kind = "centerline"
"""
    s1, s2 = parse_suite(text), parse_suite(text)
    rows = [w.params["rows"] for w in s1.worlds]
    cells = [w.params["cell_mm"] for w in s1.worlds]
    assert set(rows) == {2, 3, 4}  # integers, both ends included
    assert all(10.0 <= c <= 14.0 for c in cells) and len(set(cells)) > 30
    assert all(7.5 <= w.setup["pulse_rate_pps"] <= 15.0 for w in s1.worlds)
    assert [w.key for w in s1.worlds] == [w.key for w in s2.worlds]


def test_a_share_is_taken_from_every_stratum():
    text = """
name = "s"
[[worlds]]
name = "a"
family = "maze"
count = 10
[[worlds]]
name = "b"
family = "tube"
count = 4
[[tasks]]
kind = "loop"
share = 0.3
"""
    s = parse_suite(text)
    by = [p.world.stratum for p in s.problems]
    assert by.count("a") == 3 and by.count("b") == math.ceil(0.3 * 4)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (('family = "maze"', 'family = "labyrinth"'), "unknown generator 'labyrinth'"),
        (("rows = 2", "rowz = 2"), "unknown parameter.*rowz"),
        (('algorithm = ["prim", "wilson"]', "algorithm = []"), "grid 'algorithm' is empty"),
        (("rows = 2", "rows = 1"), "rows and cols must be integers >= 2"),
        (('kind = "plan"', 'kind = "race"'), "unknown task kind 'race'"),
        (('controllers = ["mpc", "pursuit"]', 'controllers = ["lqr"]'), "controllers"),
        (('strata = ["maze"]', 'strata = ["nope"]'), "strata"),
        (("max_time_s = 30.0", "max_time_s = -1.0"), "max_time_s must be positive"),
        (("timeout_s = 120", "timeout_s = 120\ncolour = 1"), "unknown key.*colour"),
        (('perception = "truth"', 'perception = "sonar"'), "perception 'sonar'"),
        (("share = 0.5", "share = 1.5"), r"share must be in \(0, 1\]"),
        (("max_time_s = 30.0", "max_time_s = 30.0\nfaults = ['dorp=0.1']"), "unknown fault 'dorp'"),
        (("timeout_s = 120", "timeout_s = = 1"), "not valid TOML"),
    ],
)
def test_bad_suite_files_get_named_errors(tiny_text, edit, message):
    old, new = edit
    assert old in tiny_text
    with pytest.raises(SettingsError, match=message):
        parse_suite(tiny_text.replace(old, new, 1))


def test_bad_ranges_are_named():
    base = 'name = "x"\n[[worlds]]\nfamily = "maze"\nranges = {{ cell_mm = {} }}\n[[tasks]]\nkind = "plan"\n'
    with pytest.raises(SettingsError, match="low > high"):
        parse_suite(base.format("[14.0, 10.0]"))
    with pytest.raises(SettingsError, match=r"a range is \[low, high\]"):
        parse_suite(base.format("[10.0]"))
    with pytest.raises(SettingsError, match="not a finite number"):
        parse_suite(base.format('["a", 3.0]'))
    with pytest.raises(SettingsError, match="more than once"):
        parse_suite(base.format("[10.0, 12.0]").replace("ranges =", "params = { cell_mm = 11.0 }\nranges ="))


def test_no_such_suite_is_named(tmp_path):
    with pytest.raises(SettingsError, match="not a built-in"):
        load_suite(tmp_path / "missing.toml")


def test_builtin_suites_keep_their_promises():
    smoke = load_suite("smoke")
    assert len(smoke.problems) >= 10 and smoke.task_kinds == ["centerline", "plan", "loop"]
    std = load_suite("standard")
    fams = [w.family for w in std.worlds]
    assert len(std.worlds) >= 300
    assert fams.count("maze") >= 100 and fams.count("cones") + fams.count("murray") >= 100 and fams.count("tube") >= 50
    assert any(w.family == "maze" and w.params.get("braid", 0) > 0 for w in std.worlds)
    assert any(w.family == "murray" and w.params.get("three_d") for w in std.worlds)
    assert {w.params.get("algorithm", "backtracker") for w in std.worlds if w.family == "maze"} >= {
        "backtracker",
        "prim",
        "kruskal",
        "wilson",
    }
    # Centerline and plan on every world; the loop with both controllers.
    for kind in ("centerline", "plan"):
        assert {p.world.key for p in std.problems if p.task.kind == kind} == {w.key for w in std.worlds}
    assert {p.task.controller for p in std.problems if p.task.kind == "loop"} == {"mpc", "pursuit"}
    faults = load_suite("faults")
    kinds = set()
    for p in faults.problems:
        fs = FaultSettings.parse(p.task.faults)
        kinds |= {k for k in ("drop", "false_positive", "spike_ms", "frozen", "calib_mm", "hide_s") if getattr(fs, k)}
    assert kinds == {"drop", "false_positive", "spike_ms", "frozen", "calib_mm", "hide_s"}
    assert all(p.task.perception == "xray" for p in faults.problems)
    # 840 runs: even at 15 simulated seconds each (a quick success) that is over 10,000 s.
    assert len(faults.problems) * 15.0 >= 10_000
    assist = load_suite("assist")
    assert assist.task_kinds == ["assist"]
    assert {p.task.controller for p in assist.problems} == {
        "teleop/goal",
        "assist/goal",
        "teleop/wrong-branch",
        "assist/wrong-branch",
    }
    assert {w.family for w in assist.worlds} == {"maze", "cones", "murray", "tube"}
    # Its worlds are its own: none is a standard-suite world the assist could have been tuned on.
    assert not {w.key for w in assist.worlds} & {w.key for w in std.worlds}
