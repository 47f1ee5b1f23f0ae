"""The generality issue's figures, per family and stratum, from benchmark results.

Run: ``python experiments/centerline_generality.py OUT_DIR [OUT_DIR ...]`` where each OUT_DIR holds
the ``runs.csv`` of ``autonav bench run standard|heldout --tasks centerline,plan --out OUT_DIR``.

For every stratum and family: lumens, refused (a valid mesh the loader refused), topology exactly
right (ends, junctions and loops equal the truth's), lumens whose mean deviation exceeds 0.1 r or
whose max deviation exceeds 0.3 r (outside the junctions' overlap zones r / sin(theta / 2) and
1.5 r at ends), the median over lumens of the median radius error, the centerline's seconds
(median and max), the seconds per lumen as a user waits for them (loading the mesh with its checks
plus the centerline: median, max, and how many over the issue's 2 s) and peak MB, and the planner: right, and right on the worlds whose graph is right
(plans whose robot is within a voxel of the largest that fits are borderline and counted apart).
Writes ``generality.json`` next to each ``runs.csv``.
"""

from __future__ import annotations

import csv
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any


def _f(x: str | None) -> float:
    try:
        return float(x) if x not in (None, "") else float("nan")
    except ValueError:
        return float("nan")


def summarize(rows: list[dict[str, str]]) -> dict[str, dict[str, Any]]:
    cl = [r for r in rows if r["task"] == "centerline"]
    plan = [r for r in rows if r["task"] == "plan"]
    graph_right = {r["world_key"] for r in cl if r["topology_right"] == "True" and _f(r["max_dev_rel"]) <= 1.0}
    groups: dict[str, list[dict[str, str]]] = defaultdict(list)
    for r in cl:
        groups[f"{r['family']}/{r['stratum']}"].append(r)
        groups[f"{r['family']} (all)"].append(r)
        groups["all"].append(r)
    out: dict[str, dict[str, Any]] = {}
    for name, xs in sorted(groups.items()):
        fam = name.split("/")[0].split(" ")[0]
        keys = {x["world_key"] for x in xs}
        ps = [p for p in plan if p["world_key"] in keys]
        ps_right = [p for p in ps if p["world_key"] in graph_right]
        t = [_f(x["centerline_s"]) for x in xs if x["centerline_s"]]
        tl = [_f(x["centerline_s"]) + _f(x["load_s"]) for x in xs if x["centerline_s"] and x["load_s"]]
        mem = [_f(x["peak_mem_mb"]) for x in xs if x["peak_mem_mb"]]
        rad = [_f(x["radius_err_rel"]) for x in xs if x["radius_err_rel"]]
        out[name] = {
            "family": fam,
            "lumens": len(xs),
            "refused": sum(1 for x in xs if (x["outcome"] or "").startswith("refused")),
            "topology_right": sum(1 for x in xs if x["topology_right"] == "True"),
            "mean_dev_over_0.1r": sum(1 for x in xs if _f(x["mean_dev_rel"]) > 0.1),
            "max_dev_over_0.3r": sum(1 for x in xs if _f(x["max_dev_rel"]) > 0.3),
            "median_radius_err": round(statistics.median(rad), 4) if rad else None,
            "centerline_s_median": round(statistics.median(t), 3) if t else None,
            "centerline_s_max": round(max(t), 3) if t else None,
            "lumen_s_median": round(statistics.median(tl), 3) if tl else None,
            "lumen_s_max": round(max(tl), 3) if tl else None,
            "lumen_s_over_2": sum(1 for x in tl if x > 2.0),
            "peak_mb_max": round(max(mem), 1) if mem else None,
            # A plan whose robot is within a voxel of the largest that fits is "borderline" (ok
            # empty): neither answer is wrong there, so it is counted apart.
            "plans": sum(1 for p in ps if p["ok"] in ("True", "False")),
            "plans_borderline": sum(1 for p in ps if p["ok"] not in ("True", "False")),
            "plans_right": sum(1 for p in ps if p["ok"] == "True"),
            "plans_on_right_graphs": sum(1 for p in ps_right if p["ok"] in ("True", "False")),
            "plans_right_on_right_graphs": sum(1 for p in ps_right if p["ok"] == "True"),
        }
    return out


def main() -> None:
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    for d in sys.argv[1:]:
        rows = list(csv.DictReader(open(Path(d) / "runs.csv", newline="")))
        s = summarize(rows)
        print(f"\n{d}")
        print(
            f"{'group':28s} {'n':>4} {'refused':>7} {'topo':>9} {'mean>.1r':>8} {'max>.3r':>7} {'rad err':>7} "
            f"{'t med s':>7} {'t max s':>7} {'lumen s':>7} {'max':>6} {'>2 s':>5} {'MB max':>7} {'plan right':>11} {'on right graphs':>15} {'borderline':>10}"
        )
        for name, v in s.items():
            topo = f"{v['topology_right']}/{v['lumens']}"
            pr = f"{v['plans_right']}/{v['plans']}"
            prg = f"{v['plans_right_on_right_graphs']}/{v['plans_on_right_graphs']}"
            print(
                f"{name:28s} {v['lumens']:>4} {v['refused']:>7} {topo:>9} {v['mean_dev_over_0.1r']:>8} "
                f"{v['max_dev_over_0.3r']:>7} {v['median_radius_err']!s:>7} {v['centerline_s_median']!s:>7} "
                f"{v['centerline_s_max']!s:>7} {v['lumen_s_median']!s:>7} {v['lumen_s_max']!s:>6} "
                f"{v['lumen_s_over_2']:>5} {v['peak_mb_max']!s:>7} {pr:>11} {prg:>15} {v['plans_borderline']:>10}"
            )
        (Path(d) / "generality.json").write_text(json.dumps(s, indent=1))


if __name__ == "__main__":
    main()
