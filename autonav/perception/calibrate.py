"""Image <-> twin calibration: the seed's two-point method, least-squares fits, homography.

The twin frame's x-y plane (mm) is mapped to image pixels (x right, y down). Fits are
refused with :class:`~autonav.errors.CalibrationError` when the input is degenerate
(coincident or too few points, collinear points for an affine/homography), mirrored
(a similarity needs det > 0: the image would be flipped), or absurd in scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from autonav.errors import CalibrationError
from autonav.validate import is_number

FloatArray = NDArray[np.float64]

# Plausible pixel sizes at the phantom for a C-arm or a camera at its monitor.
MIN_PX_PER_MM, MAX_PX_PER_MM = 0.2, 200.0


@dataclass(frozen=True)
class Calibration:
    """A calibrated mapping between twin (mm, x-y plane) and image (px).

    Attributes
    ----------
    T_image_twin : (3, 3) float
        Homogeneous transform: [u, v, 1]^T ~ T_image_twin @ [x_mm, y_mm, 1]^T.
    kind : {"two-point", "similarity", "affine", "homography"}
    residual_rms_px : float
        RMS of the fit residuals, px (0 for an exact two-point fit).
    tre_mm : float
        Estimated target registration error at the centroid of the points, mm.
    """

    T_image_twin: FloatArray
    kind: str
    residual_rms_px: float
    tre_mm: float

    def __post_init__(self) -> None:
        try:
            t = np.array(self.T_image_twin, float)
        except (TypeError, ValueError):
            raise CalibrationError(f"T_image_twin must be a 3x3 matrix of numbers, got {self.T_image_twin!r}") from None
        if t.shape != (3, 3):
            raise CalibrationError(f"T_image_twin must be 3x3, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise CalibrationError("T_image_twin holds NaN or infinite values")
        # A usable mapping: the plane at infinity maps away (h != 0 on the phantom), and the
        # linear part has a scale a C-arm can have (1e-3 .. 1e3 px per mm).
        if abs(t[2, 2]) < 1e-12:
            raise CalibrationError("T_image_twin is degenerate (its [2, 2] element is zero)")
        t = t / t[2, 2]
        det = float(np.linalg.det(t[:2, :2]))
        cond = float(np.linalg.cond(t))
        if not (1e-6 <= abs(det) <= 1e6) or not math.isfinite(cond) or cond > 1e12:
            raise CalibrationError(
                f"T_image_twin is degenerate or implausible (scale {math.sqrt(abs(det)):.3g} px/mm, "
                "expected 1e-3 .. 1e3)"
            )
        if self.kind == "" or not isinstance(self.kind, str):
            raise CalibrationError(f"calibration kind must be a name, got {self.kind!r}")
        for name in ("residual_rms_px", "tre_mm"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise CalibrationError(f"{name} must be a finite number >= 0, got {v!r}")
        t.setflags(write=False)
        object.__setattr__(self, "T_image_twin", t)

    @property
    def T_twin_image(self) -> FloatArray:
        return np.asarray(np.linalg.inv(self.T_image_twin), dtype=np.float64)

    @property
    def px_per_mm(self) -> float:
        """Mean scale, px per mm (square root of the area ratio of the linear part)."""
        return float(math.sqrt(abs(np.linalg.det(self.T_image_twin[:2, :2]))))

    def twin_to_image(self, xy_mm: FloatArray) -> FloatArray:
        """(n, 2|3) mm -> (n, 2) px (z is ignored: single-plane projection)."""
        p = np.atleast_2d(np.asarray(xy_mm, float))[:, :2]
        h = np.column_stack([p, np.ones(len(p))]) @ self.T_image_twin.T
        return h[:, :2] / h[:, 2:3]

    def image_to_twin(self, uv_px: FloatArray) -> FloatArray:
        """(n, 2) px -> (n, 2) mm in the twin's x-y plane."""
        p = np.atleast_2d(np.asarray(uv_px, float))
        h = np.column_stack([p, np.ones(len(p))]) @ self.T_twin_image.T
        return h[:, :2] / h[:, 2:3]


MAX_CALIBRATION_FILE_BYTES = 1 << 20


def load_calibration(path: str | Path) -> Calibration:
    """A calibration from a JSON file ``{"T_image_twin": 3x3, "kind": str, "tre_mm": float}``.

    Every entry must be a JSON number (``true`` is not 1); ``kind`` and ``tre_mm`` are optional.

    Raises
    ------
    CalibrationError
        Naming the file and what is wrong with it.
    """
    import json

    p = Path(path)
    try:
        if p.stat().st_size > MAX_CALIBRATION_FILE_BYTES:
            raise CalibrationError(f"{p}: calibration file over {MAX_CALIBRATION_FILE_BYTES >> 10} KiB")
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CalibrationError(f"{p}: unusable calibration file ({why})") from None
    if not isinstance(data, dict) or "T_image_twin" not in data:
        raise CalibrationError(f"{p}: unusable calibration file (expected an object with T_image_twin)")
    T = data["T_image_twin"]
    rows_ok = isinstance(T, list) and len(T) == 3 and all(isinstance(r, list) and len(r) == 3 for r in T)
    if not rows_ok or not all(is_number(v) for r in T for v in r):
        raise CalibrationError(f"{p}: T_image_twin must be 3 rows of 3 numbers, got {T!r}"[:200])
    kind = data.get("kind", "file")
    tre = data.get("tre_mm", 0.0)
    if not isinstance(kind, str) or not kind:
        raise CalibrationError(f"{p}: kind must be a name, got {kind!r}")
    if not is_number(tre):
        raise CalibrationError(f"{p}: tre_mm must be a number, got {tre!r}")
    try:
        return Calibration(np.array(T, float), kind, 0.0, float(tre))
    except CalibrationError as exc:
        raise CalibrationError(f"{p}: {exc}") from None


def _check(px: FloatArray, mm: FloatArray, n_min: int) -> tuple[FloatArray, FloatArray]:
    px = np.asarray(px, float).reshape(-1, 2)
    mm = np.asarray(mm, float)
    mm = mm.reshape(len(mm), -1)[:, :2]
    if len(px) != len(mm):
        raise CalibrationError(f"got {len(px)} image points but {len(mm)} twin points")
    if len(px) < n_min:
        raise CalibrationError(f"needs at least {n_min} point pairs, got {len(px)}")
    if not (np.all(np.isfinite(px)) and np.all(np.isfinite(mm))):
        raise CalibrationError("calibration points must be finite")
    for name, pts, tol in (("image", px, 0.5), ("twin", mm, 1e-3)):
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(len(pts)) * 1e9
        if d.min() < tol:
            i, j = np.unravel_index(np.argmin(d), d.shape)
            raise CalibrationError(f"{name} points {i} and {j} coincide")
    return px, mm


def _scale_ok(T: FloatArray) -> None:
    s = math.sqrt(abs(np.linalg.det(T[:2, :2])))
    if not (MIN_PX_PER_MM <= s <= MAX_PX_PER_MM):
        raise CalibrationError(f"implausible scale {s:.4g} px/mm (expected {MIN_PX_PER_MM}-{MAX_PX_PER_MM})")


def _tre(px: FloatArray, mm: FloatArray, fle_px: float, scale: float) -> float:
    """Target registration error at the points' centroid, mm (Fitzpatrick et al. 1998).

    TRE^2 = FLE^2 / N (1 + sum_k d_k^2 / f_k^2 / K), and at the centroid d = 0, so TRE = FLE / sqrt(N);
    FLE (fiducial localisation error) is in px, converted with the fit's scale.
    """
    return float(fle_px / scale / math.sqrt(len(px)))


def _finish(T: FloatArray, kind: str, px: FloatArray, mm: FloatArray, fle_px: float, dof_points: int) -> Calibration:
    """Check the scale, measure the residuals and estimate the TRE of a fitted transform.

    FLE is taken as the larger of the given localisation error and the residual RMS corrected
    for the points the fit consumed (``dof_points``).
    """
    _scale_ok(T)
    cal = Calibration(T, kind, 0.0, 0.0)
    res = cal.twin_to_image(mm) - px
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    fle = max(fle_px, rms * math.sqrt(len(px) / max(len(px) - dof_points, 1)))
    return Calibration(T, kind, rms, _tre(px, mm, fle, cal.px_per_mm))


def two_point(
    px_a: FloatArray, px_b: FloatArray, mm_a: FloatArray, mm_b: FloatArray, fle_px: float = 0.5
) -> Calibration:
    """The seed's calibration: two image points (fiducials or the phantom's ends) and their twin positions.

    Scale from the pixel distance over the real distance, rotation from the direction, offset
    from the first point. Image y points down, twin y up: the map includes that flip.
    """
    px, mm = _check(np.array([px_a, px_b]), np.array([np.asarray(mm_a)[:2], np.asarray(mm_b)[:2]]), 2)
    # Work in a y-up image frame so the fit is a proper similarity, then flip back.
    F = np.diag([1.0, -1.0, 1.0])
    q = px * [1.0, -1.0]
    dp, dm = q[1] - q[0], mm[1] - mm[0]
    s = float(np.linalg.norm(dp) / np.linalg.norm(dm))
    ang = math.atan2(dp[1], dp[0]) - math.atan2(dm[1], dm[0])
    c, sn = math.cos(ang), math.sin(ang)
    R = s * np.array([[c, -sn], [sn, c]])
    t = q[0] - R @ mm[0]
    T = F @ np.array([[R[0, 0], R[0, 1], t[0]], [R[1, 0], R[1, 1], t[1]], [0, 0, 1.0]])
    _scale_ok(T)
    return Calibration(T, "two-point", 0.0, _tre(px, mm, fle_px, s))


def fit_similarity(px: FloatArray, mm: FloatArray, fle_px: float = 0.5) -> Calibration:
    """Least-squares similarity (Umeyama 1991) from N >= 2 point pairs; refuses a mirrored fit."""
    px, mm = _check(px, mm, 2)
    q = px * [1.0, -1.0]  # y-up image frame
    mu_q, mu_m = q.mean(0), mm.mean(0)
    A, B = mm - mu_m, q - mu_q
    var = float(A.var(0).sum())
    U, S, Vt = np.linalg.svd(B.T @ A / len(px))

    def fit(sign: float) -> tuple[FloatArray, float, float]:
        D = np.diag([1.0, sign])
        R_ = U @ D @ Vt
        s_ = float(np.trace(np.diag(S) @ D) / var)
        err = float(np.sqrt(np.mean(np.sum((B - s_ * A @ R_.T) ** 2, axis=1))))
        return R_, s_, err

    d = float(np.sign(np.linalg.det(U @ Vt))) or 1.0
    Rot, s, err = fit(d)  # Umeyama: the best proper rotation (det = +1)
    if len(px) > 2:
        _, _, err_mirror = fit(-d)
        if err_mirror < 0.5 * err and err > fle_px:
            raise CalibrationError(
                f"points are mirrored: a reflection fits {err_mirror:.2f} px RMS, a proper similarity {err:.2f} px"
            )
    t = mu_q - s * Rot @ mu_m
    F = np.diag([1.0, -1.0, 1.0])
    T = F @ np.array([[s * Rot[0, 0], s * Rot[0, 1], t[0]], [s * Rot[1, 0], s * Rot[1, 1], t[1]], [0, 0, 1.0]])
    return _finish(T, "similarity", px, mm, fle_px, 2)


def fit_affine(px: FloatArray, mm: FloatArray, fle_px: float = 0.5) -> Calibration:
    """Least-squares affine map from N >= 3 non-collinear point pairs."""
    px, mm = _check(px, mm, 3)
    A = np.column_stack([mm, np.ones(len(mm))])
    if np.linalg.matrix_rank(A, tol=1e-6 * np.abs(A).max()) < 3:
        raise CalibrationError("twin points are collinear: an affine map is undetermined")
    X, *_ = np.linalg.lstsq(A, px, rcond=None)
    T = np.vstack([X.T, [0, 0, 1.0]])
    return _finish(T, "affine", px, mm, fle_px, 3)


def fit_homography(px: FloatArray, mm: FloatArray, fle_px: float = 0.5) -> Calibration:
    """Homography (normalized DLT) from N >= 4 point pairs: a camera filming the C-arm's monitor."""
    px, mm = _check(px, mm, 4)

    def norm(p: FloatArray) -> tuple[FloatArray, FloatArray]:
        c = p.mean(0)
        s = math.sqrt(2) / max(float(np.mean(np.linalg.norm(p - c, axis=1))), 1e-12)
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]]), c

    Tm, _ = norm(mm)
    Tp, _ = norm(px)
    a = (np.column_stack([mm, np.ones(len(mm))]) @ Tm.T)[:, :2]
    b = (np.column_stack([px, np.ones(len(px))]) @ Tp.T)[:, :2]
    rows = []
    for (x, y), (u, v) in zip(a, b, strict=True):
        rows.append([-x, -y, -1, 0, 0, 0, u * x, u * y, u])
        rows.append([0, 0, 0, -x, -y, -1, v * x, v * y, v])
    M = np.array(rows)
    _, S, Vt = np.linalg.svd(M)
    if S[-2] < 1e-9 * S[0]:
        raise CalibrationError("points are degenerate (three or more collinear): the homography is undetermined")
    H = Vt[-1].reshape(3, 3)
    T = np.linalg.inv(Tp) @ H @ Tm
    T = T / T[2, 2]
    return _finish(T, "homography", px, mm, fle_px, 4)


def blob_candidates(
    image: NDArray[np.uint8], radii_px: tuple[float, ...] = (2.0, 3.0, 4.5, 6.5, 9.0, 13.0), top: int = 10
) -> FloatArray:
    """Dark, round blobs (scale-normalised difference of Gaussians over ``radii_px``).

    Returns
    -------
    (k, 4) float
        Rows (x px, y px, radius px, strength), strongest first, sub-pixel centres.
    """
    import cv2

    f = np.asarray(image, dtype=np.float32)
    enh = cv2.GaussianBlur(f, (0, 0), 3.0 * max(radii_px)) - f  # dark objects positive
    noise = float(np.median(np.abs(enh - np.median(enh)))) * 1.4826 + 1e-3
    found: list[tuple[float, float, float, float]] = []
    for r in radii_px:
        s1 = r / math.sqrt(2.0)
        dog = cv2.GaussianBlur(enh, (0, 0), s1) - cv2.GaussianBlur(enh, (0, 0), 2.0 * s1)
        peaks = (dog == cv2.dilate(dog, np.ones((3, 3), np.uint8))) & (dog > 2.0 * noise * 0.25)
        ys, xs = np.nonzero(peaks)
        for x, y in zip(xs, ys, strict=True):
            found.append((float(x), float(y), r, float(dog[y, x]) / noise))
    found.sort(key=lambda c: -c[3])
    kept: list[tuple[float, float, float, float]] = []
    for c in found:  # non-maximum suppression across scales
        if all(math.hypot(c[0] - k[0], c[1] - k[1]) > max(c[2], k[2]) + 2 for k in kept):
            kept.append(c)
        if len(kept) >= top:
            break
    out = []
    h, w = f.shape
    for bx, by, br, st in kept:  # weighted centroid of the enhanced blob
        ix, iy = int(bx), int(by)
        rr = int(math.ceil(1.5 * br)) + 1
        x0, x1, y0, y1 = max(0, ix - rr), min(w, ix + rr + 1), max(0, iy - rr), min(h, iy + rr + 1)
        win = enh[y0:y1, x0:x1]
        wt = np.clip(win - 0.5 * float(enh[iy, ix]), 0, None)
        tot = float(wt.sum())
        yy, xx = np.mgrid[y0:y1, x0:x1]
        cx = float((wt * xx).sum() / tot) if tot > 0 else bx
        cy = float((wt * yy).sum() / tot) if tot > 0 else by
        # Equivalent radius of the thresholded blob.
        area = float((win > 0.5 * float(enh[iy, ix])).sum())
        out.append((cx, cy, math.sqrt(area / math.pi), st))
    return np.array(out, float).reshape(-1, 4)


def find_fiducials(
    image: NDArray[np.uint8],
    fiducials_mm: FloatArray,
    diameters_mm: FloatArray,
    prior: Calibration | None = None,
    fle_px: float = 0.5,
) -> tuple[Calibration, FloatArray]:
    """Automatic calibration from the fiducials visible in one frame.

    Candidate dark blobs are matched to the world's fiducials by trying assignments: each is
    fitted (similarity), and kept only if the blobs' measured diameters agree with the
    fiducials' real diameters at the fitted scale. With three or more fiducials the residual
    decides; with two (an exact fit) the assignment whose rotation and scale are closest to
    ``prior`` (the nominal imaging set-up) wins.

    Parameters
    ----------
    image : (h, w) uint8
        First frame (dense objects dark).
    fiducials_mm : (n, 2|3) float, mm, twin frame
    diameters_mm : (n,) float, mm
    prior : Calibration, optional
        Nominal calibration to break the two-fiducial ambiguity.

    Returns
    -------
    calibration : Calibration
    fiducials_px : (n, 2) float, px, in the order of ``fiducials_mm``

    Raises
    ------
    CalibrationError
        Fewer than two fiducials, or no consistent assignment in the image.
    """
    from itertools import permutations

    mm = np.asarray(fiducials_mm, float).reshape(len(fiducials_mm), -1)[:, :2]
    dia = np.asarray(diameters_mm, float).reshape(-1)
    n = len(mm)
    if n < 2:
        raise CalibrationError(f"automatic calibration needs at least 2 fiducials, the world has {n}")
    cand = blob_candidates(image, top=max(8, 3 * n))
    if len(cand) < n:
        raise CalibrationError(f"found {len(cand)} fiducial-like blobs in the frame, need {n}")
    best: tuple[float, Calibration, FloatArray] | None = None
    for perm in permutations(range(len(cand)), n):
        px = cand[list(perm), :2]
        try:
            cal = fit_similarity(px, mm, fle_px) if n > 2 else two_point(px[0], px[1], mm[0], mm[1], fle_px)
        except CalibrationError:
            continue
        s = cal.px_per_mm
        meas_d = 2.0 * cand[list(perm), 2]
        ratio = meas_d / (dia * s)
        if np.any(ratio < 0.5) or np.any(ratio > 1.6):
            continue  # a blob of the wrong size: the robot, a clip, noise
        score = cal.residual_rms_px + 2.0 * float(np.mean(np.abs(np.log(ratio))))
        if prior is not None:
            ps = prior.px_per_mm
            rot = cal.T_image_twin[:2, :2] / s
            prot = prior.T_image_twin[:2, :2] / ps
            ang = math.acos(max(-1.0, min(1.0, float(np.trace(rot.T @ prot)) / 2.0)))
            score += 5.0 * ang + 5.0 * abs(math.log(s / ps))
        elif n == 2:
            score -= 0.01 * float(np.sum(cand[list(perm), 3]))  # without a prior: the strongest pair
        if best is None or score < best[0]:
            best = (score, cal, px)
    if best is None:
        raise CalibrationError("no set of blobs in the frame matches the fiducials' layout and size")
    return best[1], best[2]
