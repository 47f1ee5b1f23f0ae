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
    twin_error_mm: list[float] = field(default_factory=list)  # frames with a valid estimate: in the image plane
    twin_depth_error_mm: list[float] = field(default_factory=list)  # the same frames: along z (the beam)
    branch_match: list[bool] = field(default_factory=list)  # frames with a valid estimate off the junctions
    contact_s: list[float] = field(default_factory=list)
    floor_contact: list[bool] = field(default_factory=list)  # the step's contact was with the floor
    clips: list[int] = field(default_factory=list)
    penetrated: list[bool] = field(default_factory=list)
    frame_t_s: list[float] = field(default_factory=list)  # the frame's time (t_s is the time after the step)
    last_seen_s: list[float | None] = field(default_factory=list)  # the supervisor's "last seen" at each frame
    beyond_limits: list[int] = field(default_factory=list)  # limits each delivered command breaks (must be 0)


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


def lost_stops(
    t_s: Sequence[float],
    last_seen_s: Sequence[float | None],
    frequency_hz: Sequence[float],
    lost_timeout_s: float,
) -> tuple[int, int, float | None]:
    """Lost-robot stops: how many, how many never stopped the magnet, and the longest delay, s.

    The robot is lost from ``last_seen + lost_timeout_s`` (from the first frame when it was
    never seen); the magnet is stopped at the first frame of that interval whose applied
    rotation frequency is zero. An interval that ends (the robot seen again, the run over)
    before the magnet stopped is a missed stop. Checked on the log, independently of the
    supervisor's own bookkeeping.

    Parameters
    ----------
    t_s : (n,) float, s
        Frame times (the command of frame i is applied from ``t_s[i]``).
    last_seen_s : (n,) float or None, s
        When perception last saw the robot, as known at each frame.
    frequency_hz : (n,) float, Hz
        Applied rotation frequency at each frame.
    lost_timeout_s : float, s

    Returns
    -------
    stops : int
        Intervals in which the robot was lost.
    missed : int
        Of those, intervals in which the magnet never stopped.
    max_delay_s : float or None
        Longest delay from losing the robot to the stop, over the stopped intervals, s.
    """
    stops, missed, worst = 0, 0, None
    lost_from: float | None = None
    stopped = False
    t_first = float(t_s[0]) if len(t_s) else 0.0
    for t, seen, f in zip(t_s, last_seen_s, frequency_hz, strict=True):
        start = t_first if seen is None else seen + lost_timeout_s
        lost = seen is None or t > start + 1e-9
        if lost and lost_from is None:
            lost_from, stopped = start, False
            stops += 1
        if not lost and lost_from is not None:
            missed += 0 if stopped else 1
            lost_from = None
        if lost_from is not None and not stopped and f == 0.0:
            stopped = True
            d = max(0.0, t - lost_from)
            worst = d if worst is None else max(worst, d)
    if lost_from is not None and not stopped:
        missed += 1
    return stops, missed, worst


FLOOR_COS = 0.7  # a wall whose inward normal is within 45 degrees of "up" is the floor


def is_floor(wall_normal: FloatArray, up: FloatArray | None = None) -> bool:
    """Whether an inward wall normal (twin frame) belongs to the floor the robot rests on.

    ``up`` is against gravity (default +z).
    """
    n = np.asarray(wall_normal, float)
    u = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
    norm = float(np.linalg.norm(n)) * float(np.linalg.norm(u))
    return bool(norm > 0 and float(n @ u) / norm >= FLOOR_COS)


def contact_split_s(contact_s: Sequence[float], floor: Sequence[bool]) -> tuple[float, float]:
    """Contact time with the floor and with the side walls or ceiling, s (each step by its end normal)."""
    n = min(len(contact_s), len(floor))
    c = np.asarray(contact_s[:n], float)
    f = np.asarray(floor[:n], bool)
    return round(float(c[f].sum()), 4), round(float(c[~f].sum()), 4)
