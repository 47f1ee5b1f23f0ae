"""Success over many seeds for the closed loop (the MPC and closed-loop issues' bars).

Run: ``python experiments/run_seeds.py [--seeds 20] [--perception xray|truth] [--faults drop=0.3] [--jobs 2]``

Runs the helix to every branch end of branch-v1 it fits (END_B2, END_B3; END_B1 is refused
by the planner) and the bead through maze-v1, ``--seeds`` seeds each; prints success rate,
time to goal, lateral and twin error, moves, wall penetrations, clipped commands, solver
failures, safety stops, and the frame->command latency pooled over all frames (p50/p99),
and writes the table to experiments/out/seeds/<perception>[-faults].json and the latency
histogram to experiments/out/seeds/latency_<perception>.png.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from autonav.runner import RunSettings, run_episode
from autonav.sim.faults import FaultSettings
from autonav.world import World, resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import histogram  # noqa: E402

CASES = [("branch-v1", "END_B2"), ("branch-v1", "END_B3"), ("branch-v1", "END_B1"), ("maze-v1", "END")]


_WORLDS: dict[str, World] = {}


def _world(wid: str) -> World:
    """One World per id and process: its geometry and centerline are cached on it."""
    if wid not in _WORLDS:
        _WORLDS[wid] = resolve_world(wid)
    return _WORLDS[wid]


def _one(args: tuple[str, str, int, str, str, str]) -> dict:
    wid, goal, seed, controller, perception, faults = args
    s, _ = run_episode(
        _world(wid),
        RunSettings(
            goal=goal, controller=controller, seed=seed, perception=perception, faults=FaultSettings.parse(faults)
        ),
    )
    s.pop("_control_ms", None)
    s["_total_ms"] = s.get("_total_ms", [])
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--controller", default="mpc")
    ap.add_argument("--perception", default="xray", choices=["xray", "truth"])
    ap.add_argument("--faults", default="")
    ap.add_argument("--cases", default=",".join(f"{w}:{g}" for w, g in CASES))
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (latency figures want 1 per core)")
    a = ap.parse_args()
    cases = [tuple(c.split(":")) for c in a.cases.split(",")]
    jobs = [(w, g, s, a.controller, a.perception, a.faults) for w, g in cases for s in range(a.seeds)]
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            rows = list(ex.map(_one, jobs))
    else:
        rows = [_one(j) for j in jobs]
    out = Path("experiments/out/seeds")
    out.mkdir(parents=True, exist_ok=True)
    table = []
    all_lat: list[float] = []
    for wid, goal in cases:
        rs = [r for r in rows if r["world"] == wid and r["goal"] == goal]
        ok = [r for r in rs if r["success"]]
        fails = [r["reason"] for r in rs if not r["success"]]
        lat = [r["lateral_error_rms_mm"] for r in rs if r["lateral_error_rms_mm"] is not None]
        twin = [r["twin_error_rms_mm"] for r in rs if r.get("twin_error_rms_mm") is not None]
        moves = [r["moves"] for r in ok if r["moves"] is not None]
        tot = [x for r in rs for x in r["_total_ms"]]
        all_lat += tot
        row = {
            "world": wid,
            "goal": goal,
            "success": f"{len(ok)}/{len(rs)}",
            "time_to_goal_s_mean": round(float(np.mean([r["time_to_goal_s"] for r in ok])), 2) if ok else None,
            "lateral_rms_mm_mean": round(float(np.mean(lat)), 3) if lat else None,
            "twin_error_rms_mm_mean": round(float(np.mean(twin)), 3) if twin else None,
            "twin_error_rms_mm_max": round(float(np.max(twin)), 3) if twin else None,
            "moves_max": max(moves) if moves else None,
            "wall_penetrations": sum(r.get("wall_penetrations", 0) for r in rs),
            "clipped": sum(r["clipped_commands"] for r in rs),
            "solver_failures": sum(r["solver_failures"] for r in rs),
            "safety_stops": sum(sum(1 for e in r["safety_events"] if ": stop:" in e) for r in rs),
            "latency_total_ms_p50": round(float(np.percentile(tot, 50)), 3) if tot else None,
            "latency_total_ms_p99": round(float(np.percentile(tot, 99)), 3) if tot else None,
            "not_reached": sorted(set(f[:160] for f in fails))[:3],
        }
        table.append(row)
        print(json.dumps(row), flush=True)
    if all_lat:
        pooled = {
            "frames": len(all_lat),
            "p50_ms": round(float(np.percentile(all_lat, 50)), 3),
            "p99_ms": round(float(np.percentile(all_lat, 99)), 3),
        }
        print(json.dumps({"pooled_frame_to_command_latency": pooled, "jobs": a.jobs}))
        table.append({"pooled_frame_to_command_latency": pooled, "jobs": a.jobs})
        histogram(
            out / f"latency_{a.perception}.png",
            np.clip(all_lat, 0, 30),
            60,
            "frame -> command latency, ms (clipped at 30)",
            f"{a.perception} perception, {len(all_lat)} frames, p50 {pooled['p50_ms']} ms, p99 {pooled['p99_ms']} ms",
        )
    tag = a.perception + ("-" + a.faults.replace("=", "").replace(",", "_") if a.faults else "")
    (out / f"{tag}.json").write_text(json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main()
