"""Messages passed between stages: one frozen dataclass each, units and frames in the names.

Arrays inside messages are made read-only on construction so a stage cannot change what
another stage already received.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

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


@dataclass(frozen=True)
class MagnetCommand:
    """What the arm is asked to do with the magnet, twin frame.

    Attributes
    ----------
    position_mm : (3,) float
        Magnet centre, mm.
    axis : (3,) float
        Unit spin axis (the magnet's moment turns about it, right-handed).
    frequency_hz : float
        Signed spin frequency, Hz (negative turns the other way: reverses a helix).
    timestamp_s : float
        When the command was issued, s.
    """

    position_mm: FloatArray
    axis: FloatArray
    frequency_hz: float
    timestamp_s: float = 0.0

    def __post_init__(self) -> None:
        _freeze(self)
        object.__setattr__(self, "frequency_hz", float(self.frequency_hz))
        object.__setattr__(self, "timestamp_s", float(self.timestamp_s))

    def to_json(self) -> dict[str, object]:
        return {
            "position_mm": [float(x) for x in self.position_mm],
            "axis": [float(x) for x in self.axis],
            "frequency_hz": self.frequency_hz,
            "timestamp_s": self.timestamp_s,
        }


@dataclass(frozen=True)
class Estimate:
    """The robot's estimated state, twin frame.

    Attributes
    ----------
    time_s : float
        Time the estimate refers to, s.
    position_mm : (3,) float
    velocity_mm_s : (3,) float
    covariance_mm2 : (3, 3) float
        Position covariance, mm^2.
    valid : bool
        False when the robot is lost (no usable measurement for too long).
    source : str
        "truth", "xray", ... (what produced it).
    """

    time_s: float
    position_mm: FloatArray
    velocity_mm_s: FloatArray
    covariance_mm2: FloatArray
    valid: bool = True
    source: str = "truth"

    def __post_init__(self) -> None:
        _freeze(self)


@dataclass(frozen=True)
class Frame:
    """One image with its time and, for simulated frames, the truth.

    Attributes
    ----------
    image : (h, w) uint8
        Display image, dense objects dark on a bright field (as on a C-arm monitor).
    time_s : float
    index : int
        Frame number; held frames (no new X-ray pulse) repeat the pulse index in ``pulse``.
    pulse : int
        Index of the X-ray pulse the image shows.
    truth_center_px : (2,) float or None
        Where the robot's centre projects, px (x right, y down), for simulated frames.
    lateral : Frame or None
        Biplane fluoroscopy: the lateral plane's frame taken with this one (its own pixels and
        calibration; :mod:`autonav.perception.biplane`). None for a single plane.
    """

    image: NDArray[np.uint8]
    time_s: float
    index: int
    pulse: int
    truth_center_px: FloatArray | None = None
    lateral: Frame | None = None

    def __post_init__(self) -> None:
        self.image.setflags(write=False)


@dataclass(frozen=True)
class Candidate:
    """One place that may be the robot, with the evidence for it (px, frame of the image).

    Attributes
    ----------
    center_px : (2,) float
        (x, y) px.
    radius_px : float
        The blob's size as found, px.
    score : float
        How robot-like, 0..1: the probability that it is the robot under the detector's
        calibration, or presence x (1 - exp(-cnr / 2)) without one.
    presence : float
        The learned net's presence probability there, 0..1.
    cnr : float
        Contrast-to-noise ratio measured in the image (positive: darker than its ring).
    accepted : bool
        Whether the evidence suffices for it to be the robot.
    roundness : float
        Of four directions through it, the least contrast against both neighbours over the
        greatest, 0..1 (a disc about 1, a rod near 0).
    elongation : float
        sqrt of the ratio of the principal second moments of its half-maximum region (1: round).
    length_px : float
        That region's extent along its major axis, px.
    extended : bool
        The region runs on past 10 radii: part of something larger (a wire, a bone's rim).
    """

    center_px: FloatArray
    radius_px: float
    score: float
    presence: float
    cnr: float
    accepted: bool
    roundness: float = 1.0
    elongation: float = 1.0
    length_px: float = 0.0
    extended: bool = False

    def to_json(self) -> dict[str, object]:
        return {
            "center_px": [round(float(v), 3) for v in self.center_px],
            "radius_px": round(float(self.radius_px), 2),
            "score": round(float(self.score), 4),
            "presence": round(float(self.presence), 4),
            "cnr": round(float(self.cnr), 2),
            "accepted": bool(self.accepted),
            "roundness": round(float(self.roundness), 3),
            "elongation": round(float(self.elongation), 2),
            "length_px": round(float(self.length_px), 1),
            "extended": bool(self.extended),
        }


@dataclass(frozen=True)
class Detection:
    """A detector's answer for one frame (px, x right, y down; pixel centres at integers).

    ``center_px`` and ``bbox_px`` are None when the robot was not found. ``candidates`` lists
    the places a detector weighed (the cascade: the winner first, then the runners-up).
    """

    center_px: FloatArray | None
    bbox_px: tuple[float, float, float, float] | None
    confidence: float
    detector: str
    candidates: tuple[Candidate, ...] = ()

    @property
    def found(self) -> bool:
        return self.center_px is not None

    def to_json(self) -> dict[str, object]:
        return {
            "center_px": None if self.center_px is None else [round(float(v), 3) for v in self.center_px],
            "bbox_px": None if self.bbox_px is None else [round(float(v), 2) for v in self.bbox_px],
            "confidence": round(float(self.confidence), 4),
            "detector": self.detector,
            "candidates": [c.to_json() for c in self.candidates],
        }


class ControlStatus(enum.Enum):
    """What a control stage did (replaces parsing status strings)."""

    OK = "ok"
    HOLD = "hold"  # nothing to do or must not move (robot lost, at the goal, no contact to act on)
    FALLBACK = "fallback"  # a solver failed: magnet held, rotation stopped


def _frozen_info(info: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return MappingProxyType(dict(info or {}))


@dataclass(frozen=True)
class Contact:
    """The wall the load (weight and magnetic pull) presses the robot onto, twin frame.

    Attributes
    ----------
    normal : (3,) float or None
        Unit inward normal of that wall, None when the robot touches no wall (no load, or
        the load points nowhere the lumen ends).
    wall_point_mm : (3,) float or None
        Where the load's line from the robot meets the wall, mm.
    gap_mm : float
        Distance from the robot's surface to that wall along the load, mm (inf without contact).
    support_normal : (3,) float or None
        Unit direction the wall holds the robot against, opposite the load (None without
        contact). The controllers track in the plane normal to it and roll with it: a robot
        pressed onto a curved wall settles where the wall faces the load (a round channel's
        bottom line), so the steep side under an off-centre estimate is not where it moves.
        In a flat phantom it equals ``normal``.
    """

    normal: FloatArray | None
    wall_point_mm: FloatArray | None = None
    gap_mm: float = math.inf
    support_normal: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.support_normal is None and self.normal is not None:
            object.__setattr__(self, "support_normal", self.normal)
        _freeze(self)


NO_CONTACT = Contact(None)


@dataclass(frozen=True)
class DesiredMotion:
    """A policy's answer (and an arbiter's): how the robot should move now, twin frame.

    Attributes
    ----------
    time_s : float
    velocity_mm_s : (3,) float
        Desired robot velocity, mm/s.
    horizon_mm : (n, 3) float
        Where the policy expects the robot over its horizon, mm (for the NMPC and display;
        empty for a policy without one).
    corridor_mm : (n,) float
        Lateral half-width allowed around each horizon point (lumen radius - robot radius -
        margin), mm.
    status : ControlStatus
    detail : str
        Why (for ``HOLD`` and ``FALLBACK``), or "" when OK.
    solve_ms : float
        Wall time of the policy, ms.
    move : int or None
        Straight move being made (1-based, stepwise bead policy), None otherwise.
    info : mapping
        Diagnostics (solver iterations, speed bound...), read-only.
    """

    time_s: float
    velocity_mm_s: FloatArray
    horizon_mm: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    corridor_mm: FloatArray = field(default_factory=lambda: np.zeros(0))
    status: ControlStatus = ControlStatus.OK
    detail: str = ""
    solve_ms: float = 0.0
    move: int | None = None
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _freeze(self)
        object.__setattr__(self, "info", _frozen_info(self.info))

    @classmethod
    def hold(cls, t_s: float, why: str, move: int | None = None) -> DesiredMotion:
        """Do not move (zero velocity), with the reason."""
        return cls(t_s, np.zeros(3), status=ControlStatus.HOLD, detail=why, move=move)


@dataclass(frozen=True)
class Actuation:
    """What the actuation stage made of a desired motion.

    Attributes
    ----------
    command : MagnetCommand
        Within the arm's limits (the supervisor checks again).
    status : ControlStatus
    detail : str
    solve_ms : float
        Wall time of the actuation stage, ms.
    info : mapping
        Diagnostics (frequency limit, magnet distance, axis alignment...), read-only.
    """

    command: MagnetCommand
    status: ControlStatus = ControlStatus.OK
    detail: str = ""
    solve_ms: float = 0.0
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "info", _frozen_info(self.info))


@dataclass(frozen=True)
class OperatorInput:
    """A person's command at one instant (keyboard, gamepad, 3-D mouse...), twin frame.

    Attributes
    ----------
    time_s : float
    velocity_mm_s : (3,) float
        Requested robot velocity, mm/s.
    deadman : bool
        The enabling switch is held; released means stop.
    """

    time_s: float
    velocity_mm_s: FloatArray
    deadman: bool = True

    def __post_init__(self) -> None:
        _freeze(self)
