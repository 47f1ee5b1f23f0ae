"""Regenerate every committed figure, its table and its log, by one command.

Run: ``python experiments/make_figures.py [--only NAME[,NAME]] [--seeds N] [--jobs 2]``.

Each step runs its experiment script; what the script prints is written, unedited, to the
step's ``.log`` beside its figures (so a log always agrees with its ``.json``: both come from
the same run). Steps, in order (``--only`` picks some):

- ``worlds``: experiments/out/worlds/<id>.png, render.log (top views, mm)
- ``field``: experiments/out/physics/field_distance.png, .log
- ``swimmer``: experiments/out/physics/swimmer_speed.png, .log
- ``fig2c``: experiments/out/figures/fig2c_position.png, fig2c_velocity.png, fig2c.json, .log
- ``fig3``: experiments/out/figures/fig3a_END_B2.png, fig3a_END_B3.png, fig3b_maze.png, fig3.json, .log
- ``dose``: experiments/out/figures/dose_vs_pps.png, .json, .log
- ``perception``: experiments/out/perception/error_vs_dose.png, tracking_vs_pps.png, figures.log
  (and those parts of bench_perception.json)
- ``latency``: experiments/out/seeds/latency_xray.png, xray.json, xray.log (20 seeds, one worker,
  so the latency is that of one core: about half an hour on 2 cores)
- ``assist``: experiments/out/assist/assist_vs_teleop.png, sweep.json, sweep.log (20 seeds, X-ray perception: about 30 min on 2 cores)
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "out"


def steps(seeds: int, jobs: int) -> dict[str, tuple[list[str], Path]]:
    s, j = str(seeds), str(jobs)
    return {
        "worlds": (["render_worlds.py"], OUT / "worlds" / "render.log"),
        "field": (["physics_field_distance.py"], OUT / "physics" / "field_distance.log"),
        "swimmer": (["physics_swimmer_speed.py"], OUT / "physics" / "swimmer_speed.log"),
        "fig2c": (["fig2c_straight.py", "--seeds", s, "--jobs", j], OUT / "figures" / "fig2c.log"),
        "fig3": (["fig3_branch_maze.py", "--seeds", s, "--jobs", j], OUT / "figures" / "fig3.log"),
        "dose": (["dose_vs_pps.py", "--seeds", s, "--jobs", j], OUT / "figures" / "dose_vs_pps.log"),
        "perception": (["bench_perception.py", "--parts", "dose,tracking"], OUT / "perception" / "figures.log"),
        "latency": (["run_seeds.py", "--seeds", "20", "--jobs", "1"], OUT / "seeds" / "xray.log"),
        "assist": (["assist_sweep.py", "--seeds", "20", "--jobs", j], OUT / "assist" / "sweep.log"),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated step names (default: all)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds per point for the figures with spreads")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    table = steps(a.seeds, a.jobs)
    names = [n.strip() for n in a.only.split(",") if n.strip()] or list(table)
    unknown = [n for n in names if n not in table]
    if unknown:
        ap.error(f"unknown step(s) {', '.join(unknown)} (steps: {', '.join(table)})")
    failed = []
    for name in names:
        args, log = table[name]
        log.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        # Run from the repository root: the scripts write under experiments/out/.
        r = subprocess.run(
            [sys.executable, str(HERE / args[0]), *args[1:]], cwd=HERE.parent, capture_output=True, text=True
        )
        log.write_text(r.stdout)
        dt = time.perf_counter() - t0
        status = "ok" if r.returncode == 0 else f"FAILED (exit {r.returncode})"
        print(f"{name:<11} {status:<18} {dt:7.1f} s  log {log.relative_to(HERE.parent)}", flush=True)
        if r.returncode != 0:
            failed.append(name)
            sys.stderr.write(r.stderr[-3000:])
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
