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
from plotting import COLORS, errorbars, figure, log_axes, save, style  # noqa: E402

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
        "photons_per_px": s["dose"].get("photons_per_px_per_pulse"),
        "time_to_goal_s": s["time_to_goal_s"],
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
    fig, (ax_d, ax_e, ax_t) = figure(ncols=3, size=(16.0, 4.4))
    for i, wid in enumerate(("maze-v1", "branch-v1")):
        by_rate = [[r for r in rows if r["world"] == wid and r["pps"] == p] for p in PPS]
        for p, rs in zip(PPS, by_rate, strict=True):
            twin = [r["twin"] for r in rs if r["twin"] is not None]
            done = [r["time_to_goal_s"] for r in rs if r["success"]]
            table.append(
                {
                    "world": wid,
                    "pps": p,
                    "seeds": len(rs),
                    "success": f"{sum(r['success'] for r in rs)}/{len(rs)}",
                    "pulses_mean": round(float(np.mean([r["pulses"] for r in rs])), 1),
                    "pulses_sd": round(float(np.std([r["pulses"] for r in rs], ddof=1)), 1) if len(rs) > 1 else 0.0,
                    "twin_error_rms_mm_mean": round(float(np.mean(twin)), 4) if twin else None,
                    "twin_error_rms_mm_sd": round(float(np.std(twin, ddof=1)), 4) if len(twin) > 1 else 0.0,
                    "time_to_goal_s_mean": round(float(np.mean(done)), 2) if done else None,
                }
            )
        ok = sum(r["success"] for rs in by_rate for r in rs)
        label = f"{wid} ({ok}/{sum(len(rs) for rs in by_rate)} reached)"
        errorbars(ax_d, PPS, [[r["pulses"] for r in rs] for rs in by_rate], label, COLORS[i])
        errorbars(ax_e, PPS, [[r["twin"] for r in rs if r["twin"] is not None] for rs in by_rate], label, COLORS[i])
        errorbars(ax_t, PPS, [[r["time_to_goal_s"] for r in rs if r["success"]] for rs in by_rate], label, COLORS[i])
    photons = next((r["photons_per_px"] for r in rows if r["photons_per_px"]), None)
    per_pulse = f" ({photons:g} photons/px each)" if photons else ""
    for ax in (ax_d, ax_e, ax_t):
        log_axes(ax, x=True)
        ax.set_xticks(PPS, [f"{p:g}" for p in PPS])
    log_axes(ax_d, y=True)
    style(ax_d, "pulse rate, pulses/s", f"dose per run, pulses{per_pulse}", "Dose", legend=False)
    style(ax_e, "pulse rate, pulses/s", "twin RMS error, mm", "Twin error", legend=False)
    style(ax_t, "pulse rate, pulses/s", "time to goal, s", "Time to goal (reached runs)")
    save(
        fig,
        OUT / "dose_vs_pps.png",
        f"Dose, twin error and time against the pulse rate (mean +- 1 sd over {a.seeds} seeds)",
    )
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "dose_vs_pps.json").write_text(json.dumps(table, indent=1) + "\n")
    for r in table:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
