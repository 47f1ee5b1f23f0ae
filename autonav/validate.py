"""The checks at the edges: numbers finite and in range, types as stated, sizes within limits.

Every input that comes from outside (command-line arguments, world and calibration files,
images, videos, meshes) passes through these before it reaches a library, so a bad value is
named with its range instead of failing deep inside NumPy, OpenCV or trimesh. The limits
are stated here once; the README's "Limits" table lists them.
"""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path
from typing import Any, TypeGuard

from autonav.errors import SettingsError

# Images: a C-arm's flat panel is at most about 3k x 3k; 16.8 Mpx (4096 x 4096) bounds the
# detector's working memory (about 1.5 GB) on a 16-bit frame.
MAX_IMAGE_SIDE_PX = 8192
MAX_IMAGE_PIXELS = 4096 * 4096
# A world's simulated image: the renderer holds several float64 copies of it.
MAX_WORLD_IMAGE_SIDE_PX = 4096
# Meshes: faces a lumen may have (the extraction's time and memory are stated up to 400k).
MAX_MESH_FACES = 2_000_000
MAX_MESH_BYTES = 512 << 20  # a mesh file over 512 MiB (10M binary STL faces) is refused before it is read
# Frames per second of any source, pulses per second of a C-arm (cine tops out at 60).
MAX_FPS = 1000.0
MAX_PULSE_RATE_PPS = 120.0
# Simulated time of one run.
MAX_RUN_TIME_S = 86_400.0


def is_number(value: Any) -> TypeGuard[float]:
    """A real number that is not a bool (TOML ``true`` and JSON ``true`` are not 1)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def number(
    name: str,
    value: Any,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
    integer: bool = False,
    error: type[Exception] = SettingsError,
) -> float:
    """``value`` as a float, or ``error`` naming ``name``, the value and the allowed range.

    Parameters
    ----------
    name : str
        What the value is, as the user wrote it (``--radius-px``, ``imaging.pulse_rate_pps``).
    lo, hi : float
        The range; closed unless ``lo_open`` / ``hi_open``.
    unit : str
        Unit written after the range (``px``, ``mm``, ``s``).
    integer : bool
        The value must be a whole number.
    """
    if not is_number(value):
        raise error(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise error(f"{name} must be finite, got {value!r}")
    if integer and v != int(v):
        raise error(f"{name} must be a whole number, got {value!r}")
    below = v <= lo if lo_open else v < lo
    above = v >= hi if hi_open else v > hi
    if below or above:
        raise error(f"{name} must be in {range_text(lo, hi, lo_open, hi_open, unit)}, got {value!r}")
    return v


def range_text(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False, unit: str = "") -> str:
    """``(0, 200] px`` style text of a range."""
    a = "(" if lo_open or lo == -math.inf else "["
    b = ")" if hi_open or hi == math.inf else "]"
    lo_s = "-inf" if lo == -math.inf else f"{lo:g}"
    hi_s = "inf" if hi == math.inf else f"{hi:g}"
    return f"{a}{lo_s}, {hi_s}{b}" + (f" {unit}" if unit else "")


def input_file(path: str | os.PathLike[str], what: str, max_bytes: int, error: type[Exception] = SettingsError) -> Path:
    """``path`` as a Path if it is a non-empty file of at most ``max_bytes``, else ``error`` saying which."""
    p = Path(path)
    if not p.is_file():
        raise error(f"{p}: {what} not found")
    size = p.stat().st_size
    if size == 0:
        raise error(f"{p}: empty file")
    if size > max_bytes:
        raise error(f"{p}: file of {size / 2**20:.0f} MiB is over the {max_bytes >> 20} MiB limit")
    return p


def image_size(name: str, width_px: int, height_px: int, error: type[Exception] = SettingsError) -> None:
    """Refuse an image over :data:`MAX_IMAGE_SIDE_PX` a side or :data:`MAX_IMAGE_PIXELS` in all."""
    if width_px < 1 or height_px < 1:
        raise error(f"{name}: image is empty ({width_px} x {height_px} px)")
    if max(width_px, height_px) > MAX_IMAGE_SIDE_PX or width_px * height_px > MAX_IMAGE_PIXELS:
        raise error(
            f"{name}: image of {width_px} x {height_px} px is over the limit "
            f"({MAX_IMAGE_PIXELS / 1e6:.1f} Mpx, {MAX_IMAGE_SIDE_PX} px a side); downscale it first"
        )
