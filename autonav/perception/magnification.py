"""Depth from magnification: under a cone beam a robot of known size images larger nearer the source.

A pixel at depth d from the source (along the central ray) spans ``d / f`` mm, so the robot's
apparent size s (px) is its size times ``f / d``. Its size in px is measured as the square
root of its shadow's area (the pixels darker than half the shadow's depth, against the
window's border), which blur, the display curve and the helix's turns bias by a few percent,
more than the magnification changes over a vessel. So the cue calibrates itself: on frames
whose depth the lumen prior knows well (standard deviation under ``calibrate_sigma_mm``) it
tracks the ratio ``k = s d / f`` and the scatter of that ratio; on every frame it then gives
the depth ``f k / s`` with that scatter as its standard deviation. A 5 mm bead at 0.2 mm per
pixel scatters about 0.1 % (about 1 mm of depth at 900 mm from the source), the aorta's 2 mm
helix about 1.3 % (11 mm): the cue matters where the lumen prior is unsure (a ray that misses
the lumen, a load across the beam), and :class:`FusedDepth` weighs it by its variance there.
The half-shadow contour of an opaque bead lies a fixed fraction of a pixel outside its rim, so
the measured size grows about 0.87 times as fast as the magnification: a depth Delta from where
the cue calibrated is read about 0.13 Delta short of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from autonav.errors import SettingsError
from autonav.perception.carm import Projection
from autonav.perception.track import DepthModel

FloatArray = NDArray[np.float64]


def shadow_size_px(image: NDArray[np.uint8], center_px: FloatArray, half_px: int) -> float | None:
    """The robot's apparent size, px: the square root of its shadow's area around ``center_px``.

    The shadow is the window's border median minus the (lightly smoothed) image, counted where
    it exceeds half its deepest value. None when the window leaves the image or holds no shadow.
    """
    h, w = image.shape[:2]
    u, v = int(round(float(center_px[0]))), int(round(float(center_px[1])))
    if half_px < 3 or u - half_px < 0 or v - half_px < 0 or u + half_px >= w or v + half_px >= h:
        return None
    win = np.asarray(image[v - half_px : v + half_px + 1, u - half_px : u + half_px + 1], dtype=np.float32)
    smooth = np.asarray(cv2.GaussianBlur(win, (0, 0), 1.0), dtype=np.float64)
    border = np.concatenate([smooth[0], smooth[-1], smooth[:, 0], smooth[:, -1]])
    shadow = np.maximum(float(np.median(border)) - smooth, 0.0)
    peak = float(shadow.max())
    if not peak > 0:
        return None
    return math.sqrt(float((shadow > 0.5 * peak).sum()))


@dataclass(frozen=True)
class MagnificationSettings:
    """Settings of :class:`MagnificationCue`.

    Attributes
    ----------
    half_window_px : int
        Half the side of the window the shadow is measured in, px (the robot and a margin).
    calibrate_sigma_mm : float
        Frames whose depth prior is at least this sure (standard deviation, mm) calibrate the size.
    rate : float
        Weight of one calibrating frame in the running ratio and scatter (0 < rate <= 1).
    min_frames : int
        Calibrating frames before the cue gives a depth.
    """

    half_window_px: int = 24
    calibrate_sigma_mm: float = 0.3
    rate: float = 0.05
    min_frames: int = 5

    def __post_init__(self) -> None:
        if not (3 <= self.half_window_px <= 512):
            raise SettingsError(f"half_window_px must be in [3, 512], got {self.half_window_px}")
        if not (self.calibrate_sigma_mm > 0 and 0 < self.rate <= 1 and self.min_frames >= 1):
            raise SettingsError("calibrate_sigma_mm > 0, rate in (0, 1] and min_frames >= 1 required")


class MagnificationCue:
    """The robot's depth along a cone beam from its apparent size (state: the calibration).

    Parameters
    ----------
    projection : Projection
        The calibrated C-arm.
    settings : MagnificationSettings, optional
    """

    def __init__(self, projection: Projection, settings: MagnificationSettings | None = None) -> None:
        self.projection = projection
        self.s = settings or MagnificationSettings()
        # Focal length, px: px_per_mm x depth is the same at every depth.
        self._f = float(projection.px_per_mm(projection.source_mm[None] + 1000.0 * projection.beam[None])[0]) * 1000.0
        self.reset()

    def reset(self) -> None:
        """Forget the calibration (a new run)."""
        self.k_mm: float | None = None  # size x depth / f, mm: the robot's size as the estimator sees it
        self.rel_var = 0.0  # scatter of the ratio, relative, squared
        self.frames = 0

    def observe(self, size_px: float, point_mm: FloatArray, prior_sigma_mm: float) -> tuple[float, float] | None:
        """One frame: the measured size and the 3-D point the ray and the depth prior give.

        Returns the depth from the source along the central ray, mm, and its standard
        deviation, mm, once calibrated (None before).
        """
        if not (size_px > 0 and math.isfinite(size_px)):
            return None
        d_prior = float(self.projection.depth_mm(np.asarray(point_mm, float)[None])[0])
        out = None
        if self.k_mm is not None and self.frames >= self.s.min_frames:
            d = self._f * self.k_mm / size_px
            out = (d, d * math.sqrt(max(self.rel_var, 1e-8)))
        if prior_sigma_mm <= self.s.calibrate_sigma_mm and d_prior > 0:
            k = size_px * d_prior / self._f
            if self.k_mm is None:
                self.k_mm = k
            else:
                r = self.s.rate if self.frames >= self.s.min_frames else 1.0 / (self.frames + 1)
                rel = (k - self.k_mm) / self.k_mm
                self.rel_var = (1 - r) * self.rel_var + r * rel * rel if self.frames else rel * rel
                self.k_mm += r * (k - self.k_mm)
            self.frames += 1
        return out

    def z_on_ray(self, depth_mm: float, sigma_mm: float, center_px: FloatArray) -> tuple[float, float]:
        """The twin z (mm) of the point at ``depth_mm`` from the source on the ray behind ``center_px``, and its sigma."""
        src, dirs = self.projection.rays(np.asarray(center_px, float)[None])
        d = dirs[0]
        cos = float(d @ self.projection.beam)
        t = depth_mm / cos
        return float(src[2] + t * d[2]), abs(sigma_mm / cos * float(d[2]))


class FusedDepth:
    """A depth prior and the magnification's depth, weighed by their variances (the cue while it is fresh).

    Parameters
    ----------
    prior : DepthModel
        The depth model (the lumen's, the centerline's or the start's).
    max_age_s : float
        The cue counts for this long after its frame, s.
    """

    def __init__(self, prior: DepthModel, max_age_s: float = 0.5) -> None:
        if not max_age_s > 0:
            raise SettingsError(f"max_age_s must be positive, got {max_age_s}")
        self.prior = prior
        self.max_age_s = float(max_age_s)
        self.reset()

    def reset(self) -> None:
        reset = getattr(self.prior, "reset", None)
        if callable(reset):
            reset()
        self._cue: tuple[float, float, float] | None = None  # (t, z, sigma)
        self._t = -math.inf

    def observe(self, t_s: float, z_mm: float, sigma_mm: float) -> None:
        """The magnification's z (mm, twin frame) and its standard deviation, seen at ``t_s``."""
        if math.isfinite(z_mm) and sigma_mm > 0 and math.isfinite(sigma_mm):
            self._cue = (float(t_s), float(z_mm), float(sigma_mm))

    def now(self, t_s: float) -> None:
        """The time estimates are asked for (the cue's age is judged against it)."""
        self._t = float(t_s)

    def __call__(self, x_mm: float, y_mm: float, sigma_xy_mm: float = 0.0) -> tuple[float, float]:
        z, s = self.prior(x_mm, y_mm, sigma_xy_mm)
        cue = self._cue
        if cue is None or self._t - cue[0] > self.max_age_s:
            return z, s
        wp, wc = 1.0 / max(s * s, 1e-12), 1.0 / (cue[2] * cue[2])
        return (wp * z + wc * cue[1]) / (wp + wc), math.sqrt(1.0 / (wp + wc))
