"""Dose: success and twin error against the pulse rate (30, 15, 7.5, 3.75 pps).

Run: ``python experiments/dose_vs_pps.py [--seeds 5] [--jobs 2]``. For the maze (bead) and the
branch (helix to END_B2), X-ray perception, the controller running at the imaging rate; dose
proxy = pulses per run x photons/px per pulse (the same dose per pulse at every rate). Writes
experiments/out/figures/dose_vs_pps.png and dose_vs_pps.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from autonav.runner import RunSettings, run_episode
from autonav.world import World, resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import line_plot  # noqa: E402

OUT = Path("experiments/out/figures")
PPS = (30.0, 15.0, 7.5, 3.75)


_WORLDS: dict[str, World] = {}


def _world(wid: str) -> World:
    """One World per id and process: its geometry and centerline are cached on it."""
    if wid not in _WORLDS:
        _WORLDS[wid] = resolve_world(wid)
    return _WORLDS[wid]


def _one(job: tuple[str, str, float, int]) -> dict:
    wid, goal, pps, seed = job
    s, _ = run_episode(_world(wid), RunSettings(goal=goal, seed=seed, pps=pps, max_time_s=180.0))
    return {
        "world": wid,
        "pps": pps,
        "success": s["success"],
        "twin": s["twin_error_rms_mm"],
        "pulses": s["dose"]["pulses"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    jobs = [(w, g, p, s) for w, g in (("maze-v1", "END"), ("branch-v1", "END_B2")) for p in PPS for s in range(a.seeds)]
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(_one, jobs))
    table = []
    series_s, series_e = [], []
    for wid in ("maze-v1", "branch-v1"):
        succ, err, pulses = [], [], []
        for p in PPS:
            rs = [r for r in rows if r["world"] == wid and r["pps"] == p]
            succ.append(float(np.mean([r["success"] for r in rs])))
            err.append(float(np.mean([r["twin"] for r in rs if r["twin"] is not None])))
            pulses.append(float(np.mean([r["pulses"] for r in rs])))
            table.append(
                {
                    "world": wid,
                    "pps": p,
                    "success_rate": succ[-1],
                    "twin_error_rms_mm": round(err[-1], 4),
                    "pulses_mean": pulses[-1],
                }
            )
        series_s.append((f"{wid} success", PPS, succ))
        series_e.append((f"{wid} twin error mm", PPS, err))
    line_plot(
        OUT / "dose_vs_pps.png",
        series_s + series_e,
        "pulse rate, pps",
        "success rate / twin RMS error, mm",
        "Dose vs pulse rate",
    )
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "dose_vs_pps.json").write_text(json.dumps(table, indent=1) + "\n")
    for r in table:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
