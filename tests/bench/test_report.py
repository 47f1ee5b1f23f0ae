"""Reports and comparisons: intervals that mean something, failures with the command to rerun them."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.bench.execute import run_suite
from autonav.bench.report import compare, failure_class, reproduce, summarize, write_report
from autonav.bench.stats import bootstrap_ci, iqm, performance_profile, probability_of_improvement
from autonav.bench.suite import parse_suite
from autonav.errors import SettingsError


def test_bootstrap_interval_covers_the_rate_and_narrows_with_n():
    rng = np.random.default_rng(3)
    small = (rng.random(20) < 0.7).astype(float)
    big = (rng.random(2000) < 0.7).astype(float)
    p, lo, hi = bootstrap_ci(small)
    P, LO, HI = bootstrap_ci(big)
    assert lo <= p <= hi and LO <= P <= HI and (HI - LO) < (hi - lo) / 4
    assert LO < 0.7 < HI
    # Stratified: every stratum keeps its size, so a constant per stratum has no spread.
    x = np.array([0.0] * 5 + [1.0] * 15)
    assert bootstrap_ci(x, strata=["a"] * 5 + ["b"] * 15)[1:] == (0.75, 0.75)


def test_iqm_profile_and_probability_of_improvement():
    assert iqm([0, 1, 2, 3, 4, 5, 6, 100]) == pytest.approx(3.5)
    prof = performance_profile([0.1, 0.2, 0.3, 0.4], [0.0, 0.25, 0.5])
    assert list(prof) == [1.0, 0.5, 0.0]
    assert probability_of_improvement([2, 3], [1, 1]) == 1.0
    assert probability_of_improvement([1, 1], [1, 1]) == 0.5


def test_report_and_compare_on_a_run_suite(tiny_text, tmp_path):
    s = parse_suite(tiny_text)
    a, b = tmp_path / "a", tmp_path / "b"
    run_suite(s, a)
    run_suite(s, b)
    csv_before = (a / "runs.csv").stat().st_mtime_ns
    path = write_report(a)
    assert (a / "runs.csv").stat().st_mtime_ns == csv_before  # a reader leaves the runner's files alone
    text = path.read_text()
    assert text.count("data:image/png;base64,") >= 3 and "Rates per family" in text and "provenance" in text
    summ = summarize(a)
    by = {(d["family"], d["task"], d["controller"]): d for d in summ["rates"]}
    assert by[("maze", "centerline", "-")]["counted"] == 2 and by[("murray", "plan", "-")]["counted"] == 2
    assert all(d["ci95"][0] <= d["rate"] <= d["ci95"][1] for d in summ["rates"])
    assert {(d["a"], d["b"]) for d in summ["controllers"]} == {("mpc", "pursuit")}
    cmp = compare(a, b)  # the same code on the same problems: no difference
    assert cmp["shared_problems"] == len(s.problems) and cmp["only_a"] == cmp["only_b"] == 0
    for g in cmp["groups"]:
        assert g["difference"] == 0.0 and g["p_improvement"] == 0.5


def test_failures_get_a_class_and_a_command(tmp_path):
    row = {
        "status": "done",
        "ok": False,
        "task": "loop",
        "family": "tube",
        "world_key": "tube-abc",
        "goal": "END",
        "controller": "mpc",
        "perception": "xray",
        "seed": 3,
        "faults": "drop=0.3",
        "outcome": "goal not reached in 60 s (magnet stopped: robot lost for 0.5 s)",
    }
    assert failure_class(row) == "goal not reached in N s (magnet stopped: robot lost for N s)"
    cmd = reproduce(row, tmp_path)
    assert cmd == (
        f"autonav run {tmp_path}/worlds/tube-abc --goal END --controller mpc --perception xray"
        " --seed 3 --faults drop=0.3"
    )
    cl = {
        "status": "done",
        "ok": False,
        "task": "centerline",
        "outcome": "wrong topology",
        "ends_found": 7,
        "ends_true": 10,
        "junctions_found": 8,
        "junctions_true": 8,
        "loops_found": 0,
        "loops_true": 0,
    }
    assert failure_class(cl) == "missing ends"


def test_report_of_an_empty_folder_is_a_named_error(tmp_path):
    with pytest.raises(SettingsError, match="no results.sqlite"):
        write_report(tmp_path)
