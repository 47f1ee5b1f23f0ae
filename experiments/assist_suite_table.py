"""Per-family table of the ``assist`` bench suite: teleop against assist, per simulated operator.

Run: ``autonav bench run assist --out DIR --executor dask --workers 2`` then
``python experiments/assist_suite_table.py DIR`` (the README's table; committed run in
``experiments/out/bench/assist/``: ``runs.csv``, ``report.html``, ``table.txt``).

Each cell: successes / runs with a defined answer (borderline goals left out), mean time to the
goal over the successes (s), mean lateral error RMS (mm), mean side-wall contact (s). Then how
often the goal was inferred before the last junction (assist) and the wall penetrations.
"""

from __future__ import annotations

import collections
import json
import sqlite3
import statistics as st
import sys
from pathlib import Path

FAMILY = {
    "maze-perfect": "mazes",
    "maze-braided": "mazes",
    "cones": "cone trees",
    "murray-flat": "Murray trees",
    "tube": "tubes",
}


def cell(rows: list[tuple[object, dict]]) -> tuple[str, list[object], int]:
    rows = [(ok, m) for ok, m in rows if ok is not None and ok != ""]
    succ = [m for _, m in rows if m.get("success")]
    t = [m["time_to_goal_s"] for m in succ if m.get("time_to_goal_s") is not None]
    lat = [m["lateral_error_rms_mm"] for _, m in rows if m.get("lateral_error_rms_mm") is not None]
    sw = [m["side_wall_contact_s"] for _, m in rows if m.get("side_wall_contact_s") is not None]
    inf = [m["inferred_before_last_junction"] for _, m in rows if m.get("inferred_before_last_junction") is not None]
    pen = sum(int(m.get("wall_penetrations") or 0) for _, m in rows)
    s = f"{len(succ)}/{len(rows)}"
    if t:
        s += f", {st.mean(t):.1f} s"
    if lat:
        s += f", {st.mean(lat):.3f} mm"
    if sw:
        s += f", {st.mean(sw):.2f} s"
    return s, inf, pen


def main() -> None:
    con = sqlite3.connect(Path(sys.argv[1]) / "results.sqlite")
    g: dict[tuple[str, str], list[tuple[object, dict]]] = collections.defaultdict(list)
    for stratum, ctrl, ok, metrics in con.execute("select stratum, controller, ok, metrics from runs"):
        g[(FAMILY.get(stratum, stratum), ctrl)].append((ok, json.loads(metrics) if metrics else {}))
    for op in ("goal", "wrong-branch"):
        print(f"operator {op}")
        for f in ("mazes", "cone trees", "Murray trees", "tubes"):
            a, _, pa = cell(g[(f, f"teleop/{op}")])
            b, ib, pb = cell(g[(f, f"assist/{op}")])
            print(
                f"| {f} | {a} | {b} | inferred before last junction {sum(map(bool, ib))}/{len(ib)} | penetrations {pa}+{pb}"
            )


if __name__ == "__main__":
    main()
