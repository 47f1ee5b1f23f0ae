"""Closed loop from one X-ray plane on generated 3-D lumens with exact truth: depth priors side by side.

Run: ``python experiments/three_d_families.py [--worlds 8] [--workers 2] [--out DIR]``

Draws two families of 3-D lumens from seeds never used while building the depth estimate
(9000 + i): tortuous 3-D tubes (1-4 bends, radius 2.5-4 mm, a 1.5 mm helix) and 3-D Murray
trees (depth 2-3, root diameter 6-8 mm, a 1 mm helix), writes them as world folders, and runs
each to its goals (the tube's end; two of the tree's ends) with X-ray perception and the MPC,
once with the lumen depth (the default), once with the centerline depth and once with
biplane fluoroscopy (``--planes 2``: a lateral C-arm gives the depth, the lumen depth where
it has lost the robot). Runs go through a
Dask LocalCluster on 127.0.0.1. Prints per family and depth prior: success with a 95 %
Wilson interval, time, lateral error, the twin's in-plane and depth error and branch
assignment, and writes DIR (runs.csv, table.json, depth_vs_diameter.png: each run's depth RMS
against the lumen diameter along its route).

``--carm`` images every world through a cone-beam C-arm instead (antero-posterior, SID 1000 mm,
SOD 900 mm, isocenter at the lumen's centre) with four fiducials at two depths beside the
lumen for its pose calibration; ``--configs lumen,biplane`` runs only those configurations;
``--families murray-3d`` only that family; ``--placement below`` (or ``above``) instead of the
default ``auto`` (``autonav run --placement``); ``--seed0 9500`` draws another block of worlds.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from autonav.bench.execute import local_cluster
from autonav.errors import AutonavError
from autonav.runner import RunSettings, run_episode
from autonav.world import CArmSpec, Fiducial, World, load_world
from autonav.worldgen.tree import MurrayParams, generate_murray
from autonav.worldgen.tube import TubeParams, generate_tube

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import COLORS, figure, save, style  # noqa: E402

# Configuration -> (depth prior, X-ray planes).
DEPTHS = {"lumen": ("lumen", 1), "centerline": ("centerline", 1), "biplane": ("lumen", 2)}
SEED0 = 9000


def _draw(family: str, i: int, out: Path, seed0: int = SEED0) -> tuple[Path, list[str]]:
    """World folder and goals of draw i of a family (parameters from the seed's generator)."""
    rng = np.random.default_rng(seed0 + 100 * (family == "murray-3d") + i)
    seed = seed0 + i
    if family == "tube-3d":
        p = TubeParams(
            bends=int(rng.integers(1, 5)),
            tortuosity=float(rng.uniform(0.1, 0.35)),
            radius_mm=float(rng.uniform(2.5, 4.0)),
            length_mm=float(rng.uniform(60.0, 100.0)),
            three_d=True,
            robot_diameter_mm=1.5,
        )
        g = generate_tube(p, seed)
        goals = ["END"]
    else:
        depth = int(rng.integers(2, 4))
        m = MurrayParams(
            depth=depth,
            root_diameter_mm=float(rng.uniform(6.0, 8.0)),
            asymmetry=float(rng.uniform(0.6, 1.0)),
            split_deg=float(rng.uniform(50.0, 90.0)),
            three_d=True,
        )
        g = generate_murray(m, seed)
        n = 2**depth
        goals = ["END_1", f"END_{n}"]
    folder = out / "worlds" / f"{family}-{i}"
    g.write(folder)
    return folder / "world.toml", goals


def with_carm(w: World) -> World:
    """``w`` imaged through an AP cone-beam C-arm, with four fiducials at two depths for its pose.

    They lie 5 mm beside the lumen's box in x and 5 mm below and above it, so that they image
    off the lumen in the frontal and the lateral plane, inside the field that
    :func:`autonav.worldgen.build.imaging_around` leaves around the lumen.
    """
    import dataclasses

    lo, hi = w.lumen.mesh.bounds
    ys = (lo[1] + 0.2 * (hi[1] - lo[1]), hi[1] - 0.2 * (hi[1] - lo[1]))
    corners = [(lo[0] - 5, ys[0], lo[2] - 5), (hi[0] + 5, ys[1], lo[2] - 5)]
    corners += [(lo[0] - 5, ys[1], hi[2] + 5), (hi[0] + 5, ys[0], hi[2] + 5)]
    fids = tuple(
        Fiducial(f"C{k + 1}", tuple(round(float(c), 3) for c in p), 2.0)  # type: ignore[arg-type]
        for k, p in enumerate(corners)
    )
    carm = CArmSpec(sid_mm=1000.0, sod_mm=900.0)
    return dataclasses.replace(w, fiducials=fids, imaging=dataclasses.replace(w.imaging, carm=carm))


def _run(job: tuple[str, str, int, str, str, bool, str]) -> dict[str, Any]:
    path, family, i, goal, depth, carm, placement = job
    w = load_world(path)
    if carm:
        w = with_carm(w)
    try:
        prior, planes = DEPTHS[depth]
        s, _ = run_episode(w, RunSettings(goal=goal, depth=prior, planes=planes, max_time_s=90.0, placement=placement))
    except AutonavError as exc:  # a run that cannot start (the fiducials not found) is a failure, kept
        s = {"success": False, "reason": f"error: {exc}".splitlines()[0]}
    route_r = None
    if s.get("route_length_mm"):
        from autonav.episode.assets import WorldAssets
        from autonav.planning.route import plan_route

        wa = WorldAssets.of(w)
        r = plan_route(wa.centerline, np.asarray(w.start.position_mm), np.asarray(w.goal(goal).position_mm), w.robot)
        route_r = float(np.mean(r.radius_mm))
    return {
        "family": family,
        "world": i,
        "goal": goal,
        "depth": depth,
        "robot_diameter_mm": w.robot.diameter_mm,
        "magnet_placement": (s.get("settings") or {}).get("magnet_placement"),
        "lumen_diameter_mm": round(2 * route_r, 3) if route_r else None,
        **{
            k: s.get(k)
            for k in (
                "success",
                "reason",
                "time_to_goal_s",
                "lateral_error_rms_mm",
                "twin_error_inplane_rms_mm",
                "twin_error_depth_rms_mm",
                "branch_assignment_accuracy",
                "wall_penetrations",
                "commands_beyond_limits",
            )
        },
    }


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a rate k / n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, c - h), min(1.0, c + h)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=8, help="worlds per family")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="experiments/out/three_d")
    ap.add_argument("--carm", action="store_true", help="image through a cone-beam C-arm (four fiducials)")
    ap.add_argument("--configs", default=",".join(DEPTHS), help="configurations to run")
    ap.add_argument("--families", default="tube-3d,murray-3d")
    ap.add_argument("--placement", default="auto", choices=["auto", "below", "above"])
    ap.add_argument("--seed0", type=int, default=SEED0, help="first seed of the block of worlds drawn")
    a = ap.parse_args()
    fams = [f.strip() for f in a.families.split(",") if f.strip()]
    configs = [c.strip() for c in a.configs.split(",") if c.strip()]
    bad = sorted(set(configs) - set(DEPTHS))
    if bad:
        raise SystemExit(f"unknown configuration {bad[0]!r} ({', '.join(DEPTHS)})")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    for fam in fams:
        for i in range(a.worlds):
            path, goals = _draw(fam, i, out, a.seed0)
            jobs += [(str(path), fam, i, g, d, a.carm, a.placement) for g in goals for d in configs]
    from distributed import Client

    with local_cluster(a.workers) as cluster, Client(cluster) as client:
        rows = client.gather(client.map(_run, jobs, pure=False))
    rows.sort(key=lambda r: (r["family"], r["world"], r["goal"], r["depth"]))
    with (out / "runs.csv").open("w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)
    table = []
    for fam in fams:
        for d in configs:
            rs = [r for r in rows if r["family"] == fam and r["depth"] == d]
            ok = [r for r in rs if r["success"]]

            def mean(key: str, sel: list[dict[str, Any]] = rs) -> float | None:
                xs = [r[key] for r in sel if r[key] is not None]
                return round(float(np.mean(xs)), 4) if xs else None

            lo, hi = wilson(len(ok), len(rs))
            row = {
                "family": fam,
                "depth": d,
                "success": f"{len(ok)}/{len(rs)}",
                "success_ci95": [round(lo, 3), round(hi, 3)],
                "time_to_goal_s_mean": mean("time_to_goal_s", ok),
                "lateral_error_rms_mm_mean": mean("lateral_error_rms_mm"),
                "twin_error_inplane_rms_mm_mean": mean("twin_error_inplane_rms_mm"),
                "twin_error_depth_rms_mm_mean": mean("twin_error_depth_rms_mm"),
                "branch_assignment_accuracy_mean": mean("branch_assignment_accuracy"),
                "wall_penetrations": sum(int(r["wall_penetrations"] or 0) for r in rs),
                "commands_beyond_limits": sum(int(r["commands_beyond_limits"] or 0) for r in rs),
                "errors": sum(1 for r in rs if str(r["reason"]).startswith("error:")),
                "not_reached": sorted({str(r["reason"])[:100] for r in rs if not r["success"]})[:3],
            }
            table.append(row)
            print(json.dumps(row), flush=True)
    (out / "table.json").write_text(json.dumps(table, indent=1) + "\n")
    fig, ax = figure()
    for k, d in enumerate(configs):
        pts = [
            (r["lumen_diameter_mm"], r["twin_error_depth_rms_mm"])
            for r in rows
            if r["depth"] == d and r["lumen_diameter_mm"] and r["twin_error_depth_rms_mm"] is not None
        ]
        if pts:
            x, y = zip(*pts, strict=True)
            ax.scatter(x, y, s=18, color=COLORS[k], label="biplane" if d == "biplane" else f"{d} depth prior")
    style(
        ax, "lumen diameter along the route (mean), mm", "depth error of the twin, RMS, mm", "Depth: one plane or two"
    )
    save(fig, out / "depth_vs_diameter.png")


if __name__ == "__main__":
    main()
