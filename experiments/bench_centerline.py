"""Centerline extraction and route planning: accuracy against truth and VMTK, and timings.

Run: ``python experiments/bench_centerline.py [--repeat 3] [--json out.json]``

Prints, per world: extraction time (median of ``--repeat`` runs, one process, one core),
topology against the truth, deviation / radius error against the generated worlds' true
centerlines (with one radius excluded around ends and junctions, and with the whole
tube-overlap zone of a fork excluded), against VMTK's centerline for the aorta, and route
query times (snap + graph search + polyline, and the full plan with straight moves).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from autonav.planning.centerline import extract_centerline
from autonav.planning.compare import score_against_pieces, score_against_polylines
from autonav.planning.route import RouteIndex, best_path, plan_route, snap_to_centerline
from autonav.world import resolve_world, worlds_dir

WORLDS = ["straight-v1", "branch-v1", "maze-v1", "aorta-v1"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    rows = []
    for wid in WORLDS:
        w = resolve_world(wid)
        times, cl = [], None
        for _ in range(a.repeat):
            cl = extract_centerline(w.lumen)
            times.append(cl.seconds)
        assert cl is not None
        row: dict = {"world": wid, "extract_s_median": statistics.median(times), "pitch_mm": cl.pitch_mm}
        if w.truth_centerline:
            row["truth_radius_zone"] = score_against_pieces(cl, w.truth_centerline, "radius").as_dict()
            row["truth_overlap_zone"] = score_against_pieces(cl, w.truth_centerline, "overlap").as_dict()
        else:
            ref = json.loads((worlds_dir() / wid / "vmtk-centerlines.json").read_text())
            pts = [np.array(c["points_mm"]) for c in ref["centerlines"]]
            rad = [np.array(c["max_inscribed_radius_mm"]) for c in ref["centerlines"]]
            row["vs_vmtk"] = score_against_polylines(cl, pts, rad).as_dict()
        row["endpoints"], row["junctions"] = len(cl.endpoints), len(cl.junctions)
        q_times, full_times, routes = [], [], {}
        ix = RouteIndex.of(cl)
        need = w.robot.radius_mm + 0.1
        for g in w.goals:
            for _ in range(50):
                t0 = time.perf_counter()
                es, ps, _ = snap_to_centerline(cl, "start", np.asarray(w.start.position_mm), ix)
                eg, pg, _ = snap_to_centerline(cl, "goal", np.asarray(g.position_mm), ix)
                best_path(cl, ix, (es, ps), (eg, pg), need)
                q_times.append(time.perf_counter() - t0)
            for _ in range(20):
                t0 = time.perf_counter()
                try:
                    r = plan_route(cl, w.start.position_mm, g.position_mm, w.robot)
                    routes[g.name] = {"length_mm": round(r.length_mm, 2), "moves": r.n_moves}
                except Exception as exc:  # an infeasible goal is a result here
                    routes[g.name] = {"refused": type(exc).__name__}
                full_times.append(time.perf_counter() - t0)
        row["route_query_ms_p50"] = 1e3 * float(np.percentile(q_times, 50))
        row["route_query_ms_p99"] = 1e3 * float(np.percentile(q_times, 99))
        row["plan_with_moves_ms_p50"] = 1e3 * float(np.percentile(full_times, 50))
        row["routes"] = routes
        rows.append(row)
        s = row.get("truth_radius_zone") or row["vs_vmtk"]
        print(
            f"{wid:<12} extract {row['extract_s_median']:.2f} s (pitch {cl.pitch_mm:.3f} mm)  "
            f"ends {row['endpoints']} junctions {row['junctions']}  "
            f"mean dev {s['mean_dev_mm']:.3f} mm ({s['mean_dev_rel']:.3f} r)  max {s['max_dev_mm']:.3f} mm "
            f"({s['max_dev_rel']:.3f} r)  radius err {100 * s['median_radius_err_rel']:.2f} %"
        )
        if "truth_overlap_zone" in row:
            o = row["truth_overlap_zone"]
            print(f"{'':<12} fork overlap zone excluded: mean {o['mean_dev_rel']:.4f} r, max {o['max_dev_rel']:.4f} r")
        print(
            f"{'':<12} route query p50 {row['route_query_ms_p50']:.3f} ms p99 {row['route_query_ms_p99']:.3f} ms; "
            f"with straight moves p50 {row['plan_with_moves_ms_p50']:.2f} ms; {routes}"
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
