"""Seed Fig. 3A (steering into each side branch) and Fig. 3B (maze START -> END, moves).

Run: ``python experiments/fig3_branch_maze.py [--seeds 5] [--jobs 2]``. Writes x-y paths (the
lumen's walls, the planned route, the truth of every seed, the X-ray twin of seed 0; equal axes)
to experiments/out/figures/fig3a_<goal>.png and fig3b_maze.png, and the table fig3.json with
mean +- standard deviation over the seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from autonav.errors import InfeasibleRouteError, NoRouteError
from autonav.runner import RunSettings, run_episode
from autonav.world import resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import COLORS, figure, lumen_walls, mean_sd, save, style  # noqa: E402

OUT = Path("experiments/out/figures")
CASES = [("branch-v1", "END_B2", "fig3a_END_B2.png"), ("branch-v1", "END_B3", "fig3a_END_B3.png"),
         ("branch-v1", "END_B1", None), ("maze-v1", "END", "fig3b_maze.png")]  # fmt: skip
KEYS = ("success", "reason", "time_to_goal_s", "moves", "route_moves", "lateral_error_rms_mm", "twin_error_rms_mm",
        "wall_penetrations", "frames")  # fmt: skip


def one(job: tuple[str, str, int]) -> dict:
    wid, goal, seed = job
    s, log = run_episode(resolve_world(wid), RunSettings(goal=goal, seed=seed))
    out = {"world": wid, "goal": goal, "seed": seed, **{k: s.get(k) for k in KEYS}}
    out["truth"] = np.asarray(log.truth_mm) if log.t_s else None
    out["est"] = np.asarray(log.estimate_mm)[np.asarray(log.estimate_valid, bool)] if log.t_s else None
    return out


def plot(wid: str, goal: str, runs: list[dict], png: str) -> None:
    from autonav.episode.assets import centerline_for
    from autonav.planning.route import plan_route

    w = resolve_world(wid)
    fig, ax = figure(size=(8.0, 6.0))
    lumen_walls(ax, w.lumen.mesh)
    try:
        route = plan_route(centerline_for(w), w.start.position_mm, w.goal(goal).position_mm, w.robot)
        ax.plot(route.points_mm[:, 0], route.points_mm[:, 1], color=COLORS[3], lw=2.5, alpha=0.5, label="planned route")
    except (NoRouteError, InfeasibleRouteError):  # the paths still show
        pass
    for i, r in enumerate(runs):
        if r["truth"] is not None:
            ax.plot(
                r["truth"][:, 0],
                r["truth"][:, 1],
                color="k",
                lw=0.8,
                alpha=0.6,
                label="truth, every seed" if i == 0 else None,
            )
    r0 = runs[0]
    if r0["est"] is not None:
        ax.plot(
            r0["est"][:, 0], r0["est"][:, 1], color=COLORS[0], lw=1.2, ls="--", label=f"twin (X-ray), seed {r0['seed']}"
        )
    ax.plot(*w.start.position_mm[:2], "o", color=COLORS[2], label="start")
    ax.plot(*w.goal(goal).position_mm[:2], "s", color=COLORS[1], label=f"goal {goal}")
    ax.set_aspect("equal", adjustable="datalim")
    ok = sum(bool(r["success"]) for r in runs)
    style(ax, "x, mm (twin frame)", "y, mm (twin frame)")
    save(fig, OUT / png, f"{wid} -> {goal}: {ok}/{len(runs)} seeds reached")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    jobs = [(wid, goal, s) for wid, goal, _ in CASES for s in range(a.seeds)]
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(one, jobs))
    table = []
    for wid, goal, png in CASES:
        runs = [r for r in rows if r["world"] == wid and r["goal"] == goal]
        if png:
            plot(wid, goal, runs, png)
        row: dict = {"world": wid, "goal": goal, "success": f"{sum(bool(r['success']) for r in runs)}/{len(runs)}"}
        for key in ("time_to_goal_s", "lateral_error_rms_mm", "twin_error_rms_mm", "moves"):
            m, sd, n = mean_sd([[r[key] if r[key] is not None else np.nan for r in runs]])
            row[f"{key}_mean"] = None if n[0] == 0 else round(float(m[0]), 4)
            row[f"{key}_sd"] = None if n[0] == 0 else round(float(sd[0]), 4)
        row["wall_penetrations"] = sum(r["wall_penetrations"] or 0 for r in runs)
        row["reasons"] = sorted({r["reason"] for r in runs})
        table.append(row)
        print(json.dumps(row))
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "fig3.json").write_text(json.dumps({"seeds": a.seeds, "cases": table}, indent=1) + "\n")


if __name__ == "__main__":
    main()
