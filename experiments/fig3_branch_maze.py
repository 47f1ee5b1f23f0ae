"""Seed Fig. 3A (steering into each side branch) and Fig. 3B (maze START -> END, moves).

Run: ``python experiments/fig3_branch_maze.py [--seed 0]``. Writes x-y trajectory plots (truth,
X-ray twin estimate, planned route) to experiments/out/figures/fig3a_<goal>.png and fig3b_maze.png,
and the table fig3.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from autonav.episode.assets import centerline_for
from autonav.runner import RunSettings, run_episode
from autonav.world import resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import line_plot  # noqa: E402

OUT = Path("experiments/out/figures")


def run(world_id: str, goal: str, seed: int, png: str) -> dict:
    w = resolve_world(world_id)
    s, log = run_episode(w, RunSettings(goal=goal, seed=seed))
    keys = (
        "world",
        "goal",
        "success",
        "reason",
        "time_to_goal_s",
        "moves",
        "route_moves",
        "lateral_error_rms_mm",
        "twin_error_rms_mm",
        "wall_penetrations",
        "frames",
    )
    if not log.t_s:  # refused before it started (the robot does not fit)
        return {k: s.get(k) for k in keys}
    truth = np.asarray(log.truth_mm)
    est = np.asarray(log.estimate_mm)[np.asarray(log.estimate_valid, dtype=bool)]
    series = []
    for i, (_, _, d) in enumerate(centerline_for(w).graph.edges(data=True)):
        p = d["points_mm"]
        series.append(("centerline" if i == 0 else "", p[:, 0], p[:, 1], (170, 170, 170)))
    series += [
        ("truth", truth[:, 0], truth[:, 1], (40, 160, 40)),
        ("twin (X-ray)", est[:, 0], est[:, 1], (200, 80, 30)),
    ]
    line_plot(
        OUT / png, series, "x, mm", "y, mm", f"{world_id} -> {goal}: {'reached' if s['success'] else s['reason']}"
    )
    return {k: s.get(k) for k in keys}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rows = [run("branch-v1", g, a.seed, f"fig3a_{g}.png") for g in ("END_B2", "END_B3", "END_B1")]
    rows.append(run("maze-v1", "END", a.seed, "fig3b_maze.png"))
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "fig3.json").write_text(json.dumps(rows, indent=1) + "\n")
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
