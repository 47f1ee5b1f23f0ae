"""Frame -> detection -> twin position -> track: the perception stage as one thin class.

Search strategy: while the tracker holds the robot, the detector looks only at a window
around the tracker's prediction, at full resolution (about 1 ms for the learned net). When
the track is lost (or at the start), it searches the whole frame at reduced resolution to
acquire, then refines in a full-resolution window around the coarse hit. A held frame (the
C-arm repeats the last pulse between pulses) is recognised from its content and adds no
evidence: the previous detection is reused and the tracker only predicts.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from autonav.errors import SettingsError, TrackingError
from autonav.messages import Detection, Estimate, Frame
from autonav.perception.calibrate import Calibration
from autonav.perception.carm import Projection
from autonav.perception.detect import Detector
from autonav.perception.magnification import FusedDepth, MagnificationCue, MagnificationSettings, shadow_size_px
from autonav.perception.track import ConstantDepth, DepthModel, Tracker, TrackerSettings
from autonav.world import World

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SearchSettings:
    """Settings of the search.

    Attributes
    ----------
    acquire_scale : float
        Resampling of the full frame while acquiring (0 < s <= 4).
    window_scale : float
        Resampling of the tracking window (1: full resolution; > 1 enlarges a robot smaller
        than the detector was trained on).
    window_px : int
        Minimum side of the tracking window, px (full resolution).
    sigma_window : float
        The window also spans this many standard deviations of the predicted position.
    """

    acquire_scale: float = 0.5
    window_scale: float = 1.0
    window_px: int = 96
    sigma_window: float = 4.0

    def __post_init__(self) -> None:
        if not (0.0 < self.acquire_scale <= 4.0) or not (0.0 < self.window_scale <= 4.0):
            raise SettingsError("acquire_scale and window_scale must be in (0, 4]")
        if self.window_px < 16 or self.sigma_window <= 0:
            raise SettingsError("window_px >= 16 and sigma_window > 0 required")


@dataclass(frozen=True)
class Localization:
    """What perception says about one frame.

    Attributes
    ----------
    detection : Detection
        Image-space answer (px).
    measurement_mm : (3,) float or None
        The detection mapped into the twin frame, mm; z is NaN (a single plane does not see depth).
    estimate : Estimate
        The tracker's estimate after this frame (twin frame, mm).
    mode : str
        "window", "acquire" or "held".
    held : bool
        The frame repeated the previous pulse.
    detect_ms, track_ms : float
        Wall time of detection (+ calibration) and of tracking, ms.
    """

    detection: Detection
    measurement_mm: FloatArray | None
    estimate: Estimate
    mode: str
    held: bool
    detect_ms: float
    track_ms: float


class FrameLocalizer(Protocol):
    """The perception stage as the navigator uses it: one frame in, its :class:`Localization` out."""

    @property
    def tracker(self) -> Tracker: ...

    def step(self, frame: Frame) -> Localization: ...


def _erase(image: NDArray[np.uint8], d: Detection) -> NDArray[np.uint8]:
    """A copy of ``image`` with the detection's box (grown by half) filled with the surrounding median."""
    if d.center_px is None:
        return np.array(image, copy=True)  # nothing detected: nothing to erase
    out = np.array(image, copy=True)
    if d.bbox_px is not None:
        x0, y0, x1, y1 = d.bbox_px
        r = max(x1 - x0, y1 - y0) * 0.75 + 4
    else:
        r = 12.0
    cx, cy = float(d.center_px[0]), float(d.center_px[1])
    h, w = out.shape
    a0, a1 = max(0, int(cy - r)), min(h, int(cy + r) + 1)
    b0, b1 = max(0, int(cx - r)), min(w, int(cx + r) + 1)
    ring = out[max(0, a0 - 4) : min(h, a1 + 4), max(0, b0 - 4) : min(w, b1 + 4)]
    out[a0:a1, b0:b1] = np.uint8(np.median(ring))
    return out


def lumen_footprint(world: World, calibration: Calibration, margin_mm: float = 1.5) -> NDArray[np.bool_]:
    """(h, w) bool: image pixels whose twin x-y lies over the lumen (grown by ``margin_mm``)."""
    import cv2

    geo = world.geometry
    col: NDArray[np.bool_] = np.asarray(np.asarray(geo.mask).any(axis=2), dtype=bool)  # the lumen along the beam
    grow = int(math.ceil(margin_mm / geo.pitch_mm))
    if grow > 0:
        kernel = np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)
        col = np.asarray(cv2.dilate(col.astype(np.uint8), kernel) > 0, dtype=bool)
    w, h = world.imaging.image_size_px
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    xy = calibration.image_to_twin(np.column_stack([uu.ravel(), vv.ravel()]))
    i = np.floor((xy[:, 0] - geo.origin_mm[0]) / geo.pitch_mm).astype(int)
    j = np.floor((xy[:, 1] - geo.origin_mm[1]) / geo.pitch_mm).astype(int)
    ok = (i >= 0) & (i < col.shape[0]) & (j >= 0) & (j < col.shape[1])
    out = np.zeros(len(xy), bool)
    out[ok] = col[i[ok], j[ok]]
    return out.reshape(h, w)


def frame_key(image: NDArray[np.uint8]) -> bytes:
    """A cheap content key of a frame (a strided sample: quantum noise differs between pulses)."""
    return hashlib.blake2b(np.ascontiguousarray(image[::3, ::3]).tobytes(), digest_size=8).digest()


class Localizer:
    """Detector + calibration + tracker, with the acquisition / window search."""

    def __init__(
        self,
        detector: Detector,
        calibration: Calibration,
        tracker: Tracker | None = None,
        settings: SearchSettings | None = None,
        footprint: NDArray[np.bool_] | None = None,
        projection: Projection | None = None,
        magnification: MagnificationCue | None = None,
    ) -> None:
        self.detector = detector
        self.cal = calibration
        # A cone-beam C-arm: a detection is a ray, met with the depth model (ray_point).
        self.projection = projection
        # Depth from the robot's apparent size (cone beam only), fed to a FusedDepth tracker depth.
        self.magnification = magnification
        self.tracker = tracker or Tracker()
        self.s = settings or SearchSettings()
        self.footprint = footprint
        self.rejected_outside = 0
        if footprint is not None and hasattr(detector, "allowed"):
            detector.allowed = footprint  # the learned net looks for its peak over the lumen only
        self._last_key: bytes | None = None
        self._last_det = Detection(None, None, 0.0, detector.name)

    def _window(self, center_px: FloatArray, sigma_px: float, shape: tuple[int, int]) -> tuple[int, int, int, int]:
        half = max(self.s.window_px / 2.0, self.s.sigma_window * sigma_px + 16.0)
        half = min(half, 0.5 * max(shape))
        cx, cy = float(center_px[0]), float(center_px[1])
        return (int(cx - half), int(cy - half), int(math.ceil(cx + half)) + 1, int(math.ceil(cy + half)) + 1)

    def _inside(self, d: Detection) -> bool:
        """The robot is always in the lumen: a detection outside its image footprint is something else."""
        if self.footprint is None or d.center_px is None:
            return True
        h, w = self.footprint.shape
        u, v = int(round(float(d.center_px[0]))), int(round(float(d.center_px[1])))
        return bool(0 <= u < w and 0 <= v < h and self.footprint[v, u])

    def detect(self, image: NDArray[np.uint8], t_s: float) -> tuple[Detection, str]:
        """Window search around the track's prediction, or acquisition over the whole frame.

        The robot is always over the lumen: a detector with an ``allowed`` mask (the learned
        one) looks for its peak there only; for any other, a detection off the lumen's
        footprint (a fiducial, a clip) is erased from a copy of the frame and the search
        repeated, up to three times.
        """
        work = image
        for _ in range(4):
            d, mode = self._detect_once(work, t_s)
            if d.center_px is None or self._inside(d):
                return d, mode
            self.rejected_outside += 1
            work = _erase(work, d)
        return Detection(None, None, 0.0, self.detector.name), mode

    def _detect_once(self, image: NDArray[np.uint8], t_s: float) -> tuple[Detection, str]:
        pred = self.tracker.current(t_s)
        if pred.valid:
            # Predict to this frame's time for the window centre.
            dt = max(0.0, t_s - pred.time_s)
            p = pred.position_mm + pred.velocity_mm_s * dt
            c = (
                self.cal.twin_to_image(p[None, :2])[0]
                if self.projection is None
                else self.projection.project(p[None])[0]
            )
            sig_mm = math.sqrt(max(float(np.trace(pred.covariance_mm2[:2, :2])), 0.0))
            roi = self._window(c, sig_mm * self.cal.px_per_mm, image.shape)
            d = self.detector(image, roi, self.s.window_scale)
            if d.found:
                return d, "window"
        coarse = self.detector(image, None, self.s.acquire_scale)
        if not coarse.found or coarse.center_px is None:
            return coarse, "acquire"
        if self.s.acquire_scale < self.s.window_scale:
            fine = self.detector(image, self._window(coarse.center_px, 0.0, image.shape), self.s.window_scale)
            if fine.found:
                return fine, "acquire"
        return coarse, "acquire"

    def step(self, frame: Frame) -> Localization:
        """Process one frame."""
        t0 = time.perf_counter()
        key = frame_key(frame.image)
        held = key == self._last_key
        if held:
            det, mode = self._last_det, "held"
        else:
            det, mode = self.detect(frame.image, frame.time_s)
        meas = None
        depth = self.tracker.depth
        if isinstance(depth, FusedDepth):
            depth.now(frame.time_s)
        if det.center_px is not None:
            if self.projection is not None:
                meas = ray_point(self.projection, det.center_px, self.tracker.depth, self.tracker.current(frame.time_s))
            else:
                xy = self.cal.image_to_twin(det.center_px[None])[0]
                meas = np.array([xy[0], xy[1], np.nan])
            if self.magnification is not None and meas is not None and not held:
                self._magnify(frame, det.center_px, meas)
        t1 = time.perf_counter()
        est = self.tracker.update(frame.time_s, meas, frame_id=key)
        t2 = time.perf_counter()
        self._last_key, self._last_det = key, det
        return Localization(det, meas, est, mode, held, 1e3 * (t1 - t0), 1e3 * (t2 - t1))

    def _magnify(self, frame: Frame, center_px: FloatArray, point_mm: FloatArray) -> None:
        """The robot's size in this frame: calibrates the cue, and gives the tracker's depth its depth."""
        cue = self.magnification
        if cue is None:
            return
        size = shadow_size_px(frame.image, center_px, cue.s.half_window_px)
        if size is None:
            return
        depth = self.tracker.depth
        prior = depth.prior if isinstance(depth, FusedDepth) else depth
        _, sigma = prior(float(point_mm[0]), float(point_mm[1]), 0.0)
        got = cue.observe(size, point_mm, sigma)
        if got is not None and isinstance(depth, FusedDepth):
            z, sz = cue.z_on_ray(got[0], got[1], center_px)
            depth.observe(frame.time_s, z, sz)


def ray_point(
    projection: Projection, center_px: FloatArray, depth: DepthModel, prior: Estimate | None = None, iterations: int = 4
) -> FloatArray:
    """Where the ray behind a pixel meets the depth model: (3,) mm, twin frame.

    Under a cone beam the twin x-y of a detection depends on its depth (off the central ray a
    depth error moves it sideways by about the error times the ray's slope, 0.03-0.1 in an
    antero-posterior view, 0.5 at LAO 25). Starting at the prior's depth (the twin's z = 0
    without one), the point on the ray at depth z and the depth model's z there are iterated to
    their fixed point. Each step shrinks the error by the ray's slope times the slope of the
    surface the depth model puts the robot on (a floor: nearly level), so a few steps settle it
    (tests/sim/test_xray_cone.py: within 0.02 mm at LAO 25, cranial 10).
    """
    src, dirs = projection.rays(np.asarray(center_px, float)[None])
    d = dirs[0]
    if abs(float(d[2])) < 1e-6:
        raise TrackingError("the ray behind the detection runs along the twin's x-y plane: no depth fixes it")
    ok = prior is not None and prior.valid and math.isfinite(float(prior.position_mm[2]))
    # Without a track the iteration starts in the twin's z = 0 plane and takes two steps more.
    z = float(prior.position_mm[2]) if ok and prior is not None else 0.0
    p = src + d * ((z - src[2]) / d[2])
    for _ in range(iterations + (0 if ok else 2)):
        z = float(depth(float(p[0]), float(p[1]), 0.0)[0])
        p = src + d * ((z - src[2]) / d[2])
    return np.asarray(p, float)


def projected_footprint(world: World, projection: Projection, margin_mm: float = 1.5) -> NDArray[np.bool_]:
    """(h, w) bool: pixels whose ray crosses the lumen (grown by ``margin_mm``), under a cone beam."""
    import cv2

    geo = world.geometry
    mask = np.asarray(geo.mask)
    idx = np.argwhere(mask)
    w, h = world.imaging.image_size_px
    out = np.zeros((h, w), np.uint8)
    if len(idx):
        pts = geo.origin_mm + (idx + 0.5) * geo.pitch_mm
        uv = np.round(projection.project(pts)).astype(np.int64)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        out[uv[ok, 1], uv[ok, 0]] = 1
        ppm = float(projection.px_per_mm(pts.mean(axis=0)[None])[0])
        grow = int(math.ceil((margin_mm + geo.pitch_mm) * ppm))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
        return np.asarray(cv2.dilate(out, kernel) > 0, dtype=bool)
    return np.asarray(out > 0, dtype=bool)


def robot_extent_px(world: World, calibration: Calibration) -> float:
    """The robot's largest projected size in the image, px."""
    rb = world.robot
    size_mm = max(rb.diameter_mm, rb.length_mm if rb.kind == "helix" else 0.0)
    return size_mm * calibration.px_per_mm


# A single plane's depth comes from a depth model along z (the lumen's floor under the robot):
# the ray meets it at a point only while the beam is within 60 degrees of vertical.
MIN_BEAM_Z = 0.5

BEAD_PX = 21.0  # the learned net's bead size (experiments/detector_data.py: 16.5-28 px)
HELIX_MAX_DIAMETER_PX = 12.0
HELIX_MIN_DIAMETER_PX = 5.0  # the net's helices were 3.5-12 px across; below 5 it misses most
HELIX_SMALL_TARGET_PX = 7.0


def detector_scale(world: World, calibration: Calibration) -> float:
    """Resampling that shows the robot at the size the learned net was trained on.

    A bead is shown about 21 px across, so that a fiducial (a smaller opaque disc) is never
    mistaken for it (<= 1); a helix at full resolution unless it is wider than 12 px, or
    narrower than 5 px: then enlarged (at most twice) to 7 px, the middle of the net's
    training sizes (a 1 mm helix at 0.27 mm per pixel is 3.7 px across).
    """
    rb = world.robot
    d_px = rb.diameter_mm * calibration.px_per_mm
    if rb.kind == "bead":
        return float(max(0.25, min(1.0, BEAD_PX / d_px)))
    if d_px < HELIX_MIN_DIAMETER_PX:
        return float(min(2.0, HELIX_SMALL_TARGET_PX / d_px))
    return float(max(0.25, min(1.0, HELIX_MAX_DIAMETER_PX / d_px)))


def make_detector(world: World, calibration: Calibration, kind: str = "learned", invert: bool = False) -> Detector:
    """A detector sized for the world's robot: "learned" (ONNX net) or "classical"."""
    from autonav.perception.detect import ClassicalDetector, ClassicalSettings
    from autonav.perception.learned import LearnedDetector, LearnedSettings, default_model_path

    ext = robot_extent_px(world, calibration)
    if kind == "learned":
        # A helix is thin and low in contrast: averaging the net's answers on the window and on
        # a 64 px crop around it turned by 180 degrees cancels much of its orientation-dependent
        # error (held-out median 0.31 -> 0.28 px in DS, bench_perception.py) for one more
        # small net run (about 0.5 ms). A bead is accurate in one view.
        views, view_px = (2, 64) if world.robot.kind == "helix" else (1, 0)
        return LearnedDetector(
            LearnedSettings(
                model_path=default_model_path(world.robot.kind),
                invert=invert,
                extent_px=0.5 * ext,
                scale=detector_scale(world, calibration),
                views=views,
                view_px=view_px,
            )
        )
    if kind == "classical":
        r = world.robot.radius_mm * calibration.px_per_mm
        return ClassicalDetector(
            ClassicalSettings(robot_radius_px=r, background_sigma_px=max(4 * r, r + 2), invert=invert)
        )
    raise SettingsError(f"unknown detector {kind!r} (learned, classical)")


def start_depth(world: World) -> ConstantDepth:
    """The default depth prior: the start's depth, known to a sixth of the lumen's depth extent (mm)."""
    lo, hi = world.lumen.mesh.bounds
    return ConstantDepth(float(world.start.position_mm[2]), max(float(hi[2] - lo[2]) / 6.0, 0.1))


def make_localizer(
    world: World,
    calibration: Calibration,
    detector: str | Detector = "learned",
    invert: bool = False,
    tracker: Tracker | None = None,
    use_footprint: bool = True,
    depth: DepthModel | None = None,
    projection: Projection | None = None,
    magnification: bool = False,
) -> Localizer:
    """The perception stage for a world: detector, search sized to its robot, tracker.

    The learned detector sees every image resampled by :func:`detector_scale` (the net's
    training size); acquisition searches the whole frame at that resolution, or at half
    resolution for the classical detector, and tracking searches a window around the
    prediction. With ``use_footprint`` detections outside the lumen's image footprint are
    refused (the robot cannot be there). ``depth`` gives the tracker's z (default: the
    start's depth, known to a sixth of the lumen's depth extent). ``projection``: a cone-beam
    C-arm's calibrated projection; each detection's ray is then met with the depth model
    (:func:`ray_point`) and the footprint is the lumen's projection; with ``magnification``
    the robot's apparent size gives a second depth (:class:`MagnificationCue`), weighed with
    the depth prior's by their variances (:class:`FusedDepth`).
    """
    if projection is not None and abs(float(projection.beam[2])) < MIN_BEAM_Z:
        tilt = math.degrees(math.acos(min(1.0, abs(float(projection.beam[2])))))
        raise SettingsError(
            f"the C-arm's beam is {tilt:.0f} degrees from the twin's vertical: a detection's depth is taken along z, "
            f"which needs the beam within {math.degrees(math.acos(MIN_BEAM_Z)):.0f} degrees of it"
        )
    det = make_detector(world, calibration, detector, invert) if isinstance(detector, str) else detector
    ext = robot_extent_px(world, calibration)
    scale = detector_scale(world, calibration) if det.name == "learned" else 0.5
    # The tracking window (full-resolution px) holds the robot with a margin; a helix's window
    # is smaller, as its detector looks at it twice (each view is one net run).
    win = (
        int(max(64, 2 * ext + 24))
        if world.robot.kind == "helix" and det.name == "learned"
        else int(max(64, 3 * ext + 32))
    )
    cue = None
    if magnification and projection is not None:
        cue = MagnificationCue(projection, MagnificationSettings(half_window_px=int(math.ceil(0.75 * ext)) + 6))
    if tracker is None:
        if depth is None:
            depth = start_depth(world)
        if cue is not None:
            depth = FusedDepth(depth)
        # Measurement noise from the detector's accuracy: about half a pixel.
        tracker = Tracker(TrackerSettings(measurement_sigma_mm=max(0.02, 0.5 / calibration.px_per_mm)), depth)
    return Localizer(
        det,
        calibration,
        tracker,
        SearchSettings(acquire_scale=scale, window_scale=scale if det.name == "learned" else 1.0, window_px=win),
        footprint=(
            None
            if not use_footprint
            else lumen_footprint(world, calibration)
            if projection is None
            else projected_footprint(world, projection)
        ),
        projection=projection,
        magnification=cue,
    )
