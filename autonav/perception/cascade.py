"""The cascade detector: the learned net and a model-free contrast search, in agreement.

The learned net alone misses robots it was not trained to see (a bead larger than its
training sizes, a new acquisition chain), and returns *a* robot among several without saying
which is most robot-like. The cascade, for one image of unknown acquisition:

1. **Candidates from contrast** (model-free): at several robot sizes around the hint (0.3-2x
   the radius), each on a copy resampled so that the blob is about 3 px in radius, every px's
   *surround contrast*: how much darker it is than both of its neighbours 2 radii away in
   its best direction (a blob or a short rod responds, a step edge does not). Local maxima in
   units of the noise, each moved to the centroid of its half-maximum region (an elongated
   helix lands at its middle); a region running past 10 radii (a line, a rim) ranks last.
2. **Candidates from the net**: the net's presence map on the whole frame (at the scale the
   hint asks), its few strongest separate peaks.
3. **Evidence per candidate**: its radius, fitted (:func:`fit_radius`); the net's presence on
   a crop around it resampled to show it at the net's training size; its *contrast-to-noise
   ratio* (CNR) measured on the frame itself: (median of a ring around it - mean of its
   core) / the local noise (the median absolute deviation of the frame's high-pass in that
   ring); and its :class:`Shape` (roundness, elongation, length, extended). A bright blob has
   a negative CNR: with dense objects dark, it is not the robot (``invert`` if they are
   bright).
4. **Decision**: a candidate is the robot if the net sees it (presence >= the threshold) and it
   is darker than its surroundings, or if its CNR is high (>= ``cnr_accept``) and the net does
   not rule it out (presence >= ``presence_floor``): a plainly visible robot is not missed for
   want of the net's confidence. Among accepted candidates the most robot-like wins:
   score = presence x (1 - exp(-CNR / 2)), so of a faint and a dark bead the dark one.
   A model shipped with a :class:`Calibration` beside it (``heatmap_v2``) replaces this rule:
   the score is the fitted probability (from presence, CNR, size and shape) that the
   candidate is the robot, accepted at its threshold.

The answer lists every candidate (runners-up included) with its evidence.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from autonav.errors import FrameError, SettingsError
from autonav.messages import Candidate, Detection
from autonav.perception.detect import check_image, crop_roi, surround_contrast

FloatArray = NDArray[np.float64]
NET_BEAD_RADIUS_PX = 10.5  # the net's training bead: 21 px across (localize.BEAD_PX)
NET_HELIX_RADIUS_PX = 6.0  # helices are seen at full resolution up to 12 px across
_HP_STD = 0.873  # std of (x - GaussianBlur(x, 1 px)) for unit white noise
# A blob this round or rounder (Shape.elongation) can be a bead (zoom_to_hint); a helix's is
# 1.6-5 (p2-p98 on the own camera's frames), and its fitted radius says little of its size.
COMPACT_ELONGATION = 1.5
ZOOM_MAX_RATIO = 1.4  # zoom_to_hint: candidates fitted up to this times the given radius


@dataclass(frozen=True)
class CascadeSettings:
    """Settings of :class:`CascadeDetector` (px of the frame).

    Attributes
    ----------
    radius_px : float
        The robot's radius as the user expects it, px; candidates are sought from half to
        twice this size.
    radius_known : bool
        The user gave ``radius_px`` (not a default guess): a calibrated cascade then weighs a
        candidate's size against it (``autonav detect --radius-px`` sets it).
    invert : bool
        Dense objects are bright in the source.
    proposal_scale : float
        Resolution of the net's whole-frame pass relative to the hint's scale, in (0, 1]: its
        peaks only propose places, each judged on its own crop at full scale. At 0.5 the
        cascade's p50 went from 78 to 33 ms on the tuning split, side by side, with 63 instead
        of 59 of 94 robots found (``experiments/cascade_own.py --proposal-scale``), but on the
        second renderer's frames it missed 63 instead of 53 of 134 (helices seen at half
        resolution), so the default stays 1.
    net_proposals : bool
        Let the net's whole-frame pass propose places too (most of the cascade's time). Without
        it, 15 instead of 19 of 24 visible helices of the second renderer got a candidate.
    early_exit_score : float or None
        The net's whole-frame pass is skipped when a contrast candidate is already accepted
        with at least this score (None: always run it, as before this setting).
    presence_threshold : float
        The net alone accepts a candidate at this presence (as :class:`LearnedSettings`).
    presence_floor : float
        A high-contrast candidate is accepted unless the net's presence is below this.
    cnr_accept : float
        CNR at which a candidate is accepted on contrast (with the floor above).
    cnr_min : float
        Least CNR of any candidate (a robot is darker than its ring at all).
    max_candidates : int
        Candidates examined and listed.
    model_path : Path or None
        ONNX model (None: the packaged default, ``heatmap_v1``).
    zoom_to_hint : bool
        Where the user gave the robot's radius (``radius_known``), a compact candidate
        (elongation under :data:`COMPACT_ELONGATION`) fitted no larger than
        :data:`ZOOM_MAX_RATIO` times that radius is shown to the net resampled so that the
        *given* radius is the net's training bead (10.5 px; by 0.25-2x), not at its own
        fitted size. A disc of the robot's size then looks like the net's bead, one of half
        its size like the fiducial ball the net was taught to refuse; at its own size a 4-6 px
        bead was refused (presence 0.01-0.3 at a CNR of 40-150 on the own camera). Larger
        blobs are shown at their own size (zoomed, a fiducial ball twice a helix's given
        radius looked like the net's bead). Applied with the fixed rule, or with a
        :class:`Calibration` whose ``zoom_to_hint`` says it was fitted on zoomed presences
        (``heatmap_v2``'s was not: zoomed, its threshold answered 11 of 277 robot-free frames
        instead of 0).
    calibration : Calibration, "beside" or None
        How a candidate's evidence becomes its score and acceptance: a :class:`Calibration`
        (score = its probability, accepted at its threshold); "beside" (default): the one
        shipped beside the model if there is one; None, or none beside: the fixed rule of
        :func:`accepts` and :func:`robot_score`.
    """

    radius_px: float = 8.0
    radius_known: bool = False
    invert: bool = False
    proposal_scale: float = 1.0
    net_proposals: bool = True
    early_exit_score: float | None = 0.9
    presence_threshold: float = 0.8
    presence_floor: float = 0.05
    cnr_accept: float = 4.0
    cnr_min: float = 0.5
    max_candidates: int = 6
    model_path: Path | None = None
    scales: tuple[float, ...] = field(default=(0.3, 0.5, 0.7, 1.0, 1.4, 2.0))
    zoom_to_hint: bool = True
    calibration: Calibration | str | None = "beside"

    def __post_init__(self) -> None:
        if (
            self.calibration is not None
            and not isinstance(self.calibration, Calibration)
            and self.calibration != "beside"
        ):
            raise SettingsError(f"calibration must be a Calibration, 'beside' or None, got {self.calibration!r}")
        if self.early_exit_score is not None and not (0.0 < self.early_exit_score <= 1.0):
            raise SettingsError(f"early_exit_score must be in (0, 1] or None, got {self.early_exit_score}")
        if not (0.0 < self.proposal_scale <= 1.0):
            raise SettingsError(f"proposal_scale must be in (0, 1], got {self.proposal_scale}")
        if not (0.5 <= self.radius_px <= 200):
            raise SettingsError(f"radius_px must be in [0.5, 200] px, got {self.radius_px}")
        if not (0.0 < self.presence_floor <= self.presence_threshold < 1.0):
            raise SettingsError("0 < presence_floor <= presence_threshold < 1 required")
        if not (0.0 <= self.cnr_min < self.cnr_accept):
            raise SettingsError("0 <= cnr_min < cnr_accept required")
        if self.max_candidates < 1 or not self.scales or min(self.scales) <= 0:
            raise SettingsError("max_candidates >= 1 and positive scales required")


@dataclass(frozen=True)
class Shape:
    """A dark blob's shape, measured on the frame around it (no learned part).

    Attributes
    ----------
    roundness : float
        Of the four directions through the blob, the least contrast against both neighbours
        over the greatest, 0..1: about 1 for a disc, near 0 for a rod or a line.
    elongation : float
        sqrt of the ratio of the principal second moments of the blob's half-maximum region (1: round).
    length_px : float
        The region's extent along its major axis (4 sigma), px of the frame.
    extended : bool
        The region reaches past 10 radii around the blob: part of something larger (a wire, a
        bone's rim, a channel).
    """

    roundness: float
    elongation: float
    length_px: float
    extended: bool


FEATURES = (
    "bias",
    "logit_presence",
    "log_cnr",
    "logit_presence_x_log_cnr",
    "size_octaves",
    "roundness",
    "log_elongation",
    "log_length_over_radius",
    "extended",
)


def features(
    presence: float, cnr: float, size_ratio: float | None = None, shape: Shape | None = None, radius_px: float = 1.0
) -> FloatArray:
    """A candidate's evidence as the calibration's inputs, in the order of :data:`FEATURES`.

    u = logit(presence) clipped to [-10, 10]; v = log(max(CNR, 0.1)); the size term
    |log2(candidate radius / the robot's radius)| where the user gave the robot's radius (0
    where not: a guessed size says nothing); the shape terms from :class:`Shape` (a disc's
    values where no shape was measured).
    """
    pr = min(max(presence, 1e-9), 1.0 - 1e-9)
    u = min(10.0, max(-10.0, math.log(pr / (1.0 - pr))))
    v = math.log(max(cnr, 0.1))
    sz = 0.0 if size_ratio is None else abs(math.log2(max(size_ratio, 1e-3)))
    sh = shape or Shape(1.0, 1.0, 2.0 * radius_px, False)
    return np.array(
        [
            1.0,
            u,
            v,
            u * v,
            sz,
            sh.roundness,
            math.log(max(sh.elongation, 1.0)),
            math.log1p(sh.length_px / max(radius_px, 0.5)),
            float(sh.extended),
        ]
    )


@dataclass(frozen=True)
class Calibration:
    """The probability that a candidate is the robot, from its evidence (a logistic fit).

    p = sigmoid(coef . :func:`features`): the net's presence, the CNR measured in the frame,
    the size against the user's (if given), and the blob's shape (:class:`Shape`). Fitted on
    candidates of acquisition chains the net never saw (``experiments/detector_calibrate.py``,
    ``experiments/cascade_features.py``); a candidate is accepted at ``threshold``. A file
    with five coefficients (before the shape terms) reads with the shape terms at 0.

    Attributes
    ----------
    coef : (9,) float
        One per name of :data:`FEATURES`.
    threshold : float
        Least probability of an accepted candidate, in (0, 1).
    source : str
        What it was fitted on (for the reader of the JSON).
    zoom_to_hint : bool
        The presences it was fitted on were measured with :attr:`CascadeSettings.zoom_to_hint`
        where the size was given (False for files written before it, which then keep the
        cascade from zooming: their threshold was set on presences measured without it).
    """

    coef: tuple[float, ...]
    threshold: float
    source: str = ""
    zoom_to_hint: bool = False

    def __post_init__(self) -> None:
        if len(self.coef) == 5:  # written before the shape terms
            object.__setattr__(self, "coef", tuple(self.coef) + (0.0,) * (len(FEATURES) - 5))
        if len(self.coef) != len(FEATURES) or not all(math.isfinite(c) for c in self.coef):
            raise SettingsError(f"calibration needs {len(FEATURES)} (or 5) finite coefficients, got {self.coef}")
        if not (0.0 < self.threshold < 1.0):
            raise SettingsError(f"calibration threshold must be in (0, 1), got {self.threshold}")

    def probability(
        self,
        presence: float,
        cnr: float,
        size_ratio: float | None = None,
        shape: Shape | None = None,
        radius_px: float = 1.0,
    ) -> float:
        """P(robot) of a candidate: the net's ``presence`` (0..1), its ``cnr``, its radius over the
        robot's known radius (None: not known), its ``shape`` and ``radius_px`` (see :func:`features`)."""
        t = float(np.dot(self.coef, features(presence, cnr, size_ratio, shape, radius_px)))
        return 1.0 / (1.0 + math.exp(-t)) if t > -50 else 0.0

    @classmethod
    def load(cls, path: Path) -> Calibration:
        """Read ``{"coef": [...], "threshold": t, "source": "...", "zoom_to_hint": bool}``; a bad file is a SettingsError."""
        import json

        try:
            d = json.loads(Path(path).read_text())
            names = d.get("features")
            if names is not None and tuple(names) != FEATURES[: len(names)]:
                raise ValueError(f"features {names} are not {FEATURES}")
            zoom = d.get("zoom_to_hint", False)
            if not isinstance(zoom, bool):
                raise ValueError(f"zoom_to_hint must be true or false, got {zoom!r}")
            return cls(tuple(float(c) for c in d["coef"]), float(d["threshold"]), str(d.get("source", "")), zoom)
        except (OSError, ValueError, KeyError, TypeError, SettingsError) as exc:
            raise SettingsError(f"{path}: not a cascade calibration ({type(exc).__name__}: {exc})") from None


def calibration_beside(model_path: Path) -> Calibration | None:
    """The calibration shipped beside an ONNX model (``<stem>.cascade.json``), if there is one."""
    side = Path(model_path).with_suffix(".cascade.json")
    return Calibration.load(side) if side.is_file() else None


def robot_score(presence: float, cnr: float) -> float:
    """How robot-like a candidate is, 0..1: presence x (1 - exp(-CNR / 2)), no credit for a negative CNR."""
    return presence * (1.0 - math.exp(-max(cnr, 0.0) / 2.0))


def accepts(presence: float, cnr: float, s: CascadeSettings) -> bool:
    """Whether the evidence suffices: the net sees it, or it is plainly visible and the net does not rule it out."""
    return presence >= s.presence_threshold or (cnr >= s.cnr_accept and presence >= s.presence_floor)


def _peaks(resp: NDArray[np.float32], k: int, nms_px: int, floor: float) -> list[tuple[int, int, float]]:
    """The k strongest local maxima (x, y, value) above ``floor``, at least ``nms_px`` apart."""
    size = 2 * max(1, nms_px) + 1
    dil = cv2.dilate(resp, cv2.getStructuringElement(cv2.MORPH_RECT, (size, size)))
    ys, xs = np.nonzero((resp >= dil) & (resp > floor))
    if len(xs) == 0:
        return []
    v = resp[ys, xs]
    order = np.argsort(-v)[: 4 * k]
    out: list[tuple[int, int, float]] = []
    for i in order:
        x, y = int(xs[i]), int(ys[i])
        if all((x - a) ** 2 + (y - b) ** 2 > nms_px**2 for a, b, _ in out):
            out.append((x, y, float(v[i])))
        if len(out) == k:
            break
    return out


_SEARCH_RZ = 3.0  # px: each size is searched on a copy where the blob is this big
_EXTENDED_WEIGHT = 0.2  # a peak on a line or a rim ranks as a blob of a fifth of its response


def _half_max_region(
    win: NDArray[np.float32], cx: int, cy: int, v: float, inner: tuple[bool, bool, bool, bool]
) -> tuple[NDArray[np.bool_], bool]:
    """The connected region of ``win`` at or above half of ``v`` holding (cx, cy) px of ``win``.

    Returns the region's mask and whether it reaches a side of the window that is not the
    frame's own edge (``inner``: left, right, top, bottom are inside the frame), that is
    whether it belongs to something larger than the window.
    """
    _, lab = cv2.connectedComponents((win >= 0.5 * v).astype(np.uint8), connectivity=8)
    reg = lab == lab[cy, cx]
    left, right, top, bottom = inner
    extended = bool(
        (left and reg[:, 0].any())
        or (right and reg[:, -1].any())
        or (top and reg[0].any())
        or (bottom and reg[-1].any())
    )
    return reg, extended


def _region_centre(resp: NDArray[np.float32], x: int, y: int, v: float, rz: float) -> tuple[float, float] | None:
    """The response-weighted centroid of the peak's half-maximum region (px of ``resp``).

    A disc's region is a disc around its peak; an elongated robot (a helix seen from the side)
    has its strongest response anywhere along its body, and the centroid of the region puts
    the candidate at the middle of it. A region that reaches the edge of the window around
    the peak (10 radii) is part of something larger (a wire, a bone's rim, a channel): None.
    """
    h, w = resp.shape
    R = int(math.ceil(10.0 * rz)) + 2
    x0, x1, y0, y1 = max(0, x - R), min(w, x + R + 1), max(0, y - R), min(h, y + R + 1)
    win = resp[y0:y1, x0:x1]
    reg, extended = _half_max_region(win, x - x0, y - y0, v, (x0 > 0, x1 < w, y0 > 0, y1 < h))
    if extended:
        return None
    ys, xs = np.nonzero(reg)
    wts = win[ys, xs] - 0.5 * v
    t = float(wts.sum())
    if t <= 0:
        return float(x), float(y)
    return float((xs * wts).sum() / t) + x0, float((ys * wts).sum() / t) + y0


def contrast_candidates(
    img: NDArray[np.uint8], radius_px: float, scales: tuple[float, ...], k: int
) -> list[tuple[float, float, float, float]]:
    """Dark blobs at several sizes: [(x px, y px, radius px, response / noise)], strongest first.

    Each size is searched on a copy resampled so that the blob is about 3 px in radius (a
    broad filter on the full frame would cost tens of ms).
    """
    h, w = img.shape
    f0 = img.astype(np.float32)
    found: list[tuple[float, float, float, float]] = []
    for s in scales:
        r = radius_px * s
        z = min(1.0, _SEARCH_RZ / r)
        f = (
            f0
            if z >= 1.0
            else cv2.resize(f0, (max(8, round(w * z)), max(8, round(h * z))), interpolation=cv2.INTER_AREA)
        )
        rz = r * z
        # Against its own surround, not a low-pass background: a robot on a bright channel is
        # darker than the channel either side of it but not darker than the blurred frame.
        g = np.asarray(cv2.GaussianBlur(f, (0, 0), max(0.7, rz / 2.0)), np.float32)
        sur, noise = surround_contrast(g, max(2, int(round(2.0 * rz))))
        resp = (sur / noise).astype(np.float32)
        for x, y, v in _peaks(resp, 2 * k, max(2, int(round(1.5 * rz))), 3.0):
            centre = _region_centre(resp, x, y, v, rz)
            if centre is None:  # part of a line or a rim: last, whatever its strength
                cx, cy, v = float(x), float(y), v * _EXTENDED_WEIGHT
            else:
                cx, cy = centre
            found.append(((cx + 0.5) / z - 0.5, (cy + 0.5) / z - 0.5, r, v))
    found.sort(key=lambda t: -t[3])
    # One candidate per place: the size with the strongest response.
    out: list[tuple[float, float, float, float]] = []
    for c in found:
        if all(math.hypot(c[0] - o[0], c[1] - o[1]) > max(3.0, 0.8 * min(c[2], o[2])) for o in out):
            out.append(c)
    return out[:k]


def shape_evidence(img: NDArray[np.uint8], x: float, y: float, radius_px: float) -> Shape:
    """The :class:`Shape` of the dark blob at (x, y) px of about ``radius_px``.

    Measured on a window resampled so that the blob is about 3 px in radius, with the same
    surround contrast the candidates are found with.
    """
    h, w = img.shape
    r = max(0.5, radius_px)
    z = min(1.0, _SEARCH_RZ / r)
    rz = r * z
    dd = max(2, int(round(2.0 * rz)))
    half = int(math.ceil((10.0 * rz + 3) / z))
    x0, x1 = max(0, int(round(x)) - half), min(w, int(round(x)) + half + 1)
    y0, y1 = max(0, int(round(y)) - half), min(h, int(round(y)) + half + 1)
    win = img[y0:y1, x0:x1].astype(np.float32)
    if win.shape[0] < 5 or win.shape[1] < 5:
        return Shape(0.0, 1.0, 0.0, False)
    if z < 1.0:
        win = np.asarray(
            cv2.resize(
                win, (max(5, round(win.shape[1] * z)), max(5, round(win.shape[0] * z))), interpolation=cv2.INTER_AREA
            ),
            np.float32,
        )
    sx, sy = win.shape[1] / (x1 - x0), win.shape[0] / (y1 - y0)
    g = np.asarray(cv2.GaussianBlur(win, (0, 0), max(0.7, rz / 2.0)), np.float32)
    resp, _ = surround_contrast(g, dd)
    hh, ww = resp.shape
    cx = min(ww - 1, max(0, int(round((x - x0 + 0.5) * sx - 0.5))))
    cy = min(hh - 1, max(0, int(round((y - y0 + 0.5) * sy - 0.5))))
    # The directional contrasts at the blob's brightest-responding px next to the centre.
    j0, j1, i0, i1 = max(0, cx - 1), min(ww, cx + 2), max(0, cy - 1), min(hh, cy + 2)
    k = int(np.argmax(resp[i0:i1, j0:j1]))
    cy, cx = i0 + k // (j1 - j0), j0 + k % (j1 - j0)
    e = int(round(dd / math.sqrt(2.0)))
    here = float(g[cy, cx])

    def val(dx: int, dy: int) -> float:
        return float(g[min(hh - 1, max(0, cy + dy)), min(ww - 1, max(0, cx + dx))])

    cs = [min(val(dx, dy), val(-dx, -dy)) - here for dx, dy in ((dd, 0), (0, dd), (e, e), (e, -e))]
    top = max(cs)
    roundness = float(min(1.0, max(0.0, min(cs) / top))) if top > 0 else 0.0
    v = float(resp[cy, cx])
    if v <= 0:
        return Shape(roundness, 1.0, 0.0, False)
    reg, extended = _half_max_region(resp, cx, cy, v, (x0 > 0, x1 < w, y0 > 0, y1 < h))
    ys, xs = np.nonzero(reg)
    wt = resp[ys, xs] - 0.5 * v
    if len(xs) < 3 or wt.sum() <= 0:
        return Shape(roundness, 1.0, 0.0, extended)
    mx, my = np.average(xs, weights=wt), np.average(ys, weights=wt)
    cov = np.cov(np.stack([xs - mx, ys - my]), aweights=wt) + np.eye(2) * (1.0 / 12.0)
    ev = np.linalg.eigvalsh(cov)
    elong = float(math.sqrt(max(ev[1], 1e-9) / max(ev[0], 1e-9)))
    return Shape(roundness, elong, float(4.0 * math.sqrt(max(ev[1], 0.0)) / z), extended)


def fit_radius(img: NDArray[np.uint8], x: float, y: float, lo_px: float, hi_px: float) -> float:
    """The radius (px) in [lo_px, hi_px] at which a dark blob at (x, y) stands out most.

    The matched filter's signal-to-noise ratio for a disc core of radius r against the ring
    1.3-2.2 r: r x (mean of the ring - mean of the core), greatest at the radius of a disc
    (smaller, the core holds less of it; larger, the core takes in background). Steps of a
    quarter octave, refined by a parabola through the best three. Sums come from one radial
    profile in quarter-px bins, so each radius costs O(1).
    """
    h, w = img.shape
    R = int(math.ceil(2.2 * hi_px)) + 2
    x0, x1 = max(0, int(round(x)) - R), min(w, int(round(x)) + R + 1)
    y0, y1 = max(0, int(round(y)) - R), min(h, int(round(y)) + R + 1)
    win = img[y0:y1, x0:x1].astype(np.float64)
    yy, xx = np.ogrid[y0:y1, x0:x1]
    b = (np.sqrt((xx - x) ** 2 + (yy - y) ** 2) * 4.0).astype(np.int64).ravel()  # quarter-px bins
    n_b = int(b.max()) + 2
    sums = np.concatenate([[0.0], np.cumsum(np.bincount(b, win.ravel(), n_b))])
    cnts = np.concatenate([[0.0], np.cumsum(np.bincount(b, None, n_b))])

    def upto(rad: float) -> int:  # index into the cumulative sums: every bin with d < rad
        return min(n_b, max(0, int(math.ceil(rad * 4.0))))

    n = int(max(1, math.floor(4 * math.log2(hi_px / lo_px)))) + 1
    radii = lo_px * (hi_px / lo_px) ** (np.arange(n) / max(1, n - 1))
    gains = np.full(n, -np.inf)
    for i, r in enumerate(radii):
        kc, ka, kb = upto(max(r, 0.8)), upto(1.3 * r), upto(2.2 * r)
        nc, nr = cnts[kc], cnts[kb] - cnts[ka]
        if nc >= 1 and nr >= 8:
            gains[i] = r * ((sums[kb] - sums[ka]) / nr - sums[kc] / nc)
    i = int(np.argmax(gains))
    if not np.isfinite(gains[i]):
        return float(math.sqrt(lo_px * hi_px))
    if 0 < i < n - 1 and np.all(np.isfinite(gains[i - 1 : i + 2])):
        den = gains[i - 1] - 2 * gains[i] + gains[i + 1]
        if den < 0:  # the parabola's vertex, in log radius
            t = 0.5 * (gains[i - 1] - gains[i + 1]) / den
            return float(radii[i] * (hi_px / lo_px) ** (t / max(1, n - 1)))
    return float(radii[i])


def measure_cnr(img: NDArray[np.uint8], x: float, y: float, radius_px: float) -> float:
    """Contrast-to-noise ratio of a dark blob at (x, y) px of ``radius_px``.

    (median of the ring 1.4-2.4 r - mean of the core 0.6 r) / local noise, the noise being the
    robust standard deviation of the frame's high-pass in the ring (structure larger than a few
    px does not count as noise).
    """
    h, w = img.shape
    r = max(1.0, radius_px)
    R = int(math.ceil(2.4 * r)) + 3
    x0, x1 = max(0, int(x) - R), min(w, int(x) + R + 1)
    y0, y1 = max(0, int(y) - R), min(h, int(y) + R + 1)
    win = img[y0:y1, x0:x1].astype(np.float32)
    if win.size < 9:
        return 0.0
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d = np.hypot(xx - x, yy - y)
    core = d <= max(0.8, 0.6 * r)
    ring = (d >= 1.4 * r) & (d <= 2.4 * r)
    if core.sum() < 1 or ring.sum() < 8:
        return 0.0
    hp = win - cv2.GaussianBlur(win, (0, 0), 1.0)
    ring_hp = hp[ring]
    noise = float(np.median(np.abs(ring_hp - np.median(ring_hp)))) * 1.4826 / _HP_STD
    return float((np.median(win[ring]) - win[core].mean()) / max(noise, 0.5))


class CascadeDetector:
    """Learned net + contrast search, most robot-like candidate wins (see the module)."""

    name = "cascade"

    def __init__(self, settings: CascadeSettings | None = None) -> None:
        from autonav.perception.learned import LearnedDetector, LearnedSettings

        self.s = settings or CascadeSettings()
        self.net = LearnedDetector(LearnedSettings(model_path=self.s.model_path))
        cal = self.s.calibration
        self.calibration = calibration_beside(self.net.model_path) if isinstance(cal, str) else cal
        # A map's threshold holds only for presences measured the way it was fitted on.
        self.zoom_to_hint = (
            self.s.radius_known and self.s.zoom_to_hint and (self.calibration is None or self.calibration.zoom_to_hint)
        )
        self._hint_zoom = min(2.0, max(0.25, NET_BEAD_RADIUS_PX / self.s.radius_px))  # the given radius at 10.5 px

    def judge(self, presence: float, cnr: float, radius_px: float, shape: Shape | None = None) -> tuple[float, bool]:
        """A candidate's score (0..1) and whether it is accepted, from its evidence."""
        if self.calibration is None:
            return robot_score(presence, cnr), accepts(presence, cnr, self.s)
        ratio = radius_px / self.s.radius_px if self.s.radius_known else None
        prob = self.calibration.probability(presence, cnr, ratio, shape, radius_px)
        return prob, prob >= self.calibration.threshold

    def _net_at(
        self, img: NDArray[np.uint8], x: float, y: float, r: float, zoom: float | None = None
    ) -> tuple[float, FloatArray]:
        """The net's presence and centre (px) on a crop around (x, y) showing radius r at its size
        (or resampled by ``zoom``, where given)."""
        from autonav.perception.learned import decode

        if zoom is not None:
            z = zoom
        else:
            z = min(1.0, max(0.25, NET_BEAD_RADIUS_PX / r)) if r > NET_HELIX_RADIUS_PX else 1.0
        half = int(math.ceil(32 / z))
        h, w = img.shape
        x0, y0 = max(0, int(round(x)) - half), max(0, int(round(y)) - half)
        x1, y1 = min(w, x0 + 2 * half), min(h, y0 + 2 * half)
        x0, y0 = max(0, x1 - 2 * half), max(0, y1 - 2 * half)
        sub: NDArray[np.uint8] = img[y0:y1, x0:x1]
        if sub.shape[0] < 8 or sub.shape[1] < 8:
            return 0.0, np.array([x, y])
        if z != 1.0:
            sub = np.asarray(
                cv2.resize(
                    sub,
                    (max(8, round(sub.shape[1] * z)), max(8, round(sub.shape[0] * z))),
                    interpolation=cv2.INTER_AREA if z < 1.0 else cv2.INTER_LINEAR,
                ),
                np.uint8,
            )
        sx, sy = sub.shape[1] / (x1 - x0), sub.shape[0] / (y1 - y0)
        logits = self.net.logits(np.ascontiguousarray(sub, dtype=np.uint8))
        # Look for the peak only near the candidate (within its radius, at least 3 cells).
        hc, wc = logits.shape[1:]
        cu, cv_ = (x - x0 + 0.5) * sx - 0.5, (y - y0 + 0.5) * sy - 0.5
        rr = max(3.0, r * z / 2.0)
        jj, ii = np.meshgrid(np.arange(wc) * 2 + 0.5, np.arange(hc) * 2 + 0.5)
        allowed = np.hypot(jj - cu, ii - cv_) <= 2 * rr
        c, p = decode(logits, self.net.s.window_cells, allowed)
        return p, np.array([(c[0] + 0.5) / sx - 0.5 + x0, (c[1] + 0.5) / sy - 0.5 + y0])

    def _judge_places(
        self, img: NDArray[np.uint8], places: list[tuple[float, float, float, float]], ox: int, oy: int
    ) -> list[Candidate]:
        """Each place's radius fitted, then its presence, CNR and shape measured and judged.

        ``places`` are (x px, y px, radius px, response) in ``img``; candidates come back in
        the frame's px (offset by ``ox``, ``oy``), those with a CNR under ``cnr_min`` left out.
        """
        cands: list[Candidate] = []
        lo, hi = min(self.s.scales) * self.s.radius_px, max(self.s.scales) * self.s.radius_px
        for x, y, _r, _ in places:
            r = fit_radius(img, x, y, lo, hi)
            zoom, sh_here = None, None
            # Only a blob no larger than the robot: zoomed, one larger would look like the net's bead.
            if self.zoom_to_hint and r <= ZOOM_MAX_RATIO * self.s.radius_px:
                sh_here = shape_evidence(img, x, y, r)
                if sh_here.elongation < COMPACT_ELONGATION:
                    zoom = self._hint_zoom
            p, c_net = self._net_at(img, x, y, r, zoom)
            moved = p >= 0.5 and math.hypot(*(c_net - (x, y))) <= max(3.0, r)
            c = c_net if moved else np.array([x, y])
            cnr = measure_cnr(img, float(c[0]), float(c[1]), r)
            if cnr < self.s.cnr_min:
                continue
            # The shape where the candidate ends up (measured already if it stayed put).
            sh = shape_evidence(img, float(c[0]), float(c[1]), r) if moved or sh_here is None else sh_here
            score, ok = self.judge(p, cnr, r, sh)
            cands.append(
                Candidate(c + (ox, oy), r, score, p, cnr, ok, sh.roundness, sh.elongation, sh.length_px, sh.extended)
            )
        return cands

    def __call__(
        self, image: NDArray[np.uint8], roi: tuple[int, int, int, int] | None = None, scale: float | None = None
    ) -> Detection:
        """Detect in ``image`` (or its ``roi`` = (x0, y0, x1, y1) px); ``scale`` is ignored (sizes come from the hint)."""
        img = check_image(image)
        if self.s.invert:
            img = 255 - img
        img, ox, oy = crop_roi(img, roi)
        if img.shape[0] < 8 or img.shape[1] < 8:
            return Detection(None, None, 0.0, self.name)
        img = np.ascontiguousarray(img)
        k = self.s.max_candidates
        places = contrast_candidates(img, self.s.radius_px, self.s.scales, k)
        n_contrast = min(len(places), 2 * k)
        cands = self._judge_places(img, places[:n_contrast], ox, oy)
        # The net on the whole frame, at the scale the hint asks (as `autonav detect --detector learned`)
        # times proposal_scale: its peaks only propose places, each then judged on its own crop. It
        # is most of the cascade's time, so it is skipped where a contrast candidate is already sure.
        sure = self.s.early_exit_score is not None and any(
            c.accepted and c.score >= self.s.early_exit_score for c in cands
        )
        if self.s.net_proposals and not sure:
            z = max(0.125, max(0.25, min(1.0, NET_BEAD_RADIUS_PX / self.s.radius_px)) * self.s.proposal_scale)
            small = (
                img
                if z >= 1.0
                else cv2.resize(
                    img,
                    (max(8, round(img.shape[1] * z)), max(8, round(img.shape[0] * z))),
                    interpolation=cv2.INTER_AREA,
                )
            )
            pres = self.net.logits(np.ascontiguousarray(small, dtype=np.uint8))[1]
            sx, sy = small.shape[1] / img.shape[1], small.shape[0] / img.shape[0]
            for j, i, _v in _peaks(pres, 3, 4, math.log(0.05 / 0.95)):
                x, y = (j * 2 + 0.5 + 0.5) / sx - 0.5, (i * 2 + 0.5 + 0.5) / sy - 0.5
                if all(math.hypot(x - c[0], y - c[1]) > max(3.0, 0.8 * c[2]) for c in places):
                    places.append((x, y, self.s.radius_px, 0.0))
            cands += self._judge_places(img, places[n_contrast : 2 * k], ox, oy)
        cands.sort(key=lambda c: (not c.accepted, -c.score))
        cands = cands[:k]
        if not cands or not cands[0].accepted:
            best = max((c.score for c in cands), default=0.0)
            return Detection(None, None, best, self.name, tuple(cands))
        b = cands[0]
        cx, cy = float(b.center_px[0]), float(b.center_px[1])
        bbox = (cx - b.radius_px, cy - b.radius_px, cx + b.radius_px, cy + b.radius_px)
        return Detection(np.asarray(b.center_px, float), bbox, b.score, self.name, tuple(cands))


MIN_FRAME_SIDE_PX = 16
MAX_FRAME_ASPECT = 16.0


def check_frame_shape(img: NDArray[np.uint8], name: str = "frame") -> None:
    """Refuse a degenerate frame (a side under 16 px, or one side over 16 times the other)."""
    h, w = img.shape[:2]
    if min(h, w) < MIN_FRAME_SIDE_PX or max(h, w) > MAX_FRAME_ASPECT * min(h, w):
        raise FrameError(
            f"{name}: a {w} x {h} px image is not a fluoroscopy frame (sides of at least "
            f"{MIN_FRAME_SIDE_PX} px and at most {MAX_FRAME_ASPECT:g} times each other)"
        )


def image_detector(
    kind: str,
    radius_px: float = 8.0,
    invert: bool = False,
    model_path: Path | None = None,
    radius_known: bool = False,
) -> Callable[[NDArray[np.uint8]], Detection]:
    """A detector for single images of unknown acquisition, as ``autonav detect`` uses it.

    Parameters
    ----------
    kind : {"cascade", "learned", "classical"}
    radius_px : float
        The robot's expected radius in the image, px.
    invert : bool
        Dense objects are bright.
    model_path : Path or None
        The net's ONNX file for ``cascade`` and ``learned`` (None: the packaged default).
    radius_known : bool
        ``radius_px`` is the robot's size as the user knows it, not a guess (cascade).

    Returns
    -------
    detect : callable (h, w) uint8 -> Detection
        Refuses degenerate shapes (:func:`check_frame_shape`) before it looks.
    """
    from autonav.perception.detect import ClassicalDetector, ClassicalSettings

    if kind == "cascade":
        det: Callable[[NDArray[np.uint8]], Detection] = CascadeDetector(
            CascadeSettings(radius_px=radius_px, radius_known=radius_known, invert=invert, model_path=model_path)
        )
    elif kind == "learned":
        from autonav.perception.learned import LearnedDetector, LearnedSettings

        # Show a round robot at the net's training size; never upsample.
        scale = max(0.25, min(1.0, NET_BEAD_RADIUS_PX / radius_px))
        det = LearnedDetector(LearnedSettings(model_path=model_path, invert=invert, extent_px=radius_px, scale=scale))
    elif kind == "classical":
        det = ClassicalDetector(
            ClassicalSettings(
                robot_radius_px=radius_px, background_sigma_px=max(3 * radius_px, radius_px + 1), invert=invert
            )
        )
    else:
        raise SettingsError(f"unknown detector {kind!r}: cascade, learned or classical")

    def detect(img: NDArray[np.uint8]) -> Detection:
        img = check_image(img)
        check_frame_shape(img)
        return det(img)

    return detect
