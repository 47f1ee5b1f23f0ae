"""Storage that loses nothing: a killed suite resumes without duplicates or lost rows."""

from __future__ import annotations

import csv
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from autonav.bench.execute import ExecSettings, run_suite
from autonav.bench.store import ResultStore, provenance
from autonav.bench.suite import parse_suite
from autonav.errors import SettingsError


def _db_ids(out):
    with sqlite3.connect(out / "results.sqlite") as c:
        return [r[0] for r in c.execute("SELECT problem_id FROM runs")]


def _csv_ids(out):
    with open(out / "runs.csv", newline="") as f:
        return [r["problem_id"] for r in csv.DictReader(f)]


def test_killed_suite_resumes_with_no_duplicate_and_no_lost_row(tiny_file, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "autonav", "bench", "run", str(tiny_file), "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120:  # kill it as soon as a few runs are stored
        if (out / "results.sqlite").exists():
            try:
                if len(_db_ids(out)) >= 2:
                    break
            except sqlite3.OperationalError:
                pass
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # no clean-up at all
    proc.wait()
    first = _db_ids(out)
    s = parse_suite(tiny_file.read_text())
    assert 2 <= len(first) < len(s.problems)
    res = run_suite(s, out)
    ids = _db_ids(out)
    assert res.runs == res.done == len(s.problems) and res.new == len(s.problems) - len(first)
    assert sorted(ids) == sorted({p.id for p in s.problems})  # every problem once
    assert sorted(_csv_ids(out)) == sorted(ids)  # and the CSV agrees
    again = run_suite(s, out)  # nothing left to do
    assert again.new == 0 and sorted(_db_ids(out)) == sorted(ids)
    with sqlite3.connect(out / "results.sqlite") as c:
        assert c.execute("SELECT count(*) FROM experiments").fetchone()[0] == 3
        (n_prog,) = c.execute("SELECT count(*) FROM progress").fetchone()
    assert n_prog > 0


def test_a_torn_csv_line_is_repaired_from_the_database(tiny_text, tmp_path):
    s = parse_suite(tiny_text)
    run_suite(s, tmp_path, limit=1)
    ids = _db_ids(tmp_path)
    with open(tmp_path / "runs.csv", "a") as f:
        f.write("1,deadbeef,half a row")  # as if killed while writing
    ResultStore(tmp_path).close()
    assert sorted(_csv_ids(tmp_path)) == sorted(ids)


def test_provenance_names_commit_versions_and_host():
    p = provenance()
    assert p["cpu_count"] >= 1 and p["host"] and p["versions"]["numpy"] and p["versions"]["dask"]
    assert p["git_commit"] == "unknown" or len(p["git_commit"].split("+")[0]) == 40


def test_a_foreign_database_is_refused_by_name(tmp_path):
    (tmp_path / "results.sqlite").write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(SettingsError, match="not a results database"):
        ResultStore(tmp_path)


def test_executor_settings_are_validated():
    with pytest.raises(SettingsError, match="unknown executor"):
        ExecSettings(executor="threads")
    with pytest.raises(SettingsError, match="workers"):
        ExecSettings(workers=0)
    with pytest.raises(SettingsError, match="needs --executor dask"):
        ExecSettings(scheduler="tcp://127.0.0.1:8786")


def test_a_database_from_before_a_metric_was_added_gains_its_column(tiny_text, tmp_path):
    s = parse_suite(tiny_text)
    run_suite(s, tmp_path, limit=1)
    with sqlite3.connect(tmp_path / "results.sqlite") as c:
        c.execute("ALTER TABLE runs DROP COLUMN m_sim_time_s")  # as an older version wrote it
    n = len(_db_ids(tmp_path))
    ResultStore(tmp_path, writer=False).close()  # a reader reads it as it is
    res = run_suite(s, tmp_path, limit=1)  # a writer adds the column and goes on
    with sqlite3.connect(tmp_path / "results.sqlite") as c:
        cols = [r[1] for r in c.execute("PRAGMA table_info(runs)")]
    assert "m_sim_time_s" in cols and res.new >= 1 and len(_db_ids(tmp_path)) == n + res.new
