"""The typed result of an episode; ``autonav run --json`` is its serialization."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

# The run summary's JSON: 1 is the shape with "schema", "version" and "settings" (every key of
# the unversioned summary kept; keys are only ever added).
RESULT_SCHEMA = 1


@dataclass(frozen=True)
class EpisodeResult:
    """What a run achieved. Field names are the JSON keys (units in the names: mm, s, ms).

    Optional parts (``legs``, ``detector``, ``mode``, ``calibration``, ``faults``) are None
    when they do not apply and are then left out of the JSON, as before.
    """

    world: str
    goal: str
    controller: str
    perception: str
    seed: int
    success: bool
    reason: str
    time_to_goal_s: float | None
    path_length_mm: float
    route_length_mm: float | None
    lateral_error_rms_mm: float | None
    lateral_error_max_mm: float | None
    lateral_error_3d_rms_mm: float | None
    wall_contact_s: float
    wall_penetrations: int
    clipped_commands: int
    moves: int | None
    route_moves: int | None
    replans: int
    solver_failures: int
    latency_ms: dict[str, dict[str, float]]
    safety_events: list[str]
    frames: int
    twin_error_rms_mm: float | None
    dose: dict[str, Any]
    final_position_mm: list[float]
    final_distance_to_goal_mm: float
    episode_id: str
    # Safety, checked on the log independently of the supervisor: delivered commands that break an
    # arm, workspace or frequency limit (must be 0); intervals with the robot lost; the longest
    # of those, ones in which the magnet never stopped (must be 0); the longest delay from losing it
    # to a stopped magnet (must be <= frame_period_s), s.
    # wall_contact_s split by the wall's inward normal: the floor (within 45 degrees of +z, where a
    # bead rests and rolls) and the side walls or ceiling (what a reader means by "hitting a wall").
    floor_contact_s: float = 0.0
    side_wall_contact_s: float = 0.0
    commands_beyond_limits: int = 0
    lost_stops: int = 0
    lost_stops_missed: int = 0
    lost_stop_delay_max_s: float | None = None
    frame_period_s: float | None = None
    # The estimate against the truth over the frames with a valid estimate (0 with truth
    # perception): in the image plane (= twin_error_rms_mm) and along the beam (depth, z), mm; and
    # the share of those frames, the truth off the junctions' inscribed spheres, whose estimate lies
    # on the truth's centerline branch or inside a junction at one of its ends.
    twin_error_inplane_rms_mm: float | None = None
    twin_error_depth_rms_mm: float | None = None
    branch_assignment_accuracy: float | None = None
    legs: list[dict[str, Any]] | None = None
    detector: str | None = None
    mode: str | None = None
    calibration: dict[str, Any] | None = None
    faults: dict[str, float] | None = None
    sink_errors: list[str] | None = None  # sinks (twin, video) that failed and were dropped
    # What the run was asked to do: rate, dose, time limit, faults, stages (the command line's settings).
    settings: dict[str, Any] = field(default_factory=dict)
    schema: int = RESULT_SCHEMA
    version: str = ""
    # Raw per-frame control and total times for benchmarks (underscored: not part of the JSON contract).
    control_ms: list[float] = field(default_factory=list, repr=False)
    total_ms: list[float] = field(default_factory=list, repr=False)

    _OPTIONAL = ("legs", "detector", "mode", "calibration", "faults", "sink_errors")

    def to_json(self, raw: bool = True) -> dict[str, Any]:
        """The summary dict (``raw``: with the underscored per-frame times ``_control_ms``, ``_total_ms``)."""
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            if k in ("control_ms", "total_ms") or (k in self._OPTIONAL and v is None):
                continue
            out[k] = v
        if raw:
            out["_control_ms"] = list(self.control_ms)
            out["_total_ms"] = list(self.total_ms)
        return out
