"""Text and scale for the twin: labels as textured planes, a scale bar of a round length.

meshcat has no text geometry, so a label is a small plane whose texture is the text drawn
by OpenCV: light letters on a dark plaque, legible on the light lumen and on meshcat's blue
background alike (a texture with an alpha channel drew nothing in Chromium's WebGL).
"""

from __future__ import annotations

import math

import numpy as np


def text_png(text: str, color_rgb: int, height_px: int = 40) -> tuple[bytes, float]:
    """The PNG of ``text`` on a dark plaque and its aspect ratio (width / height).

    Parameters
    ----------
    text : str
        ASCII text (OpenCV's Hershey fonts have no other glyphs; others become '?').
    color_rgb : int
        0xRRGGBB of the letters.
    height_px : int
        The texture's height in pixels.
    """
    import cv2

    text = text.encode("ascii", "replace").decode("ascii") or " "
    scale = height_px / 40.0
    thick = max(1, int(round(2 * scale)))
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    pad = int(round(6 * scale))
    w, h = tw + 2 * pad, height_px
    img = np.full((h, w, 3), 28, np.uint8)
    org = (pad, int(round(0.5 * (h + th) - 0.15 * base)))
    r, g, b = (color_rgb >> 16) & 255, (color_rgb >> 8) & 255, color_rgb & 255
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (b, g, r), thick, cv2.LINE_AA)
    ok, png = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 RGBA image
        raise RuntimeError("could not encode a label")
    return png.tobytes(), w / h


def scale_bar_length_mm(extent_mm: float) -> float:
    """A round length (1, 2 or 5 times a power of ten) near a fifth of ``extent_mm``."""
    target = max(float(extent_mm), 1e-6) / 5.0
    p = 10.0 ** math.floor(math.log10(target))
    for m in (5.0, 2.0, 1.0):
        if m * p <= target:
            return m * p
    return p


def length_text(mm: float) -> str:
    """``mm`` as written on the scale bar ('10 mm', '0.5 mm'): one unit, the twin's."""
    return f"{mm:g} mm"
