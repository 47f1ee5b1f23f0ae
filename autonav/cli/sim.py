"""``autonav sim``: open-loop replay of magnet poses."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from autonav.cli.common import EXIT_OK, SEED, emit


def cmd_sim(a: argparse.Namespace) -> int:
    from autonav.fileio import atomic_path, check_writable
    from autonav.sim.simulator import SimSettings, Simulator
    from autonav.sim.teleop import load_script, replay
    from autonav.world import resolve_world

    if a.out != "-":
        check_writable(a.out, "--out")
    w = resolve_world(a.world)
    moves = load_script(a.script)
    sim = Simulator(w, SimSettings(field_model=a.field))
    if a.out == "-":
        summary = replay(sim, moves, sys.stdout, seed=a.seed)
    else:
        with atomic_path(a.out, "--out") as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
            summary = replay(sim, moves, f, seed=a.seed)
    summary["csv"] = a.out
    if a.out != "-":
        if a.json:
            emit(summary)
        else:
            p = summary["final_position_mm"]
            print(
                f"simulated {summary['time_s']:.2f} s; robot at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) mm; "
                f"{summary['clipped']} clipped command(s); trajectory in {a.out}"
            )
    return EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("sim", help="replay a script of magnet poses in the simulator, write the trajectory CSV")
    p.add_argument("world")
    p.add_argument("--script", required=True, help="TOML file with [[moves]]")
    p.add_argument("--out", default="trajectory.csv", help="CSV path, or - for stdout")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--field", choices=["cylinder", "dipole"], default="cylinder", help="magnet truth model")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_sim)
