"""Depth from magnification under the cone-beam C-arm: how good the cue is, and what it changes.

Run: ``python experiments/magnification_depth.py [--seeds 5] [--jobs 2] [--out DIR]``

Closed-loop runs of aorta-v1 to both iliacs (X-ray, one plane, the lumen depth, the MPC) with
its own 2 mm helix and with a 5 mm bead in its place (40 s at most: the bead rarely arrives, its
frames are what counts), each with the magnification cue on (the
default) and off (``--no-magnification``), the C-arm in aorta-v1's antero-posterior view and
turned LAO 25 / cranial 10. Every frame where the cue gives a depth, its z (the point at that
depth on the detection's ray) is compared with the truth of that frame, so the table gives the
cue's own error (RMS and median of |error|, mm), the calibrated scatter it reports (its sigma),
and the runs' success, depth and in-plane RMS with the cue on and off. Writes DIR (runs.csv,
table.json, magnification.png: the cue's depth error per robot and view, mean +- SD over seeds).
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
from autonav.perception.localize import Localizer
from autonav.runner import RunSettings, run_episode
from autonav.world import World, resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import COLORS, figure, save, style  # noqa: E402

GOALS = ("ILIAC_A", "ILIAC_B")
VIEWS = {"ap": {}, "oblique": {"lao_deg": 25.0, "cranial_deg": 10.0}}
_WORLDS: dict[tuple[str, str], World] = {}
_RECORD: list[tuple[float, float, float, float]] = []  # (t, cue z, cue sigma, true z)


def _world(robot: str, view: str) -> World:
    key = (robot, view)
    if key not in _WORLDS:
        w = resolve_world("aorta-v1")
        carm = w.imaging.carm
        if carm is None:
            raise SystemExit("aorta-v1 has no [imaging.carm]: regenerate it (python worlds/generate.py)")
        w = dataclasses.replace(
            w, imaging=dataclasses.replace(w.imaging, carm=dataclasses.replace(carm, **VIEWS[view]))
        )
        if robot == "bead":
            bead = dataclasses.replace(w.robot, kind="bead", diameter_mm=5.0, length_mm=5.0, pitch_mm=0.0)
            w = dataclasses.replace(w, robot=bead)
        _WORLDS[key] = w
    return _WORLDS[key]


def _recording_episode(*args: Any, **kw: Any) -> Any:
    """build_episode, with the localizer's magnification cue recorded against the simulator's truth."""
    ep = build_episode(*args, **kw)
    loc = ep.localizer
    if isinstance(loc, Localizer) and loc.magnification is not None:
        cue = loc.magnification
        inner = cue.observe

        def observe(size_px: float, point_mm: np.ndarray, prior_sigma_mm: float) -> tuple[float, float] | None:
            got = inner(size_px, point_mm, prior_sigma_mm)
            if got is not None:
                st = ep.sim.state  # the frame being localized shows this state
                c = cue.projection.project(np.asarray(st.robot_position_mm, float)[None])[0]
                z, sz = cue.z_on_ray(got[0], got[1], c)
                _RECORD.append((float(st.time_s), z, sz, float(st.robot_position_mm[2])))
            return got

        cue.observe = observe  # type: ignore[method-assign]
    return ep


def _one(job: tuple[str, str, str, bool, int]) -> dict[str, Any]:
    robot, view, goal, mag, seed = job
    autonav.runner.build_episode = _recording_episode  # type: ignore[assignment]
    _RECORD.clear()
    # 40 s: the helix arrives in about 9 s; the 5 mm bead is not built for the aorta and rarely
    # arrives, but its frames are what the cue is measured on.
    s, _ = run_episode(_world(robot, view), RunSettings(goal=goal, seed=seed, magnification=mag, max_time_s=40.0))
    row: dict[str, Any] = {"robot": robot, "view": view, "goal": goal, "magnification": mag, "seed": seed}
    for k in ("success", "time_to_goal_s", "twin_error_inplane_rms_mm", "twin_error_depth_rms_mm", "wall_penetrations"):
        row[k] = s.get(k)
    if _RECORD:
        rec = np.asarray(_RECORD, float)
        err = rec[:, 1] - rec[:, 3]
        row.update(
            cue_frames=len(rec),
            cue_rms_mm=round(float(np.sqrt(np.mean(err**2))), 3),
            cue_median_abs_mm=round(float(np.median(np.abs(err))), 3),
            cue_bias_mm=round(float(np.mean(err)), 3),
            cue_sigma_median_mm=round(float(np.median(rec[:, 2])), 3),
        )
    return row


def _ms(xs: list[Any]) -> tuple[float | None, float | None]:
    a = np.asarray([x for x in xs if x is not None], float)
    return (round(float(a.mean()), 4), round(float(a.std()), 4)) if len(a) else (None, None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="experiments/out/magnification")
    a = ap.parse_args()
    jobs = [
        (robot, view, g, mag, s)
        for robot in ("helix", "bead")
        for view in VIEWS
        for mag in (True, False)
        for g in GOALS
        for s in range(a.seeds)
    ]
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(_one, jobs))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k) if k in rows[0] else 99)
    with (out / "runs.csv").open("w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=keys)
        wr.writeheader()
        wr.writerows(rows)
    table = []
    for robot in ("helix", "bead"):
        for view in VIEWS:
            for mag in (True, False):
                rs = [r for r in rows if (r["robot"], r["view"], r["magnification"]) == (robot, view, mag)]
                row: dict[str, Any] = {
                    "robot": robot,
                    "view": view,
                    "magnification": mag,
                    "success": f"{sum(bool(r['success']) for r in rs)}/{len(rs)}",
                    "wall_penetrations": sum(int(r["wall_penetrations"]) for r in rs),
                }
                for k in (
                    "twin_error_depth_rms_mm",
                    "twin_error_inplane_rms_mm",
                    "cue_rms_mm",
                    "cue_median_abs_mm",
                    "cue_bias_mm",
                    "cue_sigma_median_mm",
                ):
                    row[k] = _ms([r.get(k) for r in rs])
                table.append(row)
                print(json.dumps(row), flush=True)
    (out / "table.json").write_text(json.dumps(table, indent=1) + "\n")
    fig, ax = figure(1)
    on = [r for r in table if r["magnification"]]
    x = np.arange(len(on))
    for i, (key, lab) in enumerate(
        (("cue_rms_mm", "magnification cue alone"), ("twin_error_depth_rms_mm", "fused estimate"))
    ):
        ax.bar(
            x + (i - 0.5) * 0.38,
            [r[key][0] or 0.0 for r in on],
            0.38,
            yerr=[r[key][1] or 0.0 for r in on],
            capsize=3,
            color=COLORS[i],
            label=lab,
        )
    ax.set_xticks(x, [f"{r['robot']}\n{r['view']}" for r in on])
    ax.set_yscale("log")
    style(ax, "robot / C-arm view", "depth error, RMS, mm (log)", "Depth from magnification (mean +- SD over runs)")
    save(fig, out / "magnification.png")


if __name__ == "__main__":
    main()
