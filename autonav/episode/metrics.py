"""The metrics of a run, as pure functions of what the loop recorded (:class:`RunLog`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from autonav.geometry import LumenGeometry
from autonav.messages import ControlStatus, Route

FloatArray = NDArray[np.float64]
STAGES = ("perception", "estimation", "planning", "control", "total")


@dataclass
class RunLog:
    """Per-frame records of a run (for the metrics, tests and figures); index i is frame i."""

    t_s: list[float] = field(default_factory=list)
    truth_mm: list[FloatArray] = field(default_factory=list)
    estimate_mm: list[FloatArray] = field(default_factory=list)
    estimate_valid: list[bool] = field(default_factory=list)
    frequency_hz: list[float] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    control_status: list[ControlStatus] = field(default_factory=list)
    safety_hold: list[str | None] = field(default_factory=list)
    hidden: list[bool] = field(default_factory=list)
    velocities_mm_s: list[dict[str, float]] = field(default_factory=list)
    total_ms: list[float] = field(default_factory=list)
    timings_ms: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in STAGES})
    lateral_mm: list[tuple[float, float]] = field(default_factory=list)  # (image plane, 3-D), frames with a route
    twin_error_mm: list[float] = field(default_factory=list)  # frames with a valid estimate
    contact_s: list[float] = field(default_factory=list)
    clips: list[int] = field(default_factory=list)
    penetrated: list[bool] = field(default_factory=list)


def stats(xs: Sequence[float]) -> dict[str, float]:
    """p50, p99 and max of a sample (zeros when empty), rounded to 4 decimals."""
    if not len(xs):
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    a = np.asarray(xs)
    return {
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
    }


def rms(xs: Sequence[float], digits: int = 4) -> float | None:
    """Root mean square, or None for no samples."""
    return round(float(np.sqrt(np.mean(np.square(xs)))), digits) if len(xs) else None


def lateral_errors(route: Route, p: FloatArray) -> tuple[float, float]:
    """Distance from ``p`` to the route: in the imaging (x-y) plane, and in 3-D, mm.

    The in-plane figure is what the twin shows under single-plane fluoroscopy (depth is not
    observable); the 3-D one includes where the robot rides on the wall of the channel.
    """
    P = route.points_mm
    seg_a, seg_b = P[:-1], P[1:]
    ab = seg_b - seg_a
    t = np.clip(np.einsum("ij,ij->i", p - seg_a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
    q = seg_a + t[:, None] * ab
    d3 = np.linalg.norm(q - p, axis=1)
    k = int(np.argmin(d3))
    d2 = np.linalg.norm((q[:, :2] - p[:2]), axis=1)
    return float(d2.min()), float(d3[k])


def penetrates(geometry: LumenGeometry, robot_radius_mm: float, p_mm: FloatArray, tol_mm: float = 0.05) -> bool:
    """Whether the robot's body crosses the lumen wall (checked independently of the simulator)."""
    inside = float(np.asarray(geometry.sdf(p_mm[None]))[0]) > 0.0
    clearance = float(geometry.wall_distance(p_mm[None])[0])
    return not inside or clearance < robot_radius_mm - tol_mm


def path_length_mm(start_mm: FloatArray, points_mm: Sequence[FloatArray]) -> float:
    """Length of the polyline from ``start_mm`` through ``points_mm``, mm."""
    if not len(points_mm):
        return 0.0
    P = np.vstack([np.asarray(start_mm)[None], np.asarray(points_mm)])
    return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())


def solver_failures(statuses: Sequence[ControlStatus]) -> int:
    """Frames whose control fell back after a solver failure."""
    return sum(1 for s in statuses if s is ControlStatus.FALLBACK)


def dose(pulses: int, photons_per_px_per_pulse: float) -> dict[str, float | int]:
    return {
        "pulses": pulses,
        "photons_per_px_per_pulse": photons_per_px_per_pulse,
        "photons_per_px_total": round(pulses * photons_per_px_per_pulse, 1),
    }
