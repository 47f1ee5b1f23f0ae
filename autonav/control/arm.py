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
    # Float copies of the box centre, half-size and base for the per-step projection.
    _box_c: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _box_h: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _base_t: tuple[float, ...] = field(init=False, repr=False, compare=False)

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
        lo, hi = self.keepout_lo_mm.tolist(), self.keepout_hi_mm.tolist()
        object.__setattr__(self, "_box_c", tuple(0.5 * (a + b) for a, b in zip(lo, hi, strict=True)))
        object.__setattr__(self, "_box_h", tuple(0.5 * (b - a) for a, b in zip(lo, hi, strict=True)))
        object.__setattr__(self, "_base_t", tuple(self.base_mm.tolist()))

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
        # Plain floats: the simulated arm calls this every control period.
        p = [float(v) for v in np.asarray(p_mm, float).reshape(3)]
        c, h, base = self._box_c, self._box_h, self._base_t
        md = self.min_distance_mm
        for _ in range(3):
            d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]]
            q = [abs(d[0]) - h[0], abs(d[1]) - h[1], abs(d[2]) - h[2]]
            o0, o1, o2 = max(q[0], 0.0), max(q[1], 0.0), max(q[2], 0.0)
            dist = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
            moved = False
            if dist < md - 1e-9:
                moved = True
                if dist > 1e-9:
                    # Push out along the rounded box's outward normal from the nearest box point.
                    for k, o in enumerate((o0, o1, o2)):
                        sg = math.copysign(1.0, d[k]) if d[k] != 0 else 0.0
                        base_k = c[k] + sg * h[k] if q[k] > 0 else p[k]
                        p[k] = base_k + sg * o / dist * md
                else:
                    k = max(range(3), key=lambda i: q[i])  # inside the box: leave through the nearest face
                    p[k] = c[k] + math.copysign(h[k] + md, d[k] if d[k] != 0 else 1.0)
            r0, r1, r2 = p[0] - base[0], p[1] - base[1], p[2] - base[2]
            nr = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
            if nr > self.reach_mm:
                moved = True
                f = self.reach_mm / nr
                p = [base[0] + r0 * f, base[1] + r1 * f, base[2] + r2 * f]
            if not moved:
                break  # inside the workspace: nothing more to do
        return np.array(p)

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


def _rotate_towards(a: FloatArray, b: FloatArray, max_angle: float) -> FloatArray:
    ax, ay, az = a.tolist()
    bx, by, bz = b.tolist()
    cosang = min(1.0, max(-1.0, ax * bx + ay * by + az * bz))
    ang = math.acos(cosang)
    if ang <= max_angle or ang < 1e-12:
        return b
    kx, ky, kz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    n = math.sqrt(kx * kx + ky * ky + kz * kz)
    if n < 1e-12:  # opposite: turn about any perpendicular
        e = (1.0, 0.0, 0.0) if abs(ax) < 0.9 else (0.0, 1.0, 0.0)
        kx, ky, kz = ay * e[2] - az * e[1], az * e[0] - ax * e[2], ax * e[1] - ay * e[0]
        n = math.sqrt(kx * kx + ky * ky + kz * kz)
    kx, ky, kz = kx / n, ky / n, kz / n
    c, s_ = math.cos(max_angle), math.sin(max_angle)
    kd = kx * ax + ky * ay + kz * az
    ox = ax * c + (ky * az - kz * ay) * s_ + kx * kd * (1 - c)
    oy = ay * c + (kz * ax - kx * az) * s_ + ky * kd * (1 - c)
    oz = az * c + (kx * ay - ky * ax) * s_ + kz * kd * (1 - c)
    on = math.sqrt(ox * ox + oy * oy + oz * oz)
    return np.array([ox / on, oy / on, oz / on])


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
    tx, ty, tz = target.tolist()
    gx, gy, gz = np.asarray(allowed, float).tolist()
    px, py, pz = state.position_mm.tolist()
    moved = math.sqrt((gx - tx) ** 2 + (gy - ty) ** 2 + (gz - tz) ** 2)
    if moved > 1e-6:
        clips.append(Clip("position_mm (workspace)", moved, 0.0, t_s))
    v = math.sqrt((gx - px) ** 2 + (gy - py) ** 2 + (gz - pz) ** 2) / period_s
    if v > limits.max_speed_mm_s * (1 + 1e-6):
        clips.append(Clip("speed_mm_s", v, limits.max_speed_mm_s, t_s))
    cx, cy, cz = np.asarray(cmd.axis, float).tolist()
    ax, ay, az = state.axis.tolist()
    cn = math.sqrt(cx * cx + cy * cy + cz * cz)
    w = math.acos(min(1.0, max(-1.0, (ax * cx + ay * cy + az * cz) / cn))) / period_s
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
    # Plain floats: this runs every physics step, and numpy on 3-vectors costs more than the maths.
    alpha = 1.0 if limits.lag_s <= 0 else 1.0 - math.exp(-dt_s / limits.lag_s)
    px, py, pz = state.position_mm.tolist()
    gx, gy, gz = np.asarray(allowed, float).tolist()
    sx, sy, sz = alpha * (gx - px), alpha * (gy - py), alpha * (gz - pz)
    vmax = limits.max_speed_mm_s * dt_s
    n = math.sqrt(sx * sx + sy * sy + sz * sz)
    if n > vmax:
        sx, sy, sz = sx * (vmax / n), sy * (vmax / n), sz * (vmax / n)
    want = np.array([px + sx, py + sy, pz + sz])
    cx, cy, cz = np.asarray(cmd.axis, float).tolist()
    cn = math.sqrt(cx * cx + cy * cy + cz * cz)
    cx, cy, cz = cx / cn, cy / cn, cz / cn
    ax, ay, az = state.axis.tolist()
    ang_want = math.acos(min(1.0, max(-1.0, ax * cx + ay * cy + az * cz))) * alpha
    max_ang = limits.max_axis_rate_rad_s * dt_s
    if ang_want > 0:
        axis = _rotate_towards(state.axis, np.array([cx, cy, cz]), min(ang_want, max_ang))
    else:
        axis = state.axis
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
        if self.stream is None:
            raise RuntimeError("JsonLinesSink: send after close")
        self.stream.write(json.dumps(cmd.to_json()) + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self._owned is not None:
            self._owned.close()
            self._owned = None


class ZmqSink:
    """Publishes commands as JSON on a ZeroMQ PUB socket (topic ``magnet``), on 127.0.0.1 unless told.

    Parameters
    ----------
    limits : ArmLimits
        Every command is validated against them before it is published.
    port : int
    host : str
        The address to bind; loopback unless the caller asks for another.
    """

    def __init__(self, limits: ArmLimits, port: int = 5599, host: str = "127.0.0.1") -> None:
        import zmq

        self.limits = limits
        self._ctx: Any = zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.PUB)
        self.endpoint = f"tcp://{host}:{int(port)}"
        try:
            self._sock.bind(self.endpoint)
        except zmq.ZMQError as exc:
            self._sock.close(linger=0)
            raise OSError(f"cannot bind the command publisher to {self.endpoint}: {exc}") from None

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
