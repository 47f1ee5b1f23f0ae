"""Generate the seed's phantoms as autonav worlds (committed outputs, reproducible).

Run ``python worlds/generate.py`` (or ``--out DIR`` to write elsewhere). The
output is byte-for-byte identical between runs. Meshes are built with
manifold3d (:mod:`autonav.worldgen.build`), whose booleans give closed, manifold unions of the channel pieces;
each phantom is written twice as a user would have it: the lumen (fluid volume,
``lumen.stl``) and the phantom block with the channels as a cavity
(``twin.obj``, like a Fusion 360 export). Every world also stores its true
centerline as straight/conical pieces with the radius at each end.

``aorta-v1`` copies the real VMTK test aorta (see its README.md) unchanged:
its STL needs vertex merging and has inward-wound faces, which the loader repairs.

Units: mm, twin frame; the phantoms lie in the z = 0 plane, X-rays travel along -z.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
from pathlib import Path

import manifold3d as mf
import numpy as np
import trimesh

from autonav.worldgen.build import SEGMENTS, Piece, box, cone, imaging_for, to_trimesh, union, write_folder, write_world
from autonav.worldgen.build import WorldSpec as Spec

HERE = Path(__file__).resolve().parent


def straight() -> Spec:
    r, length = 6.0, 186.0
    lumen = to_trimesh(cone((0, 0, 0), (length, 0, 0), r, r))
    return Spec(
        id="straight-v1",
        title="Straight channel, 186 mm x 12 mm",
        description="The seed's transparent phantom: one closed fluid-filled channel, 186 mm long and "
        "12 mm wide, fiducials at both ends (the seed calibrates from the two end points).",
        robot={
            "kind": "helix",
            "diameter_mm": 3.0,
            "length_mm": 8.0,
            "pitch_mm": 3.0,
            "magnetic_moment_A_m2": 1.7e-3,
            "density_kg_m3": 3190.0,
            "handedness": 1,
            "mm_per_rev": 0.78,
            "rot_drag_N_m_s": 5.6e-11,
        },
        start=("START", (12.0, 0.0, 0.0)),
        goals=[("END", (174.0, 0.0, 0.0)), ("LEFT", (20.0, 0.0, 0.0))],
        fiducials=[("F_LEFT", (-4.0, 0.0, 0.0), 2.0), ("F_RIGHT", (190.0, 0.0, 0.0), 2.0)],
        imaging=imaging_for(lumen.bounds, 0.35, pps=15.0),
        pieces=[Piece((0, 0, 0), (length, 0, 0), r, r)],
        lumen=lumen,
        block_margin_mm=8.0,
    )


def branch() -> Spec:
    r = 3.0
    j = np.array([60.0, 0.0, 0.0])
    ends = {}
    parts = [cone((0, 0, 0), j, r, r), mf.Manifold.sphere(r, SEGMENTS).translate(tuple(j))]
    pieces = [Piece((0, 0, 0), tuple(j), r, r)]
    for name, ang, tip in (("B1", 30.0, 0.5), ("B2", 0.0, 1.0), ("B3", -30.0, 1.5)):
        e = j + 60.0 * np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang)), 0.0])
        e = np.round(e, 6)
        parts.append(cone(j, e, r, tip))
        pieces.append(Piece(tuple(j), tuple(e), r, tip))
        ends[name] = e
    lumen = union(parts)
    goals = []
    for name, e in ends.items():
        u = (e - j) / np.linalg.norm(e - j)
        goals.append((f"END_{name}", tuple(np.round(e - 4.0 * u, 3).tolist())))
    return Spec(
        id="branch-v1",
        title="Branch phantom: 6 mm channel into three cones (to 1, 2, 3 mm)",
        description="The seed's four-channel phantom: a main channel of constant 6 mm diameter and "
        "three conical branches that start at 6 mm and narrow to 1 mm (B1), 2 mm (B2) and 3 mm (B3); "
        "goals 4 mm before the end of each branch.",
        robot={
            "kind": "helix",
            "diameter_mm": 1.5,
            "length_mm": 5.0,
            "pitch_mm": 1.5,
            "magnetic_moment_A_m2": 5.0e-4,
            "density_kg_m3": 3190.0,
            "handedness": 1,
            "mm_per_rev": 0.47,
            "rot_drag_N_m_s": 7.7e-12,
        },
        start=("START", (5.0, 0.0, 0.0)),
        goals=goals,
        fiducials=[
            ("F1", (-6.0, 0.0, 0.0), 2.0),
            ("F2", (115.0, 40.0, 0.0), 2.0),
            ("F3", (115.0, -40.0, 0.0), 2.0),
        ],
        imaging=imaging_for(lumen.bounds, 0.25, pps=15.0),
        pieces=pieces,
        lumen=lumen,
        block_margin_mm=12.0,
        write_lumen=False,
    )


# Maze on a 12 mm grid; corridors 7 mm wide and 7 mm deep for the 5 mm bead.
MAZE_PITCH = 12.0
MAZE_HALF = 3.5
MAZE_SOLUTION = [(0, 0), (3, 0), (3, 2), (1, 2), (1, 4), (5, 4), (5, 1), (7, 1)]
MAZE_DEAD_ENDS = [
    [(2, 0), (2, 1)],
    [(1, 3), (0, 3), (0, 1)],
    [(3, 4), (3, 6)],
    [(5, 4), (5, 6)],
    [(5, 2), (6, 2), (6, 3)],
    [(3, 0), (5, 0)],
    [(1, 4), (1, 6)],
]


def maze() -> Spec:
    def p(c):
        return (c[0] * MAZE_PITCH, c[1] * MAZE_PITCH, 0.0)

    segs = list(zip(MAZE_SOLUTION[:-1], MAZE_SOLUTION[1:], strict=True))
    for d in MAZE_DEAD_ENDS:
        segs += list(zip(d[:-1], d[1:], strict=True))
    lumen = union([box(p(a), p(b), MAZE_HALF, MAZE_HALF) for a, b in segs])
    # True centerline pieces split at every junction, so they form the maze's graph.
    nodes = {c for seg in segs for c in seg}
    pieces = []
    for a, b in segs:
        steps = max(abs(b[0] - a[0]), abs(b[1] - a[1]))
        cells = [(a[0] + (b[0] - a[0]) * k // steps, a[1] + (b[1] - a[1]) * k // steps) for k in range(steps + 1)]
        cuts = [c for c in cells if c in nodes]
        pieces += [Piece(p(u), p(v), MAZE_HALF, MAZE_HALF) for u, v in zip(cuts[:-1], cuts[1:], strict=True)]
    return Spec(
        id="maze-v1",
        title="Closed maze for a 5 mm NdFeB bead",
        description="One START, one END, seven dead ends on a 12 mm grid; 7 mm square corridors. "
        "The unique solution is seven straight moves.",
        robot={
            "kind": "bead",
            "diameter_mm": 5.0,
            "magnetic_moment_A_m2": 0.069,
            "density_kg_m3": 7500.0,
        },
        start=("START", p(MAZE_SOLUTION[0])),
        goals=[("END", p(MAZE_SOLUTION[-1]))],
        fiducials=[
            ("F1", (-9.0, -9.0, 0.0), 3.0),
            ("F2", (93.0, -9.0, 0.0), 3.0),
            ("F3", (-9.0, 81.0, 0.0), 3.0),
        ],
        imaging=imaging_for(lumen.bounds, 0.2, pps=15.0),
        pieces=pieces,
        lumen=lumen,
        block_margin_mm=10.0,
        write_lumen=False,
        extra={"maze": {"grid_pitch_mm": MAZE_PITCH, "solution_moves": len(MAZE_SOLUTION) - 1}},
    )


def aorta_spec(src: Path) -> tuple[Spec, dict]:
    cl = json.loads((src / "vmtk-centerlines.json").read_text())
    lines = cl["centerlines"]

    def pts(line):
        return np.asarray(line["points_mm"], float)

    def along(p: np.ndarray, s_mm: float) -> np.ndarray:
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        s = np.concatenate([[0], np.cumsum(seg)])
        return np.array([np.interp(s_mm, s, p[:, k]) for k in range(3)])

    a, b = pts(lines[0]), pts(lines[1])
    start = along(a, 5.0)
    goals = []
    for name, line in (("ILIAC_A", a), ("ILIAC_B", b)):
        rev = line[::-1]
        goals.append((name, tuple(np.round(along(rev, 5.0), 3).tolist())))
    mesh = trimesh.load(src / "aorta-surface.stl", process=False, force="mesh")
    lo, hi = mesh.bounds
    spec = Spec(
        id="aorta-v1",
        title="Abdominal aorta with iliac bifurcation (VMTK test data)",
        description="A real segmented abdominal aorta (VMTK test data, BSD-style licence; see README.md): "
        "inlet as start, the two iliac outlets as goals. ILIAC_A is the outlet near x = 234 mm, "
        "ILIAC_B the one near x = 210 mm.",
        robot={
            "kind": "helix",
            "diameter_mm": 2.0,
            "length_mm": 6.0,
            "pitch_mm": 2.0,
            "magnetic_moment_A_m2": 9.0e-4,
            "density_kg_m3": 3190.0,
            "handedness": 1,
            "mm_per_rev": 0.6,
            "rot_drag_N_m_s": 2.0e-11,
        },
        start=("INLET", tuple(np.round(start, 3).tolist())),
        goals=goals,
        # Four fiducials at two depths, well inside the field at any C-arm angle the README
        # uses: the cone beam's pose is fitted to them (two would fix a parallel camera only).
        # Beside the lumen in x and 6 mm below and above it, they image off the lumen in the
        # frontal and in the lateral plane (a fiducial over the lumen is a robot-like blob).
        fiducials=[
            ("F1", (round(lo[0] - 8, 1), round(lo[1] + 8, 1), round(lo[2] - 6, 1)), 2.0),
            ("F2", (round(hi[0] + 8, 1), round(hi[1] - 8, 1), round(lo[2] - 6, 1)), 2.0),
            ("F3", (round(lo[0] - 8, 1), round(hi[1] - 8, 1), round(hi[2] + 6, 1)), 2.0),
            ("F4", (round(hi[0] + 8, 1), round(lo[1] + 8, 1), round(hi[2] + 6, 1)), 2.0),
        ],
        # A cone-beam C-arm in the antero-posterior view: the detector 100 mm below the
        # isocenter (under the table), the source 900 mm above it (magnification 1.11).
        imaging={**imaging_for(mesh.bounds, 0.2, pps=15.0), "carm": {"sid_mm": 1000.0, "sod_mm": 900.0}},
        pieces=[],
    )
    return spec, cl


def generate(out_root: Path, shared: Path | None = None) -> list[str]:
    made = []
    for spec in (straight(), branch(), maze()):
        write_folder(spec, out_root / spec.id)
        made.append(spec.id)
    src = shared or (HERE.parent.parent / "shared" / "data" / "vmtk-aorta")
    if not src.is_dir():
        src = HERE / "aorta-v1"  # no shared/ beside the checkout: the copy committed here
    spec, cl = aorta_spec(src)
    out = out_root / spec.id
    out.mkdir(parents=True, exist_ok=True)
    for name in ("aorta-surface.stl", "vmtk-centerlines.json", "README.md"):
        if (src / name).resolve() != (out / name).resolve():
            shutil.copyfile(src / name, out / name)
    spec.lumen = trimesh.load(out / "aorta-surface.stl", process=False, force="mesh")
    write_world(spec, out, {"lumen": "aorta-surface.stl"})
    made.append(spec.id)
    return made


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE, help="folder to write worlds into")
    ap.add_argument("--shared", type=Path, default=None, help="folder with the VMTK aorta data")
    a = ap.parse_args()
    made = generate(a.out, a.shared)
    for m in made:
        print(f"wrote {a.out / m}")


if __name__ == "__main__":
    main()
