"""A second X-ray renderer, written apart from the simulator's camera and the training crops.

Neither :class:`autonav.sim.xray.XRayCamera` nor ``experiments/detector_data*.py`` is used
here. The packaged default net (``heatmap_v1``) never saw a frame from here; ``heatmap_v2`` and
the leave-one-domain-out nets of ``experiments/detector_lodo.py`` train on crops of some
domains (``detector_data_foreign.py``, seeds 1,000,000+) and are judged on the others (seeds
0+), calibrated on seeds 20,000+. It draws whole 640 x 480 frames (or another size) in six
*domains*, each a different acquisition and display chain:

``clinical``
    Soft tissue and bone-like structures (a spine's vertebrae, ribs as curved cortical bands),
    scatter (a broad blur of the primary, scatter-to-primary 0.3-1.5), Poisson counts plus
    electronic noise, log display with a window and level, 8-bit PNG.
``grid``
    As clinical, with the lines of a stationary anti-scatter grid (period 2.2-6 px, so that
    some alias into moire) and veiling glare.
``lag``
    Detector lag: a share of the two previous frames, with the robot where it was (a trail),
    and strong veiling glare.
``highbit``
    Raw linear detector counts saved as 12-bit or 16-bit PNG (bright = more photons), with an
    offset and a gain; the reader and the detector must scale them themselves.
``webcam``
    The monitor photographed by a webcam: a perspective warp, the screen's pixel grid (moire),
    defocus, colour noise, a colour JPEG at quality 35-85.
``phantom``
    An acrylic phantom block with channels (saline or contrast, from clearly visible to
    invisible), the robot anywhere (on or off a channel), the magnet and the arm's link as
    occluders with the automatic brightness control's gain jump, fiducial balls and a wire.

Robots: an opaque bead (a sphere, radius 5-16 px) or a helix (a filament swept on a 3-D helix
at any heading, tilt and spin phase; diameter 4-14 px, 2-5 diameters long, partial contrast);
a quarter of the frames have no robot. The dose is 80-3000 photons/px (log-uniform).

Each frame comes with its truth: the robot's centre (px, x right, y down, pixel centres at
integers), its kind and size, and its contrast-to-noise ratio in the saved image, measured
against the same frame rendered without noise: (mean of a ring around the robot - mean over
the robot's footprint) / the noise's standard deviation in that ring.

    python experiments/foreign_xray.py --domain clinical --n 8 --out /tmp/foreign
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

DOMAINS = ("clinical", "grid", "lag", "highbit", "webcam", "phantom")


@dataclass(frozen=True)
class Truth:
    """What was drawn: centre (px) or None, kind, radius (px), CNR in the saved image."""

    center_px: tuple[float, float] | None
    kind: str | None
    radius_px: float
    cnr: float
    domain: str
    suffix: str


# --- geometry -----------------------------------------------------------------------------


def _sphere_path(xx: np.ndarray, yy: np.ndarray, cx: float, cy: float, r: float) -> np.ndarray:
    """Path length (px) through a sphere of radius r, supersampled 2x2 at the rim."""
    acc = np.zeros_like(xx)
    for ox in (-0.25, 0.25):
        for oy in (-0.25, 0.25):
            d2 = (xx + ox - cx) ** 2 + (yy + oy - cy) ** 2
            acc += 2.0 * np.sqrt(np.clip(r * r - d2, 0.0, None))
    return acc / 4.0


def _helix_path(
    shape: tuple[int, int], cx: float, cy: float, diameter: float, length: float, rng: np.random.Generator
) -> np.ndarray:
    """Path length (px) through a filament swept on a 3-D helix, projected along z."""
    h, w = shape
    wire_r = rng.uniform(0.1, 0.18) * diameter + 0.35
    pitch = rng.uniform(0.5, 1.2) * diameter
    helix_r = 0.5 * diameter - wire_r
    phase = rng.uniform(0, 2 * math.pi)  # the spin phase
    # Heading: any in-plane angle, tilted out of the plane by up to 50 degrees.
    yaw, tilt = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(0, 50))
    axis = np.array([math.cos(yaw) * math.cos(tilt), math.sin(yaw) * math.cos(tilt), math.sin(tilt)])
    e1 = np.cross(axis, [0.0, 0.0, 1.0])
    e1 = e1 / (np.linalg.norm(e1) + 1e-12) if np.linalg.norm(e1) > 1e-6 else np.array([1.0, 0, 0])
    e2 = np.cross(axis, e1)
    s = np.linspace(-length / 2, length / 2, max(64, int(8 * length)))
    ang = 2 * math.pi * s / pitch + phase
    pts = s[:, None] * axis + helix_r * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    ext = int(math.ceil(length / 2 + diameter)) + 3
    x0, x1 = max(0, int(cx) - ext), min(w, int(cx) + ext + 1)
    y0, y1 = max(0, int(cy) - ext), min(h, int(cy) + ext + 1)
    out = np.zeros(shape)
    if x0 >= x1 or y0 >= y1:
        return out
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float64)
    # A tube of radius wire_r around the curve: the chord through it at each pixel, summed over
    # the curve's samples weighted by their spacing (front and back turns add where they cross).
    ds = float(np.linalg.norm(pts[1] - pts[0]))
    tang = np.gradient(pts, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    sin_t = np.sqrt(np.clip(1.0 - tang[:, 2] ** 2, 0.05, 1.0))  # projected length per unit arc
    sub = np.zeros_like(xx)
    for p, st in zip(pts, sin_t, strict=True):
        d2 = (xx - (cx + p[0])) ** 2 + (yy - (cy + p[1])) ** 2
        chord = 2.0 * np.sqrt(np.clip(wire_r**2 - d2, 0.0, None))
        sub += chord * (ds * st) / (2.0 * wire_r)  # area-preserving splat of one segment
    out[y0:y1, x0:x1] = sub
    return out


def _band(xx: np.ndarray, yy: np.ndarray, x0: float, y0: float, ang: float, half_w: float, curv: float) -> np.ndarray:
    """Signed distance-ish coordinate across a (slightly curved) band; returns the chord of a rod."""
    nx, ny = -math.sin(ang), math.cos(ang)
    t = (xx - x0) * math.cos(ang) + (yy - y0) * math.sin(ang)
    d = (xx - x0) * nx + (yy - y0) * ny - curv * t * t
    return 2.0 * np.sqrt(np.clip(half_w * half_w - d * d, 0.0, None))


def _smooth_field(shape: tuple[int, int], rng: np.random.Generator, scale_px: float, amp: float) -> np.ndarray:
    h, w = shape
    small = rng.normal(0.0, 1.0, (max(2, int(h / scale_px)) + 2, max(2, int(w / scale_px)) + 2))
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return amp * big / (np.std(big) + 1e-9)


# --- the scene ----------------------------------------------------------------------------


def _anatomy(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Line integral of attenuation (nats) of soft tissue and bone."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    mu = rng.uniform(1.0, 2.5) + _smooth_field(shape, rng, rng.uniform(60, 160), rng.uniform(0.1, 0.35))
    if rng.random() < 0.8:  # a spine: a column of vertebral bodies with rounded ends
        sx = rng.uniform(0.1, 0.9) * w
        vw, vh = rng.uniform(60, 120), rng.uniform(45, 80)
        y = rng.uniform(-vh, 0)
        while y < h + vh:
            body = np.clip(1.0 - (((xx - sx) / (vw / 2)) ** 4 + ((yy - y) / (vh / 2)) ** 4), 0, 1) ** 0.3
            cortex = np.clip(1.0 - np.abs(body - 0.35) / 0.12, 0, 1)  # the dense rim of the bone
            mu += rng.uniform(0.3, 0.8) * body + rng.uniform(0.2, 0.5) * cortex
            y += vh + rng.uniform(8, 16)
    for _ in range(rng.integers(0, 5)):  # ribs: curved bands with a dense cortex
        ang = rng.uniform(-0.6, 0.6) + (math.pi if rng.random() < 0.5 else 0)
        band = _band(xx, yy, rng.uniform(0, w), rng.uniform(0, h), ang, rng.uniform(7, 16), rng.uniform(-2e-3, 2e-3))
        mu += rng.uniform(0.01, 0.03) * band
    return mu


def _phantom(shape: tuple[int, int], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Acrylic block with channels: (line integral nats, channel mask)."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    bx0, by0 = rng.uniform(-0.2, 0.2) * w, rng.uniform(-0.2, 0.2) * h
    inside = (xx > bx0) & (xx < bx0 + rng.uniform(0.8, 1.3) * w) & (yy > by0) & (yy < by0 + rng.uniform(0.8, 1.3) * h)
    mu = 0.6 + 0.8 * inside.astype(float) + _smooth_field(shape, rng, 200, 0.05)
    chan = np.zeros(shape)
    # Channels: saline in acrylic is a little less dense (brighter); contrast agent denser.
    contrast = rng.choice([-1.0, 1.0]) * 10 ** rng.uniform(-3.0, -0.7)
    for _ in range(rng.integers(1, 4)):
        ang = rng.uniform(0, math.pi)
        rod = _band(xx, yy, rng.uniform(0, w), rng.uniform(0, h), ang, rng.uniform(8, 30), rng.uniform(-1e-3, 1e-3))
        chan = np.maximum(chan, rod)
    mu += contrast * chan * inside
    return mu, chan > 0


def _occluders(shape: tuple[int, int], rng: np.random.Generator, robot: tuple[float, float] | None) -> np.ndarray:
    """The magnet (a big disc or block at the edge) and the arm's link (a long bar)."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    mu = np.zeros(shape)
    if rng.random() < 0.35:
        for _ in range(20):  # keep the robot visible: the occluder may come close, not over it
            r = rng.uniform(0.18, 0.4) * min(h, w)
            side = rng.integers(0, 4)
            cx = [rng.uniform(0, w), rng.uniform(0, w), -0.3 * r, w + 0.3 * r][side]
            cy = [-0.3 * r, h + 0.3 * r, rng.uniform(0, h), rng.uniform(0, h)][side]
            if robot is None or math.hypot(robot[0] - cx, robot[1] - cy) > r + 25:
                mu += rng.uniform(4.0, 8.0) * np.clip((r - np.hypot(xx - cx, yy - cy)) / 3.0, 0, 1)
                break
        if rng.random() < 0.5:
            for _ in range(20):
                ang = rng.uniform(0, math.pi)
                x0, y0 = rng.uniform(0, w), rng.uniform(0, h)
                half = rng.uniform(20, 45)
                nx, ny = -math.sin(ang), math.cos(ang)
                if robot is None or abs((robot[0] - x0) * nx + (robot[1] - y0) * ny) > half + 25:
                    d = np.abs((xx - x0) * nx + (yy - y0) * ny)
                    mu += rng.uniform(2.0, 5.0) * np.clip((half - d) / 2.0, 0, 1)
                    break
    return mu


def _distractors(shape: tuple[int, int], rng: np.random.Generator, robot: tuple[float, float] | None, r_robot: float):
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    mu = np.zeros(shape)
    for _ in range(rng.integers(0, 3)):  # fiducial balls: small, opaque (at most half the robot's size)
        for _ in range(20):
            qx, qy = rng.uniform(10, w - 10), rng.uniform(10, h - 10)
            if robot is None or math.hypot(qx - robot[0], qy - robot[1]) > 40:
                mu += rng.uniform(0.3, 0.8) * _sphere_path(xx, yy, qx, qy, rng.uniform(1.5, max(2.0, 0.5 * r_robot)))
                break
    if rng.random() < 0.4:  # a guide wire: a thin rod, curved
        ang = rng.uniform(0, math.pi)
        mu += rng.uniform(0.2, 0.6) * _band(
            xx, yy, rng.uniform(0, w), rng.uniform(0, h), ang, rng.uniform(0.8, 1.6), rng.uniform(-2e-3, 2e-3)
        )
    return mu


def _robot(shape: tuple[int, int], rng: np.random.Generator, where: np.ndarray | None) -> tuple[np.ndarray, dict]:
    h, w = shape
    kind = "bead" if rng.random() < 0.45 else "helix"
    if where is not None and where.any() and rng.random() < 0.7:
        ys, xs = np.nonzero(where)
        k = rng.integers(len(xs))
        cx, cy = float(xs[k]) + rng.uniform(-0.5, 0.5), float(ys[k]) + rng.uniform(-0.5, 0.5)
    else:  # anywhere, off any channel too
        cx, cy = rng.uniform(25, w - 25), rng.uniform(25, h - 25)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    if kind == "bead":
        r = rng.uniform(5.0, 16.0)
        mu = rng.uniform(0.25, 0.6) * _sphere_path(xx, yy, cx, cy, r)  # NdFeB: nearly opaque at the centre
        return mu, {"kind": kind, "center": (cx, cy), "radius": r}
    d = rng.uniform(4.0, 14.0)
    length = rng.uniform(2.0, 5.0) * d
    t = _helix_path(shape, cx, cy, d, length, rng)
    contrast = rng.uniform(0.08, 0.6)  # the filament's dip in transmission at its thickest
    mu = t * (-math.log(1 - contrast) / max(float(t.max()), 1e-9))
    return mu, {"kind": kind, "center": (cx, cy), "radius": 0.5 * d}


def _blur(a: np.ndarray, s: float) -> np.ndarray:
    if s > 8.0:  # a broad blur at reduced resolution (it holds no detail to lose), then back up
        k = int(s // 4)
        small = cv2.resize(a, (a.shape[1] // k, a.shape[0] // k), interpolation=cv2.INTER_AREA)
        small = cv2.GaussianBlur(small, (0, 0), s / k)
        return np.asarray(cv2.resize(small, (a.shape[1], a.shape[0]), interpolation=cv2.INTER_LINEAR), dtype=np.float64)
    return np.asarray(cv2.GaussianBlur(a, (0, 0), s), dtype=np.float64)


def _expected_counts(mu: np.ndarray, n0: float, rng_par: dict) -> np.ndarray:
    """Primary + scatter + glare + vignetting + blur (expected photons per px)."""
    h, w = mu.shape
    prim = n0 * np.exp(-mu)
    prim = _blur(prim, rng_par["mtf_sigma"])
    scat = rng_par["spr"] * _blur(prim, rng_par["scatter_sigma"])
    glare = rng_par["glare"] * (_blur(prim, 6.0) + _blur(prim, 40.0)) / 2
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    rr = np.hypot((xx - w / 2) / (w / 2), (yy - h / 2) / (h / 2))
    vign = 1.0 - rng_par["vignette"] * np.clip(rr, 0, 1.6) ** 2
    return (prim + scat + glare) * vign


def render(domain: str, seed: int, shape: tuple[int, int] = (480, 640), robot: bool | None = None):
    """One frame of ``domain``: (encoded image bytes, suffix, Truth).

    Parameters
    ----------
    domain : one of :data:`DOMAINS`
    seed : int
        The only source of randomness.
    shape : (h, w) px
    robot : bool or None
        Force a robot in (True) or out (False); None: present in 3 of 4 frames.
    """
    if domain not in DOMAINS:
        raise ValueError(f"unknown domain {domain!r}; one of {DOMAINS}")
    rng = np.random.default_rng([zlib_crc(domain), seed])
    present = bool(rng.random() < 0.75) if robot is None else robot
    if domain == "phantom":
        mu_bg, chan = _phantom(shape, rng)
    else:
        mu_bg, chan = _anatomy(shape, rng), None
        if rng.random() < 0.5:  # a vessel with a little contrast in it
            pm, chan = _phantom(shape, rng)
            mu_bg = mu_bg + 0.3 * (pm - pm.mean())
    mu_robot, info = _robot(shape, rng, chan) if present else (np.zeros(shape), {"kind": None, "radius": 8.0})
    center = info.get("center")
    mu_other = _distractors(shape, rng, center, info["radius"]) + (
        _occluders(shape, rng, center) if domain in ("phantom", "clinical", "grid") else 0.0
    )
    n0 = float(math.exp(rng.uniform(math.log(80), math.log(3000))))
    par = {
        "mtf_sigma": rng.uniform(0.4, 1.1),
        "spr": rng.uniform(0.3, 1.5) if domain != "phantom" else rng.uniform(0.05, 0.4),
        "scatter_sigma": rng.uniform(30, 90),
        "glare": rng.uniform(0.1, 0.3) if domain in ("grid", "lag") else rng.uniform(0.0, 0.05),
        "vignette": rng.uniform(0.0, 0.45),
    }
    # The automatic brightness control raises the dose when a dense occluder fills the view.
    occl = float(np.mean(mu_other > 2.0))
    n0 *= 1.0 + 2.0 * occl
    e_clean = _expected_counts(mu_bg + mu_other + mu_robot, n0, par)
    if domain == "lag":  # the previous frames' image decays into this one, with the robot elsewhere
        a1, a2 = rng.uniform(0.1, 0.3), rng.uniform(0.03, 0.12)
        step = rng.normal(0, 4.0, 2)
        prev = []
        for k in (1, 2):
            shifted = np.roll(mu_robot, (int(round(-k * step[1])), int(round(-k * step[0]))), axis=(0, 1))
            prev.append(_expected_counts(mu_bg + mu_other + shifted, n0, par))
        e_clean = (1 - a1 - a2) * e_clean + a1 * prev[0] + a2 * prev[1]
    if domain == "grid":  # stationary grid lines modulate the primary and scatter alike
        period, ang = rng.uniform(2.2, 6.0), rng.uniform(0, math.pi)
        yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
        e_clean = e_clean * (
            1
            - rng.uniform(0.05, 0.2)
            * (0.5 + 0.5 * np.cos(2 * np.pi * (xx * math.cos(ang) + yy * math.sin(ang)) / period))
        )
    sigma_e = rng.uniform(0.5, 4.0)  # electronic noise, photons-equivalent
    noisy = rng.poisson(np.clip(e_clean, 0, None)).astype(np.float64) + rng.normal(0, sigma_e, shape)
    if domain == "lag":
        noisy = _blur(noisy, 0.4)  # lag's temporal filter also correlates noise a little

    def display(counts: np.ndarray) -> tuple[np.ndarray, str]:
        if domain == "highbit":
            bits = int(rng.choice([12, 16]))
            gain, offset = rng.uniform(0.5, 4.0), rng.uniform(50, 400)
            top = 2**bits - 1
            return np.clip(np.round(offset + gain * counts), 0, top).astype(np.uint16), ".png"
        lo_c = max(1.0, float(np.percentile(e_clean, 0.5)))
        log_img = -np.log(np.clip(counts, 1.0, None) / n0)
        lo, hi = -math.log(float(np.percentile(e_clean, 99.5)) / n0), -math.log(lo_c / n0)
        lo, hi = lo - rng.uniform(0, 0.3), hi + rng.uniform(0, 0.3)  # window and level
        v = np.clip((log_img - lo) / max(hi - lo, 1e-6), 0, 1)
        v = (1 - v) ** win_gamma  # dense dark, as on the monitor
        return np.round(255 * v).astype(np.uint8), ".png"

    win_gamma = rng.uniform(0.7, 1.4)
    state = rng.bit_generator.state
    img, suffix = display(noisy)
    rng.bit_generator.state = state  # the clean image goes through the same display draw
    clean, _ = display(e_clean)
    rng.bit_generator.state = state
    _ = display(noisy)
    if domain == "webcam":
        img, clean = _webcam(img, clean, rng)
        suffix = ".jpg"
    cnr = _cnr(img, clean, mu_robot) if present else 0.0
    if domain == "webcam":
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(35, 86))])
    else:
        ok, buf = cv2.imencode(suffix, img)
    if not ok:
        raise RuntimeError("encoding failed")
    truth = Truth(
        center_px=None if center is None else (float(center[0]), float(center[1])),
        kind=info["kind"],
        radius_px=float(info["radius"]),
        cnr=float(cnr),
        domain=domain,
        suffix=suffix,
    )
    if domain == "webcam" and truth.center_px is not None:
        truth = Truth(_warp_point(truth.center_px), truth.kind, truth.radius_px, truth.cnr, domain, suffix)
    return buf.tobytes(), suffix, truth


_WARP: dict[str, np.ndarray] = {}


def _warp_point(c: tuple[float, float]) -> tuple[float, float]:
    m = _WARP["H"]
    p = m @ np.array([c[0], c[1], 1.0])
    return float(p[0] / p[2]), float(p[1] / p[2])


def _webcam(img: np.ndarray, clean: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The monitor seen by a webcam: perspective, screen pixel grid, defocus, colour noise."""
    h, w = img.shape
    src = np.float32([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]])
    j = rng.uniform(-0.06, 0.06, (4, 2)) * [w, h]
    dst = np.float32(src + j)
    H = cv2.getPerspectiveTransform(src, dst)
    _WARP["H"] = H
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    pitch = rng.uniform(2.5, 4.0)
    screen = 1 - rng.uniform(0.05, 0.15) * (0.5 + 0.5 * np.cos(2 * np.pi * xx / pitch)) * (
        0.5 + 0.5 * np.cos(2 * np.pi * yy / pitch)
    )
    blur = rng.uniform(0.5, 1.5)
    tint = rng.uniform(0.85, 1.15, 3)
    out = []
    for a, noise in ((img, True), (clean, False)):
        f = a.astype(np.float64) * screen
        f = cv2.warpPerspective(f, H, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=20)
        f = _blur(f, blur)
        col = np.stack([f * t for t in tint], axis=2)
        if noise:
            col = col + rng.normal(0, 2.5, col.shape)
        out.append(np.clip(np.round(col), 0, 255).astype(np.uint8))
    grey = [cv2.cvtColor(o, cv2.COLOR_BGR2GRAY) for o in out]
    # CNR is measured in grey; the saved frame is colour.
    _WARP["grey_clean"] = grey[1]
    _WARP["grey_noisy"] = grey[0]
    return out[0], out[1]


def _cnr(img: np.ndarray, clean: np.ndarray, mu_robot: np.ndarray) -> float:
    """(ring mean - footprint mean) / ring noise std, in the saved image's grey levels."""
    if img.ndim == 3:
        img, clean = _WARP["grey_noisy"], _WARP["grey_clean"]
        mu_robot = cv2.warpPerspective(mu_robot, _WARP["H"], (img.shape[1], img.shape[0]))
    a, c = img.astype(np.float64), clean.astype(np.float64)
    foot = mu_robot > 0.5 * mu_robot.max()
    if not foot.any():
        return 0.0
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    near = cv2.dilate(foot.astype(np.uint8), k, iterations=1) > 0
    far = cv2.dilate(foot.astype(np.uint8), k, iterations=3) > 0
    ring = far & ~near
    noise = float(np.std((a - c)[ring])) if ring.sum() > 10 else 1.0
    return float((c[ring].mean() - c[foot].mean()) / max(noise, 0.5))


def zlib_crc(s: str) -> int:
    import zlib

    return zlib.crc32(s.encode())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", choices=DOMAINS, default="clinical")
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("experiments/out/foreign"))
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(a.n):
        data, suffix, t = render(a.domain, a.seed + i)
        name = f"{a.domain}_{a.seed + i:05d}{suffix}"
        (a.out / name).write_bytes(data)
        rows.append({"file": name, **t.__dict__})
    (a.out / f"{a.domain}_truth.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
