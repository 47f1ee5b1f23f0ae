"""Depth priors for single-plane fluoroscopy: where along the beam the robot is, and how sure.

The image gives x and y; the lumen says which depths are possible there. :class:`CenterlineDepth`
takes the centerline point nearest to (x, y) in the image plane: z is its depth and the
standard deviation is that of a uniform position across the lumen's radius there (r / sqrt 3).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from autonav.errors import SettingsError

FloatArray = NDArray[np.float64]


class CenterlineDepth:
    """Depth from a centerline's points (n, 3) mm and lumen radii (n,) mm, twin frame."""

    def __init__(self, points_mm: FloatArray, radius_mm: FloatArray) -> None:
        pts = np.asarray(points_mm, float)
        rad = np.asarray(radius_mm, float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or rad.shape != (len(pts),):
            raise SettingsError("CenterlineDepth needs (n, 3) points and (n,) radii, n >= 1")
        self._z = pts[:, 2].copy()
        self._sigma = np.maximum(rad, 1e-3) / math.sqrt(3.0)
        self._tree = cKDTree(pts[:, :2])

    def __call__(self, x_mm: float, y_mm: float, sigma_xy_mm: float = 0.0) -> tuple[float, float]:
        _, i = self._tree.query((x_mm, y_mm))
        return float(self._z[i]), float(self._sigma[i])
