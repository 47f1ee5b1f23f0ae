"""3-D navigation in the aorta from single-plane X-ray: both iliacs, depth priors, controllers, flow.

Run: ``python experiments/aorta_3d.py [--seeds 20] [--compare-seeds 10] [--jobs 2]``

Runs ``autonav run aorta-v1 --goal ILIAC_A`` and ``--goal ILIAC_B`` (X-ray perception, one plane,
the learned detector, the MPC, the lumen depth: the defaults) over ``--seeds`` seeds, in still
fluid and in pulsatile flow (3 mm/s mean down the aorta, 1.2 Hz, amplitude 0.5); then, over
``--compare-seeds`` seeds, the centerline depth prior (the old default), pure pursuit in
place of the MPC, in still fluid and in flow, and biplane fluoroscopy (``--planes 2``: a
lateral C-arm gives the depth) in still fluid and in flow.

The C-arm (``--cameras``): ``ap`` is aorta-v1's own cone-beam C-arm (SID 1000 mm, SOD 900 mm,
antero-posterior); ``oblique`` the same turned LAO 25 and cranial 10 degrees (over ``--seeds``);
``parallel`` the parallel camera of the worlds before the cone beam; ``plane-map`` the oblique
cone beam with each detection mapped through the isocenter plane's homography instead of its
ray (what localization would be without the projection). Prints one row per configuration and goal
(success, time, lateral error, wall contact, penetrations, the twin's in-plane and depth error,
branch assignment) and writes experiments/out/aorta3d/ (table.json, runs.csv, aorta3d.png:
depth error and lateral error per configuration, mean +- one standard deviation over seeds).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

import autonav.runner
from autonav.episode.builder import build_episode
from autonav.runner import RunSettings, run_episode
from autonav.world import World, resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import COLORS, figure, save, style  # noqa: E402

GOALS = ("ILIAC_A", "ILIAC_B")
FLOW = {"still": (0.0, 0.0, 0.0), "pulsatile": (3.0, 1.2, 0.5)}
KEYS = (
    "success",
    "time_to_goal_s",
    "lateral_error_rms_mm",
    "side_wall_contact_s",
    "wall_penetrations",
    "twin_error_inplane_rms_mm",
    "twin_error_depth_rms_mm",
    "branch_assignment_accuracy",
    "commands_beyond_limits",
)
_WORLDS: dict[str, World] = {}
OBLIQUE = {"lao_deg": 25.0, "cranial_deg": 10.0}


def _world(camera: str) -> World:
    """aorta-v1 under the named C-arm (built once per process)."""
    if camera not in _WORLDS:
        w = resolve_world("aorta-v1")
        carm = w.imaging.carm
        if carm is None:
            raise SystemExit("aorta-v1 has no [imaging.carm]: regenerate it (python worlds/generate.py)")
        if camera == "parallel":
            w = dataclasses.replace(w, imaging=dataclasses.replace(w.imaging, carm=None))
        elif camera in ("oblique", "plane-map"):
            w = dataclasses.replace(
                w, imaging=dataclasses.replace(w.imaging, carm=dataclasses.replace(carm, **OBLIQUE))
            )
        elif camera != "ap":
            raise SystemExit(f"unknown camera {camera!r}")
        _WORLDS[camera] = w
    return _WORLDS[camera]


def _plane_map_episode(*args: Any, **kw: Any) -> Any:
    """build_episode, then the localizer maps detections through the isocenter plane (no rays)."""
    ep = build_episode(*args, **kw)
    if ep.localizer is not None:
        ep.localizer.projection = None  # type: ignore[attr-defined]
    return ep


def _one(job: tuple[str, str, str, str, int, str, int]) -> dict[str, Any]:
    goal, depth, controller, flow, planes, camera, seed = job
    autonav.runner.build_episode = _plane_map_episode if camera == "plane-map" else build_episode  # type: ignore[assignment]
    m, hz, amp = FLOW[flow]
    s, log = run_episode(
        _world(camera),
        RunSettings(
            goal=goal,
            controller=controller,
            seed=seed,
            depth=depth,
            planes=planes,
            flow_mean_mm_s=m,
            flow_pulse_hz=hz,
            flow_pulse_amplitude=amp,
        ),
    )
    row = {
        "goal": goal,
        "depth": depth,
        "controller": controller,
        "flow": flow,
        "planes": planes,
        "camera": camera,
        "seed": seed,
    }
    row.update({k: s.get(k) for k in KEYS})
    # Depth error once the robot has settled from its start in mid-lumen onto the floor (after 1 s).
    # The run's own depth errors pair each estimate with the truth its frame showed (log.truth_mm
    # is the state after the step, one period later); they are kept for the valid frames only.
    valid = np.asarray(log.estimate_valid, bool)
    t_frame = np.asarray(log.t_s)[valid] - float(s["frame_period_s"])
    e = np.asarray(log.twin_depth_error_mm)
    ok = t_frame > 1.0
    row["twin_error_depth_rms_settled_mm"] = round(float(np.sqrt(np.mean(e[ok] ** 2))), 4) if ok.any() else None
    # In the image plane too: under an oblique beam the fall's depth error moves the estimate sideways.
    ei = np.asarray(log.twin_error_mm)
    row["twin_error_inplane_rms_settled_mm"] = round(float(np.sqrt(np.mean(ei[ok] ** 2))), 4) if ok.any() else None
    return row


def _mean_sd(xs: list[float]) -> tuple[float | None, float | None]:
    a = np.asarray([x for x in xs if x is not None], float)
    return (round(float(a.mean()), 4), round(float(a.std()), 4)) if len(a) else (None, None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--compare-seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="experiments/out/aorta3d")
    ap.add_argument("--cameras", default="ap,oblique,parallel,plane-map", help="C-arm configurations to run")
    a = ap.parse_args()
    cams = [c.strip() for c in a.cameras.split(",") if c.strip()]
    configs = [("lumen", "mpc", "still", 1, "ap", a.seeds), ("lumen", "mpc", "pulsatile", 1, "ap", a.seeds)]
    configs += [
        ("centerline", "mpc", "still", 1, "ap", a.compare_seeds),
        ("lumen", "pursuit", "still", 1, "ap", a.compare_seeds),
        ("lumen", "pursuit", "pulsatile", 1, "ap", a.compare_seeds),
        ("lumen", "mpc", "still", 2, "ap", a.compare_seeds),
        ("lumen", "mpc", "pulsatile", 2, "ap", a.compare_seeds),
    ]
    if "ap" not in cams:
        configs = []
    configs += [("lumen", "mpc", "still", 1, "oblique", a.seeds)] if "oblique" in cams else []
    configs += [("lumen", "mpc", "still", 1, "parallel", a.compare_seeds)] if "parallel" in cams else []
    configs += [("lumen", "mpc", "still", 1, "plane-map", a.compare_seeds)] if "plane-map" in cams else []
    jobs = [(g, d, c, f, pl, cam, s) for d, c, f, pl, cam, n in configs for g in GOALS for s in range(n)]
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(_one, jobs))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "runs.csv").open("w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)
    table = []
    for d, c, f, pl, cam, _ in configs:
        for g in GOALS:
            rs = [
                r
                for r in rows
                if (r["depth"], r["controller"], r["flow"], r["planes"], r["camera"], r["goal"])
                == (d, c, f, pl, cam, g)
            ]
            ok = [r for r in rs if r["success"]]
            row: dict[str, Any] = {
                "goal": g,
                "depth": d,
                "controller": c,
                "flow": f,
                "planes": pl,
                "camera": cam,
                "success": f"{len(ok)}/{len(rs)}",
                "wall_penetrations": sum(int(r["wall_penetrations"]) for r in rs),
                "commands_beyond_limits": sum(int(r["commands_beyond_limits"]) for r in rs),
            }
            for k in (
                "time_to_goal_s",
                "lateral_error_rms_mm",
                "side_wall_contact_s",
                "twin_error_inplane_rms_mm",
                "twin_error_depth_rms_mm",
                "twin_error_depth_rms_settled_mm",
                "twin_error_inplane_rms_settled_mm",
                "branch_assignment_accuracy",
            ):
                row[k] = _mean_sd([r[k] for r in (ok if k == "time_to_goal_s" else rs)])
            row["branch_assignment_min"] = min(
                (r["branch_assignment_accuracy"] for r in rs if r["branch_assignment_accuracy"] is not None),
                default=None,
            )
            table.append(row)
            print(json.dumps(row), flush=True)
    (out / "table.json").write_text(json.dumps(table, indent=1) + "\n")
    fig, (ax1, ax2) = figure(2)
    labels = [
        f"{'biplane' if r['planes'] == 2 else r['depth']}\n{r['controller']}\n{r['flow']}\n{r['camera']}"
        for r in table
        if r["goal"] == GOALS[0]
    ]
    x = np.arange(len(labels))
    for i, g in enumerate(GOALS):
        rs = [r for r in table if r["goal"] == g]
        for ax, key in ((ax1, "twin_error_depth_rms_mm"), (ax2, "lateral_error_rms_mm")):
            m = [r[key][0] or 0.0 for r in rs]
            sd = [r[key][1] or 0.0 for r in rs]
            ax.bar(x + (i - 0.5) * 0.38, m, 0.38, yerr=sd, capsize=3, color=COLORS[i], label=g)
    for ax, ylab, title in (
        (ax1, "depth error of the twin, RMS, mm", "Depth: one plane or biplane (mean +- SD over seeds)"),
        (ax2, "lateral error from the route (image plane), RMS, mm", "Tracking of the route"),
    ):
        ax.set_xticks(x, labels, fontsize=8)
        style(ax, "depth prior (or biplane) / controller / flow / C-arm", ylab, title)
    save(fig, out / "aorta3d.png")


if __name__ == "__main__":
    main()
