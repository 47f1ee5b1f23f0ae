"""Swimmer speed vs spin frequency for the seed's helix (straight-v1) in water and in glycerol.

Run: ``python experiments/physics_swimmer_speed.py`` -> table on stdout and
``experiments/out/physics/swimmer_speed.png``.

Each point is the simulator's steady speed along the channel with the magnet kept 120 mm
below the robot and the field axis along the channel (the same closed loop a user runs in
``autonav sim``), so arm lag, wall friction and the truth (finite-cylinder) field are in it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from plotting import COLORS, figure, save, style

from autonav.control.magnetics import magnet_axis_for_field_axis
from autonav.messages import MagnetCommand
from autonav.sim.simulator import SimSettings, Simulator
from autonav.world import FluidSpec, resolve_world

OUT = Path(__file__).resolve().parent / "out" / "physics"


def steady_speed(sim: Simulator, f_hz: float) -> tuple[float, float]:
    s = sim.reset(seed=0)
    xs = []
    for k in range(90):  # the arm turns the axis and the robot settles on the floor first
        p = s.robot_position_mm
        mpos = p + np.array([0.0, 0.0, -120.0])
        na = magnet_axis_for_field_axis((p - mpos) * 1e-3, np.array([1.0, 0.0, 0.0]))
        s = sim.step(MagnetCommand(mpos, np.asarray(na), f_hz, s.time_s)).state
        if k >= 50:
            xs.append(s.robot_position_mm[0])
    return (xs[-1] - xs[0]) / (sim.settings.step_s * (len(xs) - 1)), s.step_out_hz


def main() -> None:
    w = resolve_world("straight-v1")
    fluids = {"water (1 mPa s)": FluidSpec(1e-3, 1000.0), "glycerol (1 Pa s)": FluidSpec(1.0, 1260.0)}
    freqs = np.array([2, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100], float)
    series = []
    print(
        f"helix {w.robot.diameter_mm:g} mm x {w.robot.length_mm:g} mm, k_v = {w.robot.mm_per_rev} mm/rev, magnet 120 mm below"
    )
    for name, fluid in fluids.items():
        sim = Simulator(dataclasses.replace(w, fluid=fluid), SimSettings(noise_mm_per_sqrt_s=0.0))
        v = []
        for f in freqs:
            speed, f_so = steady_speed(sim, float(f))
            v.append(speed)
        print(f"{name}: step-out {f_so:.1f} Hz")
        print("  f [Hz]   " + " ".join(f"{f:6.0f}" for f in freqs))
        print("  v [mm/s] " + " ".join(f"{x:6.2f}" for x in v))
        series.append((name, freqs, np.array(v)))
    fig, ax = figure()
    for k, (name, f, v) in enumerate(series):
        ax.plot(f, v, marker="o", ms=3, color=COLORS[k], label=name)
    style(ax, "spin frequency, Hz", "speed, mm/s")
    save(fig, OUT / "swimmer_speed.png", "Helix speed vs spin frequency (straight-v1, magnet 120 mm below)")
    print(f"wrote {OUT / 'swimmer_speed.png'}")


if __name__ == "__main__":
    main()
