"""The learned detector: a small fully-convolutional heatmap net run by onnxruntime.

The model (``autonav/models/heatmap_v1.onnx``, made by ``experiments/train_detector.py`` from
seeded synthetic crops; no downloaded weights) maps a grey uint8 image of any size to two
stride-2 logit maps: presence per cell and location. Decoding follows the lesson measured in
``shared/reference/perception.md``: the argmax of the presence map picks the cell, then a
soft-argmax of the location logits in a (2k+1)^2-cell window around it gives the sub-pixel
centre. A global soft-argmax would be diluted by the background of a full frame.

Pixel convention: x right, y down, pixel centres at integer coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from autonav.errors import SettingsError
from autonav.messages import Detection
from autonav.perception.detect import check_image, crop_roi

FloatArray = NDArray[np.float64]
STRIDE = 2


def default_model_path(robot_kind: str | None = None) -> Path:
    """The packaged model file for a robot kind.

    ``heatmap_v1.onnx`` (beads, helices, any round dark object; stages 1-2 of
    ``experiments/train_detector.py``) is the default; ``heatmap_helix_v1.onnx`` is that net
    fine-tuned on helices rendered by the simulator's camera (stages 3-4): about 0.25 px
    instead of 0.35 px on helices, but twice the error on beads, so each kind gets its own.
    """
    name = "heatmap_helix_v1.onnx" if robot_kind == "helix" else "heatmap_v1.onnx"
    return Path(str(resources.files("autonav") / "models" / name))


def resolve_model(name_or_path: str | Path) -> Path:
    """A packaged model by name (``heatmap_v1``, ``heatmap_v2``, ``heatmap_helix_v1``) or a file.

    ``heatmap_v2`` is ``heatmap_v1`` fine-tuned on the project's own crops and on crops of the
    second renderer's six acquisition chains (``experiments/detector_lodo.py``), with the
    cascade's calibration beside it (``heatmap_v2.cascade.json``); it is not the default yet
    (it takes the simulator's small fiducial balls for beads, see the README).
    """
    p = Path(name_or_path)
    if p.suffix == "" and not p.exists():
        packaged = Path(str(resources.files("autonav") / "models" / f"{p.name}.onnx"))
        if packaged.is_file():
            return packaged
        raise SettingsError(f"{name_or_path}: neither a model file nor a packaged model (heatmap_v1, heatmap_v2, ...)")
    return p


@dataclass(frozen=True)
class LearnedSettings:
    """Settings of :class:`LearnedDetector`.

    Attributes
    ----------
    model_path : Path or None
        ONNX file; None for the packaged model.
    presence_threshold : float
        Below this presence probability the answer is "none". 0.8 was chosen on held-out
        synthetic frames (seeds 50200-50201: robot-free frames with fiducials, the magnet in
        view, DS and low dose), where 0.5 let 3-27 % false detections through in DS mode.
    window_cells : int
        Half-width k of the soft-argmax window, in output cells ((2k+1)^2 cells).
    scale : float
        Resampling applied before the net (0 < scale <= 4; < 1 searches at reduced resolution,
        > 1 enlarges a robot smaller than the net was trained on).
    threads : int
        onnxruntime intra-op threads (1 is fastest for a net this small on a loaded machine).
    invert : bool
        Dense objects are bright in the source (the net expects them dark, as on a C-arm monitor).
    extent_px : float
        Half-size of the reported bounding box when the blob's extent cannot be measured, px.
    views : {1, 2, 4}
        Average the centres found in this many views of the image: as is, turned by 180
        degrees, and mirrored left-right and top-bottom (each view costs one more net run).
    view_px : int
        Side of the crop around the first answer that the other views look at, px of the net's
        input (0: the whole input).
    require_agreement : bool
        With ``views`` > 1, answer "none" unless the turned view also finds the robot, within
        3 px: a robot is seen in both, a noise pattern seldom (on held-out robot-free helix
        frames at low dose, DS, this took false detections from 10/540 to 0/540 and cost 3 %
        of the detections at 100 photons/px).
    tile_px : int
        Where a search of the whole frame (no ``roi``) finds nothing, tiles of this side (px of the net's input,
        overlapping by a quarter) are searched again, each standardised on its own as the
        training crops were (0: never).
    """

    model_path: Path | None = None
    presence_threshold: float = 0.8
    window_cells: int = 3
    scale: float = 1.0
    threads: int = 1
    invert: bool = False
    extent_px: float = 8.0
    views: int = 1
    view_px: int = 0
    require_agreement: bool = True
    tile_px: int = 128

    def __post_init__(self) -> None:
        if not (0.0 < self.presence_threshold < 1.0):
            raise SettingsError(f"presence_threshold must be in (0, 1), got {self.presence_threshold}")
        if self.window_cells < 1 or not (0.0 < self.scale <= 4.0) or self.threads < 1 or self.extent_px <= 0:
            raise SettingsError("window_cells >= 1, 0 < scale <= 4, threads >= 1 and extent_px > 0 required")
        if self.views not in (1, 2, 4):
            raise SettingsError(f"views must be 1, 2 or 4, got {self.views}")
        if self.view_px < 0 or self.view_px % 4:
            raise SettingsError(f"view_px must be 0 or a positive multiple of 4, got {self.view_px}")
        if self.tile_px != 0 and (self.tile_px < 32 or self.tile_px % 4):
            raise SettingsError(f"tile_px must be 0 or a multiple of 4 of at least 32, got {self.tile_px}")
        if self.model_path is not None and not Path(self.model_path).is_file():
            raise SettingsError(f"{self.model_path}: model file not found")


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x)) if x > -50 else 0.0


def decode(
    logits: NDArray[np.float32], window_cells: int = 3, allowed: NDArray[np.bool_] | None = None
) -> tuple[FloatArray, float]:
    """Argmax of presence, then local soft-argmax of location.

    Parameters
    ----------
    logits : (2, h, w) float
        Channel 0 location logits, channel 1 presence logits, one cell per STRIDE x STRIDE px.
    window_cells : int
        Half-width of the soft-argmax window in cells.
    allowed : (h, w) bool, optional
        Cells where the robot may be (e.g. over the lumen); the presence peak is sought there only.

    Returns
    -------
    center_px : (2,) float
        (x, y) in the net's input pixels.
    presence : float
        Probability that the robot is in the image, 0..1.
    """
    loc, pres = logits[0], logits[1]
    if allowed is not None:
        if not allowed.any():
            return np.zeros(2), 0.0
        pres = np.where(allowed, pres, np.float32(-1e4))
    i0_, j0_ = np.unravel_index(int(np.argmax(pres)), pres.shape)
    i, j = int(i0_), int(j0_)
    presence = _sigmoid(float(pres[i, j]))
    # The presence peak finds the robot; the location logits' own peak nearby centres the window
    # (a large bead has a broad presence plateau, and a window cut off-centre biases the mean).
    r = 2 * window_cells
    a0, a1 = max(0, i - r), min(pres.shape[0], i + r + 1)
    b0, b1 = max(0, j - r), min(pres.shape[1], j + r + 1)
    di, dj = np.unravel_index(int(np.argmax(loc[a0:a1, b0:b1])), (a1 - a0, b1 - b0))
    i, j = a0 + int(di), b0 + int(dj)
    k = window_cells
    i0, i1 = max(0, i - k), min(pres.shape[0], i + k + 1)
    j0, j1 = max(0, j - k), min(pres.shape[1], j + k + 1)
    win = loc[i0:i1, j0:j1].astype(np.float64)
    p = np.exp(win - win.max())
    p /= p.sum()
    ys = np.arange(i0, i1) * STRIDE + (STRIDE - 1) / 2
    xs = np.arange(j0, j1) * STRIDE + (STRIDE - 1) / 2
    cx = float((p.sum(axis=0) * xs).sum())
    cy = float((p.sum(axis=1) * ys).sum())
    return np.array([cx, cy]), presence


def blob_bbox(img: NDArray[np.uint8], center_px: FloatArray, max_half_px: float) -> tuple[float, float, float, float]:
    """Bounding box (x0, y0, x1, y1) px of the dark blob around ``center_px`` (half-depth threshold)."""
    h, w = img.shape
    r = int(math.ceil(max_half_px))
    cx, cy = int(round(center_px[0])), int(round(center_px[1]))
    x0, x1 = max(0, cx - r), min(w, cx + r + 1)
    y0, y1 = max(0, cy - r), min(h, cy + r + 1)
    win = cv2.GaussianBlur(img[y0:y1, x0:x1].astype(np.float32), (0, 0), 1.0)
    if win.size == 0:
        return (cx - 1.0, cy - 1.0, cx + 1.0, cy + 1.0)
    bg = float(np.percentile(win, 90))
    lo = float(win[min(cy - y0, win.shape[0] - 1), min(cx - x0, win.shape[1] - 1)])
    ys, xs = np.nonzero(win < 0.5 * (bg + lo)) if bg - lo > 2 else (np.array([]), np.array([]))
    if len(xs) == 0:
        return (cx - 2.0, cy - 2.0, cx + 2.0, cy + 2.0)
    return (float(x0 + xs.min()), float(y0 + ys.min()), float(x0 + xs.max()), float(y0 + ys.max()))


def _pt(x: float, y: float) -> FloatArray:
    return np.array([x, y], dtype=np.float64)


# Test-time views: (image -> view, view point -> image point for an image w px wide, h high).
# The net is not exactly equivariant to turns and mirrors; averaging its answers over a few
# of them cancels much of the error that depends on the helix's orientation in the image.
_VIEWS: tuple[tuple[Callable[[NDArray[Any]], NDArray[Any]], Callable[[FloatArray, int, int], FloatArray]], ...] = (
    (lambda a: a, lambda c, w, h: c),
    (lambda a: a[::-1, ::-1], lambda c, w, h: _pt(w - 1 - c[0], h - 1 - c[1])),
    (lambda a: a[:, ::-1], lambda c, w, h: _pt(w - 1 - c[0], c[1])),
    (lambda a: a[::-1, :], lambda c, w, h: _pt(c[0], h - 1 - c[1])),
)


class LearnedDetector:
    """Heatmap net via onnxruntime behind the :class:`~autonav.perception.detect.Detector` protocol."""

    name = "learned"

    def __init__(self, settings: LearnedSettings | None = None) -> None:
        import onnxruntime as ort

        self.s = settings or LearnedSettings()
        path = self.s.model_path or default_model_path()
        if not Path(path).is_file():
            raise SettingsError(f"{path}: model file not found (the package ships heatmap_v1.onnx)")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = self.s.threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            self._sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for corrupt files
            raise SettingsError(f"{path}: not a loadable ONNX model ({type(exc).__name__})") from None
        self._input = self._sess.get_inputs()[0].name
        self.model_path = Path(path)
        # Where the robot may be, (h, w) bool in full-frame px (None: anywhere); set by the localizer.
        self.allowed: NDArray[np.bool_] | None = None

    def logits(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """(2, ceil(h/2), ceil(w/2)) logits of a checked grey image (no resampling).

        The image is padded (edge values, bottom and right) to a multiple of 4 px: the net's
        stride-4 features are upsampled onto the stride-2 grid, which is exact only then.
        """
        h, w = image.shape
        ph, pw = (-h) % 4, (-w) % 4
        if ph or pw:
            image = np.asarray(cv2.copyMakeBorder(image, 0, ph, 0, pw, cv2.BORDER_REPLICATE), dtype=np.uint8)
        x = image.astype(np.float32)[None, None]
        out = self._sess.run(None, {self._input: x})[0]
        return np.asarray(out[0, :, : (h + 1) // 2, : (w + 1) // 2], dtype=np.float32)

    def _cells_allowed(
        self, shape: tuple[int, int], x0: int, y0: int, sx: float, sy: float
    ) -> NDArray[np.bool_] | None:
        """``self.allowed`` (full-frame px) sampled at the net's output cells for an input of ``shape``."""
        if self.allowed is None:
            return None
        h, w = (shape[0] + 1) // 2, (shape[1] + 1) // 2
        u = ((np.arange(w) * STRIDE + (STRIDE - 1) / 2 + 0.5) / sx - 0.5 + x0).round().astype(int)
        v = ((np.arange(h) * STRIDE + (STRIDE - 1) / 2 + 0.5) / sy - 0.5 + y0).round().astype(int)
        H, W = self.allowed.shape
        ok_u, ok_v = (u >= 0) & (u < W), (v >= 0) & (v < H)
        out = np.zeros((h, w), bool)
        sub = self.allowed[np.clip(v, 0, H - 1)][:, np.clip(u, 0, W - 1)]
        out[:] = sub & ok_v[:, None] & ok_u[None, :]
        return out

    def _locate_tiles(self, img: NDArray[np.uint8], x0: int, y0: int, sx: float, sy: float) -> tuple[FloatArray, float]:
        """The best answer over overlapping tiles of ``img`` (the net's input, resampled by sx, sy), px of ``img``."""
        t = int(self.s.tile_px)
        step = max(8, 2 * ((3 * t // 4) // 2))  # even: keeps the output cell grid
        h, w = img.shape
        ys = list(range(0, max(h - t, 0) + 1, step)) or [0]
        xs = list(range(0, max(w - t, 0) + 1, step)) or [0]
        if ys[-1] + t < h:
            ys.append(2 * (max(h - t, 0) // 2))
        if xs[-1] + t < w:
            xs.append(2 * (max(w - t, 0) // 2))
        best_c, best_p = np.zeros(2), 0.0
        for ty in ys:
            for tx in xs:
                tile = np.ascontiguousarray(img[ty : ty + t, tx : tx + t])
                allowed = self._cells_allowed(tile.shape, x0 + int(round(tx / sx)), y0 + int(round(ty / sy)), sx, sy)
                if allowed is not None and not allowed.any():
                    continue  # no lumen under this tile: the robot cannot be there
                c, p = self._locate(tile, allowed)
                if p > best_p:
                    best_c, best_p = c + (tx, ty), p
        return best_c, best_p

    def _locate(self, img: NDArray[np.uint8], allowed: NDArray[np.bool_] | None = None) -> tuple[FloatArray, float]:
        c, presence = decode(self.logits(img), self.s.window_cells, allowed)
        n_views = self.s.views
        if n_views > 1 and presence >= self.s.presence_threshold:
            # The other views look at a crop around the first answer only (each view is a net run).
            h, w = img.shape
            half = self.s.view_px // 2 if self.s.view_px else max(h, w)
            x0 = 2 * (max(0, min(int(round(c[0])) - half, w - 2 * half)) // 2)  # even: keeps the cell grid
            y0 = 2 * (max(0, min(int(round(c[1])) - half, h - 2 * half)) // 2)
            sub = img[y0 : y0 + 2 * half, x0 : x0 + 2 * half]
            sub_allowed = None
            if allowed is not None:
                sub_allowed = allowed[
                    y0 // 2 : y0 // 2 + (sub.shape[0] + 1) // 2, x0 // 2 : x0 // 2 + (sub.shape[1] + 1) // 2
                ]
            sh, sw = sub.shape
            acc, n = c.copy(), 1
            for k, (view, back) in enumerate(_VIEWS[1:n_views], start=1):
                a = None if sub_allowed is None else np.ascontiguousarray(view(sub_allowed))
                cv, pv = decode(self.logits(np.ascontiguousarray(view(sub))), self.s.window_cells, a)
                cv = back(cv, sw, sh) + (x0, y0)
                agrees = pv >= self.s.presence_threshold and float(np.hypot(*(cv - c))) < 3.0
                if agrees:
                    acc += cv
                    n += 1
                elif k == 1 and self.s.require_agreement:
                    # The turned view does not see the robot there: noise or clutter, not the robot.
                    return c, (pv if pv < self.s.presence_threshold else 0.0)
            c = acc / n
        return c, presence

    def __call__(
        self, image: NDArray[np.uint8], roi: tuple[int, int, int, int] | None = None, scale: float | None = None
    ) -> Detection:
        """Detect in ``image`` (or in ``roi`` = (x0, y0, x1, y1) px), optionally resampled by ``scale``."""
        img = check_image(image)
        if self.s.invert:
            img = 255 - img
        full = img
        img, x0, y0 = crop_roi(img, roi)
        if roi is not None and (img.shape[0] < 8 or img.shape[1] < 8):
            return Detection(None, None, 0.0, self.name)
        s = self.s.scale if scale is None else scale
        if s != 1.0:
            small = cv2.resize(  # type: ignore[assignment]
                img,
                (max(8, round(img.shape[1] * s)), max(8, round(img.shape[0] * s))),
                interpolation=cv2.INTER_AREA if s < 1.0 else cv2.INTER_LINEAR,
            )
            sx, sy = small.shape[1] / img.shape[1], small.shape[0] / img.shape[0]
            c, presence = self._locate(
                np.asarray(small, dtype=np.uint8), self._cells_allowed(small.shape, x0, y0, sx, sy)
            )
            c = np.array([(c[0] + 0.5) / sx - 0.5, (c[1] + 0.5) / sy - 0.5])
        else:
            small, sx, sy = img, 1.0, 1.0
            c, presence = self._locate(img, self._cells_allowed(img.shape, x0, y0, 1.0, 1.0))
        tiles = roi is None and self.s.tile_px and max(small.shape) > self.s.tile_px
        if presence < self.s.presence_threshold and tiles:
            # The net standardises its input by the image's own mean and spread. Over a whole
            # frame, fiducials, the block's edge and the open field widen that spread far beyond
            # the training crops', and a faint robot falls below the threshold there although a
            # crop around it finds it (a 1 mm helix in a 3-D tree: presence 0.02 in the frame,
            # 0.9 in a 96 px window). Tiles of about the training crops' size look again.
            ct, pt = self._locate_tiles(np.asarray(small, dtype=np.uint8), x0, y0, sx, sy)
            if pt > presence:
                c = np.array([(ct[0] + 0.5) / sx - 0.5, (ct[1] + 0.5) / sy - 0.5])
                presence = pt
        if presence < self.s.presence_threshold:
            return Detection(None, None, presence, self.name)
        center = c + (x0, y0)
        bbox = blob_bbox(full, center, 2.0 * self.s.extent_px)
        return Detection(center, bbox, presence, self.name)
