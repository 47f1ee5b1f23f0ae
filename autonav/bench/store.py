"""Where results go, as each run finishes: ``OUT/results.sqlite`` and ``OUT/runs.csv``.

The database follows OMPL's benchmark schema in spirit: ``experiments`` (one row per
``bench run`` call, with its provenance), ``configs`` (one row per problem: world, task,
controller and the full spec), ``runs`` (one row per finished problem, metrics as columns
and as JSON) and ``progress`` (a loop run's time series). Each run is committed in one
transaction, so a killed suite loses at most the runs in flight; ``runs.csv`` is rewritten
from the database when a store opens and appended after each commit, so the two never
disagree for long and never hold a row twice.
"""

from __future__ import annotations

import csv
import json
import os
import platform
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

from autonav.bench.suite import Problem, Suite
from autonav.bench.tasks import METRIC_KEYS, PROGRESS_KEYS, RECORD_KEYS
from autonav.errors import SettingsError

CSV_KEYS = ("experiment_id", *RECORD_KEYS, *METRIC_KEYS, "finished_at")
FINISHED = ("done", "invalid-world")  # statuses a resumed suite skips (errors and timeouts too unless asked)
PACKAGES = (
    "autonav",
    "numpy",
    "scipy",
    "trimesh",
    "manifold3d",
    "networkx",
    "casadi",
    "onnxruntime",
    "opencv-python-headless",
    "scikit-image",
    "dask",
    "distributed",
    "matplotlib",
)

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS experiments (
    id INTEGER PRIMARY KEY AUTOINCREMENT, name TEXT, suite_file TEXT, suite_hash TEXT,
    started TEXT, finished TEXT, seconds REAL, executor TEXT, workers INTEGER,
    git_commit TEXT, versions TEXT, host TEXT, cpu_count INTEGER, python TEXT, platform TEXT,
    runs INTEGER, new INTEGER, failed INTEGER);
CREATE TABLE IF NOT EXISTS configs (
    problem_id TEXT PRIMARY KEY, world_key TEXT, family TEXT, stratum TEXT, task TEXT, goal TEXT,
    controller TEXT, perception TEXT, faults TEXT, seed INTEGER, spec TEXT);
CREATE TABLE IF NOT EXISTS runs (
    problem_id TEXT PRIMARY KEY, experiment_id INTEGER,
    {", ".join(f"{k} " + ("REAL" if k in ("seconds", "peak_mem_mb") else "TEXT") for k in RECORD_KEYS[1:])},
    {", ".join(f"m_{k}" for k in METRIC_KEYS)},
    metrics TEXT, finished_at TEXT);
CREATE TABLE IF NOT EXISTS progress (
    problem_id TEXT, {", ".join(f"{k} REAL" for k in PROGRESS_KEYS)});
CREATE INDEX IF NOT EXISTS progress_run ON progress (problem_id);
"""


_RUN_COLUMNS = (
    "problem_id",
    "experiment_id",
    *RECORD_KEYS[1:],
    *(f"m_{k}" for k in METRIC_KEYS),
    "metrics",
    "finished_at",
)


def git_commit() -> str:
    """The commit of the autonav source tree (with ``+dirty`` when it has changes), or "unknown"."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance() -> dict[str, Any]:
    """Who ran it where: commit, package versions, host, CPU count, Python."""
    versions: dict[str, str | None] = {}
    for p in PACKAGES:
        try:
            versions[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            versions[p] = None
    return {
        "git_commit": git_commit(),
        "versions": versions,
        "host": socket.gethostname(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
    }


def _cell(v: Any) -> Any:
    if v is None or isinstance(v, (int, float, str)):
        return v
    return json.dumps(v)


class ResultStore:
    """The results of one output folder (state: the open database and the CSV file).

    Parameters
    ----------
    out : path
        The output folder (created). ``results.sqlite`` and ``runs.csv`` live there.
    writer : bool
        Whether this store writes runs (it then rebuilds ``runs.csv`` from the database first); a
        reader (reports, comparisons) leaves both files as they are, even while a suite runs.
    """

    def __init__(self, out: str | Path, writer: bool = True) -> None:
        self.out = Path(out)
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(self.out / "results.sqlite", timeout=30.0)
        except (OSError, sqlite3.Error) as exc:
            raise SettingsError(f"cannot open results in {self.out}: {exc}") from None
        try:
            self.db.executescript(_SCHEMA)
            self.db.commit()
            cols = [r[1] for r in self.db.execute("PRAGMA table_info(runs)")]
        except sqlite3.DatabaseError as exc:
            raise SettingsError(f"{self.out / 'results.sqlite'}: not a results database ({exc})") from None
        missing = [c for c in _RUN_COLUMNS if c not in cols]
        if {"problem_id", "metrics"} - set(cols):
            raise SettingsError(f"{self.out / 'results.sqlite'}: its runs table is not autonav bench's")
        if missing and writer:  # written by an older version: metrics are only ever added, so add their columns
            for c in missing:
                self.db.execute(f"ALTER TABLE runs ADD COLUMN {c}")
            self.db.commit()
        self._csv_ids: set[str] = set()
        if writer:
            self._rewrite_csv()

    # ------------------------------------------------------------------ experiments

    def begin(self, suite: Suite, executor: str, workers: int) -> int:
        """A new experiment row (provenance now); returns its id."""
        pv = provenance()
        cur = self.db.execute(
            "INSERT INTO experiments (name, suite_file, suite_hash, started, executor, workers, git_commit, versions,"
            " host, cpu_count, python, platform, runs) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)",
            (
                suite.name,
                suite.path,
                suite.text_hash,
                time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                executor,
                workers,
                pv["git_commit"],
                json.dumps(pv["versions"]),
                pv["host"],
                pv["cpu_count"],
                pv["python"],
                pv["platform"],
                len(suite.problems),
            ),
        )
        self.db.commit()
        return int(cur.lastrowid or 0)

    def end(self, experiment_id: int, seconds: float, new: int, failed: int) -> None:
        self.db.execute(
            "UPDATE experiments SET finished=?, seconds=?, new=?, failed=? WHERE id=?",
            (time.strftime("%Y-%m-%dT%H:%M:%S%z"), round(seconds, 3), new, failed, experiment_id),
        )
        self.db.commit()

    def add_configs(self, problems: Iterable[Problem]) -> None:
        rows = []
        for p in problems:
            t = p.task
            rows.append(
                (
                    p.id,
                    p.world.key,
                    p.world.family,
                    p.world.stratum,
                    t.kind,
                    t.goal,
                    t.controller,
                    t.perception,
                    t.faults if t.kind == "loop" else None,
                    t.seed if t.kind in ("loop", "assist") else None,
                    json.dumps(p.to_json(), sort_keys=True),
                )
            )
        self.db.executemany("INSERT OR IGNORE INTO configs VALUES (?,?,?,?,?,?,?,?,?,?,?)", rows)
        self.db.commit()

    # ------------------------------------------------------------------ runs

    def finished(self, retry_failed: bool = False) -> set[str]:
        """Problem ids already run (with ``retry_failed``: only those that did not error or time out)."""
        if retry_failed:
            q = f"SELECT problem_id FROM runs WHERE status IN ({','.join('?' * len(FINISHED))})"
            return {r[0] for r in self.db.execute(q, FINISHED)}
        return {r[0] for r in self.db.execute("SELECT problem_id FROM runs")}

    def record(self, rec: Mapping[str, Any], experiment_id: int) -> None:
        """Commit one finished run (and its time series), then append it to ``runs.csv``."""
        m = rec.get("metrics") or {}
        now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        vals = [
            rec["problem_id"],
            experiment_id,
            *(_cell(rec.get(k)) for k in RECORD_KEYS[1:]),
            *(_cell(m.get(k)) for k in METRIC_KEYS),
            json.dumps(m),
            now,
        ]
        with self.db:  # one transaction: the run and its progress rows, or nothing
            self.db.execute(
                f"INSERT OR REPLACE INTO runs ({','.join(_RUN_COLUMNS)}) VALUES ({','.join('?' * len(vals))})", vals
            )
            self.db.execute("DELETE FROM progress WHERE problem_id=?", (rec["problem_id"],))
            self.db.executemany(
                f"INSERT INTO progress VALUES (?{',?' * len(PROGRESS_KEYS)})",
                [(rec["problem_id"], *row) for row in rec.get("progress", ())],
            )
        if rec["problem_id"] in self._csv_ids:  # a retried run replaces its row
            self._rewrite_csv()
            return
        self._append_csv(
            {"experiment_id": experiment_id, **{k: rec.get(k) for k in RECORD_KEYS}, **m, "finished_at": now}
        )

    def rows(self) -> list[dict[str, Any]]:
        """Every run, as dicts with the metrics merged in (``metrics`` parsed)."""
        cur = self.db.execute("SELECT * FROM runs ORDER BY rowid")
        names = [d[0] for d in cur.description]
        out = []
        for r in cur.fetchall():
            d = dict(zip(names, r, strict=True))
            m = json.loads(d.pop("metrics") or "{}")
            for k in [k for k in d if k.startswith("m_")]:
                d.pop(k)
            d["ok"] = {"True": True, "False": False, "1": True, "0": False}.get(str(d["ok"]), None)
            out.append({**d, **m})
        return out

    def experiments(self) -> list[dict[str, Any]]:
        cur = self.db.execute("SELECT * FROM experiments ORDER BY id")
        names = [d[0] for d in cur.description]
        return [dict(zip(names, r, strict=True)) for r in cur.fetchall()]

    def close(self) -> None:
        self.db.close()

    # ------------------------------------------------------------------ csv

    def _rewrite_csv(self) -> None:
        path = self.out / "runs.csv"
        tmp = path.with_suffix(".csv.tmp")
        rows = self.rows()
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=CSV_KEYS, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: _cell(r.get(k)) for k in CSV_KEYS})
        os.replace(tmp, path)
        self._csv_ids = {r["problem_id"] for r in rows}

    def _append_csv(self, row: Mapping[str, Any]) -> None:
        with open(self.out / "runs.csv", "a", newline="", encoding="utf-8") as f:
            csv.DictWriter(f, fieldnames=CSV_KEYS, extrasaction="ignore").writerow(
                {k: _cell(row.get(k)) for k in CSV_KEYS}
            )
            f.flush()
        self._csv_ids.add(str(row["problem_id"]))


def read_rows(out: str | Path) -> list[dict[str, Any]]:
    """The runs of a results folder (named error when it holds none)."""
    p = Path(out) / "results.sqlite"
    if not p.is_file():
        raise SettingsError(f"{out}: no results.sqlite (run `autonav bench run SUITE --out {out}` first)")
    st = ResultStore(out, writer=False)
    try:
        return st.rows()
    finally:
        st.close()
