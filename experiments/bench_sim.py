"""Simulator speed: simulated seconds per wall second for the helix in branch-v1 (one core).

Run: ``python experiments/bench_sim.py [--seconds 20]``

The magnet is driven open-loop-but-sensible (no planner in the timing): it hovers 120 mm
below the robot's truth position and spins so the field axis points along the route 5 mm
ahead (Mahoney-Abbott inverse), at 20 Hz. Only ``step()`` is timed. Prints real-time factors for the cylinder truth
model and for the dipole model, measured side by side in one run, interleaved over ``--repeats`` episodes
(median, and the range; the machines are shared and noisy). The bar (simulator issue) is >= 200x on one core.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autonav.control.magnetics import magnet_axis_for_field_axis
from autonav.messages import MagnetCommand
from autonav.planning.centerline import extract_centerline
from autonav.planning.route import plan_route
from autonav.sim.simulator import SimSettings, Simulator
from autonav.world import resolve_world


def drive(sim: Simulator, route_pts: np.ndarray, seconds: float, f_hz: float = 20.0) -> tuple[float, float]:
    st = sim.reset(seed=0)
    steps = int(seconds / sim.settings.step_s)
    wall = 0.0
    for _ in range(steps):
        p = st.robot_position_mm
        i = int(np.argmin(np.linalg.norm(route_pts - p, axis=1)))
        ahead = route_pts[min(i + 10, len(route_pts) - 1)]
        d = ahead - p
        d = d / max(np.linalg.norm(d), 1e-9)
        mpos = p + np.array([0.0, 0.0, -120.0])
        na = magnet_axis_for_field_axis((p - mpos) * 1e-3, d)
        cmd = MagnetCommand(mpos, np.asarray(na), f_hz, st.time_s)
        t0 = time.perf_counter()
        st = sim.step(cmd).state
        wall += time.perf_counter() - t0
    return st.time_s / wall, float(st.robot_position_mm[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    w = resolve_world("branch-v1")
    cl = extract_centerline(w.lumen)
    route = plan_route(cl, w.start.position_mm, w.goal("END_B2").position_mm, w.robot)
    sims = {model: Simulator(w, SimSettings(field_model=model)) for model in ("cylinder", "dipole")}
    factors: dict[str, list[float]] = {m: [] for m in sims}
    reached: dict[str, float] = {}
    for _ in range(a.repeats):
        for model, sim in sims.items():
            rt, x = drive(sim, route.points_mm, a.seconds)
            factors[model].append(rt)
            reached[model] = x
    for model, f in factors.items():
        print(
            f"helix in branch-v1, {model:8s} field: {np.median(f):6.0f}x real time "
            f"(range {min(f):.0f}-{max(f):.0f}x over {a.repeats} episodes of {a.seconds:g} s; "
            f"robot reached x = {reached[model]:.1f} mm)"
        )


if __name__ == "__main__":
    main()
