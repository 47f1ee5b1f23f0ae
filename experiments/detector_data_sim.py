"""Training crops rendered by the simulator's own camera (helices), for fine-tuning the detector.

``experiments/detector_data.py`` draws robots in pixel space with a recipe of its own; the
closed loop sees frames from :class:`autonav.sim.xray.XRayCamera`, whose helix (a filament on a
helix, integrated over each pixel's area, front and back turns overlapping) differs in detail.
This script renders full frames with that camera and cuts 96 x 96 crops around the robot, with:

- the built-in phantoms (branch, straight, maze, aorta) with a helix of random size put in:
  diameter 4-12 px, length 2.5-5.5 diameters (at most 45 px), pitch 0.7-1.3 diameters,
  filament attenuation 0.2-0.7 /mm;
- random 3D heading (up to 30 degrees out of the image plane), positions inside the lumen;
- dose 150-3000 photons/px, cine or DS (40 % by default; mask with the robot elsewhere: its ghost), blur,
  vignetting and display gamma drawn per clip; the magnet beside the phantom in 40 % of frames;
- a quarter of the crops robot-free (presence 0), cut from frames without the robot.

Seeds start at 7000 (training); the perception benchmark's held-out clips use 50000 and up.

    python experiments/detector_data_sim.py --n 16000 --out experiments/out/detector/crops_sim.npz
    python experiments/detector_data_sim.py --n 16000 --seed 8000 --ds-frac 0.6 --max-diameter-px 8 \
        --out experiments/out/detector/crops_sim_thin.npz
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from multiprocessing import Pool
from pathlib import Path

import numpy as np

from autonav.sim.xray import XRayCamera, XRaySettings
from autonav.world import resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_perception import inside_points, magnet_beside  # noqa: E402

SIZE = 96
WORLDS = ("branch-v1", "straight-v1", "maze-v1", "aorta-v1")
SEED0 = 7000


def _clip(args: tuple[int, int, float, float]) -> dict[str, np.ndarray]:
    """One clip: a camera with drawn settings and robot, ``m`` crops."""
    seed, m, ds_frac, d_max_px = args
    rng = np.random.default_rng(seed)
    base = resolve_world(WORLDS[seed % len(WORLDS)])
    px_mm = base.imaging.pixel_size_mm
    d_px = rng.uniform(4.0, d_max_px)
    d_mm = d_px * px_mm
    length_mm = min(rng.uniform(2.5, 5.5) * d_mm, 45.0 * px_mm)
    robot = dataclasses.replace(
        base.robot, kind="helix", diameter_mm=d_mm, length_mm=length_mm, pitch_mm=rng.uniform(0.7, 1.3) * d_mm
    )
    world = dataclasses.replace(base, robot=robot)
    settings = XRaySettings(
        dose_photons_per_px=float(math.exp(rng.uniform(math.log(150), math.log(3000)))),
        robot_mu_per_mm=float(rng.uniform(0.2, 0.7)),
        blur_sigma_px=float(rng.uniform(0.5, 1.0)),
        vignetting=float(rng.uniform(0.1, 0.35)),
        display_gamma=float(rng.uniform(0.5, 0.9)),
        mode="ds" if rng.random() < ds_frac else "cine",
        pps=30.0,
    )
    cam = XRayCamera(world, settings, seed=seed)
    pts = inside_points(world, rng, m + 1)
    if len(pts) < 2:
        return {
            "images": np.zeros((0, SIZE, SIZE), np.uint8),
            "centers_px": np.zeros((0, 2), np.float32),
            "presence": np.zeros(0, np.float32),
        }
    cam.render(0.0, 0, pts[0], np.array([1.0, 0.0, 0.0]))  # DS mask: the robot elsewhere (a ghost)
    imgs, centers, presence = [], [], []
    W, H = world.imaging.image_size_px
    for k in range(1, len(pts)):
        th = rng.uniform(0, 2 * math.pi)
        el = rng.uniform(-math.radians(30), math.radians(30))
        heading = np.array([math.cos(th) * math.cos(el), math.sin(th) * math.cos(el), math.sin(el)])
        magnet = magnet_beside(world, pts[k], rng) if rng.random() < 0.4 else None
        empty = rng.random() < 0.25
        fr = cam.render(k / 30.0, k, None if empty else pts[k], heading, magnet)
        if empty:
            truth = None
            cx, cy = rng.uniform(SIZE / 2, W - SIZE / 2), rng.uniform(SIZE / 2, H - SIZE / 2)
        else:
            truth = fr.truth_center_px
            cx, cy = truth + rng.uniform(-SIZE / 2 + 8, SIZE / 2 - 8, 2)
        x0 = int(np.clip(round(cx - SIZE / 2), 0, W - SIZE))
        y0 = int(np.clip(round(cy - SIZE / 2), 0, H - SIZE))
        crop = fr.image[y0 : y0 + SIZE, x0 : x0 + SIZE]
        if truth is None:
            c = np.array([np.nan, np.nan])
        else:
            c = truth - np.array([x0, y0])
            if not (4 <= c[0] <= SIZE - 5 and 4 <= c[1] <= SIZE - 5):
                continue  # the robot near an image edge: not a training crop
        imgs.append(crop)
        centers.append(c)
        presence.append(0.0 if truth is None else 1.0)
    return {
        "images": np.asarray(imgs, np.uint8).reshape(-1, SIZE, SIZE),
        "centers_px": np.asarray(centers, np.float32).reshape(-1, 2),
        "presence": np.asarray(presence, np.float32),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=16000, help="crops (about)")
    ap.add_argument("--per-clip", type=int, default=100)
    ap.add_argument("--seed", type=int, default=SEED0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--ds-frac", type=float, default=0.4, help="fraction of clips in DS mode")
    ap.add_argument("--max-diameter-px", type=float, default=12.0, help="helix diameters 4 px up to this")
    ap.add_argument("--out", type=Path, default=Path("experiments/out/detector/crops_sim.npz"))
    a = ap.parse_args()
    clips = [(a.seed + i, a.per_clip, a.ds_frac, a.max_diameter_px) for i in range(math.ceil(a.n / a.per_clip))]
    with Pool(a.jobs) as pool:
        parts = pool.map(_clip, clips)
    out = {k: np.concatenate([p[k] for p in parts]) for k in ("images", "centers_px", "presence")}
    # Shuffle so that the trainer's first 1000 (validation) crops mix all clips.
    order = np.random.default_rng(a.seed).permutation(len(out["presence"]))
    out = {k: v[order] for k, v in out.items()}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(a.out, **out)
    print(f"{len(order)} crops ({int(out['presence'].sum())} with a robot) from {len(clips)} clips -> {a.out}")


if __name__ == "__main__":
    main()
