"""Seed Fig. 2C: the straight channel left -> right -> left, position and the three velocities.

Run: ``python experiments/fig2c_straight.py [--seed 0]``. Writes
experiments/out/figures/fig2c_position.png, fig2c_velocity.png and fig2c.json: the twin's estimate
(X-ray perception) against the simulator's truth, and the seed's instantaneous, 1 s and 10 s
averaged speeds.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from autonav.runner import RunSettings, run_episode
from autonav.world import resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import line_plot  # noqa: E402

OUT = Path("experiments/out/figures")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    w = resolve_world("straight-v1")
    s, log = run_episode(w, RunSettings(goal="END,LEFT", seed=a.seed, max_time_s=240.0))
    t = np.asarray(log.t_s)
    truth = np.asarray(log.truth_mm)
    est = np.asarray(log.estimate_mm)
    ok = np.asarray(log.estimate_valid)
    v_true = np.r_[0.0, np.linalg.norm(np.diff(truth[:, :2], axis=0), axis=1) / np.diff(t)]
    k = max(1, int(round(1.0 / np.median(np.diff(t)))))
    v_true_1s = np.convolve(v_true, np.ones(k) / k, mode="same")
    line_plot(
        OUT / "fig2c_position.png",
        [("truth x", t, truth[:, 0]), ("twin x (X-ray)", t[ok], est[ok, 0])],
        "time, s",
        "x, mm",
        "Straight channel: left -> right -> left",
    )
    vel = {
        key: np.array([v.get(key, 0.0) for v in log.velocities_mm_s])
        for key in ("instant_mm_s", "avg_1s_mm_s", "avg_10s_mm_s")
    }
    line_plot(
        OUT / "fig2c_velocity.png",
        [
            ("twin instantaneous", t, vel["instant_mm_s"]),
            ("twin 1 s average", t, vel["avg_1s_mm_s"]),
            ("twin 10 s average", t, vel["avg_10s_mm_s"]),
            ("truth 1 s average", t, v_true_1s),
        ],
        "time, s",
        "speed, mm/s",
        "The seed's three velocities, twin vs truth",
    )
    table = {
        "success": s["success"],
        "legs": s.get("legs"),
        "twin_error_rms_mm": s["twin_error_rms_mm"],
        "speed_1s_error_rms_mm_s": round(float(np.sqrt(np.mean((vel["avg_1s_mm_s"][k:] - v_true_1s[k:]) ** 2))), 4),
        "mean_speed_truth_mm_s": round(float(np.mean(v_true)), 3),
        "frames": s["frames"],
        "latency_total_ms": s["latency_ms"]["total"],
    }
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "fig2c.json").write_text(json.dumps(table, indent=1) + "\n")
    print(json.dumps(table))


if __name__ == "__main__":
    main()
