"""Open-loop teleop: replay a script of magnet poses and frequencies, record the trajectory.

Script (TOML)::

    [[moves]]
    duration_s = 3.0
    position_mm = [60.0, 0.0, 120.0]   # or offset_mm = [0, 0, 120] from the robot at the move's start
    axis = [1.0, 0.0, 0.0]             # magnet spin axis, or field_axis = [...] (Mahoney-Abbott at the robot)
    frequency_hz = 20.0
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from autonav.control.magnetics import magnet_axis_for_field_axis
from autonav.errors import ScriptError
from autonav.messages import MagnetCommand
from autonav.sim.simulator import SimState, Simulator
from autonav.validate import is_number


@dataclass(frozen=True)
class Move:
    duration_s: float
    position_mm: tuple[float, float, float] | None
    offset_mm: tuple[float, float, float] | None
    axis: tuple[float, float, float] | None
    field_axis: tuple[float, float, float] | None
    frequency_hz: float


def _vec(path: str, i: int, key: str, v: Any) -> tuple[float, float, float] | None:
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != 3 or not all(is_number(x) and math.isfinite(x) for x in v):
        raise ScriptError(f"{path}: [moves[{i}].{key}] must be three finite numbers, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


MAX_SCRIPT_S = 3600.0  # simulated seconds of one script (the simulator steps at the physics rate)


def load_script(path: str | Path) -> list[Move]:
    """Read and validate a teleop script."""
    p = Path(path)
    if not p.is_file():
        raise ScriptError(f"{p}: script not found")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScriptError(f"{p}: not valid TOML ({exc})") from None
    raw = data.get("moves")
    if not isinstance(raw, list) or not raw:
        raise ScriptError(f"{p}: needs at least one [[moves]] entry")
    moves = []
    for i, m in enumerate(raw):
        if not isinstance(m, dict):
            raise ScriptError(f"{p}: [moves[{i}]] must be a table")
        dur = m.get("duration_s")
        if not is_number(dur) or not (0 < dur < 3600):
            raise ScriptError(f"{p}: [moves[{i}].duration_s] must be in (0, 3600) s, got {dur!r}")
        f = m.get("frequency_hz", 0.0)
        if not is_number(f) or not math.isfinite(f):
            raise ScriptError(f"{p}: [moves[{i}].frequency_hz] must be a number, got {f!r}")
        pos = _vec(str(p), i, "position_mm", m.get("position_mm"))
        off = _vec(str(p), i, "offset_mm", m.get("offset_mm"))
        ax = _vec(str(p), i, "axis", m.get("axis"))
        fax = _vec(str(p), i, "field_axis", m.get("field_axis"))
        if (pos is None) == (off is None):
            raise ScriptError(f"{p}: [moves[{i}]] needs exactly one of position_mm and offset_mm")
        if (ax is None) == (fax is None):
            raise ScriptError(f"{p}: [moves[{i}]] needs exactly one of axis and field_axis")
        for key, vec in (("axis", ax), ("field_axis", fax)):
            if vec is not None and np.linalg.norm(vec) < 1e-9:
                raise ScriptError(f"{p}: [moves[{i}].{key}] must not be zero")
        moves.append(Move(float(dur), pos, off, ax, fax, float(f)))
    total = sum(mv.duration_s for mv in moves)
    if total > MAX_SCRIPT_S:
        raise ScriptError(f"{p}: the moves last {total:g} s in all, over the limit of {MAX_SCRIPT_S:g} s")
    return moves


CSV_COLUMNS = [
    "time_s",
    "robot_x_mm",
    "robot_y_mm",
    "robot_z_mm",
    "heading_x",
    "heading_y",
    "heading_z",
    "magnet_x_mm",
    "magnet_y_mm",
    "magnet_z_mm",
    "axis_x",
    "axis_y",
    "axis_z",
    "frequency_hz",
    "wall_contact",
    "b_min_mT",
    "step_out_hz",
    "speed_mm_s",
    "clipped",
]


def _row(s: SimState, clipped: int) -> list[Any]:
    return [
        round(s.time_s, 6),
        *np.round(s.robot_position_mm, 5),
        *np.round(s.robot_heading, 5),
        *np.round(s.arm.position_mm, 4),
        *np.round(s.arm.axis, 5),
        round(s.arm.frequency_hz, 4),
        int(s.wall_contact),
        round(s.b_min_mT, 5),
        round(s.step_out_hz, 3) if math.isfinite(s.step_out_hz) else "inf",
        round(s.speed_mm_s, 4),
        clipped,
    ]


def replay(sim: Simulator, moves: list[Move], out: IO[str], seed: int = 0) -> dict[str, Any]:
    """Run the script on the simulator, writing one CSV row per control step; returns a summary."""
    w = csv.writer(out)
    w.writerow(CSV_COLUMNS)
    st = sim.reset(seed=seed)
    w.writerow(_row(st, 0))
    clipped = 0
    events: list[str] = []
    for mv in moves:
        p0 = st.robot_position_mm
        pos = np.array(mv.position_mm if mv.position_mm is not None else p0 + np.array(mv.offset_mm))
        if mv.axis is not None:
            axis = np.array(mv.axis) / np.linalg.norm(np.array(mv.axis))
        else:
            fax = np.array(mv.field_axis, float)
            fax = fax / np.linalg.norm(fax)
            axis = np.asarray(magnet_axis_for_field_axis((p0 - pos) * 1e-3, fax))
        cmd = MagnetCommand(pos, axis, mv.frequency_hz, st.time_s)
        steps = max(1, int(round(mv.duration_s / sim.settings.step_s)))
        for _ in range(steps):
            r = sim.step(cmd)
            st = r.state
            clipped += len(r.clips)
            events.extend(r.events)
            w.writerow(_row(st, len(r.clips)))
    return {
        "time_s": st.time_s,
        "final_position_mm": [float(x) for x in st.robot_position_mm],
        "clipped": clipped,
        "events": events,
    }
