"""Detectors: find the robot in a frame (px, x right, y down, pixel centres at integers).

The classical detector needs no model: flat-field the frame with a large blur, keep what is
darker than its surroundings (dense objects are dark on a C-arm monitor; ``invert`` for the
other convention), match-filter at the robot's size, take the strongest peak and refine it
to sub-pixel precision with an intensity-weighted centroid. The confidence is the peak's
height in units of the image's robust noise, and below a threshold the answer is "none".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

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


@dataclass(frozen=True)
class ClassicalSettings:
    """Settings of :class:`ClassicalDetector` (sizes in px)."""

    robot_radius_px: float = 8.0
    background_sigma_px: float = 20.0
    threshold: float = 6.0
    invert: bool = False

    def __post_init__(self) -> None:
        if self.robot_radius_px <= 0 or self.background_sigma_px <= self.robot_radius_px or self.threshold <= 0:
            raise SettingsError("robot_radius_px > 0, background_sigma_px > robot_radius_px and threshold > 0 required")


class ClassicalDetector:
    """Enhancement + matched filter + weighted centroid (OpenCV, model-free)."""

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
        conf = float(peak / noise)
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
