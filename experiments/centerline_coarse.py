"""How coarse a pitch the suites' slow lumens stand: each extracted at a multiple of its automatic pitch.

Takes the lumens of a ``centerline_suite_times.py time`` CSV whose centerline took over
``--min-s`` seconds, extracts each at ``--factor`` times the pitch ``auto_pitch`` picks for it
(the hard caps included; ``--work-voxels 1e12`` asks for the rule without the work budget, as
before it), scores it against the generator's truth and prints one line per lumen: the voxels
across its thinnest channel at that pitch, the topology against the truth, and the mean and
max deviation (relative to the local radius, outside the junctions' overlap zones)::

    python experiments/centerline_coarse.py experiments/out/centerline_generality/times/thin_walls_standard.csv \\
        --factor 1.6 --work-voxels 1e12 > coarse_standard.txt

``--random LO HI N`` instead extracts each lumen at N pitches drawn (seed 7) so that its
thinnest channel is LO-HI voxels across, keeping only those coarser than the pitch the hard
caps set (what the work-voxel rule can do to it)::

    python experiments/centerline_coarse.py experiments/out/centerline_generality/times/thin_walls_heldout.csv \
        --random 3.2 5 5

The worlds are read from ``--worlds`` (default ``~/.cache/autonav/suite-worlds``), where
``centerline_suite_times.py time`` writes them.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import networkx as nx
import numpy as np


def main() -> None:
    from autonav.geometry import auto_pitch, thinnest_diameter
    from autonav.planning.centerline import CenterlineSettings, extract_centerline
    from autonav.planning.compare import score_against_pieces
    from autonav.world import load_world

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("times_csv", type=Path)
    ap.add_argument("--factor", type=float, default=1.6)
    ap.add_argument("--min-s", type=float, default=1.0)
    ap.add_argument("--work-voxels", type=float, default=1e12)
    ap.add_argument("--random", type=float, nargs=3, metavar=("LO", "HI", "N"))
    ap.add_argument("--worlds", type=Path, default=Path.home() / ".cache/autonav/suite-worlds")
    a = ap.parse_args()
    with a.times_csv.open(encoding="utf-8") as fh:
        rows = [r for r in csv.DictReader(fh) if float(r["cl_s"]) > a.min_s]
    rng = np.random.default_rng(7)
    print("world family pitch_mm voxels_across seconds topology ends true junctions true mean_dev_r max_dev_r coverage")
    for r in rows:
        folder = a.worlds / r["world_id"]
        world = load_world(folder / "world.toml")
        gen = json.loads((folder / "truth.json").read_text(encoding="utf-8"))["generator"]
        mesh, ends = world.lumen.mesh, world.lumen.open_ends_mm
        thin = thinnest_diameter(mesh, open_ends_mm=ends)
        capped = auto_pitch(mesh, open_ends_mm=ends, work_voxels=a.work_voxels)
        if a.random is None:
            pitches = [a.factor * capped]
        else:
            lo, hi, n = a.random
            pitches = [p for p in thin / rng.uniform(lo, hi, int(n)) if p > capped]
        for pitch in pitches:
            t0 = time.perf_counter()
            cl = extract_centerline(world.lumen, CenterlineSettings(pitch_mm=float(pitch)))
            dt = time.perf_counter() - t0
            sc = score_against_pieces(cl, world.truth_centerline, junction_zone="overlap")
            g = nx.Graph(cl.graph)
            loops = cl.graph.number_of_edges() - g.number_of_nodes() + nx.number_connected_components(g)
            found = (len(cl.endpoints), len(cl.junctions), loops)
            right = found == (gen["ends"], gen["junctions"], gen.get("loops", 0))
            print(
                f"{r['world_id']} {r['family']} {pitch:.4f} {thin / pitch:.2f} {dt:.2f} {'right' if right else 'WRONG'} "
                f"{found[0]} {gen['ends']} {found[1]} {gen['junctions']} {sc.mean_dev_rel:.4f} {sc.max_dev_rel:.4f} "
                f"{sc.coverage:.3f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
