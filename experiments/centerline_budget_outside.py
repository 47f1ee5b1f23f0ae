"""The work-voxel pitch rule on fans of cones made outside the suite's generators.

Each lumen is a trunk (radius 2-3 mm, 30-50 mm long) with a sphere at its end and 2-4 cones
leaving it (30-60 mm long, tapering to tips 0.6-1.4 mm across), unioned with manifold3d, in a
random orientation: half of them with every cone in one plane (as a phantom is milled), half
in 3-D. Seeds 0-N; nothing here was tuned on them. The truth is the trunk's and each cone's
axis. Each lumen is extracted twice, in one process: with the default work budget
(``CenterlineSettings.work_voxels`` 2e6: the pitch coarsens toward 3.2 voxels across the
thinnest tip) and without it (five across, as before), and the rows give both::

    python experiments/centerline_budget_outside.py --n 24 > experiments/out/centerline_generality/times/budget_outside.txt

Columns: seed, layout, box voxels at five across (in the frame it is extracted in: a planar
fan is turned into the x-y plane first), pitch (mm) and seconds with and without the
budget, and for each the topology against the truth and the max deviation over the local
radius (outside the junction's overlap zone and the 1.5 r zones at the ends).
"""

from __future__ import annotations

import argparse
import math
import time

import manifold3d as mf
import networkx as nx
import numpy as np
import trimesh

from autonav.control.magnetics import perpendicular_basis
from autonav.geometry import auto_pitch, prepare_lumen
from autonav.planning.centerline import CenterlineSettings, extract_centerline, slab_rotation
from autonav.planning.compare import score_against_pieces
from autonav.world import TruthPiece


def _cone(a: np.ndarray, b: np.ndarray, r0: float, r1: float) -> mf.Manifold:
    z = (b - a) / np.linalg.norm(b - a)
    u, v = perpendicular_basis(z)  # (u, v, z) right-handed: the cone stays outward-wound
    m = mf.Manifold.cylinder(float(np.linalg.norm(b - a)), r0, r1, 48)
    return m.transform(np.column_stack([u, v, z, a]))


def _fan(seed: int, planar: bool) -> tuple[trimesh.Trimesh, list[TruthPiece], int]:
    rng = np.random.default_rng(seed)
    r0 = float(rng.uniform(2.0, 3.0))
    j = np.array([float(rng.uniform(30, 50)), 0.0, 0.0])
    k = int(rng.integers(2, 5))
    parts = [_cone(np.zeros(3), j, r0, r0), mf.Manifold.sphere(r0, 48).translate(tuple(j))]
    pieces = [TruthPiece((0.0, 0.0, 0.0), tuple(j), r0, r0)]
    dirs: list[np.ndarray] = []
    tries = 0
    while len(dirs) < k:
        tries += 1
        if tries % 200 == 0:  # the first directions left no room for the rest: draw them again
            dirs = []
        el = 0.0 if planar else math.radians(float(rng.uniform(-50, 50)))
        az = math.radians(float(rng.uniform(-75, 75)))
        d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        if all(np.degrees(np.arccos(np.clip(d @ e, -1, 1))) >= 30 for e in dirs):
            dirs.append(d)
    for d in dirs:
        tip = j + float(rng.uniform(30, 60)) * d
        r1 = float(rng.uniform(0.3, 0.7))
        parts.append(_cone(j, tip, r0, r1))
        pieces.append(TruthPiece(tuple(j), tuple(tip), r0, r1))
    g = mf.Manifold.batch_boolean(parts, mf.OpType.Add).to_mesh64()
    mesh = trimesh.Trimesh(np.asarray(g.vert_properties)[:, :3], np.asarray(g.tri_verts), process=False)
    # A random orientation: the grid sees the fan at any angle.
    q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    mesh.apply_transform(np.block([[q, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]))
    pieces = [
        TruthPiece(
            tuple(q @ np.asarray(p.start_mm)), tuple(q @ np.asarray(p.end_mm)), p.radius_start_mm, p.radius_end_mm
        )
        for p in pieces
    ]
    return mesh, pieces, k


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=24)
    a = ap.parse_args()
    print("seed layout box_voxels_at_5 | budget: pitch s topology max_dev_r | none: pitch s topology max_dev_r")
    for seed in range(a.n):
        planar = seed % 2 == 0
        mesh, pieces, k = _fan(seed, planar)
        lumen = prepare_lumen(mesh, f"fan-{seed}")
        # In the frame the centerline is extracted in (a planar fan is turned into the x-y plane).
        rot = slab_rotation(lumen.mesh)
        v = np.asarray(lumen.mesh.vertices) @ (rot.T if rot is not None else np.eye(3))
        turned = trimesh.Trimesh(v, np.asarray(lumen.mesh.faces), process=False)
        fine = auto_pitch(turned, 1e12, 1e12, work_voxels=1e12)
        box = float(np.prod(turned.extents)) / fine**3
        row = [f"{seed:3d}", "planar" if planar else "3-d   ", f"{box:10.3g}"]
        for wv in (2e6, 1e12):
            t0 = time.perf_counter()
            cl = extract_centerline(lumen, CenterlineSettings(work_voxels=wv))
            dt = time.perf_counter() - t0
            g = nx.Graph(cl.graph)
            loops = cl.graph.number_of_edges() - g.number_of_nodes() + nx.number_connected_components(g)
            right = (len(cl.endpoints), len(cl.junctions), loops) == (k + 1, 1, 0)
            sc = score_against_pieces(cl, pieces, junction_zone="overlap")
            row += ["|", f"{cl.pitch_mm:.3f}", f"{dt:5.2f}", "right" if right else "WRONG", f"{sc.max_dev_rel:.3f}"]
        print(" ".join(row), flush=True)


if __name__ == "__main__":
    main()
