"""Detectors: find the robot in a frame (px, x right, y down, pixel centres at integers).

The classical detector needs no model: flat-field the frame with a large blur, keep what is
darker than its surroundings (dense objects are dark on a C-arm monitor; ``invert`` for the
other convention), match-filter at the robot's size, take the strongest peak and refine it
to sub-pixel precision with an intensity-weighted centroid. The confidence is the lesser of
the peak's height in units of the image's robust noise and how much darker the place is than
both of its neighbours two radii away (``ClassicalSettings.surround``); below a threshold the
answer is "none".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from autonav.errors import SettingsError
from autonav.messages import Detection

FloatArray = NDArray[np.float64]


class Detector(Protocol):
    name: str

    def __call__(
        self, image: NDArray[np.uint8], roi: tuple[int, int, int, int] | None = None, scale: float | None = None
    ) -> Detection: ...


def check_image(image: object) -> NDArray[np.uint8]:
    """A 2-D uint8 image (a BGR frame is converted to grey); named errors otherwise."""
    from autonav.errors import FrameError

    if not isinstance(image, np.ndarray):
        raise FrameError(f"frame must be a NumPy array, got {type(image).__name__}")
    if image.size == 0:
        raise FrameError("frame is empty")
    if image.ndim == 3 and image.shape[2] in (3, 4):
        if image.dtype != np.uint8:
            raise FrameError(f"frame must be uint8, got {image.dtype}")
        return np.asarray(
            cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY), dtype=np.uint8
        )
    if image.ndim != 2:
        raise FrameError(f"frame must be 2-D (h, w) or (h, w, 3), got shape {image.shape}")
    if image.dtype != np.uint8:
        if np.issubdtype(image.dtype, np.floating) and not np.all(np.isfinite(image)):
            raise FrameError("frame holds NaN or infinite values")
        raise FrameError(f"frame must be uint8, got {image.dtype}")
    return image


def crop_roi(img: NDArray[np.uint8], roi: tuple[int, int, int, int] | None) -> tuple[NDArray[np.uint8], int, int]:
    """The part of ``img`` in ``roi`` = (x0, y0, x1, y1) px, clipped to the image, and its offset (x0, y0) px."""
    if roi is None:
        return img, 0, 0
    x0, y0, x1, y1 = (int(v) for v in roi)
    x0, y0 = max(0, x0), max(0, y0)
    return img[y0 : min(img.shape[0], y1), x0 : min(img.shape[1], x1)], x0, y0


def surround_contrast(g: NDArray[np.float32], d: int) -> tuple[NDArray[np.float32], float]:
    """How much darker each px of ``g`` is than both of its neighbours ``d`` px away, in the best direction.

    For each of four directions the lesser of the two opposite neighbours, less the px itself;
    the greatest of the four. A blob or a short rod is darker than both sides across it; a step
    edge (a bone's rim, an occluder's border) is not, in any direction, so it does not respond.
    Returns the map and its noise unit (the robust std of a one-sided difference, from every
    third px each way).
    """
    h, w = g.shape
    pad = np.asarray(cv2.copyMakeBorder(g, d, d, d, d, cv2.BORDER_REPLICATE), np.float32)

    def at(dx: int, dy: int) -> NDArray[np.float32]:
        return pad[d + dy : d + dy + h, d + dx : d + dx + w]

    e = int(round(d / math.sqrt(2.0)))
    # OpenCV's min/max, in place: the same float32 values as numpy's, in two thirds of the time.
    best = cv2.min(at(d, 0), at(-d, 0))
    for dx, dy in ((0, d), (e, e), (e, -e)):
        cv2.max(best, cv2.min(at(dx, dy), at(-dx, -dy)), dst=best)
    resp = cv2.subtract(best, g)
    one = at(d, 0)[::3, ::3] - g[::3, ::3]
    noise = float(np.median(np.abs(one - np.median(one)))) * 1.4826 + 1e-6
    return np.asarray(resp, np.float32), noise


@dataclass(frozen=True)
class ClassicalSettings:
    """Settings of :class:`ClassicalDetector` (sizes in px)."""

    robot_radius_px: float = 8.0
    background_sigma_px: float = 20.0
    # The threshold and the surround form were chosen together on a tuning split of the second
    # renderer (experiments/classical_operating_point.py): "map" at 5 answered wrong 24 times and
    # on 103 per 1,000 robot-free frames of the evaluation seeds, "point" at 6 101 and 423, with
    # 73 and 74 visible robots missed.
    threshold: float = 5.0
    invert: bool = False
    # How the surround check measures "darker than both neighbours": "map" (the cascade's
    # surround-contrast map on a patch around the peak) or "point" (disc means at the peak).
    surround: Literal["map", "point"] = "map"

    def __post_init__(self) -> None:
        if self.robot_radius_px <= 0 or self.background_sigma_px <= self.robot_radius_px or self.threshold <= 0:
            raise SettingsError("robot_radius_px > 0, background_sigma_px > robot_radius_px and threshold > 0 required")
        if self.surround not in ("point", "map"):
            raise SettingsError(f"surround must be 'point' or 'map', got {self.surround!r}")


class ClassicalDetector:
    """Enhancement + matched filter + weighted centroid (OpenCV, model-free), checked against the surroundings."""

    name = "classical"

    def __init__(self, settings: ClassicalSettings | None = None) -> None:
        self.s = settings or ClassicalSettings()

    def __call__(
        self, image: NDArray[np.uint8], roi: tuple[int, int, int, int] | None = None, scale: float | None = None
    ) -> Detection:
        """Detect in ``image`` or its ``roi`` (x0, y0, x1, y1) px; ``scale`` < 1 searches a resampled copy."""
        img = check_image(image)
        if scale is not None and scale < 1.0:
            small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            sub = ClassicalDetector(
                ClassicalSettings(
                    robot_radius_px=max(0.5, self.s.robot_radius_px * scale),
                    background_sigma_px=max(self.s.background_sigma_px * scale, self.s.robot_radius_px * scale + 1),
                    threshold=self.s.threshold,
                    invert=self.s.invert,
                    surround=self.s.surround,
                )
            )
            sub_roi = None if roi is None else tuple(int(v * scale) for v in roi)
            d = sub(np.asarray(small, dtype=np.uint8), sub_roi)  # type: ignore[arg-type]
            if d.center_px is None or d.bbox_px is None:
                return Detection(None, None, d.confidence, self.name)
            c = (d.center_px + 0.5) / scale - 0.5
            b = tuple((v + 0.5) / scale - 0.5 for v in d.bbox_px)
            return Detection(c, (b[0], b[1], b[2], b[3]), d.confidence, self.name)
        x0, y0 = 0, 0
        if roi is not None:
            x0, y0, x1, y1 = (int(v) for v in roi)
            x0, y0 = max(0, x0), max(0, y0)
            img = img[y0 : min(img.shape[0], y1), x0 : min(img.shape[1], x1)]
            if img.size == 0:
                return Detection(None, None, 0.0, self.name)
        f = img.astype(np.float32)
        bg = cv2.GaussianBlur(f, (0, 0), self.s.background_sigma_px)
        enh = (f - bg) if self.s.invert else (bg - f)
        sig = max(0.5, self.s.robot_radius_px / 2.0)
        mf = cv2.GaussianBlur(enh, (0, 0), sig)
        noise = float(np.median(np.abs(mf - np.median(mf)))) * 1.4826 + 1e-6
        _, peak, _, (px, py) = cv2.minMaxLoc(mf)
        # The blurred background rises around a bright object, so the ring just outside a bright
        # bead (one that needs --invert) reads as dark in ``enh``. A robot is darker than its own
        # surroundings as well: the confidence is the lesser of the matched filter's and the
        # contrast against the surroundings, both in noise units.
        around = self._surround_map_snr if self.s.surround == "map" else self._surround_snr
        conf = min(float(peak / noise), around(f, px, py))
        if conf < self.s.threshold:
            return Detection(None, None, conf, self.name)
        r = int(np.ceil(1.5 * self.s.robot_radius_px)) + 1
        ya, yb = max(0, py - r), min(mf.shape[0], py + r + 1)
        xa, xb = max(0, px - r), min(mf.shape[1], px + r + 1)
        win = mf[ya:yb, xa:xb]
        w = np.clip(win - 0.5 * peak, 0, None)
        yy, xx = np.mgrid[ya:yb, xa:xb]
        tot = float(w.sum())
        cx = float((w * xx).sum() / tot) if tot > 0 else float(px)
        cy = float((w * yy).sum() / tot) if tot > 0 else float(py)
        blob = enh[ya:yb, xa:xb] > 0.5 * float(enh[py, px])
        ys, xs = np.nonzero(blob)
        bbox = (
            (float(xa + xs.min() + x0), float(ya + ys.min() + y0), float(xa + xs.max() + x0), float(ya + ys.max() + y0))
            if len(xs)
            else (cx + x0 - r, cy + y0 - r, cx + x0 + r, cy + y0 + r)
        )
        return Detection(np.array([cx + x0, cy + y0]), bbox, conf, self.name)

    def _surround_snr(self, f: NDArray[np.float32], px: int, py: int) -> float:
        """How much darker than its surroundings the place (px, py) is, in noise units of the raw image.

        The contrast is the most, over four directions, by which a disc of 0.7 radii at the
        place is darker than *both* of its neighbours two radii away along that direction (each
        a disc of half a radius; one outside the image is left out). A step edge or the rim
        beside a bright object is never darker than both sides; a bead is, every way, and a
        helix across its axis. The noise is the pixels' spread within the neighbours (their
        median absolute deviation), carried to the difference of two disc means.
        """
        r = max(1.0, float(self.s.robot_radius_px))
        h, w = f.shape

        def disc(cx: float, cy: float, rad: float) -> NDArray[np.float32] | None:
            a = int(np.ceil(rad))
            x, y = int(round(cx)), int(round(cy))
            if not (0 <= x < w and 0 <= y < h):
                return None
            ya, yb, xa, xb = max(0, y - a), min(h, y + a + 1), max(0, x - a), min(w, x + a + 1)
            yy, xx = np.mgrid[ya:yb, xa:xb]
            v = f[ya:yb, xa:xb][np.hypot(xx - cx, yy - cy) <= rad]
            return v if v.size else f[y : y + 1, x]

        centre = disc(px, py, 0.7 * r)
        if centre is None:
            return 0.0
        c = float(centre.mean())
        best, spreads, n_side = -np.inf, [], centre.size
        for ang in (0.0, 0.25 * np.pi, 0.5 * np.pi, 0.75 * np.pi):
            dx, dy = 2.0 * r * np.cos(ang), 2.0 * r * np.sin(ang)
            sides = [v for v in (disc(px + dx, py + dy, 0.5 * r), disc(px - dx, py - dy, 0.5 * r)) if v is not None]
            if not sides:
                continue
            means = [float(v.mean()) for v in sides]
            spreads += [1.4826 * float(np.median(np.abs(v - np.median(v)))) for v in sides]
            n_side = min(n_side, *(v.size for v in sides))
            # A robot brighter than its surroundings (--invert) against the brightest side.
            best = max(best, c - max(means) if self.s.invert else min(means) - c)
        if not spreads:
            return 0.0
        # 8-bit quantization leaves a flat background a spread of 0: at least half a grey level.
        sigma = max(float(np.median(spreads)), 0.5) * float(np.sqrt(1.0 / centre.size + 1.0 / n_side))
        return max(0.0, float(best / sigma))

    def _surround_map_snr(self, f: NDArray[np.float32], px: int, py: int) -> float:
        """The same check through the cascade's surround-contrast map, in that map's noise units.

        A patch of 5 radii around (px, py), smoothed to a third of a radius, goes through
        :func:`surround_contrast` (the cascade's candidate map) with neighbours two radii away;
        the answer is the map's greatest value within half a radius of the place, over the
        patch's own noise unit.
        """
        r = max(1.0, float(self.s.robot_radius_px))
        h, w = f.shape
        a = int(np.ceil(5.0 * r))
        ya, yb, xa, xb = max(0, py - a), min(h, py + a + 1), max(0, px - a), min(w, px + a + 1)
        patch = f[ya:yb, xa:xb]
        g = np.asarray(cv2.GaussianBlur(patch, (0, 0), max(0.5, r / 3.0)), np.float32)
        resp, unit = surround_contrast(-g if self.s.invert else g, max(1, int(round(2.0 * r))))
        b = max(1, int(round(0.5 * r)))
        cy, cx = py - ya, px - xa
        near = resp[max(0, cy - b) : cy + b + 1, max(0, cx - b) : cx + b + 1]
        return max(0.0, float(near.max()) / unit)
