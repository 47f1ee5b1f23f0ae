"""Seed Fig. 2C: the straight channel left -> right -> left, position and the three velocities.

Run: ``python experiments/fig2c_straight.py [--seeds 5] [--jobs 2]``. Writes
experiments/out/figures/fig2c_position.png, fig2c_velocity.png and fig2c.json: the twin's estimate
(X-ray perception) against the simulator's truth, and the seed's instantaneous, 1 s and 10 s
averaged speeds; spreads are over ``--seeds`` seeds (mean +- one standard deviation).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from autonav.runner import RunSettings, run_episode
from autonav.world import resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import COLORS, band, figure, save, style  # noqa: E402

OUT = Path("experiments/out/figures")
SPEEDS = ("instant_mm_s", "avg_1s_mm_s", "avg_10s_mm_s")


def one(seed: int) -> dict:
    """One run: the summary and its time series (arrays, so the pool can send them back)."""
    w = resolve_world("straight-v1")
    s, log = run_episode(w, RunSettings(goal="END,LEFT", seed=seed, max_time_s=240.0))
    t = np.asarray(log.t_s)
    truth = np.asarray(log.truth_mm)
    v_true = np.r_[0.0, np.linalg.norm(np.diff(truth[:, :2], axis=0), axis=1) / np.diff(t)]
    k = max(1, int(round(1.0 / np.median(np.diff(t)))))
    # The estimate is of the frame's moment; the truth log is of the state after each step (one
    # frame later: 0.5 mm at 7.5 mm/s). The truth at the frames' times, for the error.
    t_frame = np.asarray(log.frame_t_s)
    truth_at_frame = np.column_stack([np.interp(t_frame, t, truth[:, i]) for i in range(3)])
    return {
        "seed": seed,
        "summary": {key: s.get(key) for key in ("success", "legs", "twin_error_rms_mm", "frames")},
        "latency_p50_ms": s["latency_ms"]["total"]["p50"],
        "t": t,
        "truth": truth,
        "est": np.asarray(log.estimate_mm),
        "t_frame": t_frame,
        "truth_at_frame": truth_at_frame,
        "ok": np.asarray(log.estimate_valid, bool),
        "vel": {key: np.array([v.get(key, 0.0) for v in log.velocities_mm_s]) for key in SPEEDS},
        "v_true": v_true,
        "v_true_1s": np.convolve(v_true, np.ones(k) / k, mode="same"),
        "k": k,
    }


def on_grid(runs: list[dict], key, grid: np.ndarray) -> np.ndarray:
    """Each run's series ``key(run)`` interpolated onto ``grid`` (s): (n_runs, len(grid))."""
    return np.array([np.interp(grid, r["t"], key(r)) for r in runs])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    with ProcessPoolExecutor(a.jobs) as ex:
        runs = list(ex.map(one, range(a.seeds)))
    r0 = runs[0]
    t_end = min(float(r["t"][-1]) for r in runs)
    grid = np.arange(0.0, t_end, 1.0 / 15.0)

    fig, (ax1, ax2) = figure(ncols=2)
    ok = r0["ok"]
    # The twin underneath, wide and pale; the truth on top, thin: both stay visible where they agree.
    ax1.plot(r0["t_frame"][ok], r0["est"][ok, 0], color=COLORS[0], lw=4, alpha=0.45, label="twin x (X-ray)")
    ax1.plot(r0["t"], r0["truth"][:, 0], color="k", lw=1.0, ls="--", label="truth x")
    style(ax1, "time, s", "x, mm (twin frame)", f"seed {r0['seed']}")
    err = np.array(
        [
            np.interp(
                grid,
                r["t_frame"],
                np.where(r["ok"], np.linalg.norm(r["est"][:, :2] - r["truth_at_frame"][:, :2], axis=1), np.nan),
            )
            for r in runs
        ]
    )
    band(ax2, grid, err, "in-plane twin error", COLORS[1])
    style(ax2, "time, s", "twin error, mm", f"over {len(runs)} seeds")
    save(fig, OUT / "fig2c_position.png", "Straight channel: left -> right -> left (straight-v1)")

    fig, (ax1, ax2) = figure(ncols=2)
    names = {
        "instant_mm_s": "twin instantaneous",
        "avg_1s_mm_s": "twin 1 s average",
        "avg_10s_mm_s": "twin 10 s average",
    }
    for i, key in enumerate(SPEEDS):
        ax1.plot(
            r0["t"],
            r0["vel"][key],
            color=COLORS[i],
            lw=1.0 if i == 0 else 1.6,
            alpha=0.6 if i == 0 else 1.0,
            label=names[key],
        )
    ax1.plot(r0["t"], r0["v_true_1s"], color="k", ls="--", lw=1.0, label="truth 1 s average")
    style(ax1, "time, s", "speed, mm/s", f"seed {r0['seed']}")
    band(ax2, grid, on_grid(runs, lambda r: r["vel"]["avg_1s_mm_s"], grid), "twin 1 s average", COLORS[1])
    band(ax2, grid, on_grid(runs, lambda r: r["v_true_1s"], grid), "truth 1 s average", "k")
    style(ax2, "time, s", "speed, mm/s", f"over {len(runs)} seeds")
    save(fig, OUT / "fig2c_velocity.png", "The seed's three velocities, twin vs truth (straight-v1)")

    per_seed = []
    for r in runs:
        k = r["k"]
        per_seed.append(
            {
                "seed": r["seed"],
                **r["summary"],
                "speed_1s_error_rms_mm_s": round(
                    float(np.sqrt(np.mean((r["vel"]["avg_1s_mm_s"][k:] - r["v_true_1s"][k:]) ** 2))), 4
                ),
                "mean_speed_truth_mm_s": round(float(np.mean(r["v_true"])), 3),
                "latency_total_ms_p50": r["latency_p50_ms"],
            }
        )
    twin = np.array([p["twin_error_rms_mm"] for p in per_seed], float)
    table = {
        "seeds": a.seeds,
        "success": f"{sum(bool(p['success']) for p in per_seed)}/{len(per_seed)}",
        "twin_error_rms_mm_mean": round(float(np.mean(twin)), 4),
        "twin_error_rms_mm_sd": round(float(np.std(twin, ddof=1)), 4) if len(twin) > 1 else 0.0,
        "per_seed": per_seed,
    }
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "fig2c.json").write_text(json.dumps(table, indent=1) + "\n")
    for p in per_seed:
        print(json.dumps(p))
    print(json.dumps({k: v for k, v in table.items() if k != "per_seed"}))


if __name__ == "__main__":
    main()
