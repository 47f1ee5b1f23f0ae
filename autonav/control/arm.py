"""Arm command interface: limits, validation, the simulated arm, and command sinks.

A :class:`~autonav.messages.MagnetCommand` is validated (finite, unit axis, frequency and
workspace limits) before it leaves for any sink. The simulated arm additionally follows
commands with a first-order lag and rate limits, and reports every clipped command.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from autonav.errors import CommandLimitError, SettingsError
from autonav.messages import MagnetCommand
from autonav.world import World

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ArmLimits:
    """Workspace and rate limits of the magnet on the arm (mm, s, rad, Hz; twin frame).

    ``keepout_lo_mm``/``keepout_hi_mm`` bound the phantom; the magnet centre stays at least
    ``min_distance_mm`` from that box.
    """

    base_mm: FloatArray
    reach_mm: float
    max_speed_mm_s: float
    max_axis_rate_rad_s: float
    max_frequency_hz: float
    min_distance_mm: float
    keepout_lo_mm: FloatArray
    keepout_hi_mm: FloatArray
    lag_s: float = 0.03
    spin_lag_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("reach_mm", "max_speed_mm_s", "max_axis_rate_rad_s", "max_frequency_hz"):
            if not getattr(self, name) > 0:
                raise SettingsError(f"ArmLimits.{name} must be positive")
        if self.min_distance_mm < 0 or self.lag_s < 0 or self.spin_lag_s < 0:
            raise SettingsError("ArmLimits distances and lags must be non-negative")
        for name in ("base_mm", "keepout_lo_mm", "keepout_hi_mm"):
            a = np.array(getattr(self, name), float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @classmethod
    def from_world(cls, world: World) -> ArmLimits:
        lo, hi = world.lumen.mesh.bounds
        return cls(
            base_mm=np.array(world.arm.base_mm),
            reach_mm=world.arm.reach_mm,
            max_speed_mm_s=world.arm.max_speed_mm_s,
            max_axis_rate_rad_s=world.arm.max_axis_rate_rad_s,
            max_frequency_hz=world.magnet.max_frequency_hz,
            min_distance_mm=world.arm.min_magnet_distance_mm,
            keepout_lo_mm=np.array(lo),
            keepout_hi_mm=np.array(hi),
            lag_s=world.arm.lag_s,
        )

    def keepout_distance(self, p_mm: FloatArray) -> float:
        """Distance from p to the phantom box, mm (0 inside it)."""
        c = 0.5 * (self.keepout_lo_mm + self.keepout_hi_mm)
        h = 0.5 * (self.keepout_hi_mm - self.keepout_lo_mm)
        q = np.maximum(np.abs(np.asarray(p_mm) - c) - h, 0.0)
        return float(np.linalg.norm(q))

    def project_workspace(self, p_mm: FloatArray) -> FloatArray:
        """Nearest allowed magnet position: within reach, outside the keep-out margin."""
        p = np.asarray(p_mm, float).copy()
        c = 0.5 * (self.keepout_lo_mm + self.keepout_hi_mm)
        h = 0.5 * (self.keepout_hi_mm - self.keepout_lo_mm)
        for _ in range(3):
            d = p - c
            q = np.abs(d) - h
            outside = np.maximum(q, 0.0)
            dist = float(np.linalg.norm(outside))
            if dist < self.min_distance_mm - 1e-9:
                if dist > 1e-9:
                    # Push out along the rounded box's outward normal from the nearest box point.
                    n = np.sign(d) * outside / dist
                    base = np.where(q > 0, c + np.sign(d) * h, p)
                    p = base + n * self.min_distance_mm
                else:
                    k = int(np.argmax(q))  # inside the box: leave through the nearest face
                    p[k] = c[k] + math.copysign(h[k] + self.min_distance_mm, d[k] if d[k] != 0 else 1.0)
            r = p - self.base_mm
            nr = float(np.linalg.norm(r))
            if nr > self.reach_mm:
                p = self.base_mm + r * (self.reach_mm / nr)
        return p

    def violations(self, cmd: MagnetCommand, tol: float = 1e-6) -> list[str]:
        """Which limits a command breaks (empty when it is within all of them)."""
        out = []
        if not (
            np.all(np.isfinite(cmd.position_mm)) and np.all(np.isfinite(cmd.axis)) and math.isfinite(cmd.frequency_hz)
        ):
            return ["non-finite value"]
        if abs(float(np.linalg.norm(cmd.axis)) - 1.0) > 1e-6:
            out.append(f"axis is not a unit vector (|axis| = {float(np.linalg.norm(cmd.axis)):.6f})")
        if abs(cmd.frequency_hz) > self.max_frequency_hz + tol:
            out.append(f"|frequency| {abs(cmd.frequency_hz):.2f} Hz > {self.max_frequency_hz:g} Hz")
        if float(np.linalg.norm(cmd.position_mm - self.base_mm)) > self.reach_mm + tol:
            out.append(f"position beyond the arm's reach of {self.reach_mm:g} mm")
        if self.keepout_distance(cmd.position_mm) < self.min_distance_mm - tol:
            out.append(
                f"position {self.keepout_distance(cmd.position_mm):.1f} mm from the phantom "
                f"(minimum {self.min_distance_mm:g} mm)"
            )
        return out


def validate_command(cmd: MagnetCommand, limits: ArmLimits) -> MagnetCommand:
    """Raise :class:`CommandLimitError` naming every broken limit; return the command otherwise."""
    bad = limits.violations(cmd)
    if bad:
        raise CommandLimitError("magnet command refused: " + "; ".join(bad))
    return cmd


@dataclass(frozen=True)
class ArmState:
    """Where the magnet is (twin frame): position mm, unit spin axis, spin frequency Hz, phase rad."""

    position_mm: FloatArray
    axis: FloatArray
    frequency_hz: float
    phase_rad: float


@dataclass(frozen=True)
class Clip:
    """One clipped quantity of a command: what, asked, given (same units as the command)."""

    what: str
    asked: float
    given: float
    time_s: float


def _cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _rotate_towards(a: FloatArray, b: FloatArray, max_angle: float) -> FloatArray:
    cosang = min(1.0, max(-1.0, float(a @ b)))
    ang = math.acos(cosang)
    if ang <= max_angle or ang < 1e-12:
        return b
    axis = _cross3(a, b)
    n = math.sqrt(float(axis @ axis))
    if n < 1e-12:  # opposite: turn about any perpendicular
        axis = _cross3(a, np.array([1.0, 0, 0])) if abs(a[0]) < 0.9 else _cross3(a, np.array([0, 1.0, 0]))
        n = float(np.linalg.norm(axis))
    k = axis / n
    t = max_angle
    out = a * math.cos(t) + _cross3(k, a) * math.sin(t) + k * float(k @ a) * (1 - math.cos(t))
    return out / math.sqrt(float(out @ out))


def command_clips(
    state: ArmState,
    cmd: MagnetCommand,
    limits: ArmLimits,
    period_s: float,
    t_s: float,
    allowed: FloatArray | None = None,
) -> list[Clip]:
    """What of a command the arm cannot do within one control period (each is a clipped command).

    A pose command every ``period_s`` asks for the speed (cmd - pose) / period; beyond the
    Cartesian speed or axis rate limit the arm saturates, and that is reported, as are
    frequencies beyond the motor limit and positions outside the workspace.
    """
    clips: list[Clip] = []
    target = np.asarray(cmd.position_mm, float)
    if allowed is None:
        allowed = limits.project_workspace(target)
    moved = float(np.linalg.norm(allowed - target))
    if moved > 1e-6:
        clips.append(Clip("position_mm (workspace)", moved, 0.0, t_s))
    v = float(np.linalg.norm(allowed - state.position_mm)) / period_s
    if v > limits.max_speed_mm_s * (1 + 1e-6):
        clips.append(Clip("speed_mm_s", v, limits.max_speed_mm_s, t_s))
    ax = np.asarray(cmd.axis, float)
    ax = ax / math.sqrt(float(ax @ ax))
    w = math.acos(min(1.0, max(-1.0, float(state.axis @ ax)))) / period_s
    if w > limits.max_axis_rate_rad_s * (1 + 1e-6):
        clips.append(Clip("axis_rate_rad_s", w, limits.max_axis_rate_rad_s, t_s))
    if abs(cmd.frequency_hz) > limits.max_frequency_hz:
        clips.append(
            Clip("frequency_hz", cmd.frequency_hz, math.copysign(limits.max_frequency_hz, cmd.frequency_hz), t_s)
        )
    return clips


def arm_step(
    state: ArmState, cmd: MagnetCommand, limits: ArmLimits, dt_s: float, allowed: FloatArray | None = None
) -> ArmState:
    """Advance the simulated arm by ``dt_s`` toward ``cmd``.

    First-order lag (time constant ``lag_s``) with the Cartesian speed and axis rate
    saturated at their limits, the position kept in the workspace, the spin frequency
    following the motor's lag within +-f_max. ``allowed`` is the command's position already
    projected into the workspace, when the caller has it.
    """
    if allowed is None:
        allowed = limits.project_workspace(np.asarray(cmd.position_mm, float))
    alpha = 1.0 if limits.lag_s <= 0 else 1.0 - math.exp(-dt_s / limits.lag_s)
    step = alpha * (allowed - state.position_mm)
    vmax = limits.max_speed_mm_s * dt_s
    n = math.sqrt(float(step @ step))
    want = state.position_mm + (step * (vmax / n) if n > vmax else step)
    axis_cmd = np.asarray(cmd.axis, float)
    axis_cmd = axis_cmd / math.sqrt(float(axis_cmd @ axis_cmd))
    ang_want = math.acos(min(1.0, max(-1.0, float(state.axis @ axis_cmd)))) * alpha
    max_ang = limits.max_axis_rate_rad_s * dt_s
    axis = _rotate_towards(state.axis, axis_cmd, min(ang_want, max_ang)) if ang_want > 0 else state.axis
    f_cmd = max(-limits.max_frequency_hz, min(limits.max_frequency_hz, float(cmd.frequency_hz)))
    beta = 1.0 if limits.spin_lag_s <= 0 else 1.0 - math.exp(-dt_s / limits.spin_lag_s)
    f = state.frequency_hz + beta * (f_cmd - state.frequency_hz)
    if f_cmd == 0.0 and abs(f) < 0.05:
        f = 0.0  # the motor brakes to a stop
    phase = (state.phase_rad + 2 * math.pi * f * dt_s) % (2 * math.pi)
    return ArmState(want, axis, f, phase)


# --------------------------------------------------------------------------- sinks


class CommandSink(Protocol):
    """Where validated magnet commands go (the simulated arm, a stream a real driver reads...)."""

    def send(self, cmd: MagnetCommand) -> None: ...

    def close(self) -> None: ...


@dataclass
class JsonLinesSink:
    """Writes one JSON object per command to a text stream or file (a real arm driver reads it)."""

    limits: ArmLimits
    stream: IO[str] | None = None
    path: Path | None = None
    _owned: IO[str] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.stream is None and self.path is None:
            raise SettingsError("JsonLinesSink needs a stream or a path")
        if self.stream is None and self.path is not None:
            self._owned = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
            self.stream = self._owned

    def send(self, cmd: MagnetCommand) -> None:
        validate_command(cmd, self.limits)
        assert self.stream is not None
        self.stream.write(json.dumps(cmd.to_json()) + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self._owned is not None:
            self._owned.close()
            self._owned = None


class ZmqSink:
    """Publishes commands as JSON on a ZeroMQ PUB socket bound to 127.0.0.1 (topic ``magnet``)."""

    def __init__(self, limits: ArmLimits, port: int = 5599) -> None:
        import zmq

        self.limits = limits
        self._ctx: Any = zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.PUB)
        self._sock.bind(f"tcp://127.0.0.1:{int(port)}")
        self.endpoint = f"tcp://127.0.0.1:{int(port)}"

    def send(self, cmd: MagnetCommand) -> None:
        validate_command(cmd, self.limits)
        self._sock.send_multipart([b"magnet", json.dumps(cmd.to_json()).encode()])

    def close(self) -> None:
        self._sock.close(linger=0)


@dataclass
class CallbackSink:
    """Validates, then hands each command to a function (the simulator's arm input in the loop)."""

    limits: ArmLimits
    callback: Callable[[MagnetCommand], None]

    def send(self, cmd: MagnetCommand) -> None:
        validate_command(cmd, self.limits)
        self.callback(cmd)

    def close(self) -> None:
        return None
