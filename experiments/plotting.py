"""A small line-plot writer on OpenCV (the project has no plotting dependency)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

COLORS = [(200, 80, 30), (30, 120, 220), (40, 160, 40), (150, 40, 160), (0, 0, 0)]


def line_plot(
    path: str | Path,
    series: Sequence[tuple],
    xlabel: str,
    ylabel: str,
    title: str,
    logy: bool = False,
    size: tuple[int, int] = (800, 520),
) -> None:
    """Write a PNG with one polyline per (label, x, y) or (label, x, y, bgr) series."""
    w, h = size
    ml, mr, mt, mb = 80, 20, 40, 60
    img = np.full((h, w, 3), 255, np.uint8)
    xs = np.concatenate([np.asarray(s[1], float) for s in series])
    ys = np.concatenate([np.asarray(s[2], float) for s in series])
    ys_t = np.log10(np.maximum(ys, 1e-12)) if logy else ys
    x0, x1 = float(xs.min()), float(xs.max())
    y0, y1 = float(np.nanmin(ys_t)), float(np.nanmax(ys_t))
    if y1 == y0:
        y1 = y0 + 1
    if not logy:
        y0 = min(y0, 0.0)
    pad = 0.05 * (y1 - y0)
    y0, y1 = y0 - pad, y1 + pad

    def px(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        yt = np.log10(np.maximum(y, 1e-12)) if logy else y
        u = ml + (np.asarray(x) - x0) / max(x1 - x0, 1e-12) * (w - ml - mr)
        v = h - mb - (yt - y0) / (y1 - y0) * (h - mt - mb)
        return np.column_stack([u, v])

    cv2.rectangle(img, (ml, mt), (w - mr, h - mb), (0, 0, 0), 1)
    for k in range(6):
        xv = x0 + k * (x1 - x0) / 5
        u = int(ml + k * (w - ml - mr) / 5)
        cv2.line(img, (u, h - mb), (u, h - mb + 5), (0, 0, 0), 1)
        cv2.putText(img, f"{xv:.3g}", (u - 18, h - mb + 22), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
        yv = y0 + k * (y1 - y0) / 5
        v = int(h - mb - k * (h - mt - mb) / 5)
        cv2.line(img, (ml - 5, v), (ml, v), (0, 0, 0), 1)
        lab = f"{10**yv:.3g}" if logy else f"{yv:.3g}"
        cv2.putText(img, lab, (5, v + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, xlabel, (w // 2 - 60, h - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    cv2.putText(img, ylabel, (5, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    cv2.putText(img, title, (ml + 10, mt - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    k_label = 0
    for i, ser in enumerate(series):
        label, x, y = ser[0], ser[1], ser[2]
        col = ser[3] if len(ser) > 3 else COLORS[i % len(COLORS)]  # type: ignore[misc]
        pts = px(np.asarray(x, float), np.asarray(y, float))
        cv2.polylines(img, [np.round(pts).astype(np.int32)], False, col, 2, cv2.LINE_AA)
        for q in pts:
            cv2.circle(img, (int(q[0]), int(q[1])), 3, col, -1)
        if label:
            cv2.putText(img, label, (w - mr - 260, mt + 20 + 20 * k_label), cv2.FONT_HERSHEY_SIMPLEX, 0.5, col, 1)
            k_label += 1
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)


def histogram(
    path: str | Path, values: np.ndarray, bins: int, xlabel: str, title: str, size: tuple[int, int] = (800, 520)
) -> None:
    """Write a PNG histogram of ``values`` (counts per bin)."""
    v = np.asarray(values, float)
    counts, edges = np.histogram(v, bins=bins)
    w, h = size
    ml, mr, mt, mb = 80, 20, 40, 60
    img = np.full((h, w, 3), 255, np.uint8)
    cv2.rectangle(img, (ml, mt), (w - mr, h - mb), (0, 0, 0), 1)
    cmax = max(int(counts.max()), 1)
    bw = (w - ml - mr) / len(counts)
    for i, c in enumerate(counts):
        x0 = int(ml + i * bw)
        y0 = int(h - mb - c / cmax * (h - mt - mb))
        cv2.rectangle(img, (x0 + 1, y0), (int(x0 + bw) - 1, h - mb), COLORS[0], -1)
    for k in range(6):
        u = int(ml + k * (w - ml - mr) / 5)
        xv = edges[0] + k * (edges[-1] - edges[0]) / 5
        cv2.putText(img, f"{xv:.3g}", (u - 18, h - mb + 22), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
        v_ = int(h - mb - k * (h - mt - mb) / 5)
        cv2.putText(img, f"{cmax * k / 5:.0f}", (5, v_ + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, xlabel, (w // 2 - 60, h - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    cv2.putText(img, "count", (5, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    cv2.putText(img, title, (ml + 10, mt - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
