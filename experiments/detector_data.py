"""Domain-randomised training crops for the learned detector (numpy + OpenCV only).

Follows the synthetic-frame recipe of ``shared/reference/perception.md`` section 3, in pixel
space: a water-equivalent background with a low-frequency field, faint lumen channels, block
edges, the robot (an opaque bead or a partial-contrast helix with its pitch), distractors that
are *not* the robot (small opaque fiducial discs, wires, clips, the ghost a moving robot leaves
in a subtraction mask), an occluding magnet edge with the brightness-control gain jump,
Poisson counts at 30-3000 photons/px, blur, vignetting, a display curve, cine or
digital-subtraction display, 8-bit quantisation and sometimes JPEG (a webcam at the monitor).

Objects are dark on a bright field (the C-arm convention the detector expects). The detector
resamples frames so that a bead spans about 21 px (:func:`autonav.perception.localize.detector_scale`),
so beads here are 16.5-28 px across and fiducial-like opaque discs 3-13 px: a small opaque disc
is not the robot. Helices (diameter 3.5-12 px, length 10-45 px) are seen at full resolution.

Run ``python experiments/detector_data.py --n 48000 --out experiments/out/detector/crops.npz``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np

SIZE = 96


def _disc_chord(xx, yy, cx, cy, r):
    d2 = (xx - cx) ** 2 + (yy - cy) ** 2
    return 2.0 * np.sqrt(np.maximum(r * r - d2, 0.0))


def _helix_thickness(xx, yy, cx, cy, rng):
    """Projected thickness (px) of a helical filament; returns (map, half-extent px)."""
    d = rng.uniform(3.5, 12.0)
    length = rng.uniform(max(10.0, 2.0 * d), 45.0)
    pitch = rng.uniform(0.6, 1.4) * d
    big_r, a = 0.375 * d, 0.125 * d + 0.6
    th0 = rng.uniform(0, 2 * math.pi)
    hx, hy = math.cos(th0), math.sin(th0)
    tilt = rng.uniform(0.7, 1.0)  # out-of-plane tilt shortens the projection
    ph = rng.uniform(0, 2 * math.pi)
    s = np.linspace(-length / 2, length / 2, max(48, int(length * 3)))
    ang = 2 * math.pi * s / pitch + ph
    # Helix in the image: axis along (hx, hy) (scaled by tilt), the transverse wiggle along the normal.
    px = cx + tilt * s * hx - big_r * np.cos(ang) * hy
    py = cy + tilt * s * hy + big_r * np.cos(ang) * hx
    acc = np.zeros_like(xx)
    r = int(math.ceil(length / 2 + big_r + a)) + 2
    x0, x1 = max(0, int(cx) - r), min(xx.shape[1], int(cx) + r + 1)
    y0, y1 = max(0, int(cy) - r), min(xx.shape[0], int(cy) + r + 1)
    if x0 >= x1 or y0 >= y1:
        return acc
    sx, sy = xx[y0:y1, x0:x1], yy[y0:y1, x0:x1]
    sub = np.zeros_like(sx)
    for qx, qy in zip(px, py, strict=True):
        d2 = (sx - qx) ** 2 + (sy - qy) ** 2
        sub = np.maximum(sub, 2.0 * np.sqrt(np.maximum(a * a - d2, 0.0)))
    # The core of the helix (front and back turns overlap) is a bit denser than one filament.
    acc[y0:y1, x0:x1] = sub * 1.6
    return acc


def _line_thickness(xx, yy, rng, width):
    th = rng.uniform(0, math.pi)
    nx, ny = -math.sin(th), math.cos(th)
    c = rng.uniform(-SIZE / 2, SIZE / 2)
    d = (xx - SIZE / 2) * nx + (yy - SIZE / 2) * ny - c
    curv = rng.uniform(-0.01, 0.01)
    d = d + curv * ((xx - SIZE / 2) * ny - (yy - SIZE / 2) * nx) ** 2
    return np.clip(width / 2 + 0.5 - np.abs(d), 0.0, 1.0) * width


def make_crop(
    rng: np.random.Generator, size: int = SIZE, helix_frac: float = 0.55
) -> tuple[np.ndarray, np.ndarray, float]:
    """One crop: (image uint8 (size, size), center px (2,) or NaN, presence 0/1)."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    mu = np.full((size, size), rng.uniform(0.3, 2.0))
    for _ in range(rng.integers(1, 4)):  # low-frequency field
        gx, gy, gs = rng.uniform(-size, 2 * size), rng.uniform(-size, 2 * size), rng.uniform(30, 150)
        mu += rng.uniform(-0.4, 0.4) * np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / (2 * gs * gs))
    if rng.random() < 0.25:  # block edge: a step in thickness
        th = rng.uniform(0, 2 * math.pi)
        d = (xx - size / 2) * math.cos(th) + (yy - size / 2) * math.sin(th) - rng.uniform(-40, 40)
        mu += rng.uniform(0.2, 1.2) * np.clip(d / rng.uniform(0.5, 3), 0, 1)
    for _ in range(rng.integers(0, 3)):  # faint lumen channels
        mu += rng.uniform(-0.05, 0.05) * np.clip(_line_thickness(xx, yy, rng, rng.uniform(5, 40)), 0, 1)

    present = rng.random() < 0.7
    center = np.array([np.nan, np.nan])
    margin = 6.0
    robot_mu = np.zeros_like(mu)
    ghost_mu = np.zeros_like(mu)
    if present:
        cx, cy = rng.uniform(margin, size - margin), rng.uniform(margin, size - margin)
        center = np.array([cx, cy])
        if rng.random() >= helix_frac:
            r = 0.5 * rng.uniform(16.5, 28.0)
            robot_mu = rng.uniform(0.6, 2.5) * _disc_chord(xx, yy, cx, cy, r)
        else:
            t = _helix_thickness(xx, yy, cx, cy, rng)
            # 10-60 % contrast at the filament
            want = -math.log(1 - rng.uniform(0.1, 0.6))
            robot_mu = t * (want / max(float(t.max()), 1e-6))
    # Distractors: never the robot.
    for _ in range(rng.poisson(0.9)):
        kind = rng.integers(0, 4)
        qx, qy = rng.uniform(0, size), rng.uniform(0, size)
        if present and math.hypot(qx - center[0], qy - center[1]) < 18:
            continue
        if kind == 0:  # fiducial: small opaque ball
            mu += rng.uniform(1.5, 4.0) * _disc_chord(xx, yy, qx, qy, 0.5 * rng.uniform(3.0, 13.0))
        elif kind == 1:  # guide wire
            mu += rng.uniform(0.3, 2.0) * _line_thickness(xx, yy, rng, rng.uniform(1.0, 3.0))
        elif kind == 2:  # surgical clip: a small opaque bar
            w, h, th = rng.uniform(1.5, 3.0), rng.uniform(8, 20), rng.uniform(0, math.pi)
            u = (xx - qx) * math.cos(th) + (yy - qy) * math.sin(th)
            v = -(xx - qx) * math.sin(th) + (yy - qy) * math.cos(th)
            mu += rng.uniform(2.0, 5.0) * (
                np.clip(w / 2 + 0.5 - np.abs(u), 0, 1) * np.clip(h / 2 + 0.5 - np.abs(v), 0, 1)
            )
        else:  # ghost of the robot in a subtraction mask (used by DS mode below)
            ghost_mu += rng.uniform(0.5, 2.0) * _disc_chord(xx, yy, qx, qy, 0.5 * rng.uniform(6, 30))
    occl = np.zeros_like(mu)
    if rng.random() < 0.25:  # the magnet entering the field: a large opaque disc edge
        R = rng.uniform(60, 300)
        th = rng.uniform(0, 2 * math.pi)
        dist = rng.uniform(R - 20, R + 50)
        ox, oy = size / 2 + dist * math.cos(th), size / 2 + dist * math.sin(th)
        if not present or math.hypot(center[0] - ox, center[1] - oy) > R + 8:
            occl = rng.uniform(3.0, 6.0) * np.clip((R - np.hypot(xx - ox, yy - oy)) / rng.uniform(1, 10), 0, 1)
    gain = rng.uniform(0.5, 1.0) * (rng.uniform(1.2, 2.0) if occl.max() > 0 else 1.0)
    k = rng.uniform(0.1, 0.4)
    vx, vy = rng.uniform(-1, 1, 2)
    vign = 1 - k * ((xx / size - 0.5 + vx) ** 2 + (yy / size - 0.5 + vy) ** 2) / 1.5
    n0 = math.exp(rng.uniform(math.log(30), math.log(3000)))
    blur = rng.uniform(0.5, 1.5)

    def expose(total_mu):
        lam = np.clip(np.exp(-total_mu) * vign * gain * math.exp(float(np.mean(mu))) * 0.6, 0, 10)
        counts = rng.poisson(lam * n0) / n0
        return cv2.GaussianBlur(counts, (0, 0), blur)

    live = expose(mu + robot_mu + occl)
    if rng.random() < 0.3:  # digital subtraction against an independent, robot-free mask
        mask = expose(mu + ghost_mu + (occl if rng.random() < 0.5 else 0))
        disp = np.clip(
            0.5 + rng.uniform(1.0, 3.0) * (np.log(np.maximum(live, 1e-3)) - np.log(np.maximum(mask, 1e-3))), 0, 1
        )
    else:
        if rng.random() < 0.3:
            lo, hi = np.percentile(live, [1, 99.5])
            disp = np.clip((live - lo) / max(hi - lo, 1e-6), 0, 1)
        else:
            disp = np.clip(live, 0, 1) ** rng.uniform(0.5, 1.0)
        disp = disp * rng.uniform(0.6, 1.0) + rng.uniform(0.0, 0.2)
    img = np.clip(np.round(disp * 255), 0, 255).astype(np.uint8)
    if rng.random() < 0.15:  # webcam at the monitor: JPEG
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(60, 96))])
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return img, center, float(present)


def make_set(n: int, seed: int, helix_frac: float = 0.55) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    imgs = np.empty((n, SIZE, SIZE), np.uint8)
    centers = np.empty((n, 2), np.float32)
    presence = np.empty(n, np.float32)
    for i in range(n):
        imgs[i], centers[i], presence[i] = make_crop(rng, helix_frac=helix_frac)
    return {"images": imgs, "centers_px": centers, "presence": presence}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=48000)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--helix-frac", type=float, default=0.55, help="fraction of robot crops showing a helix")
    ap.add_argument("--out", type=Path, default=Path("experiments/out/detector/crops.npz"))
    a = ap.parse_args()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(a.out, **make_set(a.n, a.seed, a.helix_frac))


if __name__ == "__main__":
    main()
