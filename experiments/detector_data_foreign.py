"""Training crops from the second renderer (``experiments/foreign_xray.py``), per domain.

The net's first training data came from one recipe (``detector_data.py``) and the simulator's
camera (``detector_data_sim.py``); on frames of another acquisition chain it missed plainly
visible robots and saw robots in bone edges and fiducials (issue 15). This script cuts 96 x 96
crops out of foreign frames of the chosen domains, so that a net can be trained on a mix of
rendering paths and judged on a domain it never saw (leave-one-domain-out):

- frames are rendered at 288 x 288 px (the renderer's structures keep their size in px: a
  vertebra is 60-120 px wide at any frame size) and read back through ``autonav detect``'s own
  reader (12/16-bit PNG scaled, colour JPEG to grey), so the crops are what the detector gets;
- a frame with a robot of CNR >= 1 gives one crop showing it (a fainter one is left out,
  as neither robot nor background), resampled as the cascade shows a candidate
  to the net (a bead of radius r > 6 px at ``10.5 / r``, the radius known to within 20 %;
  helices at full resolution), the robot anywhere but 6 px from the border;
- and one robot-free crop (two from a frame without a robot): half of them centred on the
  frame's strongest dark blobs that are not the robot (bone rims, fiducial balls, wire
  crossings: the false detections seen), half anywhere, at a random scale of 0.5-1.

Training seeds start at 1,000,000; ``bench_detector_domains.py`` evaluates on seeds 0 and up.

    python experiments/detector_data_foreign.py --domains clinical,grid,lag --n 1200 \
        --out experiments/out/detector/crops_foreign_a.npz
"""

from __future__ import annotations

import argparse
import math
import sys
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import foreign_xray  # noqa: E402
from bench_detector_domains import read_as_user  # noqa: E402

SIZE = 96
FRAME = (288, 288)
SEED0 = 1_000_000
NET_BEAD_RADIUS_PX = 10.5
HELIX_SEED_OFFSET = 500_000  # --helix-only frames: seeds 1,500,000+


def _cut(img: np.ndarray, cx: float, cy: float, z: float) -> tuple[np.ndarray, float, float] | None:
    """A SIZE x SIZE crop whose pixel (cx, cy) lands at a random place, after resampling by z.

    Returns (crop, x, y) with (x, y) where (cx, cy) lands in the crop's px, or None if the
    frame is too small at this scale.
    """
    h, w = img.shape
    side = int(math.ceil(SIZE / z))
    if side > min(h, w):
        return None
    x0 = int(np.clip(round(cx - side / 2), 0, w - side))
    y0 = int(np.clip(round(cy - side / 2), 0, h - side))
    sub = img[y0 : y0 + side, x0 : x0 + side]
    if z < 1.0:
        sub = cv2.resize(sub, (SIZE, SIZE), interpolation=cv2.INTER_AREA)
        s = SIZE / side
    else:
        sub, s = sub[:SIZE, :SIZE], 1.0
    return np.ascontiguousarray(sub, np.uint8), (cx - x0 + 0.5) * s - 0.5, (cy - y0 + 0.5) * s - 0.5


def crops_of_frame(domain: str, seed: int, helix_only: bool = False) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The crops of one frame: [(image (96, 96) uint8, centre px (2,) or NaN, presence)].

    ``helix_only``: a robot in every frame (seeds from 1,500,000), two crops of each helix at
    different places in the crop, none of a bead (its frame still gives a robot-free crop).
    """
    from autonav.perception.cascade import contrast_candidates

    base = SEED0 + (HELIX_SEED_OFFSET if helix_only else 0)
    rng = np.random.default_rng([base, foreign_xray.zlib_crc(domain), seed])
    data, suffix, truth = foreign_xray.render(domain, base + seed, shape=FRAME, robot=True if helix_only else None)
    img = read_as_user(data, suffix)
    out: list[tuple[np.ndarray, np.ndarray, float]] = []
    nan = np.array([np.nan, np.nan], np.float32)
    c = truth.center_px
    # A robot below CNR 1 is not there to be seen: neither a positive nor a negative.
    n_pos = 0 if (helix_only and truth.kind != "helix") else (2 if helix_only else 1)
    if c is not None and truth.cnr >= 1.0:
        for _ in range(n_pos):
            r_seen = truth.radius_px * rng.uniform(0.8, 1.2)
            z = min(1.0, max(0.25, NET_BEAD_RADIUS_PX / r_seen)) if truth.kind == "bead" and r_seen > 6.0 else 1.0
            # Where the robot lands in the crop: anywhere but 6 px from its border.
            side = SIZE / z
            ox, oy = rng.uniform(6 / z - side / 2, side / 2 - 6 / z, 2)
            got = _cut(img, c[0] - ox, c[1] - oy, z)
            if got is not None:
                sub, x, y = got
                x, y = x + ox * z, y + oy * z
                if 4 <= x <= SIZE - 5 and 4 <= y <= SIZE - 5:
                    out.append((sub, np.array([x, y], np.float32), 1.0))
    n_neg = 1 if c is not None else 2
    blobs = contrast_candidates(img, 8.0, (0.5, 0.7, 1.0, 1.4, 2.0), 8)
    for _ in range(12):
        if n_neg == 0:
            break
        z = float(rng.uniform(0.5, 1.0))
        if blobs and rng.random() < 0.5:
            bx, by = blobs[int(rng.integers(len(blobs)))][:2]
            px, py = bx - rng.uniform(-30, 30), by - rng.uniform(-30, 30)
        else:
            px, py = rng.uniform(0, img.shape[1]), rng.uniform(0, img.shape[0])
        side = int(math.ceil(SIZE / z))
        x0 = int(np.clip(round(px - side / 2), 0, img.shape[1] - side))
        y0 = int(np.clip(round(py - side / 2), 0, img.shape[0] - side))
        if c is not None:  # the robot, with a margin of its size, must be outside the crop
            m = truth.radius_px * 2.5 + 4
            if x0 - m < c[0] < x0 + side + m and y0 - m < c[1] < y0 + side + m:
                continue
        got = _cut(img, x0 + side / 2, y0 + side / 2, z)
        if got is not None:
            out.append((got[0], nan, 0.0))
            n_neg -= 1
    return out


def _work(job: tuple[str, int, int, bool]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    domain, start, n, helix_only = job
    return [cr for s in range(start, start + n) for cr in crops_of_frame(domain, s, helix_only)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domains", required=True, help="comma-separated, of " + ",".join(foreign_xray.DOMAINS))
    ap.add_argument("--n", type=int, default=1200, help="frames per domain")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--helix-only", action="store_true", help="helix positives only, two per frame (other seeds)")
    a = ap.parse_args()
    doms = a.domains.split(",")
    bad = [d for d in doms if d not in foreign_xray.DOMAINS]
    if bad:
        ap.error(f"unknown domain(s) {bad}")
    chunk = 50
    jobs = [(d, s, min(chunk, a.n - s), a.helix_only) for d in doms for s in range(0, a.n, chunk)]
    with Pool(a.jobs) as pool:
        crops = [cr for part in pool.map(_work, jobs) for cr in part]
    rng = np.random.default_rng(0)
    order = rng.permutation(len(crops))  # the trainer's validation split is the first 500
    a.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        a.out,
        images=np.stack([crops[i][0] for i in order]),
        centers_px=np.stack([crops[i][1] for i in order]).astype(np.float32),
        presence=np.array([crops[i][2] for i in order], np.float32),
        domains=np.array(doms),
    )
    pres = np.array([c[2] for c in crops])
    print(f"{a.out}: {len(crops)} crops from {a.n} frames x {len(doms)} domains, {pres.mean():.2f} with a robot")


if __name__ == "__main__":
    main()
