"""Fault injection for closed-loop runs: ``--faults drop=0.3,spike_ms=80,...``.

Faults are drawn from a generator made from the run's seed, so a faulty run repeats exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from autonav.errors import SettingsError
from autonav.messages import Frame

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FaultSettings:
    """What goes wrong, and how often (fractions are per frame).

    Attributes
    ----------
    drop : float
        Fraction of frames that never arrive.
    false_positive : float
        Fraction of frames with a surgical clip somewhere else in the image.
    spike_ms : float
        Extra latency of a latency spike, ms: the command reaches the arm that much later.
    spike_rate : float
        Fraction of frames with a spike (when ``spike_ms`` > 0).
    frozen : float
        Fraction of frames where the video freezes (the previous image repeats).
    calib_mm : float
        Calibration error: the image <-> twin map is offset by this much, mm.
    hide_s, hide_at_s : float
        The robot is invisible (e.g. behind an occluder) for ``hide_s`` seconds from ``hide_at_s``.
    """

    drop: float = 0.0
    false_positive: float = 0.0
    spike_ms: float = 0.0
    spike_rate: float = 0.05
    frozen: float = 0.0
    calib_mm: float = 0.0
    hide_s: float = 0.0
    hide_at_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("drop", "false_positive", "spike_rate", "frozen"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise SettingsError(f"fault {name}={v}: must be a fraction in [0, 1]")
        for name in ("spike_ms", "calib_mm", "hide_s", "hide_at_s"):
            v = getattr(self, name)
            if not (0.0 <= v < 1e6):
                raise SettingsError(f"fault {name}={v}: must be >= 0")

    @property
    def any(self) -> bool:
        return bool(self.drop or self.false_positive or self.spike_ms or self.frozen or self.calib_mm or self.hide_s)

    @classmethod
    def parse(cls, text: str | None) -> FaultSettings:
        """``"drop=0.3,spike_ms=80"`` -> FaultSettings; unknown keys and bad numbers are named."""
        if not text:
            return cls()
        known = {f.name for f in fields(cls)}
        vals: dict[str, float] = {}
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            key, sep, raw = part.partition("=")
            key = key.strip()
            if not sep:
                raise SettingsError(f"fault {part!r}: expected key=value")
            if key not in known:
                raise SettingsError(f"unknown fault {key!r} (known: {', '.join(sorted(known))})")
            try:
                vals[key] = float(raw)
            except ValueError:
                raise SettingsError(f"fault {key}={raw!r}: not a number") from None
        return cls(**vals)

    def to_json(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class FaultInjector:
    """Draws the faults of one run from its own generator (state: the generator, the last image).

    The draws happen in a fixed order per frame (clutter, frozen, drop, then the latency
    spike after the navigator's step), so a run repeats exactly with one seed.
    """

    def __init__(self, settings: FaultSettings, seed: int) -> None:
        self.s = settings
        self.rng = np.random.default_rng([seed, 0xFA017])
        self._prev: Frame | None = None

    def hidden(self, t_s: float) -> bool:
        """Whether the robot is hidden from the camera at ``t_s``."""
        s = self.s
        return s.hide_s > 0 and s.hide_at_s <= t_s < s.hide_at_s + s.hide_s

    def calibration_offset_mm(self) -> FloatArray | None:
        """A calibration error of ``calib_mm`` in a random direction (x, y mm), or None."""
        if self.s.calib_mm <= 0:
            return None
        th = self.rng.uniform(0, 2 * math.pi)
        return self.s.calib_mm * np.array([math.cos(th), math.sin(th)])

    def clutter_mm(self, bounds_mm: FloatArray) -> FloatArray | None:
        """(1, 2) x-y of a robot-like false object in this frame, mm, or None; ``bounds_mm`` (2, 3) of the lumen."""
        s = self.s
        if s.false_positive and self.rng.random() < s.false_positive:
            lo, hi = bounds_mm
            return np.array([[self.rng.uniform(lo[0], hi[0]), self.rng.uniform(lo[1], hi[1])]])
        return None

    def deliver(self, frame: Frame, t_s: float, index: int) -> Frame | None:
        """The frame as it reaches the navigator: frozen (the previous image again) or dropped (None)."""
        s = self.s
        if s.frozen and self._prev is not None and self.rng.random() < s.frozen:
            p = self._prev
            frame = Frame(p.image, t_s, index, p.pulse, p.truth_center_px)
        out: Frame | None = frame
        if s.drop and self.rng.random() < s.drop:
            out = None
        if out is not None:
            self._prev = out
        return out

    def spike(self) -> bool:
        """Whether this frame's command arrives late (a latency spike of ``spike_ms``)."""
        return self.s.spike_ms > 0 and self.rng.random() < self.s.spike_rate
