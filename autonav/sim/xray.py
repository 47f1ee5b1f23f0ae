"""Synthetic fluoroscopy: the simulator's camera (parallel projection along -z, or a cone beam).

A world with ``[imaging.carm]`` is imaged by a cone-beam C-arm
(:func:`autonav.perception.carm.world_carm`): every pixel has its own ray from the source,
the block's and the lumen's path lengths are marched along it, and the robot, fiducials, clips
and magnet attenuate each ray by their chord across it, so that objects nearer the source
image larger and off-axis depth moves them in the image.

Beer-Lambert attenuation through the phantom block, the fluid-filled lumen (almost the same
attenuation, so nearly invisible), the robot (an opaque bead, or a helix at partial contrast
with its pitch visible), X-ray-opaque fiducials and the magnet when it enters the field (an
occluder, with the automatic brightness control's gain jump). Poisson quantum noise from the
dose per pulse, blur, vignetting and a display curve; cine or digital-subtraction mode; a
new image every 1/pps, held in between. Every frame carries its truth.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from autonav.errors import SettingsError
from autonav.messages import Frame
from autonav.perception.calibrate import Calibration
from autonav.perception.carm import Projection, world_carm
from autonav.world import World

FloatArray = NDArray[np.float64]
Windowed = tuple[tuple[slice, slice], FloatArray] | None


def _slab(src: FloatArray, dirs: FloatArray, lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Where rays ``src + t dirs`` (dirs (n, 3)) enter and leave the box [lo, hi]: (t_in, t_out), (n,) mm."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(dirs) > 1e-12, dirs, 1e-12)
    t0 = (lo[None, :] - src[None, :]) * inv
    t1 = (hi[None, :] - src[None, :]) * inv
    t_in = np.maximum(np.minimum(t0, t1).max(axis=1), 0.0)
    t_out = np.maximum(t0, t1).min(axis=1)
    return t_in, t_out


@dataclass(frozen=True)
class WebcamSettings:
    """A camera filming the C-arm's monitor (the seed's set-up): perspective, blur, 8-bit, JPEG.

    Attributes
    ----------
    tilt_deg : float
        Tilt of the camera against the monitor (a homography), degrees.
    blur_sigma_px : float
    jpeg_quality : int
        1-100; 0 for no JPEG.
    """

    tilt_deg: float = 6.0
    blur_sigma_px: float = 0.6
    jpeg_quality: int = 80

    def __post_init__(self) -> None:
        if not (0.0 <= self.tilt_deg <= 20.0) or self.blur_sigma_px < 0 or not (0 <= self.jpeg_quality <= 100):
            raise SettingsError("webcam: tilt_deg in [0, 20], blur_sigma_px >= 0, jpeg_quality in [0, 100]")

    def homography(self, size: tuple[int, int]) -> FloatArray:
        """Monitor px -> camera px: the monitor seen tilted about its vertical axis."""
        w, h = size
        k = math.tan(math.radians(self.tilt_deg))
        src = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float32)
        dst = np.array([[0, h * 0.5 * k], [w, 0], [w, h], [0, h * (1 - 0.5 * k)]], dtype=np.float32)
        return np.asarray(cv2.getPerspectiveTransform(src, dst), dtype=np.float64)


@dataclass(frozen=True)
class XRaySettings:
    """Imaging parameters (attenuation in 1/mm, dose in photons per pixel per pulse).

    ``robot_mu_per_mm`` is None for the robot's default: an opaque bead (NdFeB) or a helix
    of PDMS:NdFeB whose contrast is about 35 % at its filament.

    ``webcam``: film the monitor with a camera (:class:`WebcamSettings`); frames and their truth
    are then in the camera's pixels (calibrate with a 4-point homography).

    ``detector_gap_mm``: the flat-panel detector lies this far below the phantom block (tube
    above, detector under the table). A magnet under the detector, where the arm holds it in the
    closed loop, is outside the beam; one beside or above the phantom shadows the image.

    ``abc_anatomy_mean``: where the brightness control meters. None: the mean of the open field
    is kept at 0.6. A number: the mean over the phantom block is kept at it (the dose rises
    with the gain, as a C-arm raises mA for thicker anatomy): the lateral plane of a biplane
    system looks through the whole block's width and is metered on it.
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
    abc_anatomy_mean: float | None = None
    detector_gap_mm: float = 15.0
    webcam: WebcamSettings | None = None

    def __post_init__(self) -> None:
        if self.dose_photons_per_px <= 0 or self.blur_sigma_px < 0 or not (0 <= self.vignetting < 1):
            raise SettingsError("dose must be positive, blur >= 0, vignetting in [0, 1)")
        if self.mode not in ("cine", "ds"):
            raise SettingsError(f"mode must be 'cine' or 'ds', got {self.mode!r}")
        a = self.abc_anatomy_mean
        if a is not None and not (isinstance(a, (int, float)) and 0.0 < a <= 1.0):
            raise SettingsError(f"abc_anatomy_mean must be in (0, 1] or None, got {a!r}")


def plane_calibration(proj: Projection, z_mm: float, kind: str = "truth") -> Calibration:
    """The image <-> twin map of the plane ``z = z_mm`` under a cone-beam projection (a homography)."""
    P = np.asarray(proj.P_image_twin, float)
    H = np.column_stack([P[:, 0], P[:, 1], P[:, 2] * z_mm + P[:, 3]])
    return Calibration(H / H[2, 2], kind, proj.rms_px, 0.0)


def world_calibration(world: World) -> Calibration:
    """The true image <-> twin map of a world's imaging set-up.

    For a cone-beam C-arm: the map of the plane through the isocenter (exact there; other
    depths image larger or smaller and, off the central ray, elsewhere).
    """
    carm = world_carm(world)
    if carm is not None:
        return plane_calibration(carm.projection, float(carm.isocenter_mm[2]))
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
        carm = world_carm(world)
        self.carm = carm
        self.projection: Projection | None = None if carm is None else carm.projection
        lo, hi = world.lumen.mesh.bounds
        if self.projection is None:
            mu = self._static_mu_parallel(world)
        else:
            mu = self._static_mu_cone(world, self.projection)
        inside_block = mu > 0
        for f in world.fiducials:
            ch = self._sphere_chord(np.array(f.position_mm), 0.5 * f.diameter_mm)
            if ch is not None:
                mu[ch[0]] += self.s.fiducial_mu_per_mm * ch[1]
        self._detector_z_mm = float(lo[2]) - 10.0 - self.s.detector_gap_mm
        r = np.hypot(uu - w / 2, vv - h / 2) / math.hypot(w / 2, h / 2)
        self._vignette = 1.0 - self.s.vignetting * r**2
        self._static_I = (np.exp(-mu) * self._vignette).astype(np.float32)
        self._block = inside_block if bool(inside_block.any()) else np.ones_like(inside_block)
        self._gamma_lut = np.round((np.arange(4096) / 4095.0) ** self.s.display_gamma * 255).astype(np.uint8)
        self._mask_log: FloatArray | None = None
        self._pulse = -1
        self._last: Frame | None = None

    def _static_mu_parallel(self, world: World) -> FloatArray:
        """Attenuation (mu x path) of block and lumen per pixel, the parallel beam along -z."""
        w, h = self.size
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
        return np.asarray(
            np.where(
                inside_block, self.s.mu_block_per_mm * (block_t - lumen_t) + self.s.mu_fluid_per_mm * lumen_t, 0.0
            ),
            float,
        )

    def _static_mu_cone(self, world: World, proj: Projection) -> FloatArray:
        """Attenuation (mu x path) of block and lumen along each pixel's ray from the source.

        The block (the lumen's box grown by 15 mm in x-y and 10 mm in z, as the parallel
        camera's) is cut by each ray exactly; the lumen's path is marched through its voxel mask
        at half a voxel, only on rays that meet the lumen's box.
        """
        w, h = self.size
        src, dirs = proj.rays(self._uv.reshape(-1, 2))
        self._src = src
        self._dirs = dirs.reshape(h, w, 3)
        lo, hi = world.lumen.mesh.bounds
        blo = np.array([lo[0] - 15.0, lo[1] - 15.0, lo[2] - 10.0])
        bhi = np.array([hi[0] + 15.0, hi[1] + 15.0, hi[2] + 10.0])
        t_in, t_out = _slab(src, dirs, blo, bhi)
        block_t = np.maximum(t_out - t_in, 0.0)
        geo = world.geometry
        mask = np.asarray(geo.mask)
        pitch = float(geo.pitch_mm)
        l_in, l_out = _slab(
            src, dirs, np.asarray(geo.origin_mm, float), np.asarray(geo.origin_mm, float) + pitch * np.array(mask.shape)
        )
        hit = np.flatnonzero(l_out > l_in)
        lumen_t = np.zeros(len(dirs))
        step = 0.5 * pitch
        shape = np.array(mask.shape)
        for chunk in np.array_split(hit, max(1, len(hit) // 4096)):
            if len(chunk) == 0:
                continue
            n = int(np.ceil(float((l_out[chunk] - l_in[chunk]).max()) / step)) + 1
            t = l_in[chunk, None] + step * (np.arange(n)[None, :] + 0.5)
            valid = t < l_out[chunk, None]
            pts = src[None, None, :] + t[..., None] * dirs[chunk, None, :]
            ijk = np.floor((pts - geo.origin_mm) / pitch).astype(np.int64)
            ok = valid & np.all((ijk >= 0) & (ijk < shape), axis=-1)
            inside = np.zeros(ok.shape, bool)
            q = ijk[ok]
            inside[ok] = mask[q[:, 0], q[:, 1], q[:, 2]]
            lumen_t[chunk] = step * inside.sum(axis=1)
        lumen_t = np.minimum(lumen_t, block_t)
        mu = np.where(block_t > 0, self.s.mu_block_per_mm * (block_t - lumen_t) + self.s.mu_fluid_per_mm * lumen_t, 0.0)
        return np.asarray(mu.reshape(h, w), float)

    def project(self, points_mm: FloatArray) -> FloatArray:
        """Image pixels (n, 2) of twin points (n, 3) mm: the C-arm's projection, or the parallel camera's."""
        p = np.atleast_2d(np.asarray(points_mm, float))
        if self.projection is not None:
            return self.projection.project(p)
        return self.cal.twin_to_image(p[:, :2])

    def _px_per_mm(self, p_mm: FloatArray) -> float:
        if self.projection is not None:
            return float(self.projection.px_per_mm(np.asarray(p_mm, float)[None])[0])
        return self.cal.px_per_mm

    def _dist2(
        self, win: tuple[slice, slice], offset_px: FloatArray | None = None
    ) -> Callable[[FloatArray], FloatArray]:
        """Squared distance, mm^2, of a twin point from the ray of each pixel of ``win`` (shifted by ``offset_px``)."""
        if self.projection is None:
            sub = self._xy[win]
            if offset_px is not None:
                sub = sub + self.cal.T_twin_image[:2, :2] @ offset_px
            x, y = sub[..., 0], sub[..., 1]
            return lambda q: np.asarray((x - q[0]) ** 2 + (y - q[1]) ** 2, float)
        if offset_px is None:
            d = self._dirs[win]
        else:
            uv = self._uv[win] + offset_px
            _, dd = self.projection.rays(uv.reshape(-1, 2))
            d = dd.reshape(uv.shape[0], uv.shape[1], 3)
        src = self._src

        def f(q: FloatArray) -> FloatArray:
            r = np.asarray(q, float) - src
            along = d @ r
            return np.asarray(np.maximum(float(r @ r) - along * along, 0.0), float)

        return f

    def anatomy_mean(self) -> float:
        """The mean intensity over the phantom block of a frame without robot or magnet, after the brightness control."""
        static = self._static_I
        if not self.s.abc:
            return float(static[self._block].mean())
        if self.s.abc_anatomy_mean is not None:
            return float(self.s.abc_anatomy_mean)
        return float(static[self._block].mean()) * 0.6 / max(float(static.mean()), 1e-6)

    def reset(self, seed: int = 0) -> None:
        """Start a new clip: fresh noise from ``seed``, no held image, no subtraction mask
        (the static scene, the expensive part, is kept)."""
        self.rng = np.random.default_rng(seed)
        self._mask_log = None
        self._pulse = -1
        self._last = None

    # Each contributor returns its attenuation (mu * path length) on a window of the image only:
    # (rows, cols) slices and the values there, or None when it is outside the image.

    def _sphere_chord(self, c_mm: FloatArray, r_mm: float) -> Windowed:
        c_mm = np.asarray(c_mm, float)
        win = self._window(self.project(c_mm)[0], int(math.ceil(r_mm * self._px_per_mm(c_mm))) + 2)
        if win is None:
            return None
        d2 = self._dist2(win)(c_mm)
        return win, 2.0 * np.sqrt(np.maximum(r_mm * r_mm - d2, 0.0))

    def _robot_mu(self, p_mm: FloatArray, heading: FloatArray) -> Windowed:
        """The robot's attenuation, integrated over each pixel's area (2 x 2 sub-samples).

        Point sampling at pixel centres would alias a filament thinner than a pixel (the
        1.5 mm helix's filament is 0.75 px in radius), which no detector sees on a real panel.
        """
        one = self._robot_mu_point(p_mm, heading, np.zeros(2))
        if one is None:
            return None
        win = one[0]
        acc = np.zeros_like(one[1])
        for du, dv in ((-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)):
            sub = self._robot_mu_point(p_mm, heading, np.array([du, dv]), win)
            if sub is None:  # the window held the robot a moment ago: an internal inconsistency
                raise RuntimeError("X-ray render: sub-pixel robot sample fell outside its window")
            acc += np.exp(-sub[1])
        return win, -np.log(np.maximum(acc / 4.0, 1e-300))

    def _robot_mu_point(
        self, p_mm: FloatArray, heading: FloatArray, offset_px: FloatArray, win: tuple[slice, slice] | None = None
    ) -> Windowed:
        rb = self.world.robot
        ppm = self._px_per_mm(p_mm)
        if rb.kind == "bead":
            mu = self.s.robot_mu_per_mm if self.s.robot_mu_per_mm is not None else 2.0
            r_mm = rb.radius_mm
            if win is None:
                win = self._window(self.project(p_mm)[0], int(math.ceil(r_mm * ppm)) + 2)
                if win is None:
                    return None
            # Each ray (pixel centre shifted by offset_px) against the bead: its chord.
            d2 = self._dist2(win, offset_px)(np.asarray(p_mm, float))
            return win, mu * 2.0 * np.sqrt(np.maximum(r_mm * r_mm - d2, 0.0))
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
        if win is None:
            rad = int(math.ceil((R + a + L / 2) * ppm)) + 3
            win = self._window(self.project(p_mm)[0], rad)
            if win is None:
                return None
        dist2 = self._dist2(win, offset_px)
        acc = np.zeros((win[0].stop - win[0].start, win[1].stop - win[1].start))
        for q in pts[:: max(1, n // 200)]:
            d2 = dist2(q)
            acc = np.maximum(acc, 2.0 * np.sqrt(np.maximum(a * a - d2, 0.0)))
        # Front and back turns overlap in projection: about twice the single-filament chord.
        return win, mu * acc * 2.0

    def _clip_mu(self, c_mm: FloatArray) -> Windowed:
        # Axis-aligned in the twin: a 1.5 mm x 6 mm steel clip.
        c_mm = np.asarray(c_mm, float)
        if len(c_mm) == 2:
            z = 0.5 * float(sum(self.world.lumen.mesh.bounds[:, 2]))
            c_mm = np.array([c_mm[0], c_mm[1], z])
        win = self._window(self.project(c_mm)[0], int(4.0 * self._px_per_mm(c_mm)) + 2)
        if win is None:
            return None
        if self.projection is None:
            sub = self._xy[win]
        else:  # each ray where it passes the clip's depth
            d = self._dirs[win]
            t = (c_mm[2] - self._src[2]) / np.where(np.abs(d[..., 2]) > 1e-9, d[..., 2], 1e-9)
            sub = self._src[None, None, :2] + t[..., None] * d[..., :2]
        u = np.abs(sub[..., 0] - c_mm[0])
        v = np.abs(sub[..., 1] - c_mm[1])
        return win, 6.0 * np.clip(0.75 + 0.2 - u, 0, 1) * np.clip(3.0 + 0.2 - v, 0, 1)

    def in_beam(self, magnet_mm: FloatArray) -> bool:
        """Whether the magnet is between the tube and the detector (then it shadows the image)."""
        if self.projection is not None and self.carm is not None:
            # Between the source and the detector (which lies sid from the source along the beam).
            near = (
                float(self.projection.depth_mm(np.asarray(magnet_mm, float)[None])[0])
                - 0.5 * self.world.magnet.length_mm
            )
            return 0.0 < near < self.carm.sid_mm
        return float(magnet_mm[2]) + 0.5 * self.world.magnet.length_mm > self._detector_z_mm

    def _magnet_mu(self, magnet_mm: FloatArray) -> Windowed:
        if not self.in_beam(magnet_mm):
            return None
        r = 0.5 * self.world.magnet.diameter_mm
        m = np.asarray(magnet_mm, float)
        win = self._window(self.project(m)[0], int(math.ceil((r + 2.0) * self._px_per_mm(m))) + 2)
        if win is None:
            return None
        if self.projection is None:
            sub = self._xy[win]
            d = np.hypot(sub[..., 0] - m[0], sub[..., 1] - m[1])
        else:
            d = np.sqrt(self._dist2(win)(m))
        return win, 50.0 * np.clip((r - d) / 2.0, 0.0, 1.0)  # NdFeB: opaque, soft edge

    def _webcam(self, img: NDArray[np.uint8], truth: FloatArray | None) -> tuple[NDArray[np.uint8], FloatArray | None]:
        wc = self.s.webcam
        if wc is None:
            raise RuntimeError("webcam rendering called without webcam settings")
        H = wc.homography(self.size)
        out = cv2.warpPerspective(img, H, self.size, flags=cv2.INTER_LINEAR, borderValue=0)
        if wc.blur_sigma_px > 0:
            out = cv2.GaussianBlur(out, (0, 0), wc.blur_sigma_px)
        if wc.jpeg_quality > 0:
            ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(wc.jpeg_quality)])
            if ok:
                out = np.asarray(cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE), dtype=np.uint8)
        if truth is not None:
            q = H @ np.array([truth[0], truth[1], 1.0])
            truth = q[:2] / q[2]
        return np.asarray(out, dtype=np.uint8), truth

    def _window(self, c_px: FloatArray, rad: int) -> tuple[slice, slice] | None:
        w, h = self.size
        u0, u1 = max(0, int(c_px[0]) - rad), min(w, int(c_px[0]) + rad + 1)
        v0, v1 = max(0, int(c_px[1]) - rad), min(h, int(c_px[1]) + rad + 1)
        if u0 >= u1 or v0 >= v1:
            return None
        return slice(v0, v1), slice(u0, u1)

    @staticmethod
    def _attenuate(intensity: NDArray[np.float32], contrib: Windowed) -> None:
        """Multiply ``intensity`` by exp(-mu) over the contributor's window."""
        if contrib is not None:
            win, mu = contrib
            intensity[win] *= np.exp(-mu).astype(np.float32)

    def render(
        self,
        t_s: float,
        index: int,
        robot_mm: FloatArray | None,
        heading: FloatArray,
        magnet_mm: FloatArray | None = None,
        clutter_mm: FloatArray | None = None,
    ) -> Frame:
        """The frame at ``t_s``: a new pulse every 1/pps, the last image held in between.

        ``clutter_mm`` : (k, 2|3) float, mm, twin frame - surgical clips (opaque bars, 1.5 x 6 mm)
        that are not the robot, for fault injection.

        Quantum noise is Poisson; above 200 photons/px per pulse it is drawn from the normal
        approximation (mean and variance lambda), which is indistinguishable there and 4x faster.
        """
        pps = self.s.pps or self.world.imaging.pulse_rate_pps
        pulse = int(math.floor(t_s * pps + 1e-9))
        truth = None if robot_mm is None else self.project(np.asarray(robot_mm, float))[0]
        if self._last is not None and pulse == self._pulse:
            return Frame(self._last.image, t_s, index, pulse, self._last.truth_center_px)
        intensity = self._static_I.copy()
        if robot_mm is not None:
            self._attenuate(intensity, self._robot_mu(np.asarray(robot_mm, float), heading))
        if clutter_mm is not None:
            for c in np.atleast_2d(np.asarray(clutter_mm, float)):
                self._attenuate(intensity, self._clip_mu(c))
        occluder = None if magnet_mm is None else self._magnet_mu(np.asarray(magnet_mm, float))
        self._attenuate(intensity, occluder)
        if self.s.abc and self.s.abc_anatomy_mean is not None:
            intensity *= np.float32(self.s.abc_anatomy_mean / max(float(intensity[self._block].mean()), 1e-6))
        elif self.s.abc:
            # Brightness control keeps the mean of the open field constant: an occluder raises the gain.
            total, n = float(intensity.sum(dtype=np.float64)), intensity.size
            if occluder is not None:
                owin, omu = occluder
                shadow = omu >= 1e-3
                total -= float(intensity[owin][shadow].sum(dtype=np.float64))
                n -= int(shadow.sum())
            intensity *= np.float32(0.6 / max(total / max(n, 1), 1e-6))
        dose = self.s.dose_photons_per_px
        lam = np.clip(intensity, 0, 10) * np.float32(dose)
        if dose >= 200.0:
            noise = self.rng.standard_normal(lam.shape, dtype=np.float32)
            img = (lam + np.sqrt(lam) * noise) * np.float32(1.0 / dose)
        else:
            img = (self.rng.poisson(lam) * (1.0 / dose)).astype(np.float32)
        if self.s.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.s.blur_sigma_px)
        if self.s.mode == "ds":
            lg = np.log(np.maximum(img, np.float32(1e-3)))
            if self._mask_log is None:
                self._mask_log = lg
            disp = np.clip(0.5 + 2.0 * (lg - self._mask_log), 0, 1)
            out = np.round(disp * 255).astype(np.uint8)
        else:
            idx = np.clip(img * np.float32(4095.0), 0, 4095).astype(np.uint16)
            out = self._gamma_lut[idx]
        if self.s.webcam is not None:
            out, truth = self._webcam(out, truth)
        frame = Frame(out, t_s, index, pulse, truth)
        self._pulse = pulse
        self._last = frame
        return frame
