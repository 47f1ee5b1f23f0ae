"""MPC solve times and closed-loop tracking, side by side in one run (one core).

Run: ``python experiments/bench_mpc.py [--seeds 3] [--sqp]``

For each controller (cascaded MPC with qrqp and with osqp, the full NMPC with warm-started
ipopt, the pure-pursuit baseline; ``--sqp`` adds the NMPC with one SQP iteration per period)
the helix runs to END_B2 and END_B3 in branch-v1 with full-state feedback. Printed per
controller: control time p50/p99/max over all frames, success, time to goal, image-plane
lateral error RMS and max, clipped commands and solver failures.
"""

from __future__ import annotations

import argparse

import numpy as np

from autonav.control.settings import MPCSettings
from autonav.runner import RunSettings, run_episode
from autonav.world import resolve_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--sqp", action="store_true", help="also time the NMPC with one SQP iteration (slow here)")
    a = ap.parse_args()
    w = resolve_world("branch-v1")
    configs = [
        ("cascaded MPC, qrqp (N=20)", "mpc", MPCSettings(horizon=20, solver="qrqp")),
        ("cascaded MPC, osqp (N=20)", "mpc", MPCSettings(horizon=20, solver="osqp")),
        ("full NMPC, warm ipopt (N=20)", "nmpc", MPCSettings(horizon=20, solver="ipopt")),
        ("pure pursuit baseline", "pursuit", None),
    ]
    if a.sqp:
        configs.append(("full NMPC, SQP-RTI qrqp (N=20)", "nmpc", MPCSettings(horizon=20, solver="sqp")))
    print(
        f"{'controller':<32} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7}  success  t_goal s  lat rms  lat max  clipped  fails"
    )
    for label, name, cfg in configs:
        times: list[float] = []
        ok, tg, lr, lm, clip, fails, runs = 0, [], [], [], 0, 0, 0
        for goal in ("END_B2", "END_B3"):
            for seed in range(a.seeds):
                s, log = run_episode(w, RunSettings(goal=goal, controller=name, seed=seed, max_time_s=60.0), mpc=cfg)
                runs += 1
                ok += int(s["success"])
                if s["success"]:
                    tg.append(s["time_to_goal_s"])
                lr.append(s["lateral_error_rms_mm"])
                lm.append(s["lateral_error_max_mm"])
                clip += s["clipped_commands"]
                fails += s["solver_failures"]
                times.extend(s["_control_ms"])
        t = np.array(times)
        print(
            f"{label:<32} {np.percentile(t, 50):7.2f} {np.percentile(t, 99):7.2f} {t.max():7.2f}  {ok:>3}/{runs:<3}  "
            f"{(np.mean(tg) if tg else float('nan')):8.1f}  {np.mean(lr):7.3f}  {np.max(lm):7.3f}  {clip:7d}  {fails:5d}"
        )


if __name__ == "__main__":
    main()
