"""Success over many seeds for the closed loop with full-state feedback (the MPC issue's bar).

Run: ``python experiments/run_seeds.py [--seeds 20] [--controller mpc]``

Runs the helix to every branch end of branch-v1 it fits (END_B2, END_B3; END_B1 is refused
by the planner) and the bead through maze-v1, ``--seeds`` seeds each; prints success rate,
time to goal, lateral error, moves, clipped commands and solver failures.
"""

from __future__ import annotations

import argparse

import numpy as np

from autonav.runner import RunSettings, run_episode
from autonav.world import resolve_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--controller", default="mpc")
    a = ap.parse_args()
    cases = [("branch-v1", "END_B2"), ("branch-v1", "END_B3"), ("branch-v1", "END_B1"), ("maze-v1", "END")]
    for wid, goal in cases:
        w = resolve_world(wid)
        rows = [run_episode(w, RunSettings(goal=goal, controller=a.controller, seed=s))[0] for s in range(a.seeds)]
        ok = [r for r in rows if r["success"]]
        fails = [r["reason"] for r in rows if not r["success"]]
        lat = [r["lateral_error_rms_mm"] for r in rows if r["lateral_error_rms_mm"] is not None]
        moves = [r["moves"] for r in ok if r["moves"] is not None]
        print(
            f"{wid} {goal}: {len(ok)}/{len(rows)} success; "
            + (f"time to goal {np.mean([r['time_to_goal_s'] for r in ok]):.1f} s; " if ok else "")
            + (f"lateral rms mean {np.mean(lat):.3f} max {np.max(lat):.3f} mm; " if lat else "")
            + (f"moves max {max(moves)}; " if moves else "")
            + f"clipped {sum(r['clipped_commands'] for r in rows)}; solver failures {sum(r['solver_failures'] for r in rows)}"
        )
        for f in sorted(set(fails))[:3]:
            print(f"   not reached: {f[:160]}")


if __name__ == "__main__":
    main()
