"""Messages passed between stages: one frozen dataclass each, units and frames in the names.

Arrays inside messages are made read-only on construction so a stage cannot change what
another stage already received.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _freeze(obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray):
            a = np.array(v, dtype=float, copy=True)
            a.setflags(write=False)
            object.__setattr__(obj, f.name, a)


@dataclass(frozen=True)
class Route:
    """A planned route through the lumen, twin frame.

    Attributes
    ----------
    points_mm : (n, 3) float
        Resampled polyline from the start to the goal, mm.
    radius_mm : (n,) float
        Lumen radius (distance to the wall) at each point, mm.
    arc_length_mm : (n,) float
        Arc length from the start, mm.
    tangent : (n, 3) float
        Unit tangent at each point.
    curvature_per_mm : (n,) float
        Curvature |dT/ds| at each point, 1/mm.
    moves_mm : (k + 1, 3) float
        Waypoints of ``k`` straight moves that stay inside the lumen with the robot's clearance.
    robot_radius_mm : float
        Radius of the robot the route was planned for, mm.
    margin_mm : float
        Clearance margin beyond the robot radius, mm.
    """

    points_mm: FloatArray
    radius_mm: FloatArray
    arc_length_mm: FloatArray
    tangent: FloatArray
    curvature_per_mm: FloatArray
    moves_mm: FloatArray
    robot_radius_mm: float
    margin_mm: float

    def __post_init__(self) -> None:
        _freeze(self)

    @property
    def length_mm(self) -> float:
        return float(self.arc_length_mm[-1]) if len(self.arc_length_mm) else 0.0

    @property
    def n_moves(self) -> int:
        return max(0, len(self.moves_mm) - 1)

    @property
    def min_radius_mm(self) -> float:
        return float(self.radius_mm.min())

    def closest(self, p_mm: FloatArray) -> tuple[int, float]:
        """Index of the route point nearest to ``p_mm`` and its distance, mm."""
        d = np.linalg.norm(self.points_mm - np.asarray(p_mm, float), axis=1)
        i = int(np.argmin(d))
        return i, float(d[i])
