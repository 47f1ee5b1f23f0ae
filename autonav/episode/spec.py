"""The episode spec: everything that defines a closed-loop run, as plain data.

An :class:`EpisodeSpec` names the world (an id or a path; a generated world is passed to the
builder as a :class:`~autonav.world.World`) and the seed, and holds one small spec per
component. It is frozen, validated on construction, serializable to JSON and TOML and back,
and hashes to a stable id (the same spec gives the same id in any process), so benchmarks
can store and deduplicate runs by it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field, fields
from typing import Any

from autonav.control.stack import ACTUATIONS, CONTROLLERS
from autonav.errors import SettingsError
from autonav.sim.faults import FaultSettings

PERCEPTIONS = ("xray", "truth")
PLACEMENTS = ("auto", "below", "above")
DETECTORS = ("learned", "classical")
MODES = ("cine", "ds")
FIELD_MODELS = ("cylinder", "dipole")
SPEC_SCHEMA = 1


@dataclass(frozen=True)
class PerceptionSpec:
    """Simulated X-ray frames through the detector and tracker (``"xray"``), or the true position (``"truth"``).

    ``planes``: 1 (single-plane fluoroscopy, depth from the estimator's prior) or 2 (biplane: a
    lateral C-arm at 90 degrees gives the depth, :mod:`autonav.perception.biplane`).
    """

    kind: str = "xray"
    detector: str = "learned"
    mode: str = "cine"
    dose_photons_per_px: float = 2000.0
    auto_calibrate: bool = True
    planes: int = 1

    def __post_init__(self) -> None:
        if self.kind not in PERCEPTIONS:
            raise SettingsError(f"unknown perception {self.kind!r} ({', '.join(PERCEPTIONS)})")
        if self.detector not in DETECTORS:
            raise SettingsError(f"unknown detector {self.detector!r} ({', '.join(DETECTORS)})")
        if self.mode not in MODES:
            raise SettingsError(f"mode must be 'cine' or 'ds', got {self.mode!r}")
        if not (self.dose_photons_per_px > 0 and math.isfinite(self.dose_photons_per_px)):
            raise SettingsError("dose_photons_per_px must be positive")
        if isinstance(self.planes, bool) or self.planes not in (1, 2):
            raise SettingsError(f"planes must be 1 (single plane) or 2 (biplane), got {self.planes!r}")


DEPTHS = ("lumen", "centerline", "start")


@dataclass(frozen=True)
class EstimatorSpec:
    """The Kalman tracker in the image plane, with depth from a prior.

    ``depth``: ``lumen`` (along the beam, the robot's chain of the lumen and the wall its load
    presses it onto: :class:`~autonav.perception.raydepth.LumenDepth`), ``centerline`` (the
    centerline's depth under the estimate) or ``start`` (the start's depth).

    ``magnification``: under a cone-beam C-arm, weigh in the depth the robot's apparent size
    gives (:class:`~autonav.perception.magnification.MagnificationCue`); no effect under the
    parallel camera, nor with two planes.
    """

    kind: str = "kalman"
    depth: str = "lumen"
    magnification: bool = True

    def __post_init__(self) -> None:
        if self.kind != "kalman":
            raise SettingsError(f"unknown estimator {self.kind!r} (kalman)")
        if self.depth not in DEPTHS:
            raise SettingsError(f"unknown depth prior {self.depth!r} ({', '.join(DEPTHS)})")


@dataclass(frozen=True)
class PlannerSpec:
    """Route planning and replanning."""

    replan_margin_mm: float = 1.0
    replan_interval_s: float = 0.5

    def __post_init__(self) -> None:
        if not (self.replan_margin_mm >= 0 and self.replan_interval_s >= 0):
            raise SettingsError("replan_margin_mm and replan_interval_s must be >= 0")


@dataclass(frozen=True)
class PolicySpec:
    """The controller: ``mpc`` (cascaded QP), ``nmpc`` (QP plan + full NMPC actuation) or ``pursuit``."""

    controller: str = "mpc"

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise SettingsError(f"unknown controller {self.controller!r} ({', '.join(CONTROLLERS)})")


@dataclass(frozen=True)
class ActuationSpec:
    """Velocity -> magnet command: ``auto`` (the controller's own: the map, or the NMPC for ``nmpc``), ``map`` or ``nmpc``.

    ``placement``: where the magnet rides. ``auto`` (the default) keeps it below the robot unless
    the planned route takes a branch that rises above the other at a joint, and then above it
    and to its side (:func:`~autonav.control.placement.choose_offset`: the robot rides the
    ceiling; measured on generated 3-D trees in the README); ``below`` always below (the control
    settings' ``magnet_offset_mm``: the robot rolls on the floor); ``above`` always above. Control
    settings handed to the builder keep their own ``magnet_offset_mm`` under ``auto``.
    """

    kind: str = "auto"
    placement: str = "auto"

    def __post_init__(self) -> None:
        if self.kind not in ACTUATIONS:
            raise SettingsError(f"unknown actuation {self.kind!r} ({', '.join(ACTUATIONS)})")
        if self.placement not in PLACEMENTS:
            raise SettingsError(f"unknown magnet placement {self.placement!r} ({', '.join(PLACEMENTS)})")


@dataclass(frozen=True)
class SinksSpec:
    """Where a run is shown or recorded (not part of the spec's id: they do not change the run).

    Attributes
    ----------
    view : bool
        Serve the live twin in meshcat on 127.0.0.1.
    record : str or None
        Path of a self-contained HTML replay.
    video : str or None
        Path of an MP4 of the X-ray frames with overlays.
    host : str
        The address the twin's server binds (127.0.0.1 unless the user asks for another).
    follow : bool
        The twin (live and recorded) keeps the robot at the centre of a close view.
    """

    view: bool = False
    record: str | None = None
    video: str | None = None
    host: str = "127.0.0.1"
    follow: bool = False


@dataclass(frozen=True)
class ArbiterSpec:
    """What blends the policy with an operator: ``identity`` (autonomous)."""

    kind: str = "identity"

    def __post_init__(self) -> None:
        if self.kind != "identity":
            raise SettingsError(f"unknown arbiter {self.kind!r} (identity)")


@dataclass(frozen=True)
class SafetySpec:
    """The supervisor: the magnet stops when the robot is unseen for longer than ``lost_timeout_s``."""

    lost_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        if not (0.0 < self.lost_timeout_s <= 30.0):
            raise SettingsError(f"lost_timeout_s must be in (0, 30] s, got {self.lost_timeout_s}")


@dataclass(frozen=True)
class RigSpec:
    """The simulated rig: field model, its randomness, and the background flow.

    ``flow_mean_mm_s`` (0: still fluid) is the mean of a Poiseuille flow down the lumen from the
    start's end, pulsing as mean x (1 + ``flow_pulse_amplitude`` sin(2 pi ``flow_pulse_hz`` t)).
    """

    field_model: str = "cylinder"
    start_jitter_mm: float = 0.3
    noise_mm_per_sqrt_s: float = 0.02
    flow_mean_mm_s: float = 0.0
    flow_pulse_hz: float = 0.0
    flow_pulse_amplitude: float = 0.0

    def __post_init__(self) -> None:
        if self.field_model not in FIELD_MODELS:
            raise SettingsError(f"field_model must be 'cylinder' or 'dipole', got {self.field_model!r}")
        if not (self.start_jitter_mm >= 0 and self.noise_mm_per_sqrt_s >= 0):
            raise SettingsError("start_jitter_mm and noise_mm_per_sqrt_s must be >= 0")
        flow = (self.flow_mean_mm_s, self.flow_pulse_hz, self.flow_pulse_amplitude)
        if not all(math.isfinite(x) for x in flow) or not (
            0 <= self.flow_mean_mm_s <= 100 and 0 <= self.flow_pulse_hz <= 10 and 0 <= self.flow_pulse_amplitude <= 1
        ):
            raise SettingsError(
                "flow: flow_mean_mm_s in [0, 100] mm/s, flow_pulse_hz in [0, 10] Hz, flow_pulse_amplitude in [0, 1]"
            )


_COMPONENTS: dict[str, type] = {
    "perception": PerceptionSpec,
    "estimator": EstimatorSpec,
    "planner": PlannerSpec,
    "policy": PolicySpec,
    "actuation": ActuationSpec,
    "arbiter": ArbiterSpec,
    "sinks": SinksSpec,
    "safety": SafetySpec,
    "rig": RigSpec,
    "faults": FaultSettings,
}


@dataclass(frozen=True)
class EpisodeSpec:
    """One closed-loop run, as plain data.

    Attributes
    ----------
    world : str
        World id (``maze-v1``) or path to a world.toml; for a world given to the builder as
        an object, its id.
    seed : int
    goal : str or None
        Goal name (the world's first when None), or several separated by commas, visited in turn.
    max_time_s : float
    pps : float or None
        Imaging (and control) rate, pulses per second (the world's when None).
    perception, estimator, planner, policy, actuation, arbiter, safety, rig, faults, sinks
        The component specs.
    """

    world: str
    seed: int = 0
    goal: str | None = None
    max_time_s: float = 120.0
    pps: float | None = None
    perception: PerceptionSpec = field(default_factory=PerceptionSpec)
    estimator: EstimatorSpec = field(default_factory=EstimatorSpec)
    planner: PlannerSpec = field(default_factory=PlannerSpec)
    policy: PolicySpec = field(default_factory=PolicySpec)
    actuation: ActuationSpec = field(default_factory=ActuationSpec)
    arbiter: ArbiterSpec = field(default_factory=ArbiterSpec)
    safety: SafetySpec = field(default_factory=SafetySpec)
    rig: RigSpec = field(default_factory=RigSpec)
    faults: FaultSettings = field(default_factory=FaultSettings)
    sinks: SinksSpec = field(default_factory=SinksSpec)

    def __post_init__(self) -> None:
        if self.sinks.video is not None and self.perception.kind != "xray":
            raise SettingsError("a video needs X-ray perception (frames to draw on)")
        if not isinstance(self.world, str) or not self.world:
            raise SettingsError("EpisodeSpec.world must be a world id or path")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise SettingsError(f"seed must be an integer, got {self.seed!r}")
        if not (self.max_time_s > 0 and math.isfinite(self.max_time_s)):
            raise SettingsError("max_time_s must be positive and finite")
        if self.pps is not None and not (0.5 <= self.pps <= 120):
            raise SettingsError("pps must be in [0.5, 120]")

    # -- serialization ----------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain data (nested dicts of str, int, float, bool, None)."""
        return {"schema": SPEC_SCHEMA, **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EpisodeSpec:
        """The spec from :meth:`to_dict`'s shape; unknown keys are refused by name, missing ones take defaults."""
        if not isinstance(data, dict):
            raise SettingsError("an episode spec must be a table")
        d = dict(data)
        schema = d.pop("schema", SPEC_SCHEMA)
        if schema != SPEC_SCHEMA:
            raise SettingsError(f"unsupported episode spec schema {schema!r} (this autonav reads {SPEC_SCHEMA})")
        top = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - top)
        if unknown:
            raise SettingsError(f"unknown episode spec key(s): {', '.join(unknown)}")
        for name, typ in _COMPONENTS.items():
            if name in d:
                sub = d[name]
                if not isinstance(sub, dict):
                    raise SettingsError(f"[{name}] must be a table")
                known = {f.name for f in fields(typ)}
                bad = sorted(set(sub) - known)
                if bad:
                    raise SettingsError(f"[{name}] unknown key(s): {', '.join(bad)}")
                d[name] = typ(**sub)
        try:
            return cls(**d)
        except TypeError as exc:
            raise SettingsError(f"bad episode spec: {exc}") from None

    def to_json(self) -> str:
        """Canonical JSON (sorted keys, compact): equal specs give equal text."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> EpisodeSpec:
        try:
            return cls.from_dict(json.loads(text))
        except json.JSONDecodeError as exc:
            raise SettingsError(f"episode spec is not valid JSON ({exc})") from None

    def to_toml(self) -> str:
        """TOML text (None values are left out: they are the defaults)."""
        d = self.to_dict()
        lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict) and v is not None]
        for k, v in d.items():
            if isinstance(v, dict):
                lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items() if vv is not None]
        return "\n".join(lines) + "\n"

    @classmethod
    def from_toml(cls, text: str) -> EpisodeSpec:
        try:
            return cls.from_dict(tomllib.loads(text))
        except tomllib.TOMLDecodeError as exc:
            raise SettingsError(f"episode spec is not valid TOML ({exc})") from None

    @property
    def id(self) -> str:
        """Stable id: the first 16 hex digits of the SHA-256 of the canonical JSON, sinks left out."""
        d = self.to_dict()
        d.pop("sinks")
        if d["perception"].get("planes") == 1:
            d["perception"].pop("planes")  # added later: single-plane specs keep the ids they had
        if d["estimator"].get("magnification") is True:
            d["estimator"].pop("magnification")  # added later too, on by default
        if d["actuation"].get("placement") == "auto":
            d["actuation"].pop("placement")  # and this
        return hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            return "inf" if v > 0 else ("-inf" if v < 0 else "nan")
        return repr(v)
    return json.dumps(str(v))  # a basic TOML string is a JSON string
