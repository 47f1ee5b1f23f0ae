"""Cone-beam C-arm geometry: a 3x4 projection from the twin into the image, rays back, and its calibration.

A C-arm's X-rays leave a point source and land on a flat detector ``sid_mm`` away; the
patient (the twin) lies about ``sod_mm`` from the source, around the isocenter, so it is
magnified by ``sid / depth`` (depth: distance from the source along the central ray). The
projection is a pinhole camera, ``uv ~ K [R | -R s] [x; 1]``:

- :class:`CArm` is the physical set-up (distances, angles, detector) and gives its
  :class:`Projection`;
- :class:`Projection` projects twin points (mm) into pixels, gives the ray (source and unit
  direction, twin frame) behind a pixel, and the magnification at a point;
- :func:`fit_dlt` calibrates a projection from fiducials at different depths (11 parameters,
  six points or more, not all in one plane); :func:`fit_pose` calibrates the C-arm's pose
  when its intrinsics (``sid_mm``, detector pixel, principal point) are known (four points or
  more, OpenCV's ``solvePnP``); :func:`decompose` splits a projection into K, R and the source.

Frames: at ``lao_deg = cranial_deg = 0`` the source is above the isocenter (+z), the central
ray runs along -z, image u along +x and image v along -y (the simulator's parallel camera, as
:func:`autonav.sim.xray.world_calibration`, is this C-arm's limit of an infinitely distant
source). ``lao_deg`` turns the C-arm about the twin's y axis (the long axis of the worlds'
phantoms; positive moves the source towards +x) and ``cranial_deg`` then about the x axis
(positive moves it towards +y). Units: mm in the twin, px in the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from autonav.errors import CalibrationError, SettingsError

if TYPE_CHECKING:
    from autonav.world import World

FloatArray = NDArray[np.float64]


def _rot_y(deg: float) -> FloatArray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_x(deg: float) -> FloatArray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass(frozen=True)
class Projection:
    """A pinhole projection from the twin (mm) into the image (px): ``uv ~ P_image_twin @ [x, y, z, 1]``.

    Attributes
    ----------
    P_image_twin : (3, 4) float
        The projection matrix (scale free; stored with ``P[2, :3]`` of unit length and the
        twin in front of the source at positive depth).
    rms_px : float
        Reprojection error of the fiducials it was fitted to, px (0 for a nominal one).
    """

    P_image_twin: FloatArray
    rms_px: float = 0.0
    _Minv: FloatArray = field(init=False, repr=False, compare=False)
    _source: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        P = np.asarray(self.P_image_twin, float)
        if P.shape != (3, 4) or not np.all(np.isfinite(P)):
            raise CalibrationError("P_image_twin must be a finite 3 x 4 matrix")
        M = P[:, :3]
        if not float(np.abs(M).max()) > 0 or np.linalg.cond(M) > 1e12:
            raise CalibrationError("P_image_twin is degenerate: its left 3 x 3 block is singular")
        P = P / float(np.linalg.norm(P[2, :3]))
        Minv = np.linalg.inv(P[:, :3])
        source = -Minv @ P[:, 3]
        object.__setattr__(self, "P_image_twin", P)
        object.__setattr__(self, "_Minv", Minv)
        object.__setattr__(self, "_source", source)

    @property
    def source_mm(self) -> FloatArray:
        """The X-ray source (the projection's centre), (3,) mm, twin frame."""
        return self._source.copy()

    @property
    def beam(self) -> FloatArray:
        """Unit direction of the central ray, source to detector, twin frame."""
        return np.asarray(self.P_image_twin[2, :3], float).copy()

    def depth_mm(self, points_mm: FloatArray) -> FloatArray:
        """Distance of points (n, 3) from the source along the central ray, (n,) mm (signed: ahead > 0)."""
        p = np.atleast_2d(np.asarray(points_mm, float))
        return np.asarray((p - self._source) @ self.beam, float)

    def project(self, points_mm: FloatArray) -> FloatArray:
        """Pixels (n, 2) of twin points (n, 3) mm; points behind the source are refused."""
        p = np.atleast_2d(np.asarray(points_mm, float))
        h = p @ self.P_image_twin[:, :3].T + self.P_image_twin[:, 3]
        if np.any(h[:, 2] <= 0):
            raise CalibrationError("a point lies behind the X-ray source: it has no image")
        return np.asarray(h[:, :2] / h[:, 2:3], float)

    def rays(self, uv_px: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The rays behind pixels (n, 2): the source (3,) mm and unit directions (n, 3), twin frame."""
        uv = np.atleast_2d(np.asarray(uv_px, float))
        h = np.column_stack([uv, np.ones(len(uv))])
        d = h @ self._Minv.T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return self.source_mm, np.asarray(d, float)

    def magnification(self, points_mm: FloatArray, sid_mm: float) -> FloatArray:
        """Geometric magnification at points (n, 3): ``sid / depth``."""
        return np.asarray(sid_mm / self.depth_mm(points_mm), float)

    def px_per_mm(self, points_mm: FloatArray) -> FloatArray:
        """Image pixels per mm of twin at points (n, 3), for a small object facing the source, (n,)."""
        f = float(np.linalg.norm(self.P_image_twin[0, :3] - self.P_image_twin[0, :3] @ self.beam * self.beam))
        return np.asarray(f / self.depth_mm(points_mm), float)


@dataclass(frozen=True)
class CArm:
    """A C-arm's geometry; :attr:`projection` is its 3 x 4 projection.

    Attributes
    ----------
    sid_mm : float
        Source to image (detector) distance, mm (typically 900-1200).
    sod_mm : float
        Source to isocenter (object) distance, mm, less than ``sid_mm``.
    isocenter_mm : (3,) float
        The point the C-arm turns about, mm, twin frame.
    lao_deg, cranial_deg : float
        Angles of the C-arm (see the module docstring), degrees, within +-120 and +-60.
    detector_pixel_mm : float
        Pixel pitch of the detector, mm.
    image_size_px : (2,) int
        Width and height, px.
    principal_point_px : (2,) float or None
        Where the central ray meets the image, px (the image's centre when None).
    image_rotation_deg : float
        The image turned about the central ray, degrees (a world's ``imaging.rotation_deg``:
        positive turns the twin's x axis from image +u towards image -v).
    """

    sid_mm: float = 1000.0
    sod_mm: float = 750.0
    isocenter_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lao_deg: float = 0.0
    cranial_deg: float = 0.0
    detector_pixel_mm: float = 0.3
    image_size_px: tuple[int, int] = (640, 480)
    principal_point_px: tuple[float, float] | None = None
    image_rotation_deg: float = 0.0

    def __post_init__(self) -> None:
        nums = (
            self.sid_mm,
            self.sod_mm,
            self.lao_deg,
            self.cranial_deg,
            self.detector_pixel_mm,
            self.image_rotation_deg,
            *self.isocenter_mm,
        )
        if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in nums) or len(self.isocenter_mm) != 3:
            raise SettingsError("C-arm: distances, angles, pixel and isocenter must be finite numbers")
        if not (0 < self.sod_mm < self.sid_mm <= 1e7):
            raise SettingsError(f"C-arm: need 0 < sod_mm < sid_mm, got sod {self.sod_mm}, sid {self.sid_mm}")
        if not (abs(self.lao_deg) <= 120 and abs(self.cranial_deg) <= 60):
            raise SettingsError("C-arm: lao_deg within +-120 and cranial_deg within +-60 degrees")
        if not (0 < self.detector_pixel_mm <= 10):
            raise SettingsError(f"C-arm: detector_pixel_mm must be in (0, 10], got {self.detector_pixel_mm}")
        w, h = self.image_size_px
        if not (isinstance(w, int) and isinstance(h, int) and 16 <= w <= 8192 and 16 <= h <= 8192):
            raise SettingsError("C-arm: image_size_px must be two integers in [16, 8192]")

    @property
    def rotation(self) -> FloatArray:
        """Rows: the image's u and v axes and the central ray's direction, twin frame (3, 3)."""
        a = math.radians(self.image_rotation_deg)
        c, sn = math.cos(a), math.sin(a)
        # u = c x - s y, v = -(s x + c y) at no C-arm angle: world_calibration's in-plane turn.
        base = np.array([[c, -sn, 0.0], [-sn, -c, 0.0], [0.0, 0.0, -1.0]])
        # The C-arm turned by Q (LAO about y, then cranial about x): its axes are Q's images of the base's.
        Q = _rot_x(-self.cranial_deg) @ _rot_y(self.lao_deg)
        return np.asarray(base @ Q.T, float)

    @property
    def source_mm(self) -> FloatArray:
        return np.asarray(self.isocenter_mm, float) - self.sod_mm * self.rotation[2]

    @property
    def K(self) -> FloatArray:
        """Intrinsics (3, 3): focal length sid / pixel, px, and the principal point."""
        f = self.sid_mm / self.detector_pixel_mm
        w, h = self.image_size_px
        cu, cv = self.principal_point_px if self.principal_point_px is not None else (0.5 * w, 0.5 * h)
        return np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])

    @property
    def projection(self) -> Projection:
        R = self.rotation
        return Projection(self.K @ np.column_stack([R, -R @ self.source_mm]))

    @property
    def isocenter_pixel_mm(self) -> float:
        """Size of a pixel in the isocenter's plane, mm (detector pixel / magnification)."""
        return self.detector_pixel_mm * self.sod_mm / self.sid_mm


def _check_points(px: FloatArray, mm: FloatArray, n_min: int) -> tuple[FloatArray, FloatArray]:
    uv = np.asarray(px, float)
    xyz = np.asarray(mm, float)
    if uv.ndim != 2 or uv.shape[1] != 2 or xyz.shape != (len(uv), 3):
        raise CalibrationError("calibration needs matching (n, 2) pixels and (n, 3) twin points")
    if not (np.all(np.isfinite(uv)) and np.all(np.isfinite(xyz))):
        raise CalibrationError("calibration points hold NaN or infinite values")
    if len(uv) < n_min:
        raise CalibrationError(f"calibration needs at least {n_min} fiducials, got {len(uv)}")
    return uv, xyz


def _reprojection_rms(proj: Projection, uv: FloatArray, xyz: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.sum((proj.project(xyz) - uv) ** 2, axis=1))))


def fit_dlt(px: FloatArray, mm: FloatArray) -> Projection:
    """A projection from fiducials (direct linear transform, Hartley-normalized, 11 parameters).

    Parameters
    ----------
    px : (n, 2) float, px
        The fiducials in the image.
    mm : (n, 3) float, mm, twin frame
        The same fiducials in the twin; n >= 6, not all in one plane (at different depths).

    Raises
    ------
    CalibrationError
        Too few fiducials, all in one plane, or the source would lie among them.
    """
    uv, xyz = _check_points(px, mm, 6)
    c = xyz.mean(axis=0)
    sv = np.linalg.svd(xyz - c, compute_uv=False)
    if sv[2] <= 1e-6 * max(float(sv[0]), 1e-12):
        raise CalibrationError(
            "the fiducials lie in one plane: a projection needs them at different depths (or use fit_pose)"
        )
    # Hartley normalization: centroid at the origin, mean distance sqrt(2) (image) and sqrt(3) (twin).
    cu = uv.mean(axis=0)
    su = math.sqrt(2.0) / max(float(np.mean(np.linalg.norm(uv - cu, axis=1))), 1e-12)
    sx = math.sqrt(3.0) / max(float(np.mean(np.linalg.norm(xyz - c, axis=1))), 1e-12)
    T = np.array([[su, 0, -su * cu[0]], [0, su, -su * cu[1]], [0, 0, 1.0]])
    U = np.diag([sx, sx, sx, 1.0])
    U[:3, 3] = -sx * c
    q = np.column_stack([(xyz - c) * sx, np.ones(len(xyz))])
    p = (uv - cu) * su
    A = np.zeros((2 * len(q), 12))
    A[0::2, 0:4] = q
    A[0::2, 8:12] = -p[:, :1] * q
    A[1::2, 4:8] = q
    A[1::2, 8:12] = -p[:, 1:2] * q
    _, _, vt = np.linalg.svd(A)
    Pn = vt[-1].reshape(3, 4)
    P = np.linalg.inv(T) @ Pn @ U
    if float(np.mean(xyz @ P[2, :3] + P[2, 3])) < 0:
        P = -P  # the fiducials in front of the source
    try:
        proj = Projection(P)
    except CalibrationError as exc:
        raise CalibrationError(f"the fiducials give no projection: {exc}") from None
    if np.any(proj.depth_mm(xyz) <= 0):
        raise CalibrationError("the fitted source lies among the fiducials: check that pixels and twin points match")
    return Projection(proj.P_image_twin, _reprojection_rms(proj, uv, xyz))


def fit_pose(px: FloatArray, mm: FloatArray, carm: CArm) -> Projection:
    """The C-arm's pose from fiducials, its intrinsics (``sid_mm``, pixel, principal point) known.

    Parameters
    ----------
    px : (n, 2) float, px
    mm : (n, 3) float, mm, twin frame
        n >= 4, not all on one line; one plane is enough.
    carm : CArm
        Gives ``K`` (and the nominal pose, the solver's start).
    """
    uv, xyz = _check_points(px, mm, 4)
    c = xyz.mean(axis=0)
    sv = np.linalg.svd(xyz - c, compute_uv=False)
    if sv[1] <= 1e-6 * max(float(sv[0]), 1e-12):
        raise CalibrationError("the fiducials lie on one line: a pose needs them spread in a plane at least")
    R0 = carm.rotation
    rvec0, _ = cv2.Rodrigues(R0)
    tvec0 = -R0 @ carm.source_mm
    ok, rvec, tvec = cv2.solvePnP(
        xyz.astype(np.float64),
        uv.astype(np.float64),
        carm.K,
        None,
        rvec=rvec0.copy(),
        tvec=tvec0.reshape(3, 1).copy(),
        useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        raise CalibrationError("no C-arm pose fits the fiducials")
    R, _ = cv2.Rodrigues(rvec)
    proj = Projection(carm.K @ np.column_stack([R, np.asarray(tvec, float).ravel()]))
    if np.any(proj.depth_mm(xyz) <= 0):
        raise CalibrationError("the fitted pose puts fiducials behind the source: check the point order")
    return Projection(proj.P_image_twin, _reprojection_rms(proj, uv, xyz))


def decompose(proj: Projection) -> tuple[FloatArray, FloatArray, FloatArray]:
    """K (3, 3, with K[2, 2] = 1 and a positive focal length), R (3, 3, rows u, v, beam) and the source (3,) mm."""
    K, R, c_h, *_ = cv2.decomposeProjectionMatrix(np.asarray(proj.P_image_twin, float))
    K = np.asarray(K, float)
    R = np.asarray(R, float)
    # OpenCV may return negative diagonal entries of K; fold the signs into R.
    S = np.diag(np.sign(np.diag(K)))
    K, R = K @ S, S @ R
    K = K / K[2, 2]
    return K, R, proj.source_mm


def world_carm(world: World) -> CArm | None:
    """The cone-beam C-arm of a world's ``[imaging.carm]``, or None for the parallel camera.

    Framed like the parallel camera in the isocenter's plane: a pixel there is
    ``imaging.pixel_size_mm`` (detector pixel = that x sid / sod) and the isocenter images
    where :func:`autonav.sim.xray.world_calibration` puts it (the principal point).
    """
    im = world.imaging
    spec = im.carm
    if spec is None:
        return None
    lo, hi = world.lumen.mesh.bounds
    iso = np.asarray(spec.isocenter_mm if spec.isocenter_mm is not None else 0.5 * (lo + hi), float)
    s = 1.0 / im.pixel_size_mm
    a = math.radians(im.rotation_deg)
    c, sn = math.cos(a), math.sin(a)
    ox, oy = im.phantom_origin_px
    pp = (float(s * (c * iso[0] - sn * iso[1]) + ox), float(-s * (sn * iso[0] + c * iso[1]) + oy))
    return CArm(
        sid_mm=spec.sid_mm,
        sod_mm=spec.sod_mm,
        isocenter_mm=(float(iso[0]), float(iso[1]), float(iso[2])),
        lao_deg=spec.lao_deg,
        cranial_deg=spec.cranial_deg,
        detector_pixel_mm=im.pixel_size_mm * spec.sid_mm / spec.sod_mm,
        image_size_px=(int(im.image_size_px[0]), int(im.image_size_px[1])),
        principal_point_px=pp,
        image_rotation_deg=im.rotation_deg,
    )


# A fitted C-arm pose whose fiducials reproject worse than this is refused: the blobs matched
# are not the fiducials, or the C-arm is not where its nominal geometry says.
MAX_POSE_RMS_PX = 2.0


def calibrate_carm(
    image: NDArray[np.uint8],
    fiducials_mm: FloatArray,
    carm: CArm,
    search_px: float = 40.0,
) -> tuple[Projection, FloatArray]:
    """The C-arm's pose from one frame: each fiducial is the blob nearest where the nominal pose images it.

    A C-arm reports its angles and distances, so the nominal projection puts every fiducial
    within a few pixels of its image; matching by that prediction holds at any angle (a
    similarity fit between image and twin, as :func:`~autonav.perception.calibrate.find_fiducials`
    does, matches wrongly when the view is oblique). The pose is then fitted with the intrinsics
    known (:func:`fit_pose`).

    Parameters
    ----------
    image : (h, w) uint8
        A frame of the phantom (dense objects dark).
    fiducials_mm : (n, 3) float, mm, twin frame
        n >= 4, not all on one line.
    carm : CArm
        The nominal geometry.
    search_px : float
        How far from its predicted pixel a fiducial's blob may lie, px.

    Returns
    -------
    projection : Projection
    fiducials_px : (n, 2) float, px

    Raises
    ------
    CalibrationError
        A fiducial outside the image or not found near its prediction, two fiducials on one blob,
        or a pose that does not fit them (reprojection RMS over 2 px).
    """
    from autonav.perception.calibrate import blob_candidates

    mm = np.asarray(fiducials_mm, float).reshape(-1, 3)
    if len(mm) < 4:
        raise CalibrationError(
            f"the cone-beam C-arm's pose calibration needs 4 fiducials that image apart (not all on one line), "
            f"got {len(mm)}"
        )
    pred = carm.projection.project(mm)
    h, w = np.asarray(image).shape[:2]
    cand = blob_candidates(image, top=max(12, 4 * len(mm)))
    px = np.zeros((len(mm), 2))
    used: set[int] = set()
    for i, p in enumerate(pred):
        if not (0 <= p[0] < w and 0 <= p[1] < h):
            raise CalibrationError(f"fiducial {i + 1} images outside the frame at ({p[0]:.0f}, {p[1]:.0f}) px")
        d = np.hypot(cand[:, 0] - p[0], cand[:, 1] - p[1]) if len(cand) else np.array([])
        if len(d) == 0 or float(d.min()) > search_px:
            raise CalibrationError(
                f"fiducial {i + 1} not found within {search_px:g} px of ({p[0]:.0f}, {p[1]:.0f}) px, where the C-arm's "
                "nominal pose images it"
            )
        k = int(np.argmin(d))
        if k in used:
            raise CalibrationError(f"fiducials image onto one blob near ({p[0]:.0f}, {p[1]:.0f}) px")
        used.add(k)
        px[i] = cand[k, :2]
    proj = fit_pose(px, mm, carm)
    if proj.rms_px > MAX_POSE_RMS_PX:
        raise CalibrationError(
            f"no C-arm pose fits the fiducials (reprojection RMS {proj.rms_px:.1f} px > {MAX_POSE_RMS_PX:g} px)"
        )
    return proj, px
