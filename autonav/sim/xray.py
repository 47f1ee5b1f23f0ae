"""Synthetic fluoroscopy: the simulator's camera (parallel projection along -z).

Beer-Lambert attenuation through the phantom block, the fluid-filled lumen (almost the same
attenuation, so nearly invisible), the robot (an opaque bead, or a helix at partial contrast
with its pitch visible), X-ray-opaque fiducials and the magnet when it enters the field (an
occluder, with the automatic brightness control's gain jump). Poisson quantum noise from the
dose per pulse, blur, vignetting and a display curve; cine or digital-subtraction mode; a
new image every 1/pps, held in between. Every frame carries its truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from autonav.errors import SettingsError
from autonav.messages import Frame
from autonav.perception.calibrate import Calibration
from autonav.world import World

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class XRaySettings:
    """Imaging parameters (attenuation in 1/mm, dose in photons per pixel per pulse).

    ``robot_mu_per_mm`` is None for the robot's default: an opaque bead (NdFeB) or a helix
    of PDMS:NdFeB whose contrast is about 35 % at its filament.
    """

    dose_photons_per_px: float = 2000.0
    mu_block_per_mm: float = 0.020
    mu_fluid_per_mm: float = 0.019
    robot_mu_per_mm: float | None = None
    fiducial_mu_per_mm: float = 3.0
    blur_sigma_px: float = 0.7
    vignetting: float = 0.25
    display_gamma: float = 0.7
    mode: str = "cine"
    pps: float | None = None
    abc: bool = True  # automatic brightness control (the gain jump when the magnet enters)

    def __post_init__(self) -> None:
        if self.dose_photons_per_px <= 0 or self.blur_sigma_px < 0 or not (0 <= self.vignetting < 1):
            raise SettingsError("dose must be positive, blur >= 0, vignetting in [0, 1)")
        if self.mode not in ("cine", "ds"):
            raise SettingsError(f"mode must be 'cine' or 'ds', got {self.mode!r}")


def world_calibration(world: World) -> Calibration:
    """The true image <-> twin map of a world's imaging set-up."""
    im = world.imaging
    s = 1.0 / im.pixel_size_mm
    a = math.radians(im.rotation_deg)
    c, sn = math.cos(a), math.sin(a)
    ox, oy = im.phantom_origin_px
    T = np.array([[s * c, -s * sn, ox], [-s * sn, -s * c, oy], [0.0, 0.0, 1.0]])
    return Calibration(T, "truth", 0.0, 0.0)


class XRayCamera:
    """Renders frames of one world. Thickness maps of the static scene are computed once."""

    def __init__(self, world: World, settings: XRaySettings | None = None, seed: int = 0) -> None:
        self.world = world
        self.s = settings or XRaySettings()
        self.cal = world_calibration(world)
        w, h = world.imaging.image_size_px
        self.size = (w, h)
        self.rng = np.random.default_rng(seed)
        uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        self._uv = np.stack([uu, vv], axis=-1)
        xy = self.cal.image_to_twin(self._uv.reshape(-1, 2)).reshape(h, w, 2)
        self._xy = xy
        # Lumen thickness along z per pixel, from the voxel mask of the lumen.
        geo = world.geometry
        col = np.asarray(geo.mask).sum(axis=2) * geo.pitch_mm
        gx = (xy[..., 0] - geo.origin_mm[0]) / geo.pitch_mm
        gy = (xy[..., 1] - geo.origin_mm[1]) / geo.pitch_mm
        lumen_t = cv2.remap(
            col.T.astype(np.float32), gx.astype(np.float32), gy.astype(np.float32), cv2.INTER_LINEAR, borderValue=0
        )
        lo, hi = world.lumen.mesh.bounds
        block_t = (hi[2] - lo[2]) + 20.0  # the block is 10 mm thicker than the channels on each side
        inside_block = (
            (xy[..., 0] > lo[0] - 15)
            & (xy[..., 0] < hi[0] + 15)
            & (xy[..., 1] > lo[1] - 15)
            & (xy[..., 1] < hi[1] + 15)
        )
        mu = np.where(
            inside_block, self.s.mu_block_per_mm * (block_t - lumen_t) + self.s.mu_fluid_per_mm * lumen_t, 0.0
        )
        for f in world.fiducials:
            mu += self.s.fiducial_mu_per_mm * self._sphere_chord(np.array(f.position_mm), 0.5 * f.diameter_mm)
        self._static_mu = mu
        r = np.hypot(uu - w / 2, vv - h / 2) / math.hypot(w / 2, h / 2)
        self._vignette = 1.0 - self.s.vignetting * r**2
        self._mask_log: FloatArray | None = None
        self._pulse = -1
        self._last: Frame | None = None

    def _sphere_chord(self, c_mm: FloatArray, r_mm: float) -> FloatArray:
        d2 = (self._xy[..., 0] - c_mm[0]) ** 2 + (self._xy[..., 1] - c_mm[1]) ** 2
        return 2.0 * np.sqrt(np.maximum(r_mm * r_mm - d2, 0.0))

    def _robot_mu(self, p_mm: FloatArray, heading: FloatArray) -> FloatArray:
        rb = self.world.robot
        if rb.kind == "bead":
            mu = self.s.robot_mu_per_mm if self.s.robot_mu_per_mm is not None else 2.0
            return mu * self._sphere_chord(p_mm, rb.radius_mm)
        # Helix: a filament of radius a on a helix of radius R, pitch P, length L, along the heading.
        mu = self.s.robot_mu_per_mm if self.s.robot_mu_per_mm is not None else 0.35
        R = rb.radius_mm * 0.75
        a = rb.radius_mm * 0.25
        L, P = rb.length_mm, max(rb.pitch_mm, 0.5)
        h = np.asarray(heading, float)
        h = h / (np.linalg.norm(h) + 1e-12)
        e1 = np.cross(h, [0.0, 0.0, 1.0])
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.array([1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(h, e1)
        n = max(64, int(L / 0.05))
        s = np.linspace(-L / 2, L / 2, n)
        th = 2 * math.pi * s / P
        pts = p_mm + np.outer(s, h) + R * (np.outer(np.cos(th), e1) + np.outer(np.sin(th), e2))
        out = np.zeros(self._xy.shape[:2])
        px = 1.0 / self.world.imaging.pixel_size_mm
        rad = int(math.ceil((R + a + L / 2) * px)) + 3
        cu, cv_ = self.cal.twin_to_image(p_mm[None])[0]
        u0, v0 = max(0, int(cu) - rad), max(0, int(cv_) - rad)
        u1, v1 = min(self.size[0], int(cu) + rad + 1), min(self.size[1], int(cv_) + rad + 1)
        if u0 >= u1 or v0 >= v1:
            return out
        sub = self._xy[v0:v1, u0:u1]
        acc = np.zeros(sub.shape[:2])
        for q in pts[:: max(1, n // 200)]:
            d2 = (sub[..., 0] - q[0]) ** 2 + (sub[..., 1] - q[1]) ** 2
            acc = np.maximum(acc, 2.0 * np.sqrt(np.maximum(a * a - d2, 0.0)))
        # Front and back turns overlap in projection: about twice the single-filament chord.
        out[v0:v1, u0:u1] = mu * acc * 2.0
        return out

    def _magnet_mu(self, magnet_mm: FloatArray) -> FloatArray:
        m = self.world.magnet
        d2 = (self._xy[..., 0] - magnet_mm[0]) ** 2 + (self._xy[..., 1] - magnet_mm[1]) ** 2
        r = 0.5 * m.diameter_mm
        return 5.0 * np.clip((r - np.sqrt(d2)) / 2.0, 0.0, 1.0) * 10.0  # steel/NdFeB: opaque, soft edge

    def render(
        self,
        t_s: float,
        index: int,
        robot_mm: FloatArray | None,
        heading: FloatArray,
        magnet_mm: FloatArray | None = None,
    ) -> Frame:
        """The frame at ``t_s``: a new pulse every 1/pps, the last image held in between."""
        pps = self.s.pps or self.world.imaging.pulse_rate_pps
        pulse = int(math.floor(t_s * pps + 1e-9))
        truth = None if robot_mm is None else self.cal.twin_to_image(np.asarray(robot_mm)[None])[0]
        if self._last is not None and pulse == self._pulse:
            return Frame(self._last.image, t_s, index, pulse, self._last.truth_center_px)
        mu = self._static_mu.copy()
        if robot_mm is not None:
            mu += self._robot_mu(np.asarray(robot_mm, float), heading)
        occluder = None
        if magnet_mm is not None:
            occluder = self._magnet_mu(np.asarray(magnet_mm, float))
            mu += occluder
        intensity = np.exp(-mu) * self._vignette
        if self.s.abc:
            # Brightness control keeps the mean of the open field constant: an occluder raises the gain.
            open_field = intensity if occluder is None else intensity[occluder < 1e-3]
            intensity = intensity * (0.6 / max(float(np.mean(open_field)), 1e-6))
        counts = self.rng.poisson(np.clip(intensity, 0, 10) * self.s.dose_photons_per_px)
        img = counts / self.s.dose_photons_per_px
        if self.s.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.s.blur_sigma_px)
        if self.s.mode == "ds":
            lg = np.log(np.maximum(img, 1e-3))
            if self._mask_log is None:
                self._mask_log = lg
            disp = np.clip(0.5 + 2.0 * (lg - self._mask_log), 0, 1)
        else:
            disp = np.clip(img, 0, 1) ** self.s.display_gamma
        out = np.round(disp * 255).astype(np.uint8)
        frame = Frame(out, t_s, index, pulse, truth)
        self._pulse = pulse
        self._last = frame
        return frame
