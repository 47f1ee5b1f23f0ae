"""Frame -> command latency of the closed loop on one core, per stage (p50 / p99, ms).

Run: ``python experiments/bench_loop.py [--seeds 3]``. Pins the process to one core and runs
the maze (bead) and the branch (helix to END_B2) with simulated X-ray perception; the figures
are the wall time from a frame's arrival to its validated command: perception (detect +
calibrate), estimation (Kalman), planning (route check / replan), control (MPC) and total.
The seed paper's twin update alone took about 20 ms on average; the ratio is printed.
"""

from __future__ import annotations

import argparse
import json
import os

import cv2
import numpy as np

from autonav.runner import RunSettings, run_episode
from autonav.world import resolve_world

SEED_PAPER_MS = 20.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    a = ap.parse_args()
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        pass
    cv2.setNumThreads(1)
    out = {}
    for wid, goal in (("maze-v1", "END"), ("branch-v1", "END_B2")):
        w = resolve_world(wid)
        per: dict[str, list[float]] = {}
        succ = 0
        for seed in range(a.seeds):
            s, log = run_episode(w, RunSettings(goal=goal, seed=seed))
            succ += int(s["success"])
            per.setdefault("total", []).extend(s["_total_ms"])
        total = np.asarray(per["total"])
        out[wid] = {
            "success": f"{succ}/{a.seeds}",
            "frames": int(len(total)),
            "total_p50_ms": round(float(np.percentile(total, 50)), 3),
            "total_p99_ms": round(float(np.percentile(total, 99)), 3),
            "stages_last_run": s["latency_ms"],
            "seed_paper_twin_update_ms_over_p50": round(SEED_PAPER_MS / float(np.percentile(total, 50)), 2),
        }
        print(json.dumps({wid: out[wid]}, indent=1), flush=True)


if __name__ == "__main__":
    main()
